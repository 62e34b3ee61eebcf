"""Margins of the loss-of-control watchdog's defaults, measured in the in-process Monte Carlo.

The watchdog's rule is the project's one definition of loss of control (autopilot/loop/watchdog.py;
tools/metrics.py's ``diverged`` is ``lost_control``, the default watchdog stepped over a run's
true trace). For every case (the whole envelope with the flown hybrid law; points a and b with
every controller, command profile and disturbance), the runner's per-frame traces give the
largest |theta - theta_c| once WD_ALLOW_MS has passed since engagement (where WD_ERR_MAX
counts), the largest inside that convergence allowance (what the allowance is for), and the
largest |theta| after engagement (WD_PITCH_MAX counts from engagement); the watchdog is stepped
over each run's trace as the flight computer would step it. Then the probe,
PTCH_K1_SCALE=10: when the bounds are first exceeded, when the watchdog trips, and the longest
stretch the error stays beyond WD_ERR_MAX after the allowance (what a timer reset whenever the
condition clears would need).

The traces hold the true pitch; the flight computer sees it 16 ms late plus noise (sigma
0.01 deg), so the table gives THETA_DELAY_S * max|q| after the allowance as the extra error the
measured pitch can show. Run from the repository root:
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

from autopilot.core.scenario import Scenario
from autopilot.core.timing import frame_time_ms
from autopilot.loop.command_profiles import PROFILES
from autopilot.loop.pitch_loop import CONTROLLERS
from autopilot.loop.watchdog import LossOfControlWatchdog
from autopilot.params import ParamTable
from bench.param_ranges import SearchTable
from sim_bridge.disturbances import OneMinusCosineGust
from sim_bridge.envelope import get_point, grid_points
from sim_bridge.faults import WorldFaults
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
    lost_runs: int
    """Runs tools/metrics.py calls diverged: the default watchdog trips on the true trace."""
    max_error_rad: float
    """Largest |theta - theta_c| once WD_ALLOW_MS has passed since engagement."""
    max_error_allowance_rad: float
    """Largest |theta - theta_c| inside the convergence allowance (not bounded by WD_ERR_MAX)."""
    max_theta_rad: float
    """Largest |theta| after engagement."""
    delay_error_rad: float
    """THETA_DELAY_S * max|q| after the allowance: how much further the measured pitch can be off."""
    max_rms_rad: float = 0.0
    """Largest windowed RMS of theta - theta_c (WD_RMS_TAU_MS) after the allowance, over runs that keep control."""
    min_rms_lost_rad: float | None = None
    """Smallest such peak over runs that lose control (up to the trip)."""
    trip_times_s: list[float] = field(default_factory=list)
    first_beyond_s: float | None = None
    longest_beyond_s: float = 0.0
    latency_s: float | None = None
    """Largest time from a run's first frame beyond a bound to its trip."""


def _longest_stretch_s(mask: np.ndarray, t_s: np.ndarray) -> float:
    """Longest run of consecutive True frames, as time from its first frame to its last (``t_s``)."""
    best, start = 0.0, None
    for k, beyond in enumerate(mask.tolist() + [False]):
        if beyond and start is None:
            start = k
        elif not beyond and start is not None:
            best = max(best, float(t_s[k - 1] - t_s[start]))
            start = None
    return best


def _max(x: np.ndarray) -> float:
    """nanmax, 0 for no frames (a window the run does not reach)."""
    return float(np.nanmax(x)) if x.size else 0.0


