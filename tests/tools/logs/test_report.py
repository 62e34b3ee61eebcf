"""``pitchloop report`` on the demo's real tlogs: its metrics are the in-process run's."""

from __future__ import annotations

import json
import math

import ardupilot_log
import numpy as np
import pytest
from test_tlog_reader import FRAMES, cut_mid_record, record_offsets

from sim_bridge.envelope import get_point
from tools import cli
from tools.closed_loop import run_closed_loop
from tools.metrics import METRIC_NAMES, compute_metrics
from tools.report import build_report

# SIM_STATE and HIL_ACTUATOR_CONTROLS carry float32: |theta|, |theta_c| < 0.0625 rad, so each is
# within half a float32 ulp (2^-29 rad) of the in-process float64, and one sample's error within 2^-28.
F32_ERROR_DEG = math.degrees(2.0**-28)


@pytest.fixture(scope="module")
def in_process():
    """The demo's default flight in process: point a, one run, seed 0."""
    return run_closed_loop(get_point("a"), runs=1, seed=0)


def _report(capsys, tmp_path, *argv: str) -> tuple[int, dict, str, str]:
    out_json = tmp_path / "report.json"
    rc = cli.main(["report", *argv, "--json", str(out_json)])
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err
    return rc, json.loads(out_json.read_text()) if out_json.exists() else {}, captured.out, captured.err


def test_report_metrics_agree_with_the_in_process_run(demo_recording, in_process, capsys, tmp_path):
    png = tmp_path / "report.png"
    rc, rec, out, _ = _report(capsys, tmp_path, str(demo_recording / "autopilot-sim.tlog"), "--plot", str(png))
    assert rc == 0
    assert rec["samples"] == FRAMES and rec["engage_s"] == 2.0 and rec["kind"] == "pitchloop"
    assert rec["sources"]["theta, q"].startswith("true state: SIM_STATE")
    assert rec["sources"]["servo v"] == "ACTUATOR_OUTPUT_STATUS actuator[0]"
    assert rec["sources"]["theta_c, dtheta_c"] == "HIL_ACTUATOR_CONTROLS controls[3], controls[4]"
    assert "recomputed" in rec["sources"]["sigma"] and "recomputed" in rec["sources"]["K1"]
    ref = in_process.metrics.summary()
    assert [(g["mode"], g["engaged"], g["start_s"]) for g in rec["segments"]] == [("STANDBY", False, 0.0),
                                                                                 ("ENGAGED", True, 2.0)]
    got = rec["segments"][1]["metrics"]
    assert got["diverged"] is False and ref["diverged_runs"] == 0
    for name in ("rms_error_deg", "q_rms_error_deg_s", "servo_reversals_per_s", "convergence_time_s"):
        assert got[name] == pytest.approx(ref[name]["mean"], rel=1e-6, abs=0.0), name
    # The maximum is one sample's error, so float32 rounding shows in full there (2.6e-6 relative).
    assert abs(got["max_error_deg"] - ref["max_error_deg"]["mean"]) <= F32_ERROR_DEG
    assert "RMS e deg" in out and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_report_metrics_equal_the_in_process_metrics_of_float32_traces(demo_recording, in_process):
    """What the tlog holds is the in-process traces rounded to float32: the same metrics, exactly."""
    def f32(a):
        return np.asarray(a, dtype=np.float32).astype(np.float64)

    r = in_process
    ref = compute_metrics(r.time_s, f32(r.theta_rad), f32(r.theta_c_rad), f32(r.q_rad_s), f32(r.dtheta_c_rad_s),
                          f32(r.v_rad), r.scenario.engage_s).summary()
    rep = build_report(demo_recording / "autopilot-sim.tlog")
    assert rep.timeline.exact and np.array_equal(rep.timeline.time_s, r.time_s)
    [segment] = rep.engaged
    got = segment.metrics.summary()
    for name in METRIC_NAMES:
        assert got[name]["mean"] == ref[name]["mean"], name
    s = {name: rep.timeline.values(name) for name in ("engaged", "sigma", "p_psf", "mach", "K1", "K2")}
    engaged = s["engaged"]
    assert np.isfinite(s["sigma"][engaged]).all() and np.isnan(s["sigma"][~engaged]).all()
    assert np.all((s["p_psf"] > 195.0) & (s["p_psf"] < 230.0)) and np.all(abs(s["mach"] - 0.4) < 0.02)
    assert np.all((s["K1"] > 0) & (s["K2"] > 0))


