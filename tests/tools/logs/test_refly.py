"""``pitchloop replay refly`` on the demo's real tlogs: exact for pitchloop logs, side by side for
foreign ones, clear about damaged ones (run through ``tools.cli.main``)."""

from __future__ import annotations

import dataclasses
import json
import math
import struct

import ardupilot_log
import pytest
from test_tlog_reader import (
    CUT_RECORD,
    FRAMES,
    RECORDS,
    UNKNOWN_ID,
    cut_mid_record,
    record_offsets,
    records_and_messages,
    with_second_vehicle,
    with_unknown_ids,
)

from autopilot.loop.pitch_loop import CONTROLLERS, PitchLoop
from autopilot.wire.frames import SERVO_LIMIT_RAD, SensorFrame, command_to_pwm_us
from autopilot.wire.link import MAVLINK
from autopilot.wire.sim_link import CONTROL_U, SensorFrameDecoder
from tools import cli
from tools.logs.reader import iter_records
from tools.replay import ReflyOptions, refly

ENGAGED = FRAMES - 128  # engaged from t = 2 s: frames 128..640
PWM_STEP_DEG = math.degrees(SERVO_LIMIT_RAD / 500.0)  # one microsecond of PWM


def _run(capsys, tmp_path, *argv: str) -> tuple[int, dict, str, str]:
    out_json = tmp_path / "refly.json"
    rc = cli.main(["replay", "refly", *argv, "--json", str(out_json)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return rc, json.loads(out_json.read_text()) if out_json.exists() else {}, captured.out, captured.err


@pytest.mark.parametrize("name", ["autopilot-sim.tlog", "sim.tlog"])
def test_pitchloop_tlog_reflies_bit_for_bit(demo_recording, capsys, tmp_path, name):
    rc, rec, out, err = _run(capsys, tmp_path, str(demo_recording / name))
    assert rc == 0, err
    assert rec["kind"] == "pitchloop" and rec["exact"] is True
    assert rec["compared"] == FRAMES and rec["mismatches"] == 0 and rec["frames"] == FRAMES
    assert rec["engaged_frames"] == ENGAGED
    assert rec["unanswered"] == 0 and rec["unmatched_answers"] == 0
    assert rec["diff_max_deg"] == 0.0 and rec["vehicle_sysid"] == 1
    assert [(g["mode"], g["engaged"], g["start_s"], g["frames"], g["mismatches"]) for g in rec["segments"]] == [
        ("STANDBY", False, 0.0, FRAMES - ENGAGED, 0), ("ENGAGED", True, 2.0, ENGAGED, 0)]
    assert "mismatches (bit for bit)" in out and "SensorFrameDecoder" in out
    assert err.strip().startswith(f"refly {name}:")  # the one final line when not on a terminal


def test_refly_api_keeps_traces_and_plots(demo_recording, tmp_path):
    result = refly(demo_recording / "autopilot-sim.tlog", ReflyOptions(keep_traces=True))
    assert result.exact and len(result.traces.time_s) == FRAMES
    assert result.traces.recorded_u_rad == result.traces.reflown_u_rad
    assert sum(result.traces.engaged) == ENGAGED and result.traces.time_s[128] == 2.0
    rc = cli.main(["replay", "refly", str(demo_recording / "autopilot-sim.tlog"), "--plot", str(tmp_path / "r.png")])
    assert rc == 0 and (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_changed_parameter_is_seen_as_mismatches(demo_recording, capsys, tmp_path):
    path = str(demo_recording / "autopilot-sim.tlog")
    rc, rec, _, _ = _run(capsys, tmp_path, path, "--param", "PTCH_LAMBDA=8")
    assert rc == 0  # the comparison is written; --check judges it
    assert rec["compared"] == FRAMES and 0 < rec["mismatches"] <= ENGAGED
    assert rec["first_mismatch"]["time_boot_ms"] >= 2000 and rec["diff_max_deg"] > 0
    standby, engaged = rec["segments"]
    assert standby["mismatches"] == 0 and engaged["mismatches"] == rec["mismatches"]
    rc, _, out, _ = _run(capsys, tmp_path, path, "--param", "PTCH_LAMBDA=8", "--check")
    assert rc == 1 and f"check: FAIL: {rec['mismatches']} of {FRAMES} frames differ" in out
    rc, _, out, _ = _run(capsys, tmp_path, path, "--check")
    assert rc == 0 and "check: pass (1 engaged segment)" in out


def _servo_every_frame(src, dst) -> None:
    """Copy ``src`` as the log of an autopilot that sends SERVO_OUTPUT_RAW with every answer: after
    each HIL_ACTUATOR_CONTROLS record, a SERVO_OUTPUT_RAW (packed by pymavlink as system 1) with
    its command as PWM on channel 2; the recorded 10 Hz SERVO_OUTPUT_RAW records are left out."""
    mav = MAVLINK.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()
    for record, msg in records_and_messages(src):
        if msg.get_type() == "SERVO_OUTPUT_RAW":
            continue
        out += record
        if msg.get_type() == "HIL_ACTUATOR_CONTROLS":
            pwm = command_to_pwm_us(msg.controls[CONTROL_U] * SERVO_LIMIT_RAD)
            servo = MAVLINK.MAVLink_servo_output_raw_message(msg.time_usec & 0xFFFFFFFF, 0, 1500, pwm,
                                                             1500, 1500, 1500, 1500, 1500, 1500)
            out += record[:8] + servo.pack(mav)
    dst.write_bytes(bytes(out))


def test_foreign_path_on_servo_pwm_is_within_pwm_quantisation(demo_recording, capsys, tmp_path):
    """The demo log as another autopilot's, with SERVO_OUTPUT_RAW each frame: channel 2, PWM 1000-2000."""
    path = tmp_path / "pwm.tlog"
    _servo_every_frame(demo_recording / "autopilot-sim.tlog", path)
    rc, rec, out, _ = _run(capsys, tmp_path, str(path), "--foreign",
                           "--channel", "2", "--pwm-min", "1000", "--pwm-max", "2000", "--engage-at", "2")
    assert rc == 0
    assert rec["kind"] == "foreign" and rec["exact"] is None
    assert rec["frames"] == FRAMES and rec["engaged_frames"] == ENGAGED and rec["compared"] == ENGAGED
    assert rec["diff_max_deg"] <= PWM_STEP_DEG  # within 0.446/500 rad
    assert rec["diff_max_deg"] <= PWM_STEP_DEG / 2 + 1e-9  # rounded to the nearest microsecond
    assert rec["correlation"] > 0.999
    used = " ".join(rec["used"])
    assert "SERVO_OUTPUT_RAW servo2_raw, channel 2 (--channel), PWM range from the flags" in used
    assert "SCALED_PRESSURE" in used
    assert "zero-order hold" in used and "engaged from t = 2 s (--engage-at)" in used
    assert "64 Hz ticks stepped" in out


def test_foreign_path_on_hil_controls_and_on_vfr_hud_air_data(demo_recording, capsys, tmp_path):
    path = str(demo_recording / "autopilot-sim.tlog")
    rc, rec, _, _ = _run(capsys, tmp_path, path, "--foreign", "--engage-at", "2")
    assert rc == 0 and rec["compared"] == ENGAGED
    assert rec["diff_max_deg"] < 1e-6  # float32 of the same command
    rc, rec, _, _ = _run(capsys, tmp_path, path, "--foreign", "--engage-at", "2", "--air-data", "vfr")
    assert rc == 0 and "VFR_HUD airspeed (taken as true airspeed) and alt" in " ".join(rec["used"])
    assert rec["compared"] == ENGAGED and rec["correlation"] > 0.99
    # Without --engage-at, the sim link's heartbeats say when. A HEARTBEAT has no boot time: its
    # sample time is the tlog's host time, so it is as late as the autopilot's send and the logger's
    # write after the engaging frame, and at 4x lockstep each ms of that latency is 4 ms of sensor
    # time. On a loaded 2-core machine it has been 31 ms of sensor time (2 frames); the bound is
    # 0.1 s (6 frames, 25 ms of host latency). The simulator's end makes the autopilot send STANDBY,
    # which may be logged before the last frame's answer: one frame fewer at the end.
    rc, rec, _, _ = _run(capsys, tmp_path, path, "--foreign")
    assert rc == 0 and "HEARTBEAT says its pitch loop flies" in " ".join(rec["used"])
    [engaged] = [g for g in rec["segments"] if g["engaged"]]
    assert engaged["mode"] == "ENGAGED" and 2.0 <= engaged["start_s"] <= 2.1
    late = round((engaged["start_s"] - 2.0) * 64)
    assert ENGAGED - late - 2 <= rec["engaged_frames"] <= ENGAGED - late


def test_ground_station_tlog_is_a_foreign_log_at_its_own_rates(demo_recording, capsys, tmp_path):
    rc, rec, _, _ = _run(capsys, tmp_path, str(demo_recording / "autopilot-gcs0.tlog"))
    assert rc == 0 and rec["kind"] == "foreign"
    used = " ".join(rec["used"])
    assert "VFR_HUD airspeed" in used and "ATTITUDE_TARGET" in used and "SERVO_OUTPUT_RAW servo2_raw" in used
    assert "HEARTBEAT says its pitch loop flies" in used
    assert rec["frames"] > 0 and rec["compared"] > 0


def test_truncated_tlog_gives_the_frames_before_the_cut_and_says_where(demo_recording, capsys, tmp_path):
    cut = tmp_path / "cut.tlog"
    start = cut_mid_record(demo_recording / "autopilot-sim.tlog", cut)
    rc, rec, _, err = _run(capsys, tmp_path, str(cut))
    assert rc == 0
    assert "warning: cut.tlog: truncated: cut in the middle of a record" in err
    assert f"starting at byte {start}" in err
    frames_before = round(CUT_RECORD * FRAMES / RECORDS)
    assert rec["mismatches"] == 0 and frames_before - 1 <= rec["compared"] <= frames_before + 1
    assert rec["log"]["truncation"]["offset_bytes"] == start


def test_unknown_ids_are_skipped_with_a_message(demo_recording, capsys, tmp_path):
    path = tmp_path / "unknown.tlog"
    n = with_unknown_ids(demo_recording / "autopilot-sim.tlog", path)
    rc, rec, _, err = _run(capsys, tmp_path, str(path))
    assert rc == 0
    assert f"warning: unknown.tlog: unknown message ids (all dialect): {UNKNOWN_ID} x{n}" in err
    assert rec["compared"] == FRAMES and rec["mismatches"] == 0


def test_two_vehicles_default_to_the_autopilot_and_sysid_picks_the_other(demo_recording, capsys, tmp_path):
    path = tmp_path / "two.tlog"
    with_second_vehicle(demo_recording / "autopilot-sim.tlog", path)
    rc, rec, out, err = _run(capsys, tmp_path, str(path))
    assert rc == 0
    assert "note: two.tlog: 2 vehicles: 1 (FIXED_WING/GENERIC" in err and "choose one with --sysid" in err
    assert rec["vehicle_sysid"] == 1 and "the default vehicle id" in out
    assert rec["compared"] == FRAMES and rec["mismatches"] == 0
    rc, rec, _, _ = _run(capsys, tmp_path, str(path), "--sysid", "3", "--sim-sysid", "4")
    assert rc == 0 and rec["vehicle_sysid"] == 3
    assert rec["compared"] == FRAMES and rec["mismatches"] == 0
    rc, _, _, err = _run(capsys, tmp_path, str(path), "--sysid", "9")
    assert rc == 2 and "no messages from system id 9" in err


def test_empty_and_missing_tlogs_exit_2_with_a_clear_message(capsys, tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    rc, rec, out, err = _run(capsys, tmp_path, str(empty))
    assert rc == 2 and rec == {}
    assert "pitchloop replay refly: error:" in err and "empty.tlog: empty file (0 bytes)" in err
    rc, _, _, err = _run(capsys, tmp_path, str(tmp_path / "missing.tlog"))
    assert rc == 2 and "missing.tlog: no such file" in err


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_loop_ignores_the_vfr_hud_fields_refly_does_not_decode(demo_recording, controller):
    """refly skips VFR_HUD (airspeed, alt, climb) in pitchloop logs: the loop must not read them."""
    decoder = SensorFrameDecoder()
    frames = [f for _, m in iter_records(demo_recording / "autopilot-sim.tlog")
              if isinstance(f := decoder.feed(m), SensorFrame)]  # not resends
    assert len(frames) == FRAMES and all(math.isfinite(f.airspeed_m_s) for f in frames)
    with_hud, without = PitchLoop(controller=controller), PitchLoop(controller=controller)
    for f in frames:
        bare = dataclasses.replace(f, airspeed_m_s=math.nan, alt_m=math.nan, climb_m_s=math.nan)
        a = with_hud.step(f, f.time_s >= 2.0).to_controls()
        b = without.step(bare, f.time_s >= 2.0).to_controls()
        assert a == b


def _decimate(src, dst, keep_every: int) -> None:
    """Copy ``src`` keeping the sensor and command messages of every ``keep_every``-th frame only:
    a log at 64 / keep_every Hz, as another autopilot's telemetry would be."""
    out = bytearray()
    for record, msg in records_and_messages(src):
        ms = getattr(msg, "time_boot_ms", None)
        if ms is None and msg.get_type() in ("SERVO_OUTPUT_RAW", "HIL_ACTUATOR_CONTROLS", "ACTUATOR_OUTPUT_STATUS"):
            ms = msg.time_usec // 1000
        frame = -(-ms * 64 // 1000) if ms is not None else None  # ms = floor(k * 1000 / 64)
        if frame is None or frame % keep_every == 0:
            out += record
    dst.write_bytes(bytes(out))


def test_foreign_log_at_16_hz_is_resampled_to_64_hz(demo_recording, capsys, tmp_path):
    pwm, path = tmp_path / "pwm.tlog", tmp_path / "16hz.tlog"
    _servo_every_frame(demo_recording / "autopilot-sim.tlog", pwm)
    _decimate(pwm, path, 4)
    rc, rec, _, _ = _run(capsys, tmp_path, str(path), "--foreign", "--channel", "2", "--engage-at", "2")
    assert rc == 0
    assert rec["frames"] == FRAMES and rec["compared"] == ENGAGED  # 64 Hz ticks from 16 Hz samples
    assert "ATTITUDE at 16.0 Hz over 10.0 s, 161 air-data samples, 161 recorded commands" in rec["notes"]
    # Open loop: the re-flown u_dyn integrates on held samples and nothing pulls it back to the
    # recorded flight, so the commands drift apart (RMS about 5 deg here) but stay correlated.
    assert rec["correlation"] > 0.5


# --- vehicles that are not (only) fixed wings ----------------------------------------------------
@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    return ardupilot_log.write_flights(tmp_path_factory.mktemp("vehicles"))


def test_refly_check_of_an_ardusub_log_reflies_nothing_and_passes(flights, capsys, tmp_path):
    """An ArduSub's thrusters were compared with the pitch loop's elevator, and water pressure fed its
    air data; now nothing of it is re-flown, and --check has nothing to fail."""
    rc, rec, out, _ = _run(capsys, tmp_path, str(flights["sub"]), "--check")
    assert rc == 0 and "check: pass (0 engaged segments; what was not judged is listed above)" in out
    assert rec["fixed_wing"] is False and rec["frames"] == rec["compared"] == 0 and rec["segments"] == []
    assert rec["not_judged"] == ["the whole log: not a fixed-wing pitch loop: MAV_TYPE_SUBMARINE, a submarine: "
                                 "the controller was not re-flown, nothing compared"]
    assert "not judged: the whole log: not a fixed-wing pitch loop" in out and rec["records"] > 3000


def test_refly_of_a_quadplane_compares_its_fixed_wing_segments_only(flights, capsys, tmp_path):
    rc, rec, out, _ = _run(capsys, tmp_path, str(flights["quadplane"]), "--check")
    assert rc == 0 and "check: pass (2 engaged segments; what was not judged is listed above)" in out
    modes = [(g["mode"], g["engaged"], bool(g["not_judged"])) for g in rec["segments"]]
    assert modes == [("QSTABILIZE", False, True), ("QHOVER", False, True), ("FBWA", True, False),
                     ("AUTO", True, False), ("QLAND", False, True)]
    for g in rec["segments"]:
        assert (g["compared"] > 0) == g["engaged"], g
    assert rec["compared"] == sum(g["compared"] for g in rec["segments"]) == rec["engaged_frames"]
    assert rec["not_judged"][0].startswith("3 segments (QSTABILIZE, QHOVER, QLAND; ")
    assert "QLAND (not judged)" in out


def _hil_vehicle_log(path, bad_command: float | None, hud_alt_m: float = 1000.0) -> None:
    """A foreign vehicle (system 1, ArduPlane FBWA, armed) that sends its own HIL_ACTUATOR_CONTROLS:
    20 s at 50 Hz of ATTITUDE and the command u = 0.01 sin(t), VFR_HUD at 10 Hz. ``bad_command``
    replaces the five commands of t = 15.00 .. 15.08 s."""
    from pymavlink.dialects.v20 import ardupilotmega as apm

    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    out = bytearray()

    def put(ms: int, msg) -> None:
        out.extend(struct.pack(">Q", int(ardupilot_log.T0_S * 1e6) + ms * 1000) + bytes(msg.pack(mav)))
        mav.seq = (mav.seq + 1) % 256

    armed = (apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | apm.MAV_MODE_FLAG_STABILIZE_ENABLED
             | apm.MAV_MODE_FLAG_SAFETY_ARMED)
    for k in range(1000):
        ms = 20 * k
        t = ms / 1000.0
        if k % 50 == 0:
            put(ms, apm.MAVLink_heartbeat_message(apm.MAV_TYPE_FIXED_WING, apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                  armed, 5, apm.MAV_STATE_ACTIVE, 3))
        put(ms, apm.MAVLink_attitude_message(ms, 0.0, math.radians(3 * math.sin(0.5 * t)), 0.0, 0.0,
                                             math.radians(1.5 * math.cos(0.5 * t)), 0.0))
        if k % 5 == 0:
            put(ms, apm.MAVLink_vfr_hud_message(40.0, 40.0, 0, 50, hud_alt_m, 0.0))
        controls = [0.0] * 16
        controls[CONTROL_U] = bad_command if bad_command is not None and 750 <= k < 755 else 0.01 * math.sin(t)
        put(ms, apm.MAVLink_hil_actuator_controls_message(ms * 1000, controls, 0, 0))
    path.write_bytes(bytes(out))


@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_recorded_command_is_not_compared_and_cannot_pass_the_check(capsys, tmp_path, bad):
    """Five NaN (or inf) commands of a foreign log were compared: the RMS became NaN (inf), and NaN
    passed ``--max-rms-diff-deg`` (NaN > bound is False). Now the ticks that hold them are left out
    and said so, and the rest is compared as in the same log with those commands finite."""
    clean, damaged = tmp_path / "clean.tlog", tmp_path / "damaged.tlog"
    _hil_vehicle_log(clean, None)
    _hil_vehicle_log(damaged, bad)
    rc, ref, _, _ = _run(capsys, tmp_path, str(clean))
    assert rc == 0 and ref["kind"] == "foreign" and ref["compared"] == ref["engaged_frames"] == 1280
    rc, rec, out, _ = _run(capsys, tmp_path, str(damaged))
    # The commands of 15.00 .. 15.08 s hold until the next at 15.10 s: the ticks k / 64 s in
    # [15.00, 15.10), k = 960 .. 966, seven of them.
    assert rec["engaged_frames"] == 1280 and rec["compared"] == 1280 - 7
    assert "5 recorded commands not finite" in out
    assert math.isfinite(rec["diff_rms_deg"]) and math.isfinite(rec["correlation"])
    bound = 0.5 * rec["diff_rms_deg"]
    rc, _, out, _ = _run(capsys, tmp_path, str(damaged), "--max-rms-diff-deg", f"{bound:.6g}")
    assert rc == 1 and "check: FAIL: segment 0 (FBWA): RMS difference" in out


def _two_flights(src, dst, end_heartbeat: bool) -> None:
    """The demo's autopilot-sim.tlog twice, the second copy 3 s of log time after the first: what the
    autopilot records when a second simulator flies the same flight after the first one ended (its
    clock from 0, answered by a loop started over). ``end_heartbeat=False`` drops the simulator's
    "simulation ended" HEARTBEATs, as when it is killed: the autopilot then goes by the silence."""
    from autopilot.wire.sim_link import SIM_ENDED_STATE, SIM_SYSTEM_ID

    data = src.read_bytes()
    offsets = record_offsets(data) + [len(data)]
    records = []
    for at, end in zip(offsets, offsets[1:], strict=False):
        msg = MAVLINK.MAVLink(None).parse_char(data[at + 8:end])
        ended = (msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == SIM_SYSTEM_ID
                 and msg.system_status == SIM_ENDED_STATE)
        if end_heartbeat or not ended:
            records.append((struct.unpack_from(">Q", data, at)[0], data[at + 8:end]))
    span_us = records[-1][0] - records[0][0] + 3_000_000
    dst.write_bytes(b"".join(struct.pack(">Q", t + shift) + pkt for shift in (0, span_us) for t, pkt in records))


@pytest.mark.parametrize("end_heartbeat", [True, False], ids=["simulation-ended", "simulator-killed"])
def test_a_second_simulator_in_the_log_is_a_new_flight_reflown_bit_for_bit(demo_recording, capsys, tmp_path,
                                                                          end_heartbeat):
    """The autopilot takes a simulator whose clock starts again, after "simulation ended" or a
    silence, as a new flight and starts its loop over. refly did not: the new flight's answers
    (time_usec back at the start) were dropped as resends, its frames stepped on the old loop
    state and counted unanswered, and ``--check`` passed on the first flight alone. Now both
    flights are re-flown and compared, bit for bit, the second's times after the first's."""
    two = tmp_path / "two.tlog"
    _two_flights(demo_recording / "autopilot-sim.tlog", two, end_heartbeat)
    rc, rec, out, err = _run(capsys, tmp_path, str(two), "--check")
    assert rc == 0, out + err
    assert rec["frames"] == rec["compared"] == 2 * FRAMES and rec["mismatches"] == 0
    assert rec["engaged_frames"] == 2 * ENGAGED and rec["unanswered"] == 0 and rec["unmatched_answers"] == 0
    second = 10.0 + 1 / 64  # the first flight's last frame is at 10 s; the second starts a frame later
    assert [(g["mode"], g["start_s"], g["frames"]) for g in rec["segments"]] == [
        ("STANDBY", 0.0, 128), ("ENGAGED", 2.0, ENGAGED), ("STANDBY", second, 128), ("ENGAGED", second + 2.0, ENGAGED)]
    assert "1 new simulator(s)" in out


def test_vfr_hud_air_data_outside_the_isa_range_is_said_not_clamped_silently(capsys, tmp_path):
    """An altitude of -100 km flew as the ISA's -1000 m, with nothing said: the result equalled a sane log's."""
    sane, odd = tmp_path / "sane.tlog", tmp_path / "odd.tlog"
    _hil_vehicle_log(sane, None)
    _hil_vehicle_log(odd, None, hud_alt_m=-100_000.0)
    _, _, out, _ = _run(capsys, tmp_path, str(sane), "--air-data", "vfr")
    assert "VFR_HUD samples outside" not in out
    rc, _, out, _ = _run(capsys, tmp_path, str(odd), "--air-data", "vfr")
    assert rc == 0 and "200 VFR_HUD samples outside the ISA's -1000 to 20000 m" in out