def analyse(label: str, result: RunResult, params: ParamTable) -> CaseResult:
    """Worst figures of ``result`` after engagement (the error's split at the convergence
    allowance, as the watchdog counts it), and the watchdog stepped over each run."""
    t_s = np.array([frame_time_ms(k) / 1000.0 for k in range(result.time_s.size)])
    engaged = np.array([result.scenario.engaged(t) for t in t_s])
    t_eng = t_s[engaged]
    counted = t_eng - t_eng[0] >= params["WD_ALLOW_MS"] / 1000.0  # as the watchdog: since its first engaged frame
    err = np.abs(result.theta_rad - result.theta_c_rad)[:, engaged]
    theta = np.abs(result.theta_rad)[:, engaged]
    q = np.abs(result.q_rad_s)[:, engaged]
    case = CaseResult(label, result.theta_rad.shape[0], int(np.count_nonzero(result.metrics.diverged)),
                      _max(err[:, counted]), _max(err[:, ~counted]), _max(theta),
                      THETA_DELAY_S * _max(q[:, counted]))
    peaks = np.radians(result.metrics.error_rms_peak_deg)
    kept = ~result.metrics.diverged
    case.max_rms_rad = _max(peaks[kept])
    case.min_rms_lost_rad = float(peaks[~kept].min()) if (~kept).any() else None
    err_beyond = (err > params["WD_ERR_MAX"]) & counted
    beyond = err_beyond | (theta > params["WD_PITCH_MAX"])
    firsts = [float(t_eng[np.flatnonzero(b)[0]]) if b.any() else None for b in beyond]
    case.first_beyond_s = min((f for f in firsts if f is not None), default=None)
    case.longest_beyond_s = max(_longest_stretch_s(b, t_eng) for b in err_beyond)
    allow_from_s = t_eng[0] + params["WD_ALLOW_MS"] / 1000.0
    for run in range(case.runs):
        wd = LossOfControlWatchdog(params)
        for k, t in enumerate(t_s):
            status = wd.step(t, result.theta_rad[run, k], result.theta_c_rad[run, k], bool(engaged[k]))
            if status.rms_rad > params["WD_RMS_MAX"] and t >= allow_from_s and (firsts[run] is None or t < firsts[run]):
                firsts[run] = float(t)  # the RMS bound is exceeded first
            if status.tripped:
                case.trip_times_s.append(float(t))
                latency_s = float(t) - firsts[run]
                case.latency_s = max(latency_s, case.latency_s or 0.0)
                break
    case.first_beyond_s = min((f for f in firsts if f is not None), default=None)
    return case


def nominal_cases(runs: int, params: ParamTable):
    """(label, RunResult) of every nominal case."""
    for point in grid_points():
        yield f"envelope {point.id} hybrid paper", run_closed_loop(point, runs=runs, params=params)
    for pid, controller, profile, dist in itertools.product("ab", CONTROLLERS, PROFILES, DISTURBANCES):
        yield (f"{pid} {controller} {profile} {dist}",
               run_closed_loop(get_point(pid), runs=runs, controller=controller, params=params,
                               scenario=Scenario(profile=profile), **DISTURBANCES[dist]))


OSCILLATING_SET = {"PTCH_LAMBDA": 4.1, "PTCH_ST_LAMBDA": 0.069, "PTCH_MU": 0.23, "PTCH_R1_B2": 0.076,
                   "PTCH_R1_GAMMA": 0.0, "PTCH_R2_B0": 0.0, "PTCH_R2_B1": 0.0, "PTCH_R2_B2": 0.0,
                   "PTCH_U_MAX": 0.446, "PTCH_K1_SCALE": 2.4}
"""An in-range set: every value within its range, together a limit cycle of about 10 deg RMS at a."""


