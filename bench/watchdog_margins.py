"""Margins of the loss-of-control watchdog's defaults, measured in the in-process Monte Carlo.

For every case (the whole envelope with the flown hybrid law; points a and b with every
controller, command profile and disturbance), the runner's per-frame traces give the largest
|theta - theta_c| and |theta| after engagement, and the watchdog is stepped over each run's
trace as the flight computer would step it. Then the issue's probe, PTCH_K1_SCALE=10: when
the bounds are first exceeded, when the watchdog trips, and the longest stretch the error
stays beyond WD_ERR_MAX (what a timer reset whenever the condition clears would need).

The traces hold the true pitch; the flight computer sees it 16 ms late plus noise (sigma
0.01 deg), so the table gives THETA_DELAY_S * max|q| as the extra error the measured pitch
can show. Run from the repository root:
    python -m bench.watchdog_margins [--runs 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.command_profiles import PROFILES
from autopilot.core.scenario import Scenario
from autopilot.core.timing import frame_time_ms
from autopilot.params import ParamTable
from autopilot.pitch_loop import CONTROLLERS
from autopilot.watchdog import LossOfControlWatchdog
from bench.param_ranges import SearchTable
from sim_bridge.disturbances import OneMinusCosineGust
from sim_bridge.envelope import get_point, grid_points
from sim_bridge.sensors import THETA_DELAY_S
from tools.closed_loop import RunResult, run_closed_loop

DISTURBANCES: dict[str, dict] = {
    "nominal": {},
    "bias +0.5": {"bias_rad_s2": 0.5},
    "bias -0.5": {"bias_rad_s2": -0.5},
    "gust 10 ft/s": {"gust": OneMinusCosineGust(10.0)},
    "gust 30 ft/s": {"gust": OneMinusCosineGust(30.0)},
    "no rate sensors": {"rate_sensors": False},
}


@dataclass
class CaseResult:
    """One case over its runs: the worst figures and the watchdog's trips."""

    label: str
    runs: int
    diverged_runs: int
    max_error_rad: float
    max_theta_rad: float
    delay_error_rad: float
    """THETA_DELAY_S * max|q|: how much further the measured pitch can be off."""
    trip_times_s: list[float] = field(default_factory=list)
    first_beyond_s: float | None = None
    longest_beyond_s: float = 0.0
    latency_s: float | None = None
    """Largest time from a run's first frame beyond a bound to its trip."""


def _longest_stretch_s(mask: np.ndarray) -> float:
    """Longest run of consecutive True frames, as time from its first frame to its last."""
    best, start = 0.0, None
    for k, beyond in enumerate(mask.tolist() + [False]):
        if beyond and start is None:
            start = k
        elif not beyond and start is not None:
            best = max(best, (frame_time_ms(k - 1) - frame_time_ms(start)) / 1000.0)
            start = None
    return best


def analyse(label: str, result: RunResult, params: ParamTable) -> CaseResult:
    """Worst figures of ``result`` after engagement, and the watchdog stepped over each run."""
    t_s = np.array([frame_time_ms(k) / 1000.0 for k in range(result.time_s.size)])
    engaged = np.array([result.scenario.engaged(t) for t in t_s])
    err = np.abs(result.theta_rad - result.theta_c_rad)[:, engaged]
    theta = np.abs(result.theta_rad)[:, engaged]
    q = np.abs(result.q_rad_s)[:, engaged]
    case = CaseResult(label, result.theta_rad.shape[0], int(np.count_nonzero(result.metrics.diverged)),
                      float(np.nanmax(err)), float(np.nanmax(theta)), THETA_DELAY_S * float(np.nanmax(q)))
    beyond = (err > params["WD_ERR_MAX"]) | (theta > params["WD_PITCH_MAX"])
    t_eng = t_s[engaged]
    firsts = [float(t_eng[np.flatnonzero(b)[0]]) if b.any() else None for b in beyond]
    case.first_beyond_s = min((f for f in firsts if f is not None), default=None)
    case.longest_beyond_s = max(_longest_stretch_s(b) for b in err > params["WD_ERR_MAX"])
    for run in range(case.runs):
        wd = LossOfControlWatchdog(params)
        for k, t in enumerate(t_s):
            if wd.step(t, result.theta_rad[run, k], result.theta_c_rad[run, k], bool(engaged[k])).tripped:
                case.trip_times_s.append(float(t))
                latency_s = float(t) - firsts[run]
                case.latency_s = max(latency_s, case.latency_s or 0.0)
                break
    return case


