"""Reports and re-flights of a flight with a standby and a re-engage, cut into mode segments; and
which segments a pitch loop is judged in, by the vehicle's type and mode."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pymavlink import mavutil

from autopilot.wire.dialect import MAVLINK as M
from tools import cli
from tools.logs.signals import (
    FIXED_WING_TYPES,
    HOVER_MODES,
    FlightMode,
    VehicleType,
    check_passed,
    heartbeat_mode,
    not_judged_lines,
    segments,
)
from tools.metrics import compute_metrics
from tools.replay import ReflyOptions, refly
from tools.report import ReportOptions, build_report

ENGAGED_AT_S = ((2.0, 2.0), (20.0, 20.6))
"""Where the two engaged segments start: the scenario's 2 s exactly; the script's 20 s of flight
plus its reaction (telemetry every 0.1 s of flight at 4x, and the request's round trip)."""
STANDBY_AT_S = (15.0, 15.6)
HEARTBEAT_LAG_S = 4 / 64 + 0.001
"""A HEARTBEAT's time is the vehicle's latest message's: up to four frames off (see below)."""


def _modes(segments: list[dict]) -> list[tuple[str, bool]]:
    return [(s["mode"], s["engaged"]) for s in segments]


@pytest.mark.system
def test_report_of_the_sim_link_log_has_two_engaged_segments_and_no_loss_of_control(standby_flight, tmp_path,
                                                                                      capsys):
    out_json, png = tmp_path / "r.json", tmp_path / "r.png"
    rc = cli.main(["report", str(standby_flight / "autopilot-sim.tlog"), "--check", "--json", str(out_json),
                   "--plot", str(png)])
    text = capsys.readouterr().out
    rec = json.loads(out_json.read_text())
    assert rc == 0 and "check: pass (2 engaged segments)" in text
    assert _modes(rec["segments"]) == [("STANDBY", False), ("ENGAGED", True), ("STANDBY", False), ("ENGAGED", True)]
    first, second = (s for s in rec["segments"] if s["engaged"])
    for seg, (lo, hi) in zip((first, second), ENGAGED_AT_S, strict=True):
        assert lo <= seg["start_s"] <= hi
        m = seg["metrics"]
        assert m["diverged"] is False and m["rms_error_deg"] < 0.05 and m["convergence_time_s"] < 5.0
        assert seg["clamped_s"] == 0.0
    assert STANDBY_AT_S[0] <= first["end_s"] <= STANDBY_AT_S[1]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.system
def test_the_window_is_measured_from_each_segments_start(standby_flight):
    """The same hold after each engagement, [3, 8] s of the segment: the second segment's metrics are
    those of its own samples on a clock that starts at its engagement."""
    rep = build_report(standby_flight / "autopilot-sim.tlog", ReportOptions(plot_columns=1 << 16))  # every sample
    assert rep.window_s == (3.0, 8.0) and rep.timeline.exact
    seg = rep.engaged[1].segment
    sl = slice(seg.first, seg.stop)
    o = {name: rep.timeline.values(name) for name in ("theta_rad", "theta_c_rad", "q_rad_s", "dtheta_c_rad_s", "v_rad")}
    ref = compute_metrics(rep.timeline.time_s[sl] - seg.start_s, o["theta_rad"][sl], o["theta_c_rad"][sl],
                          o["q_rad_s"][sl], o["dtheta_c_rad_s"][sl], o["v_rad"][sl], 0.0, (3.0, 8.0)).summary()
    got = rep.engaged[1].metrics.summary()
    assert got == ref
    assert got["convergence_time_s"]["mean"] < 5.0  # from the re-engagement, not from the log's start


@pytest.mark.system
def test_report_of_the_ground_station_log_segments_by_heartbeat(standby_flight):
    rep = build_report(standby_flight / "autopilot-gcs0.tlog")
    engaged = rep.engaged
    assert len(engaged) == 2 and all(s.metrics is not None for s in engaged)
    assert not any(s.metrics_dict()["diverged"] for s in engaged)
    assert rep.sources["segments"] == "mode and engagement: HEARTBEAT of system 1"


@pytest.mark.system
def test_refly_of_the_flight_is_bit_exact_in_both_engaged_segments(standby_flight, tmp_path, capsys):
    out_json = tmp_path / "f.json"
    rc = cli.main(["replay", "refly", str(standby_flight / "autopilot-sim.tlog"), "--check", "--json", str(out_json),
                   "--plot", str(tmp_path / "f.png")])
    rec = json.loads(out_json.read_text())
    assert rc == 0 and "check: pass (2 engaged segments)" in capsys.readouterr().out
    assert rec["exact"] is True and rec["engaged_segments"] == 2
    assert _modes(rec["segments"]) == [("STANDBY", False), ("ENGAGED", True), ("STANDBY", False), ("ENGAGED", True)]
    assert sum(s["frames"] for s in rec["segments"]) == rec["frames"] == rec["compared"]
    assert all(s["mismatches"] == 0 and s["diff_max_deg"] == 0.0 for s in rec["segments"])
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.system
def test_foreign_refly_of_the_flight_engages_where_the_heartbeats_say(standby_flight):
    """Read as another autopilot's log, the flight engages where the vehicle's HEARTBEATs say: within
    a few frames of where its actuator frames say (the exact re-flight's segments). A HEARTBEAT has
    no time of its own: it takes the vehicle's latest, and the autopilot's process may log it after
    the answers of the next frames (two, seen on a loaded machine at 4x: 8 ms of wall time). A tick
    of difference in the engagement changes the re-flown command a lot, so only the timing is checked."""
    path = standby_flight / "autopilot-sim.tlog"
    exact = [s.segment for s in refly(path).engaged_segments]
    foreign = [s for s in refly(path, ReflyOptions(foreign=True)).engaged_segments]
    assert len(exact) == len(foreign) == 2
    for seg, truth in zip(foreign, exact, strict=True):
        assert abs(seg.segment.start_s - truth.start_s) <= HEARTBEAT_LAG_S
        assert abs(seg.segment.end_s - truth.end_s) <= HEARTBEAT_LAG_S
        assert seg.stats.n >= seg.frames - 5


@pytest.mark.system
def test_a_mode_step_after_the_flight_ends_is_refused_before_flying(tmp_path, capsys):
    """demo --duration 10 --mode-at 15=STANDBY flew 10 s without the standby and said nothing of it."""
    from tools import cli

    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--duration", "10", "--mode-at", "15=STANDBY"]) == 2
    assert "--mode-at 15=STANDBY is not in the flight: it ends at --duration 10 s" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


# --- which flight a pitch loop is judged in: the vehicle's type and mode ---------------------------
def _heartbeat(mav_type: int, custom: int, autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA, armed: bool = True):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    return M.MAVLink_heartbeat_message(mav_type, autopilot, base | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0),
                                       custom, M.MAV_STATE_ACTIVE, 3)