def probe_cases(runs: int):
    """The probes, flown 30 s (a limit cycle builds up): PTCH_K1_SCALE=10 (once accepted; it
    diverged every run) and the in-range set that oscillates, at a and b; and the PID on a servo
    with a quarter of its top rate at h30-m70 (the campaign's worst cell of that level)."""
    for label, values in (("PTCH_K1_SCALE=10", {"PTCH_K1_SCALE": 10.0}), ("issue-19 set", OSCILLATING_SET)):
        for pid in "ab":
            params = SearchTable(values)  # outside the validated region, on purpose
            yield f"{pid} hybrid paper {label}", params, run_closed_loop(
                get_point(pid), runs=runs, params=params, scenario=Scenario(duration_s=30.0))
    params = ParamTable()
    yield "h30-m70 pid paper servo rate / 4", params, run_closed_loop(
        get_point("h30-m70"), runs=runs, controller="pid", params=params, scenario=Scenario(duration_s=30.0),
        faults=WorldFaults(servo_move_interval=4))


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
    lost = [c for c in cases if c.lost_runs]
    held = [c for c in cases if not c.lost_runs]
    print(f"{len(cases)} cases x {args.runs} runs; WD_ERR_MAX {_deg(params['WD_ERR_MAX'])} deg after "
          f"WD_ALLOW_MS {params['WD_ALLOW_MS']:.0f}, WD_PITCH_MAX {_deg(params['WD_PITCH_MAX'])} deg, "
          f"WD_TIME_MS {params['WD_TIME_MS']:.0f}")
    worst_e = max(held, key=lambda c: c.max_error_rad)
    worst_d = max(held, key=lambda c: c.max_error_rad + c.delay_error_rad)
    worst_a = max(held, key=lambda c: c.max_error_allowance_rad)
    worst_th = max(held, key=lambda c: c.max_theta_rad)
    worst_rms = max(cases, key=lambda c: c.max_rms_rad)
    hybrid = [c for c in held if " hybrid " in f" {c.label} "]
    worst_he = max(hybrid, key=lambda c: c.max_error_rad)
    worst_ha = max(hybrid, key=lambda c: c.max_error_allowance_rad)
    print(f"cases that hold control: {len(held)}; watchdog trips in {sum(bool(c.trip_times_s) for c in held)}")
    print(f"  largest |theta - theta_c| after the allowance {_deg(worst_e.max_error_rad)} deg ({worst_e.label}), "
          f"+ measurement delay up to {_deg(worst_e.delay_error_rad)} deg; largest sum "
          f"{_deg(worst_d.max_error_rad + worst_d.delay_error_rad)} deg ({worst_d.label})")
    print(f"  largest |theta - theta_c| inside the allowance {_deg(worst_a.max_error_allowance_rad)} deg "
          f"({worst_a.label})")
    print(f"  with the flown hybrid law: after the allowance {_deg(worst_he.max_error_rad)} deg ({worst_he.label}), "
          f"inside it {_deg(worst_ha.max_error_allowance_rad)} deg ({worst_ha.label})")
    print(f"  largest |theta| {_deg(worst_th.max_theta_rad)} deg ({worst_th.label})")
    print(f"  largest RMS of theta - theta_c over WD_RMS_TAU_MS {params['WD_RMS_TAU_MS']:.0f} ms after the allowance, "
          f"runs that keep control: {_deg(worst_rms.max_rms_rad)} deg ({worst_rms.label}); "
          f"WD_RMS_MAX {_deg(params['WD_RMS_MAX'])} deg")
    print(f"cases with runs that lose control (the watchdog's rule, tools/metrics.py lost_control): {len(lost)}")
    rows = lost + [analyse(label, r, p) for label, p, r in probe_cases(args.runs)]
    print(f"{'case':44s} {'lost':>4s} {'max|e|deg':>9s} {'allow|e|':>8s} {'max|th|deg':>10s} {'beyond_s':>8s} "
          f"{'longest_s':>9s} {'trips':>5s} {'first trip_s':>12s} {'latency_s':>9s} {'rms_lost':>8s}")
    for c in rows:
        first_trip = min(c.trip_times_s) if c.trip_times_s else None
        print(f"{c.label:44s} {c.lost_runs:4d} {_deg(c.max_error_rad):>9s} {_deg(c.max_error_allowance_rad):>8s} "
              f"{_deg(c.max_theta_rad):>10s} {_s(c.first_beyond_s):>8s} {c.longest_beyond_s:9.3f} "
              f"{len(c.trip_times_s):5d} {_s(first_trip):>12s} {_s(c.latency_s):>9s} {_deg(c.min_rms_lost_rad):>8s}")
    if args.json:
        args.json.write_text(json.dumps([c.__dict__ for c in cases + rows], indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
