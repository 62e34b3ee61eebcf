"""The log layer's pieces: the PWM map, the servo channel from a log's parameters, modes and
engagement as ArduPilot and pitchloop report them, segments; and an ArduPlane-like flight."""

from __future__ import annotations

import json
import math

import ardupilot_log
import numpy as np
import pytest
from paths import ROOT
from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot.vehicle.modes import Mode, custom_mode
from autopilot.wire.frames import SERVO_LIMIT_RAD, SIM_PWM, PwmMap, command_to_pwm_us
from tools import cli
from tools.logs.signals import FlightMode, Segment, ServoFlags, heartbeat_mode, segments, servo_channel
from tools.report import ReportOptions, build_report


def test_the_sim_links_pwm_map_is_the_formula_it_replaced():
    for pwm in range(900, 2101):
        assert SIM_PWM.command_rad(pwm) == (pwm - 1500.0) / 500.0 * SERVO_LIMIT_RAD
    for u in np.linspace(-0.6, 0.6, 1201).tolist():
        assert command_to_pwm_us(u) == int(round(1500.0 + 500.0 * max(-1.0, min(1.0, u / SERVO_LIMIT_RAD))))


def test_a_range_given_high_to_low_is_a_reversed_channel():
    pwm = PwmMap.from_range(2000.0, 1000.0)
    assert pwm.reversed and (pwm.min_us, pwm.trim_us, pwm.max_us) == (1000.0, 1500.0, 2000.0)
    assert pwm.command_rad(1000.0) == SERVO_LIMIT_RAD and pwm.command_rad(2000.0) == -SERVO_LIMIT_RAD
    assert pwm.pwm_us(SERVO_LIMIT_RAD) == 1000 and pwm.pwm_us(-SERVO_LIMIT_RAD) == 2000
    off_centre = PwmMap(1100.0, 1600.0, 1900.0)  # each side of the trim scales on its own
    assert off_centre.command_rad(1100.0) == -SERVO_LIMIT_RAD and off_centre.command_rad(1900.0) == SERVO_LIMIT_RAD
    with pytest.raises(ValueError, match="min < trim < max"):
        PwmMap(1500.0, 1500.0, 2000.0)
    with pytest.raises(ValueError, match="min < trim < max"):
        PwmMap.from_range(1000.0, 2000.0, trim_us=2100.0)


def test_the_servo_channel_comes_from_the_logs_parameters_unless_flags_say_otherwise():
    params = {"SERVO3_FUNCTION": 19.0, "SERVO3_MIN": 1100.0, "SERVO3_MAX": 1900.0, "SERVO3_TRIM": 1520.0,
              "SERVO3_REVERSED": 1.0, "SERVO2_FUNCTION": 4.0}
    ch = servo_channel(params)
    assert ch.number == 3 and ch.field_name == "servo3_raw"
    assert ch.pwm == PwmMap(1100.0, 1520.0, 1900.0, reversed=True)
    assert "SERVO3_FUNCTION = 19" in ch.how and "(reversed)" in ch.how
    assert servo_channel(params, reversed=True).pwm.reversed is False  # --reversed on a reversed output
    assert servo_channel(params, number=2).pwm == PwmMap()  # no SERVO2_MIN/MAX/TRIM in the log
    assert servo_channel({}).number == 2 and servo_channel({}).pwm == PwmMap()
    flagged = servo_channel(params, min_us=2000.0, max_us=1000.0, trim_us=1500.0)
    assert flagged.pwm == PwmMap(1000.0, 1500.0, 2000.0, reversed=False)  # reversed twice


def _heartbeat(autopilot: int, base: int, custom: int):
    return apm.MAVLink_heartbeat_message(apm.MAV_TYPE_FIXED_WING, autopilot, base, custom, 0, 3)


def test_engagement_is_armed_in_a_mode_that_holds_the_attitude():
    ap = apm.MAV_AUTOPILOT_ARDUPILOTMEGA
    armed, custom = apm.MAV_MODE_FLAG_SAFETY_ARMED, apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    manual, stab = apm.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED, apm.MAV_MODE_FLAG_STABILIZE_ENABLED
    assert heartbeat_mode(_heartbeat(ap, custom | manual | armed, 0)) == FlightMode("MANUAL", True, False)
    assert heartbeat_mode(_heartbeat(ap, custom | manual | stab | armed, 5)) == FlightMode("FBWA", True, True)
    assert heartbeat_mode(_heartbeat(ap, custom | manual | stab, 5)) == FlightMode("FBWA", False, False)
    generic = apm.MAV_AUTOPILOT_GENERIC
    assert heartbeat_mode(_heartbeat(generic, custom | armed, custom_mode(Mode.ENGAGED))) == \
        FlightMode("ENGAGED", True, True)
    assert heartbeat_mode(_heartbeat(generic, custom, custom_mode(Mode.FAILSAFE))) == \
        FlightMode("FAILSAFE", False, False)