COPTERS = ("QUADROTOR", "HEXAROTOR", "OCTOROTOR", "TRICOPTER", "HELICOPTER", "COAXIAL", "DODECAROTOR", "DECAROTOR")


@pytest.mark.parametrize(("name", "family"), [*((c, "a copter or helicopter") for c in COPTERS),
                                              ("GROUND_ROVER", "a rover or boat"), ("SURFACE_BOAT", "a rover or boat"),
                                              ("SUBMARINE", "a submarine"), ("ANTENNA_TRACKER", "an antenna tracker"),
                                              ("GCS", "not a vehicle (a ground station or a peripheral)"),
                                              ("KITE", "")])
def test_a_vehicle_that_is_no_fixed_wing_is_never_engaged(name, family):
    mav_type = getattr(M, "MAV_TYPE_" + name)
    vtype = VehicleType(mav_type, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    why = f"not a fixed-wing pitch loop: MAV_TYPE_{name}" + (f", {family}" if family else "")
    assert not vtype.fixed_wing and vtype.not_fixed_wing() == why
    for custom in (0, 2, 5, 10, 20):  # STABILIZE, ALT_HOLD, ... whatever the number: never a pitch loop's
        mode = heartbeat_mode(_heartbeat(mav_type, custom))
        assert mode.armed and not mode.engaged and mode.not_judged == why


@pytest.mark.parametrize("mav_type", sorted(FIXED_WING_TYPES))
def test_a_quadplanes_q_modes_hover_and_its_plane_modes_are_engaged(mav_type):
    assert set(range(17, 24)) == HOVER_MODES
    assert {mavutil.mode_mapping_apm[n] for n in HOVER_MODES} == {"QSTABILIZE", "QHOVER", "QLOITER", "QLAND", "QRTL",
                                                                 "QAUTOTUNE", "QACRO"}
    for custom in HOVER_MODES:
        mode = heartbeat_mode(_heartbeat(mav_type, custom))
        assert mode.name == mavutil.mode_mapping_apm[custom]  # named on VTOL 22-25 too, beyond pymavlink's table
        assert not mode.engaged and mode.not_judged.startswith("hover/VTOL: a quadplane's Q-mode")
    for custom, name in ((5, "FBWA"), (10, "AUTO"), (25, "LOITERALTQLAND")):
        assert heartbeat_mode(_heartbeat(mav_type, custom)) == FlightMode(name, True, True)


def test_q_mode_numbers_are_arduplanes_only_and_an_unsaid_type_is_judged():
    """PX4 numbers its custom modes its own way: 20 is no QLAND there; a GENERIC type, or a log
    without a HEARTBEAT, says nothing of the airframe and is judged as a fixed wing."""
    assert not VehicleType(M.MAV_TYPE_VTOL_QUADROTOR, M.MAV_AUTOPILOT_PX4).hovers_in(20)
    assert VehicleType(M.MAV_TYPE_GENERIC, M.MAV_AUTOPILOT_GENERIC).fixed_wing and VehicleType().fixed_wing
    assert VehicleType().describe() == "type unknown (no HEARTBEAT)"
    assert M.MAV_TYPE_VTOL_GYRODYNE not in FIXED_WING_TYPES  # a rotorcraft, though named VTOL


def test_segments_part_where_the_judgement_changes_and_say_why_in_one_line():
    hover = VehicleType(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA).not_judged(20)
    modes = [FlightMode("QHOVER", True, False, hover)] * 3 + [FlightMode("FBWA", True, True)] * 2 + \
        [FlightMode("QLAND", True, False, hover)] * 3
    segs = segments(np.arange(8.0), modes)
    assert [(s.mode, s.engaged, s.not_judged, s.label) for s in segs] == [
        ("QHOVER", False, hover, "QHOVER (not judged)"), ("FBWA", True, "", "FBWA"),
        ("QLAND", False, hover, "QLAND (not judged)")]
    assert not_judged_lines(segs) == [f"2 segments (QHOVER, QLAND; 5.0 s): {hover}"]
    assert segs[0].to_dict()["not_judged"] == hover
    assert check_passed(1, not_judged_lines(segs)) == "check: pass (1 engaged segment; what was not judged is " \
                                                     "listed above)"