def test_ground_station_tlog_reports_from_measured_attitude_and_named_values(demo_recording, capsys, tmp_path):
    rc, rec, out, _ = _report(capsys, tmp_path, str(demo_recording / "autopilot-gcs0.tlog"))
    assert rc == 0 and rec["kind"] == "foreign"
    src = rec["sources"]
    assert src["theta, q"].startswith("measured: ATTITUDE")
    assert src["sigma"] == "NAMED_VALUE_FLOAT sigma" and src["K1"] == "NAMED_VALUE_FLOAT K1"
    assert src["p"] == "NAMED_VALUE_FLOAT p_psf" and src["Mach"] == "NAMED_VALUE_FLOAT mach"
    assert src["theta_c, dtheta_c"].startswith("ATTITUDE_TARGET")
    assert src["servo v"].startswith("the command") and src["command u"].startswith("SERVO_OUTPUT_RAW servo2_raw")
    assert src["segments"] == "mode and engagement: HEARTBEAT of system 1"
    [engaged] = [g for g in rec["segments"] if g["engaged"]]
    assert engaged["mode"] == "ENGAGED" and rec["segments"][-1]["mode"] == "STANDBY"
    assert "measured attitude and the command (not the true state)" in engaged["note"]
    assert engaged["metrics"]["rms_error_deg"] < 0.5


def test_truncated_tlog_reports_what_remains_and_warns(demo_recording, capsys, tmp_path):
    cut = tmp_path / "cut.tlog"
    start = cut_mid_record(demo_recording / "autopilot-sim.tlog", cut, record=3100)  # about frame 574 of 641
    rc, rec, _, err = _report(capsys, tmp_path, str(cut))
    assert rc == 0
    assert "warning: cut.tlog: truncated: cut in the middle of a record" in err and f"byte {start}" in err
    assert 560 <= rec["samples"] < FRAMES and rec["segments"][1]["metrics"] is not None


def test_a_log_that_ends_before_the_window_has_no_metrics_but_a_report(demo_recording, capsys, tmp_path):
    cut = tmp_path / "short.tlog"
    cut_mid_record(demo_recording / "autopilot-sim.tlog", cut, record=1000)
    rc, rec, out, _ = _report(capsys, tmp_path, str(cut))
    engaged = rec["segments"][1]
    assert rc == 0 and engaged["engaged"] and engaged["metrics"] is None
    assert "no metrics: no samples in the metric window" in engaged["note"]
    assert _report(capsys, tmp_path, str(cut), "--check")[0] == 1
    rc, rec, _, _ = _report(capsys, tmp_path, str(cut), "--window", "0", "0.5")
    assert rc == 0 and rec["segments"][1]["metrics"] is not None