def test_segments_cut_where_the_mode_changes():
    a, b = FlightMode("A", False, False), FlightMode("B", True, True)
    t = np.arange(6) * 0.5
    segs = segments(t, [None, a, a, b, b, a])
    assert [(s.mode, s.engaged, s.start_s, s.end_s, s.first, s.stop) for s in segs] == [
        ("(no HEARTBEAT yet)", False, 0.0, 0.5, 0, 1), ("A", False, 0.5, 1.5, 1, 3), ("B", True, 1.5, 2.5, 3, 5),
        ("A", False, 2.5, 2.5, 5, 6)]


@pytest.fixture(scope="module")
def plane_flight(tmp_path_factory):
    path = tmp_path_factory.mktemp("plane") / "plane.tlog"
    ardupilot_log.build_flight(path)
    return path


def test_an_arduplane_flight_is_reported_per_segment_with_exit_0(plane_flight, tmp_path, capsys):
    out_json = tmp_path / "r.json"
    rc = cli.main(["report", str(plane_flight), "--json", str(out_json), "--plot", str(tmp_path / "r.png")])
    rec = json.loads(out_json.read_text())
    assert rc == 0 and "Traceback" not in capsys.readouterr().err
    assert [(s["mode"], s["engaged"]) for s in rec["segments"]] == [
        ("MANUAL", False), ("FBWA", True), ("AUTO", True), ("MANUAL", False)]
    assert rec["sources"]["command u"].startswith("SERVO_OUTPUT_RAW servo2_raw, channel 2 (SERVO2_FUNCTION = 19")
    assert "(reversed)" in rec["sources"]["command u"]
    for seg in (s for s in rec["segments"] if s["engaged"]):
        assert seg["metrics"] is not None and seg["metrics"]["diverged"] is False
        # 25 m/s near sea level is about 8 psf: far below the schedule's 200 psf, clamped all along
        assert seg["clamped_s"] == pytest.approx(seg["duration_s"], abs=0.11) and "p below" in seg["clamped"]
        # theta - theta_c is the log's own 0.5 deg, dying out with a 5 s time constant
        assert 0.0 < seg["metrics"]["max_error_deg"] <= 0.5


def test_the_logs_reversal_gives_the_command_its_sign(plane_flight):
    rep = build_report(plane_flight)
    u, theta, theta_c = (rep.timeline.values(name) for name in ("u_rad", "theta_rad", "theta_c_rad"))
    ok = np.isfinite(u)
    expected = np.clip(-2.0 * (theta - theta_c), -SERVO_LIMIT_RAD, SERVO_LIMIT_RAD)
    # PWM = 1500 - 400 us x u / 0.446 rad, read back through SERVO2_MIN/TRIM/MAX/REVERSED: 1 us steps
    assert np.max(np.abs(u[ok] - expected[ok])) <= SERVO_LIMIT_RAD / 400 / 2 + 1e-12
    flipped = build_report(plane_flight, ReportOptions(servo=ServoFlags(reversed=True))).timeline.values("u_rad")
    assert np.allclose(flipped[ok], -u[ok])


def test_refly_of_the_arduplane_flight_compares_in_the_engaged_segments(plane_flight, tmp_path, capsys):
    out_json = tmp_path / "f.json"
    rc = cli.main(["replay", "refly", str(plane_flight), "--json", str(out_json)])
    rec = json.loads(out_json.read_text())
    assert rc == 0 and rec["kind"] == "foreign"
    engaged = [s for s in rec["segments"] if s["engaged"]]
    assert [s["mode"] for s in engaged] == ["FBWA", "AUTO"]
    assert all(s["compared"] > 0 for s in engaged)
    assert all(s["compared"] == 0 for s in rec["segments"] if not s["engaged"])
    assert math.isfinite(rec["diff_rms_deg"])


def test_servo_flags_are_checked_before_a_log_is_read():
    with pytest.raises(ValueError, match="--channel must be in 1..16"):
        ServoFlags(channel=17)
    with pytest.raises(ValueError, match="min < trim < max"):
        ServoFlags(min_us=1500.0, max_us=1500.0)
    assert not ServoFlags().explicit and ServoFlags(reversed=True).explicit