def nominal_cases(runs: int, params: ParamTable):
    """(label, RunResult) of every nominal case."""
    for point in grid_points():
        yield f"envelope {point.id} hybrid paper", run_closed_loop(point, runs=runs, params=params)
    for pid, controller, profile, dist in itertools.product("ab", CONTROLLERS, PROFILES, DISTURBANCES):
        yield (f"{pid} {controller} {profile} {dist}",
               run_closed_loop(get_point(pid), runs=runs, controller=controller, params=params,
                               scenario=Scenario(profile=profile), **DISTURBANCES[dist]))


def probe_cases(runs: int):
    """The issue's probe: PTCH_K1_SCALE=10 at a and b, flown 30 s (the limit cycle builds up)."""
    for pid in "ab":
        params = SearchTable({"PTCH_K1_SCALE": 10.0})  # outside the flight range, on purpose
        yield f"{pid} hybrid paper PTCH_K1_SCALE=10", params, run_closed_loop(
            get_point(pid), runs=runs, params=params, scenario=Scenario(duration_s=30.0))


def _deg(x_rad: float | None) -> str:
    return "-" if x_rad is None else f"{math.degrees(x_rad):.2f}"


def _s(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10, help="Monte Carlo runs per case")
    ap.add_argument("--json", type=Path, metavar="FILE")
    args = ap.parse_args(argv)
    params = ParamTable()
    cases = [analyse(label, r, params) for label, r in nominal_cases(args.runs, params)]
    lost = [c for c in cases if c.diverged_runs]
    held = [c for c in cases if not c.diverged_runs]
    print(f"{len(cases)} cases x {args.runs} runs; WD_ERR_MAX {_deg(params['WD_ERR_MAX'])} deg, "
          f"WD_PITCH_MAX {_deg(params['WD_PITCH_MAX'])} deg, WD_TIME_MS {params['WD_TIME_MS']:.0f}")
    worst_e = max(held, key=lambda c: c.max_error_rad)
    worst_th = max(held, key=lambda c: c.max_theta_rad)
    hybrid = [c for c in held if " hybrid " in f" {c.label} "]
    print(f"cases that hold control: {len(held)}; watchdog trips in {sum(bool(c.trip_times_s) for c in held)}")
    print(f"  largest |theta - theta_c| {_deg(worst_e.max_error_rad)} deg ({worst_e.label}), "
          f"+ measurement delay up to {_deg(worst_e.delay_error_rad)} deg")
    print(f"  largest |theta - theta_c| with the flown hybrid law "
          f"{_deg(max(c.max_error_rad for c in hybrid))} deg")
    print(f"  largest |theta| {_deg(worst_th.max_theta_rad)} deg ({worst_th.label})")
    print(f"cases with diverged runs (|e| > 10 deg, tools/metrics.py): {len(lost)}")
    rows = lost + [analyse(label, r, p) for label, p, r in probe_cases(args.runs)]
    print(f"{'case':44s} {'diverged':>8s} {'max|e|deg':>9s} {'max|th|deg':>10s} {'beyond_s':>8s} "
          f"{'longest_s':>9s} {'trips':>5s} {'first trip_s':>12s} {'latency_s':>9s}")
    for c in rows:
        first_trip = min(c.trip_times_s) if c.trip_times_s else None
        print(f"{c.label:44s} {c.diverged_runs:8d} {_deg(c.max_error_rad):>9s} {_deg(c.max_theta_rad):>10s} "
              f"{_s(c.first_beyond_s):>8s} {c.longest_beyond_s:9.3f} {len(c.trip_times_s):5d} "
              f"{_s(first_trip):>12s} {_s(c.latency_s):>9s}")
    if args.json:
        args.json.write_text(json.dumps([c.__dict__ for c in cases + rows], indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
