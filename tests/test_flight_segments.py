"""Reports and re-flights of a flight with a standby and a re-engage, cut into mode segments."""

from __future__ import annotations

import json

from tools import cli
from tools.metrics import compute_metrics
from tools.replay import ReflyOptions, refly
from tools.report import build_report

ENGAGED_AT_S = ((2.0, 2.0), (20.0, 20.6))
"""Where the two engaged segments start: the scenario's 2 s exactly; the script's 20 s of flight
plus its reaction (telemetry every 0.1 s of flight at 4x, and the request's round trip)."""
STANDBY_AT_S = (15.0, 15.6)
HEARTBEAT_LAG_S = 4 / 64 + 0.001
"""A HEARTBEAT's time is the vehicle's latest message's: up to four frames off (see below)."""


def _modes(segments: list[dict]) -> list[tuple[str, bool]]:
    return [(s["mode"], s["engaged"]) for s in segments]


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


def test_the_window_is_measured_from_each_segments_start(standby_flight):
    """The same hold after each engagement, [3, 8] s of the segment: the second segment's metrics are
    those of its own samples on a clock that starts at its engagement."""
    rep = build_report(standby_flight / "autopilot-sim.tlog")
    assert rep.window_s == (3.0, 8.0)
    seg = rep.engaged[1].segment
    sl = slice(seg.first, seg.stop)
    o = rep.series
    ref = compute_metrics(rep.time_s[sl] - seg.start_s, o["theta_rad"][sl], o["theta_c_rad"][sl], o["q_rad_s"][sl],
                          o["dtheta_c_rad_s"][sl], o["v_rad"][sl], 0.0, (3.0, 8.0)).summary()
    got = rep.engaged[1].metrics.summary()
    assert got == ref
    assert got["convergence_time_s"]["mean"] < 5.0  # from the re-engagement, not from the log's start


def test_report_of_the_ground_station_log_segments_by_heartbeat(standby_flight):
    rep = build_report(standby_flight / "autopilot-gcs0.tlog")
    engaged = rep.engaged
    assert len(engaged) == 2 and all(s.metrics is not None for s in engaged)
    assert not any(s.metrics_dict()["diverged"] for s in engaged)
    assert rep.sources["segments"] == "mode and engagement: HEARTBEAT of system 1"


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


def test_a_mode_step_after_the_flight_ends_is_refused_before_flying(tmp_path, capsys):
    """demo --duration 10 --mode-at 15=STANDBY flew 10 s without the standby and said nothing of it."""
    from tools import cli

    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--duration", "10", "--mode-at", "15=STANDBY"]) == 2
    assert "--mode-at 15=STANDBY is not in the flight: it ends at --duration 10 s" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()