def test_pwm_flags_read_the_command_from_the_servo_output_even_beside_actuator_frames(demo_recording):
    """A pitchloop log has HIL_ACTUATOR_CONTROLS; a PWM flag asks for SERVO_OUTPUT_RAW, and gets it."""
    rep = build_report(demo_recording / "autopilot-sim.tlog", ReportOptions(servo=ServoFlags(min_us=2000.0,
                                                                                               max_us=1000.0)))
    source = rep.sources["command u"]
    assert source.startswith("SERVO_OUTPUT_RAW servo2_raw") and "(reversed)" in source


def test_an_elevator_function_outside_servo_output_raws_16_channels_is_not_the_channel():
    """SERVO17_FUNCTION = 19 (ArduPilot has 32 outputs) or a stray SERVO0_FUNCTION chose a channel
    SERVO_OUTPUT_RAW has no field for: an AttributeError traceback while reading the log."""
    for params in ({"SERVO17_FUNCTION": 19.0}, {"SERVO0_FUNCTION": 19.0}, {"SERVO\u00b2_FUNCTION": 19.0}):
        assert servo_channel(params).number == 2
    assert servo_channel({"SERVO17_FUNCTION": 19.0, "SERVO16_FUNCTION": 19.0}).number == 16


def test_a_logs_empty_pwm_range_is_refused_with_the_parameters_that_made_it():
    """SERVO2_MIN = SERVO2_MAX in a log gave 'PWM range must satisfy min < trim < max, got 1500 /
    1500 / 1500 us', as if a flag were wrong; the error now names the log's parameters and the fix."""
    with pytest.raises(ValueError, match=r"SERVO2_MIN = 1500 us, SERVO2_MAX = 1500 us\): give the range with --pwm"):
        servo_channel({"SERVO2_FUNCTION": 19.0, "SERVO2_MIN": 1500.0, "SERVO2_MAX": 1500.0})
    assert servo_channel({"SERVO2_MIN": 1500.0, "SERVO2_MAX": 1500.0}, min_us=1000.0, max_us=2000.0).pwm == PwmMap()
    with pytest.raises(ValueError, match=r"got 1000 / 2500 / 2000 us$"):  # a flag's own bad trim: as before
        servo_channel({}, trim_us=2500.0)


@pytest.mark.parametrize("command", [["report"], ["replay", "refly"]])
def test_engage_at_after_the_log_ends_is_an_error_not_a_flight_never_engaged(plane_flight, command, capsys):
    """--engage-at 100 on a 70 s log gave a report with no engaged segment (and --check its exit 1
    for a flight that failed), where the flag itself was wrong."""
    assert cli.main([*command, str(plane_flight), "--engage-at", "100"]) == 2
    err = capsys.readouterr().err
    assert "--engage-at 100 s is after the log's last" in err and "Traceback" not in err
    assert cli.main([*command, str(plane_flight), "--engage-at", "60"]) == 0


def test_the_review_plot_of_a_segment_whose_rms_is_undefined_is_drawn(plane_flight, tmp_path):
    """A NaN ATTITUDE inside an engaged segment's window makes its RMS e None (null in the JSON):
    report --plot died with a TypeError traceback formatting it."""
    from tools.metrics import compute_metrics
    from tools.review_plot import plot_review

    rep = build_report(plane_flight)
    t = np.arange(0.0, 10.0, 0.1)
    theta = np.where((t > 4.0) & (t < 5.0), np.nan, 0.0)
    rep.engaged[0].metrics = compute_metrics(t, theta, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t),
                                             np.zeros_like(t), 0.0, (3.0, 8.0))
    assert rep.engaged[0].metrics_dict()["rms_error_deg"] is None
    assert plot_review(rep, tmp_path / "r.png").stat().st_size > 0


def test_a_bound_on_an_undefined_rms_fails_the_check_without_a_traceback(plane_flight):
    """--max-rms-deg on a segment whose RMS e is None (a NaN pitch in its window) raised
    TypeError: '<=' not supported between 'NoneType' and 'float'."""
    from tools.metrics import compute_metrics

    rep = build_report(plane_flight)
    t = np.arange(0.0, 10.0, 0.1)
    theta = np.where((t > 4.0) & (t < 5.0), np.nan, 0.0)
    rep.engaged[0].metrics = compute_metrics(t, theta, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t),
                                             np.zeros_like(t), 0.0, (3.0, 8.0))
    failures = rep.check(max_rms_deg=1.0, max_error_deg=1.0)
    assert any("RMS e n/a deg > 1" in f for f in failures) and any("max e n/a deg > 1" in f for f in failures)


