"""The demo's recordings are complete, readable tlogs (the fixture every replay test uses)."""

from pymavlink import mavutil
from test_replay_play import Listener

from autopilot.wire.link import MAVLINK, Link
from autopilot.wire.sim_link import SIM_ENDED_STATE
from tools.demo import GCS_TLOG, gcs_urls
from tools.replay_play import play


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
    # and once more after its last frame, to say the simulation has ended
    assert _types(demo_recording / "autopilot-sim.tlog", 2).get("HEARTBEAT") == 11 + 1


def test_gcs_tlog_holds_telemetry(demo_recording):
    kinds = _types(demo_recording / "autopilot-gcs0.tlog")
    assert kinds.get("HEARTBEAT", 0) >= 1
    assert kinds.get("NAMED_VALUE_FLOAT", 0) > 0 and kinds.get("ATTITUDE", 0) > 0


def test_mode_changes_are_in_the_sim_tlog_and_the_simulators_log(demo_recording):
    log = mavutil.mavlink_connection(str(demo_recording / "autopilot-sim.tlog"))
    texts = []
    while (m := log.recv_match(type="STATUSTEXT")) is not None:
        texts.append((m.get_srcSystem(), m.severity, m.text))
    assert texts == [(1, 6, "mode ENGAGED: scenario engagement at t = 2.000 s"),
                     (1, 6, "mode STANDBY: simulation ended")]
    sim_log = (demo_recording / "sim.log").read_text()
    assert "sim: autopilot [6]: mode ENGAGED: scenario engagement at t = 2.000 s" in sim_log


# --- the end of the flight and the ground station's log ----------------------------------
def _heartbeats(path, sysid: int = 1) -> list:
    log = mavutil.mavlink_connection(str(path))
    out = []
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        if m.get_srcSystem() == sysid:
            out.append(m)
    return out


def test_demo_ends_the_flight_in_standby_not_failsafe(demo_recording):
    """The last heartbeat a ground station got says STANDBY (the mode it had before engagement),
    system_status STANDBY, not armed; no FAILSAFE on the way; the autopilot exited by itself."""
    beats = _heartbeats(demo_recording / "autopilot-gcs0.tlog")
    first, last = beats[0], beats[-1]
    assert last.system_status == MAVLINK.MAV_STATE_STANDBY
    assert not last.base_mode & MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED
    assert last.custom_mode == first.custom_mode and first.system_status == MAVLINK.MAV_STATE_STANDBY
    assert MAVLINK.MAV_STATE_ACTIVE in {b.system_status for b in beats}  # it did fly engaged
    ap_log = (demo_recording / "autopilot.log").read_text()
    assert "FAILSAFE" not in ap_log and "CRITICAL" not in ap_log
    assert ap_log.strip().splitlines()[-1].endswith("final mode STANDBY")
    modes = [line for line in ap_log.splitlines() if line.startswith("autopilot: mode ")]
    assert modes == ["autopilot: mode ENGAGED: scenario engagement at t = 2.000 s",
                     "autopilot: mode STANDBY: simulation ended"]


def test_simulator_says_when_the_simulation_has_ended(demo_recording):
    sim_beats = _heartbeats(demo_recording / "autopilot-sim.tlog", sysid=2)
    assert [b.system_status for b in sim_beats].count(SIM_ENDED_STATE) == 1
    assert sim_beats[-1].system_status == SIM_ENDED_STATE


def test_the_played_gcs_log_gives_a_ground_station_the_flight(demo_recording):
    """``replay play`` of the README's example log over real UDP: a ground station gets the vehicle
    heartbeat in each of its modes, SYS_STATUS, attitude, air data, command, servo and the texts."""
    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    try:
        stats = play(str(demo_recording / GCS_TLOG), sender, sysid=1, speed=20.0)
    finally:
        sender.close()
        listener.close()
    parser = MAVLINK.MAVLink(None)
    got = [m for _, data in listener._datagrams for m in parser.parse_buffer(data) or []]
    assert stats.sent == len(got) > 0
    kinds = {m.get_type() for m in got}
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "VFR_HUD", "ATTITUDE_TARGET", "SERVO_OUTPUT_RAW",
            "NAMED_VALUE_FLOAT", "STATUSTEXT"} <= kinds
    beats = [m for m in got if m.get_type() == "HEARTBEAT"]
    assert all(b.type == MAVLINK.MAV_TYPE_FIXED_WING and b.autopilot != MAVLINK.MAV_AUTOPILOT_INVALID for b in beats)
    assert {b.system_status for b in beats} == {MAVLINK.MAV_STATE_STANDBY, MAVLINK.MAV_STATE_ACTIVE}
    assert any(b.base_mode & MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED for b in beats)  # armed while engaged
    assert beats[-1].system_status == MAVLINK.MAV_STATE_STANDBY
    assert [m.text for m in got if m.get_type() == "STATUSTEXT"] == [
        "mode ENGAGED: scenario engagement at t = 2.000 s", "mode STANDBY: simulation ended"]


def test_demo_without_gcs_still_keeps_a_ground_station_log():
    (url,) = gcs_urls(None)
    assert url.startswith("udpin:127.0.0.1:")
    assert gcs_urls(["udpout:127.0.0.1:14550"]) == ["udpout:127.0.0.1:14550"]
