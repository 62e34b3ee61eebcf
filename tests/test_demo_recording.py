"""The demo's recordings are complete, readable tlogs (the fixture every replay test uses)."""

from pymavlink import mavutil


def _types(path, sysid: int | None = None) -> dict[str, int]:
    log = mavutil.mavlink_connection(str(path))
    kinds: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        if sysid is None or m.get_srcSystem() == sysid:
            kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
    return kinds


def test_autopilot_sim_tlog_holds_both_directions_of_every_frame(demo_recording):
    kinds = _types(demo_recording / "autopilot-sim.tlog")
    frames = 641  # 10 s at 64 Hz, frames 0..640
    for name in ("ATTITUDE", "SCALED_PRESSURE", "SIM_STATE", "ACTUATOR_OUTPUT_STATUS", "HIL_ACTUATOR_CONTROLS"):
        assert kinds.get(name) == frames, (name, kinds.get(name))
    # display data at display rates over t = 0..10 s: one per 250 ms (0..40) and per 100 ms (0..100);
    # SERVO_OUTPUT_RAW both ways: the autopilot's PWM (system 1), the simulator's servo report (system 2)
    assert kinds.get("VFR_HUD") == 41
    assert _types(demo_recording / "autopilot-sim.tlog", 1).get("SERVO_OUTPUT_RAW") == 101
    assert _types(demo_recording / "autopilot-sim.tlog", 2).get("SERVO_OUTPUT_RAW") == 101
    # the simulator's heartbeat at 1 Hz of sensor time (t = 0..10 s) says it runs in lockstep
    assert _types(demo_recording / "autopilot-sim.tlog", 2).get("HEARTBEAT") == 11


def test_gcs_tlog_holds_telemetry(demo_recording):
    kinds = _types(demo_recording / "autopilot-gcs0.tlog")
    assert kinds.get("HEARTBEAT", 0) >= 1
    assert kinds.get("NAMED_VALUE_FLOAT", 0) > 0 and kinds.get("ATTITUDE", 0) > 0


def test_mode_changes_are_in_the_sim_tlog_and_the_simulators_log(demo_recording):
    log = mavutil.mavlink_connection(str(demo_recording / "autopilot-sim.tlog"))
    texts = []
    while (m := log.recv_match(type="STATUSTEXT")) is not None:
        texts.append((m.get_srcSystem(), m.severity, m.text))
    assert texts == [(1, 6, "mode ENGAGED: scenario engagement at t = 2.000 s")]
    sim_log = (demo_recording / "sim.log").read_text()
    assert "sim: autopilot [6]: mode ENGAGED: scenario engagement at t = 2.000 s" in sim_log