def test_a_flapping_modes_plot_names_a_few_segments_not_a_thousand():
    """A mode flapping at each heartbeat (1000 engaged segments of 200 s) wrote a thousand
    'RMS e' parts into the title and a thousand mode names over each other."""
    from types import SimpleNamespace

    import matplotlib.pyplot as plt

    from tools.report import SegmentReport
    from tools.review_plot import TITLE_SEGMENTS, review_title, shade_segments

    segs = [Segment(k, "FBWA" if k % 2 else "MANUAL", bool(k % 2), 0.1 * k, 0.1 * (k + 1), k, k + 1)
            for k in range(2000)] + [Segment(2000, "AUTO", True, 200.0, 260.0, 2000, 2600)]
    rep = SimpleNamespace(path="flap.tlog", engaged=[SegmentReport(s) for s in segs if s.engaged])
    title = review_title(rep)
    assert title.count("#") == TITLE_SEGMENTS and "995 more in the report" in title
    fig, ax = plt.subplots(2, 1)
    shade_segments(ax, segs)
    assert [t.get_text() for t in ax[0].texts] == ["AUTO"]
    plt.close(fig)


@pytest.mark.system
def test_report_and_refly_without_plot_do_not_import_matplotlib(plane_flight):
    """matplotlib was imported by every report and refly (2 s of a 7.6 s report of a 40 s flight)."""
    import os
    import subprocess
    import sys

    code = ("import sys; from tools import cli; "
            f"assert cli.main(['report', {str(plane_flight)!r}]) == 0; "
            f"assert cli.main(['replay', 'refly', {str(plane_flight)!r}]) == 0; "
            "sys.exit(3 if 'matplotlib' in sys.modules else 0)")
    root = ROOT
    env = {**os.environ, "PYTHONPATH": str(root)}
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, cwd=root, env=env).returncode == 0


def test_heartbeats_that_cannot_be_placed_in_time_are_not_called_absent(tmp_path):
    """The vehicle (system 1) sent HEARTBEATs but no timed message, its ATTITUDE came from system
    3: the report said 'the log has no HEARTBEAT of the vehicle', which the log contradicts."""
    import struct

    out = bytearray()
    mavs = {s: apm.MAVLink(None, srcSystem=s, srcComponent=1) for s in (1, 3)}
    base = apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | apm.MAV_MODE_FLAG_SAFETY_ARMED | apm.MAV_MODE_FLAG_STABILIZE_ENABLED
    for k in range(50):
        msgs = [(3, apm.MAVLink_attitude_message(100 * k, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0))]
        if k % 10 == 0:
            msgs.insert(0, (1, apm.MAVLink_heartbeat_message(apm.MAV_TYPE_FIXED_WING, apm.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                             base, 5, 4, 3)))
        for sysid, msg in msgs:
            out.extend(struct.pack(">Q", int((1_700_000_000.0 + 0.1 * k) * 1e6)) + bytes(msg.pack(mavs[sysid])))
    path = tmp_path / "untimed.tlog"
    path.write_bytes(bytes(out))
    how = build_report(path).sources["segments"]
    assert "no HEARTBEAT" not in how and "HEARTBEAT of system 1" in how and "cannot be placed" in how


@pytest.mark.parametrize("u", [math.nan, math.inf, -math.inf])
def test_a_non_finite_command_is_neutral_pwm_not_a_full_deflection(u):
    assert command_to_pwm_us(u) == 1500
    assert PwmMap.from_range(2000.0, 1000.0, trim_us=1480.0).pwm_us(u) == 1480


def test_a_logged_integer_parameter_is_decoded_as_its_sender_encoded_it():
    """pitchloop now and PX4: the integer's bytes; ArduPilot and pitchloop's logs of before: the value."""
    from autopilot.gcs.params import int_to_wire
    from tools.logs.signals import param_value

    def pv(x: float, kind: int = apm.MAV_PARAM_TYPE_INT32):
        return apm.MAVLink_param_value_message(b"FS_TIMEOUT_MS", x, kind, 1, 0)

    generic, ardupilot, px4 = apm.MAV_AUTOPILOT_GENERIC, apm.MAV_AUTOPILOT_ARDUPILOTMEGA, apm.MAV_AUTOPILOT_PX4
    assert param_value(pv(int_to_wire(150)), generic) == 150.0  # bytewise: a denormal
    assert param_value(pv(150.0), generic) == 150.0  # C cast, as pitchloop logged it before
    assert param_value(pv(150.0), ardupilot) == 150.0
    assert param_value(pv(int_to_wire(150)), px4) == 150.0
    assert param_value(pv(int_to_wire(-7)), None) == -7.0  # a NaN's bytes
    assert param_value(pv(0.25, apm.MAV_PARAM_TYPE_REAL32), generic) == 0.25