def test_empty_tlog_exits_2(capsys, tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    rc, rec, _, err = _report(capsys, tmp_path, str(empty))
    assert rc == 2 and rec == {} and "pitchloop report: error:" in err and "empty file (0 bytes)" in err


def _segment_report(seg, t_s, out, window_s, truth):
    """One segment's report from whole arrays (``out`` as a report's pass computes them), fed at once."""
    from tools.logs.signals import FlightMode
    from tools.report import _SegmentRun

    run = _SegmentRun(seg.index, FlightMode(seg.mode, seg.engaged, seg.engaged, seg.not_judged), seg.first,
                      seg.start_s, window_s)
    run.add(slice(seg.first, seg.stop), t_s, out)
    return run.report(seg.end_s, truth)


def test_a_segment_whose_pitch_is_all_nan_has_no_metrics_not_a_loss_of_control():
    """An ATTITUDE of NaN throughout an engaged segment was reported as 'lost control: YES',
    0 reversals/s and a 0 s convergence: verdicts from no measurement."""
    t_s = np.arange(0.0, 20.0, 0.02)
    n = t_s.size
    out = {"theta_rad": np.full(n, np.nan), "q_rad_s": np.full(n, np.nan), "theta_c_rad": np.full(n, 0.05),
           "dtheta_c_rad_s": np.zeros(n), "v_rad": np.zeros(n), "dt_s": np.full(n, 0.02),
           **{k: np.zeros(n, dtype=bool) for k in ("clamped", "clamp_p_low", "clamp_p_high", "clamp_m_low",
                                                    "clamp_m_high")}}
    from tools.logs.signals import Segment

    rep = _segment_report(Segment(0, "FBWA", True, 0.0, float(t_s[-1]), 0, n), t_s, out, (3.0, 8.0), False)
    assert rep.metrics is None and "no finite pitch" in rep.note
    out["theta_rad"] = np.full(n, 0.05)
    assert _segment_report(Segment(0, "FBWA", True, 0.0, float(t_s[-1]), 0, n), t_s, out, (3.0, 8.0),
                           False).metrics is not None


def test_metrics_of_a_segment_that_ends_inside_the_window_say_the_window_was_cut_short():
    """A 4 s STABILIZE segment of a real ArduCopter log had its metrics labelled 't in [3, 8] s of
    the segment' though they came from [3, 3.49] s: half a second presented as the window."""
    t_s = np.arange(0.0, 4.0, 0.02)
    n = t_s.size
    out = {"theta_rad": np.full(n, 0.05), "q_rad_s": np.zeros(n), "theta_c_rad": np.full(n, 0.05),
           "dtheta_c_rad_s": np.zeros(n), "v_rad": np.zeros(n), "dt_s": np.full(n, 0.02),
           **{k: np.zeros(n, dtype=bool) for k in ("clamped", "clamp_p_low", "clamp_p_high", "clamp_m_low",
                                                    "clamp_m_high")}}
    from tools.logs.signals import Segment

    rep = _segment_report(Segment(0, "FBWA", True, 0.0, 4.0, 0, n), t_s, out, (3.0, 8.0), False)
    assert rep.metrics is not None and "cut short" in rep.note and "[3, 3.98] s only" in rep.note
    assert "cut short" not in _segment_report(Segment(0, "FBWA", True, 0.0, 4.0, 0, n), t_s, out, (1.0, 3.5),
                                              False).note


# --- vehicles that are not (only) fixed wings ----------------------------------------------------
@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    return ardupilot_log.write_flights(tmp_path_factory.mktemp("vehicles"))


SUB_WHY = "not a fixed-wing pitch loop: MAV_TYPE_SUBMARINE, a submarine"


def test_report_check_of_an_ardusub_log_passes_and_says_it_judged_nothing(flights, capsys, tmp_path):
    """An ArduSub dive was judged as a flight: STABILIZE and ALT_HOLD engaged, a thruster read as the
    elevator and water pressure as air data, 8 deg RMS e and 'lost control' failing --check."""
    png = tmp_path / "sub.png"
    rc, rec, out, _ = _report(capsys, tmp_path, str(flights["sub"]), "--check", "--max-rms-deg", "1",
                              "--plot", str(png))
    assert rc == 0 and "check: pass (0 engaged segments; what was not judged is listed above)" in out
    assert rec["vehicle_type"] == "MAV_TYPE_SUBMARINE (12), MAV_AUTOPILOT_ARDUPILOTMEGA (3)"
    assert rec["fixed_wing"] is False and rec["engaged_segments"] == 0
    assert [(g["mode"], g["engaged"], g["not_judged"], g["metrics"]) for g in rec["segments"]] == [
        (mode, False, SUB_WHY, None) for mode in ("MANUAL", "STABILIZE", "ALT_HOLD", "MANUAL")]
    assert rec["not_judged"] == [f"4 segments (MANUAL, STABILIZE, ALT_HOLD; 59.9 s): {SUB_WHY}"]
    assert f"not judged: 4 segments (MANUAL, STABILIZE, ALT_HOLD; 59.9 s): {SUB_WHY}" in out
    assert "STABILIZE (not judged)" in out
    assert rec["sources"]["command u, servo v, p, Mach, K1, K2, sigma"].startswith(f"not read: {SUB_WHY}")
    assert "command u" not in rec["sources"] and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rep = build_report(flights["sub"])
    assert all(np.isnan(rep.timeline.values(k)).all() for k in ("u_rad", "v_rad", "p_psf", "mach", "K1", "sigma"))
    rc, rec, out, _ = _report(capsys, tmp_path, str(flights["sub"]), "--engage-at", "5", "--check")
    assert rc == 0 and rec["engaged_segments"] == 0 and rec["segments"][1]["not_judged"] == SUB_WHY


def test_report_check_of_a_quadplane_judges_its_wing_borne_flight_only(flights, capsys, tmp_path):
    """A quadplane's QHOVER take-off and QLAND were engaged segments, their 8 deg from the fixed-wing
    nav pitch failing --check; they are hover/VTOL now, and FBWA and AUTO are judged as before."""
    rc, rec, out, _ = _report(capsys, tmp_path, str(flights["quadplane"]), "--check", "--max-rms-deg", "1")
    assert rc == 0 and "check: pass (2 engaged segments; what was not judged is listed above)" in out
    assert rec["vehicle_type"] == "MAV_TYPE_VTOL_QUADROTOR (20), MAV_AUTOPILOT_ARDUPILOTMEGA (3)"
    assert rec["fixed_wing"] is True
    hover = "hover/VTOL: a quadplane's Q-mode, flown on its lift motors, not by the fixed-wing pitch loop"
    assert [(g["mode"], g["engaged"], g["not_judged"]) for g in rec["segments"]] == [
        ("QSTABILIZE", False, hover), ("QHOVER", False, hover), ("FBWA", True, ""), ("AUTO", True, ""),
        ("QLAND", False, hover)]
    assert rec["not_judged"] == [f"3 segments (QSTABILIZE, QHOVER, QLAND; 34.9 s): {hover}"]
    for g in rec["segments"]:
        assert (g["metrics"] is not None) == g["engaged"]
        assert g["metrics"] is None or g["metrics"]["rms_error_deg"] < 0.5
    assert "QLAND (not judged)" in out and "servo2_raw" in rec["sources"]["command u"]


def test_a_fixed_wing_without_metrics_still_fails_the_check(flights, capsys, tmp_path):
    """Nothing judged passes only when nothing was engaged and something was set aside for a reason:
    an ArduPlane's engaged FBWA and AUTO with no metrics (a window past their end) still fail."""
    rc, _, out, _ = _report(capsys, tmp_path, str(flights["plane"]), "--check", "--window", "100", "101")
    assert rc == 1 and "check: FAIL: no engaged segment has metrics" in out


# --- streaming: bounded memory, the same report ----------------------------------------------------
PLOTTED = ("theta_rad", "q_rad_s", "theta_c_rad", "dtheta_c_rad_s", "u_rad", "v_rad", "sigma", "p_psf", "mach", "K1",
           "K2")


def test_a_log_far_longer_than_the_plots_columns_keeps_a_bounded_timeline_whose_envelope_holds_every_sample(
        demo_recording, tmp_path):
    """641 frames on 32 columns: the timeline is at most 32 columns of min/max, each series' largest
    and smallest sample are its columns' extremes, the report itself does not change, and the plot
    draws the envelope."""
    from tools.report import ReportOptions
    from tools.review_plot import plot_review

    path = demo_recording / "autopilot-sim.tlog"
    exact = build_report(path)
    small = build_report(path, ReportOptions(plot_columns=32))
    tl = small.timeline
    assert exact.timeline.exact and not tl.exact and tl.columns <= 32 and tl.per_column >= 641 / 32
    assert small.samples == exact.samples == FRAMES and small.to_dict() == exact.to_dict()
    for name in PLOTTED:
        values = exact.timeline.values(name)
        assert np.nanmax(tl.hi(name)) == np.nanmax(values) and np.nanmin(tl.lo(name)) == np.nanmin(values), name
    assert tl.any("engaged").any() and not tl.any("clamped").any()
    assert plot_review(small, tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("log", ["autopilot-sim.tlog", "autopilot-gcs0.tlog"])
def test_a_probe_too_short_to_see_the_sources_gives_the_report_of_the_whole_file(demo_recording, monkeypatch, log):
    """The first pass chooses the vehicle and sources from the file's first records; the whole file's
    summary at the end of the pass decides, and the file is read again when it chose otherwise."""
    import tools.report as report

    path = demo_recording / log
    whole = build_report(path).to_dict()
    monkeypatch.setattr(report, "PROBE_RECORDS", 3)
    assert build_report(path).to_dict() == whole


def test_the_clamped_time_is_the_exact_sum_of_its_samples_dt():
    """A segment's time outside the schedule's envelope is summed exactly (math.fsum's partials, as
    the samples come); before, numpy summed the whole array pairwise, whose relative error on n
    positive terms is below about log2(n) x 1.1e-16 (2e-15 for n = 10^5, a half-hour flight at 64 Hz).
    So the two agree within 1e-12 relative, far below the 0.01 s the report prints."""
    import math

    rng = np.random.default_rng(1)
    n = 100_000
    dt = rng.uniform(0.014, 0.017, n)
    t_s = np.concatenate(([0.0], np.cumsum(dt)[:-1]))
    clamped = rng.random(n) < 0.7
    out = {"theta_rad": np.full(n, 0.05), "q_rad_s": np.zeros(n), "theta_c_rad": np.full(n, 0.05),
           "dtheta_c_rad_s": np.zeros(n), "v_rad": np.zeros(n), "dt_s": dt, "clamped": clamped,
           "clamp_p_low": clamped, **{k: np.zeros(n, dtype=bool) for k in ("clamp_p_high", "clamp_m_low",
                                                                            "clamp_m_high")}}
    from tools.logs.signals import Segment

    rep = _segment_report(Segment(0, "FBWA", True, 0.0, float(t_s[-1]), 0, n), t_s, out, (3.0, 8.0), False)
    assert rep.clamped_s == math.fsum(dt[clamped].tolist())
    assert rep.clamped_s == pytest.approx(float(dt[clamped].sum()), rel=1e-12, abs=0.0)
    assert rep.clamped_why == "p below the schedule's envelope"


def _reordering_link_log(path, late_every: int | None, rate_hz: float = 200.0, duration_s: float = 30.0) -> None:
    """A vehicle without HEARTBEAT (one segment, taken as engaged) at ``rate_hz``: ATTITUDE,
    NAV_CONTROLLER_OUTPUT and SERVO_OUTPUT_RAW each frame; with ``late_every``, every such frame's
    three records are logged 100 frames (0.5 s) late, as a link that reorders delivers them."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as apm

    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    out, late = bytearray(), {}
    n, t0_us = int(duration_s * rate_hz), 1_700_000_000 * 10**6
    for k in range(n):
        t_s = k / rate_hz
        ms = int(round(t_s * 1000))
        theta_c = math.radians(3.0)
        theta = theta_c + math.radians(0.4) * math.sin(1.3 * t_s) + math.radians(0.05) * math.sin(37.0 * t_s)
        pwm = 1500 + int(round(400 * math.sin(0.9 * t_s)))
        frame = b"".join(bytes(m.pack(mav)) for m in (
            apm.MAVLink_attitude_message(ms, 0.0, theta, 0.0, 0.0, 0.0, 0.0),
            apm.MAVLink_nav_controller_output_message(0.0, math.degrees(theta_c), 0, 0, 0, 0.0, 0.0, 0.0),
            apm.MAVLink_servo_output_raw_message(ms * 1000, 0, 1500, pwm, 1500, 1500, 1500, 1500, 1500, 1500)))
        logged = [late.pop(k)] if k in late else []
        if late_every and k % late_every == 1 and k + 100 < n:
            late[k + 100] = frame
        else:
            logged.insert(0, frame)
        for f in logged:
            i = 0
            while i < len(f):  # each packet with the time it is logged at
                size = 12 + f[i + 1]
                out += struct.pack(">Q", t0_us + int(t_s * 1e6)) + f[i:i + size]
                i += size
    path.write_bytes(bytes(out))


def test_a_link_that_reorders_frames_by_half_a_second_gives_the_in_order_logs_rms_and_max(tmp_path):
    """Every 9th frame logged 0.5 s late (within the hold's 1 s reordering allowance): each sample
    is still held at its own time, so the window's RMS e (an exact sum) and max e are those of the
    log in order, to the bit. Before, a late ATTITUDE resolved in the block after the one that had
    passed its time took the pitch and command of that block's last sample instead."""
    in_order, reordered = tmp_path / "in_order.tlog", tmp_path / "reordered.tlog"
    _reordering_link_log(in_order, None)
    _reordering_link_log(reordered, 9)
    ref, got = build_report(in_order), build_report(reordered)
    assert got.summary.records == ref.summary.records == 3 * 6000
    assert got.summary.time_backwards == 0 and got.samples == ref.samples == 6000
    [r], [g] = ref.engaged, got.engaged
    assert r.metrics is not None and g.metrics is not None
    mr, mg = r.metrics_dict(), g.metrics_dict()
    assert mr["rms_error_deg"] > 0.1
    assert mg["rms_error_deg"] == mr["rms_error_deg"] and mg["max_error_deg"] == mr["max_error_deg"]


def _strict(text: str) -> dict:
    def refuse(constant: str):
        raise ValueError(f"not JSON: {constant}")
    return json.loads(text, parse_constant=refuse)


def test_the_json_of_a_window_holding_an_infinite_pitch_is_strict_json_with_null_for_it(capsys, tmp_path):
    """JSON has no infinity or NaN: jq and browsers refuse Python's ``Infinity``. A log whose metric
    window holds one inf pitch (a glitched sensor) gives null where the figure is not finite."""
    import struct

    from pymavlink.dialects.v20 import ardupilotmega as apm

    mav = apm.MAVLink(None, srcSystem=1, srcComponent=1)
    out, t0_us = bytearray(), 1_700_000_000 * 10**6
    for k in range(50 * 12):
        t_s = k / 50.0
        theta = math.inf if k == 50 * 7 else math.radians(3.0) + math.radians(0.2) * math.sin(1.3 * t_s)
        for m in (apm.MAVLink_attitude_message(k * 20, 0.0, theta, 0.0, 0.0, 0.0, 0.0),
                  apm.MAVLink_nav_controller_output_message(0.0, 3.0, 0, 0, 0, 0.0, 0.0, 0.0),
                  apm.MAVLink_servo_output_raw_message(k * 20_000, 0, *([1500] * 8))):
            out += struct.pack(">Q", t0_us + k * 20_000) + bytes(m.pack(mav))
    log = tmp_path / "inf.tlog"
    log.write_bytes(bytes(out))
    rc, _, _, _ = _report(capsys, tmp_path, str(log))
    assert rc == 0
    text = (tmp_path / "report.json").read_text()
    assert "Infinity" not in text and "NaN" not in text
    doc = _strict(text)
    assert None in [v for seg in doc["segments"] for v in (seg.get("metrics") or {}).values()], doc["segments"]


@pytest.mark.parametrize("order", ["reversed", "shuffled"])
def test_a_log_whose_records_are_out_of_order_is_refused_not_reported(demo_recording, capsys, tmp_path, order):
    """The demo's tlog with its records reversed gave segments of negative length, and shuffled a 10 s
    flight "over 3134 s", both with exit 0: the order cannot be told, so report and refly refuse it."""
    import random

    data = (demo_recording / "autopilot-sim.tlog").read_bytes()
    offsets = record_offsets(data) + [len(data)]
    records = [data[a:b] for a, b in zip(offsets, offsets[1:], strict=False)]
    if order == "reversed":
        records.reverse()
    else:
        random.Random(3).shuffle(records)
    bad = tmp_path / f"{order}.tlog"
    bad.write_bytes(b"".join(records))
    for argv in (["report", str(bad)], ["replay", "refly", str(bad)]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert "records are stamped earlier than the one before" in err and "Traceback" not in err
