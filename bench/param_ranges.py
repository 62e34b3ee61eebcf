"""Parameter ranges that mean something: how far each flight parameter can move.

    python -m bench.param_ranges [--runs 1] [--confirm-runs 20] [--seed 0] [--jobs 2] [--json docs/param_ranges.json]

Run it from the repository root (``-m`` puts the working tree first on ``sys.path``).
Every evaluation is one call of the in-process runner, exactly what
``pitchloop simulate --point P --runs R --seed 0 --param NAME=VALUE`` computes: the
paper scenario (10 s, engaged at 1 s, ramp to 2 deg), ``paper-mc`` noise, no bias, no
gust. The mode follows the parameter: ``PID_*`` fly ``--controller pid``, ``DIFF_*``
fly the hybrid law with ``--no-rate-sensors`` (the differentiators only run then), and the
PID on the same estimates, whose diverged runs count too (it must keep control on them),
``PTCH_RELAY_GAIN`` flies ``--controller relay`` (the only law that reads it), every
other ``PTCH_*`` flies the hybrid law with rate sensors. ``FS_*`` are not flight
parameters and are left alone.

Steps 1 to 4 fly ``--runs`` runs per value (default 1: a one-run world takes the float
path, about ten times cheaper than a vectorised call, whose cost hardly depends on the
number of runs). Every value of a step is flown with the same seed as the nominal it is
compared with, so both see the same noise. Step 5 confirms the result with the
``--confirm-runs``-run Monte Carlo (default 20).

1. **Nominal**: each mode with the default table at every point: mean RMS error
   over t in [5, 10] s, ``nominal``.
2. **One-at-a-time limits** at the search points (a and b). A value *fails* when
   any run diverges (|e| > 10 deg after engagement, ``tools/metrics.py``) or the mean
   RMS error reaches 2 x nominal. Each side of each parameter: the search limit (the
   table's original ranges, ``SEARCH_LIMITS``) is tried first; if it passes, it is
   the measured limit. Otherwise the value is doubled (halved) from the default until it
   fails (at most 10 halvings toward a zero limit), then the last pass / first fail
   bracket is bisected 3 times in log scale (about 9 % apart at the end). The measured
   limit is the last value that passed, on the default's side of the first failure.
3. **Range ends**: the candidate end is 80 % of the way (in log scale) from the default
   to the measured limit closer to the default over the search points, or the search
   limit itself when it passed everywhere; rounded toward the default to 2 significant
   digits. It is accepted when, at every check point (a, b, and the grid points h00-m75,
   833 psf at sea level, and h30-m70, 216 psf at 30000 ft), no run diverges and the
   mean RMS error stays <= 1.5 x that point's nominal; otherwise it moves 80 % of the
   way again toward the default, and is checked again.
4. **Combinations** with every parameter at its new range: the four corners of each
   coupled pair (``PAIRS``; the others at their defaults) and a Latin hypercube over all
   the parameters of each mode (each axis piecewise log-uniform: half the samples between
   lo and the default, half between the default and hi), at a and b. A combination fails
   when a run diverges. Each failure pulls the range end(s) it used 80 % of the way toward
   the default (a corner: both of its ends; a hypercube sample: the ends of the parameters
   whose return to the default alone saves it, else the one sitting farthest out), and
   the whole set is flown again until none fails. Without rate sensors only DIFF_* vary.
5. **Confirmation** with the ``--confirm-runs`` Monte Carlo at a and b: every end one at
   a time, accepted as in step 3; a failing end is pulled in as in step 3 and every end
   is confirmed again.

This is a benchmark, not a test: nothing here asserts. It writes the JSON that
``tools/params_doc.py`` turns into the "How the ranges were found" section of
``docs/parameters.md``; ``autopilot/params.py`` is then edited by hand to the ranges
it proposes (``tests/autopilot/test_param_ranges.py`` checks that they agree).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from collections.abc import Mapping
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.core.validation import require_in_range
from autopilot.params import FLIGHT_PARAM_NAMES, PARAM_BY_NAME, ParamTable
from bench.provenance import git_rev
from sim_bridge.envelope import get_point
from tools.closed_loop import run_closed_loop

SEARCH_POINTS = ("a", "b")
CHECK_POINTS = ("a", "b", "h00-m75", "h30-m70")
"""a, b and two opposite corners of the reconstructed grid: 0 ft M 0.75 (833 psf) and 30000 ft M 0.70 (216 psf)."""
FAIL_RATIO = 2.0
"""A value fails when the mean RMS error reaches this multiple of the nominal (or a run diverges)."""
ACCEPT_RATIO = 1.5
"""A range end is accepted when the mean RMS error stays at or below this multiple at every check point."""
WAY = 0.8
"""A range end sits this fraction of the way (log scale) from the default to the measured limit."""
MAX_HALVINGS = 10
BISECTIONS = 3
LHS_SAMPLES = {"hybrid": 16, "hybrid-diff": 8, "pid": 8}

SEARCH_LIMITS: dict[str, tuple[float, float]] = {
    "PTCH_LAMBDA": (0.1, 50.0), "PTCH_ST_LAMBDA": (0.0, 1.0), "PTCH_MU": (0.0, 1.0),
    "PTCH_R1_B0": (0.0, 1.0), "PTCH_R1_B1": (0.0, 2.0), "PTCH_R1_B2": (0.0, 2.0), "PTCH_R1_GAMMA": (0.0, 100.0),
    "PTCH_R2_B0": (0.0, 1.0), "PTCH_R2_B1": (0.0, 2.0), "PTCH_R2_B2": (0.0, 2.0), "PTCH_R2_GAMMA": (0.0, 100.0),
    "PTCH_U_MAX": (0.01, 0.446), "PTCH_RELAY_GAIN": (0.0, 0.446), "PTCH_K1_SCALE": (0.1, 10.0),
    "PTCH_K2_SCALE": (0.1, 10.0), "PTCH_CMD_MAX": (0.0, 0.5), "PTCH_CMD_RATE": (0.0, 1.0),
    "DIFF_U_RATE": (0.01, 100.0), "DIFF_DELAY_S": (0.0, 0.05), "DIFF_CMD_L": (0.01, 1000.0),
    "PID_TCONST": (0.1, 2.0), "PID_RATE_P": (0.0, 5.0), "PID_RATE_I": (0.0, 10.0), "PID_RATE_D": (0.0, 1.0),
    "PID_RATE_FF": (0.0, 5.0), "PID_IMAX": (0.0, 0.446), "PID_REF_EAS": (50.0, 400.0),
    "PID_SCALE_MIN": (0.05, 1.0), "PID_SCALE_MAX": (1.0, 5.0),
}
"""The table's original ranges (before they were measured): how far the search may go (the
PTCH_U_MAX and relay ends, 0.446 rad, are the servo's travel)."""

PAIRS: tuple[tuple[str, str], ...] = (
    ("PTCH_MU", "PTCH_ST_LAMBDA"), ("PTCH_K1_SCALE", "PTCH_K2_SCALE"), ("PTCH_LAMBDA", "PTCH_K1_SCALE"),
    ("PTCH_LAMBDA", "PTCH_MU"), ("PTCH_K2_SCALE", "PTCH_U_MAX"), ("PTCH_R1_B1", "PTCH_R2_B1"),
    ("PTCH_R1_GAMMA", "PTCH_R2_GAMMA"), ("PTCH_K1_SCALE", "PTCH_MU"),
    ("DIFF_U_RATE", "DIFF_DELAY_S"), ("DIFF_U_RATE", "DIFF_CMD_L"),
    ("PID_RATE_P", "PID_RATE_I"), ("PID_TCONST", "PID_RATE_P"),
    ("PID_RATE_P", "PID_RATE_D"), ("PID_RATE_P", "PID_REF_EAS"),
)
"""Pairs that act on the same term: mu and lambda both in u_func (14); K1 and K2 scale
u_func and u_dyn; Lambda sets sigma, which K1, mu and the r-gains multiply; K2 and U_M
meet in the u_dyn limiter (15); beta11/beta12 and gamma1/gamma2 are the two twisting
gains; the pitch differentiator's L and the delay it is carried over shape one q estimate,
and both differentiators feed one sigma; the PID's P, I, D and TCONST one rate loop,
whose gains PID_REF_EAS scales by (EAS_ref/EAS)^2."""

FLIGHT_PARAMS: tuple[str, ...] = FLIGHT_PARAM_NAMES
MODES: dict[str, tuple[str, bool]] = {"hybrid": ("hybrid", True), "hybrid-diff": ("hybrid", False),
                                      "pid": ("pid", True), "relay": ("relay", True)}


def mode_of(name: str) -> str:
    """The mode a parameter is measured in (the one whose loop reads it)."""
    if name.startswith("PID_"):
        return "pid"
    if name.startswith("DIFF_"):
        return "hybrid-diff"
    if name == "PTCH_RELAY_GAIN":
        return "relay"
    return "hybrid"


def mode_params(mode: str) -> tuple[str, ...]:
    """The parameters a mode's hypercube varies (the others stay at their defaults).

    Without rate sensors only the differentiators vary: the PTCH_* ranges are measured with
    rate sensors, and wide PTCH_* combinations do diverge at b without them (docs/parameters.md).
    """
    hybrid = tuple(n for n in FLIGHT_PARAMS if n.startswith("PTCH_") and n != "PTCH_RELAY_GAIN")
    if mode == "hybrid":
        return hybrid
    if mode == "hybrid-diff":
        return ("DIFF_U_RATE", "DIFF_DELAY_S", "DIFF_CMD_L")
    if mode == "pid":
        return tuple(n for n in FLIGHT_PARAMS if n.startswith("PID_")) + ("PTCH_CMD_MAX", "PTCH_CMD_RATE")
    return ("PTCH_RELAY_GAIN",)


class SearchTable(ParamTable):
    """The parameter table validated against ``SEARCH_LIMITS`` instead of the flight ranges.

    For this benchmark only: it must fly values outside the ranges it is measuring.
    """

    def __init__(self, overrides: Mapping[str, float] | None = None, specs=None) -> None:
        super().__init__(overrides, specs, check_region=False)

    def set(self, name: str, value: float) -> float:
        spec = PARAM_BY_NAME.get(name.upper())
        if spec is None:
            raise KeyError(f"unknown parameter {name!r}")
        lo, hi = SEARCH_LIMITS.get(spec.name, (spec.lo, spec.hi))
        v = require_in_range(spec.name, value, lo, hi, spec.unit)
        if self._values[spec.name] != v:
            self._values[spec.name] = v
            self.version += 1
        return v


@dataclass(frozen=True)
class Settings:
    runs: int
    seed: int


def _fly(point_id: str, controller: str, rate_sensors: bool, overrides: Mapping[str, float],
         settings: Settings) -> dict:
    result = run_closed_loop(get_point(point_id), runs=settings.runs, seed=settings.seed, controller=controller,
                             noise="paper-mc", rate_sensors=rate_sensors,
                             scenario=Scenario(profile="paper", duration_s=10.0), params=SearchTable(overrides))
    return result.metrics.summary()


def evaluate(point_id: str, mode: str, overrides: Mapping[str, float], settings: Settings) -> dict:
    """One Monte Carlo call: mean RMS error [deg] and diverged runs.

    Without rate sensors the PID flies the same estimates too (and must keep control): its runs count
    toward the diverged runs, so a differentiator setting that loses the PID is refused, while the RMS
    criterion stays the hybrid law's."""
    controller, rate_sensors = MODES[mode]
    summary = _fly(point_id, controller, rate_sensors, overrides, settings)
    rms = summary["rms_error_deg"]["mean"]
    diverged = summary["diverged_runs"]
    if mode == "hybrid-diff":
        diverged += _fly(point_id, "pid", False, overrides, settings)["diverged_runs"]
    if rms is None or not math.isfinite(rms):
        rms, diverged = math.inf, max(diverged, 1)
    return {"rms_deg": rms, "diverged": diverged}


def _ratio(ev: dict, nominal_deg: float) -> float:
    return ev["rms_deg"] / nominal_deg


def way(default: float, limit: float, fraction: float) -> float:
    """``fraction`` of the way from ``default`` to ``limit``: log scale for positive values, else linear."""
    if limit > 0.0 and default > 0.0:
        return default * (limit / default) ** fraction
    return default + fraction * (limit - default)


def round_toward(value: float, default: float) -> float:
    """``value`` to 2 significant digits, rounded toward ``default`` (so it stays on the measured side)."""
    if value == 0.0 or value == default:
        return value
    step = 10.0 ** (math.floor(math.log10(abs(value))) - 1)
    q = value / step
    q = math.floor(q + 1e-9) if value > default else math.ceil(q - 1e-9)
    return float(f"{q * step:.6g}")


# --------------------------------------------------------------------------- step 2: limits

def search_side(name: str, side: str, point_id: str, nominal_deg: float, settings: Settings) -> dict:
    """Measured limit of one side of one parameter at one point (module docstring, step 2)."""
    default = PARAM_BY_NAME[name].default
    lo, hi = SEARCH_LIMITS[name]
    bound = lo if side == "lo" else hi
    mode = mode_of(name)
    trail: list[dict] = []

    def passes(v: float) -> bool:
        ev = evaluate(point_id, mode, {name: v}, settings)
        ok = ev["diverged"] == 0 and _ratio(ev, nominal_deg) < FAIL_RATIO
        trail.append({"value": v, "rms_ratio": _ratio(ev, nominal_deg), "diverged_runs": ev["diverged"], "pass": ok})
        return ok

    if passes(bound):
        return {"limit": bound, "first_fail": None, "trail": trail}
    good, bad = default, bound
    for k in range(1, MAX_HALVINGS + 1):
        v = default * 2.0**k if side == "hi" else default / 2.0**k
        if (side == "hi" and v >= hi) or (side == "lo" and v <= lo):
            break
        if passes(v):
            good = v
        else:
            bad = v
            break
    if bad > 0.0 and good > 0.0:
        for _ in range(BISECTIONS):
            mid = math.sqrt(good * bad)
            if passes(mid):
                good = mid
            else:
                bad = mid
    return {"limit": good, "first_fail": bad, "trail": trail}


def _search_task(args: tuple[str, str, str, float, Settings]) -> tuple[str, str, str, dict]:
    name, side, point_id, nominal_deg, settings = args
    return name, side, point_id, search_side(name, side, point_id, nominal_deg, settings)


# --------------------------------------------------------------------------- step 3: range ends

def check_end(name: str, value: float, nominal: dict, settings: Settings,
              points: tuple[str, ...] = CHECK_POINTS) -> dict:
    """The end at every check point: RMS ratio and diverged runs, and whether it is accepted."""
    mode = mode_of(name)
    out = {}
    for pid in points:
        ev = evaluate(pid, mode, {name: value}, settings)
        out[pid] = {"rms_ratio": _ratio(ev, nominal[mode][pid]), "diverged_runs": ev["diverged"]}
    ok = all(r["diverged_runs"] == 0 and r["rms_ratio"] <= ACCEPT_RATIO for r in out.values())
    return {"value": value, "points": out, "accepted": ok}


def choose_end(name: str, side: str, limit: float, limit_is_search_bound: bool, nominal: dict,
               settings: Settings) -> dict:
    """Step 3 for one side: the first candidate end accepted at every check point."""
    default = PARAM_BY_NAME[name].default
    candidate = limit if limit_is_search_bound else round_toward(way(default, limit, WAY), default)
    tried = []
    for _ in range(8):
        res = check_end(name, candidate, nominal, settings)
        tried.append(res)
        if res["accepted"] or candidate == default:
            break
        candidate = round_toward(way(default, candidate, WAY), default)
    return {"end": tried[-1]["value"], "tried": tried}


def _check_task(args: tuple) -> tuple[str, str, dict]:
    name, side, value, nominal, settings, points = args
    return name, side, check_end(name, value, nominal, settings, points)


def _end_task(args: tuple) -> tuple[str, str, dict]:
    name, side, limit, at_bound, nominal, settings = args
    return name, side, choose_end(name, side, limit, at_bound, nominal, settings)


# --------------------------------------------------------------------------- step 4: combinations

def corner_cases(ranges: Mapping[str, tuple[float, float]]) -> list[dict]:
    cases = []
    for a, b in PAIRS:
        for sa in ("lo", "hi"):
            for sb in ("lo", "hi"):
                values = {a: ranges[a][sa == "hi"], b: ranges[b][sb == "hi"]}
                cases.append({"kind": "corner", "mode": mode_of(a), "values": values, "sides": {a: sa, b: sb}})
    return cases


def _piecewise(u: float, lo: float, default: float, hi: float) -> tuple[float, str, float]:
    """u in [0, 1) -> a value, the side it is on and how far out (0 at the default, 1 at the end)."""
    side, end, frac = ("lo", lo, 1.0 - 2.0 * u) if u < 0.5 else ("hi", hi, 2.0 * u - 1.0)
    return way(default, end, frac), side, frac


def lhs_cases(ranges: Mapping[str, tuple[float, float]], seed: int) -> list[dict]:
    """Latin hypercube over each mode's parameters, piecewise log-uniform about the defaults."""
    rng = np.random.default_rng(seed)
    cases = []
    for mode, n in LHS_SAMPLES.items():
        names = mode_params(mode)
        strata = np.stack([rng.permutation(n) for _ in names])  # (params, samples)
        u = (strata + rng.random(strata.shape)) / n
        for j in range(n):
            values, sides, fracs = {}, {}, {}
            for i, name in enumerate(names):
                lo, hi = ranges[name]
                v, side, frac = _piecewise(float(u[i, j]), lo, PARAM_BY_NAME[name].default, hi)
                values[name], sides[name], fracs[name] = float(f"{v:.6g}"), side, frac
            far = max(fracs, key=fracs.get)
            cases.append({"kind": "lhs", "mode": mode, "values": values, "sides": {far: sides[far]},
                          "all_sides": sides})
    return cases


def _combo_task(args: tuple) -> tuple[int, str, dict]:
    index, point_id, case, nominal, settings = args
    ev = evaluate(point_id, case["mode"], case["values"], settings)
    return index, point_id, {"rms_ratio": _ratio(ev, nominal[case["mode"]][point_id]),
                             "diverged_runs": ev["diverged"]}


# --------------------------------------------------------------------------- driver

def _nominal_task(args: tuple[str, str, Settings]) -> tuple[str, str, float]:
    mode, point_id, settings = args
    ev = evaluate(point_id, mode, {}, settings)
    return mode, point_id, ev["rms_deg"]


def _nominals(pool: ProcessPoolExecutor, settings: Settings, points: tuple[str, ...]) -> dict[str, dict[str, float]]:
    nominal: dict[str, dict[str, float]] = {m: {} for m in MODES}
    for mode, pid, rms in pool.map(_nominal_task, [(m, p, settings) for m in MODES for p in points]):
        nominal[mode][pid] = rms
    return nominal


def _fly_cases(pool: ProcessPoolExecutor, cases: list[dict], nominal: dict, settings: Settings) -> list[dict]:
    """Fly each combination at the search points; return those where a run diverged."""
    tasks = [(i, p, c, nominal, settings) for i, c in enumerate(cases) for p in SEARCH_POINTS]
    for i, pid, res in pool.map(_combo_task, tasks):
        cases[i].setdefault("points", {})[pid] = res
    return [c for c in cases if any(r["diverged_runs"] for r in c["points"].values())]


def _find_culprits(pool: ProcessPoolExecutor, failed: list[dict], nominal: dict, settings: Settings) -> None:
    """For each failed hypercube sample, the parameters whose return to the default alone saves it.

    Those ends are the ones pulled in; when no single one saves it, the farthest-out end is.
    """
    for case in failed:
        if case["kind"] != "lhs":
            continue
        names = list(case["values"])
        reverts = [{"kind": "revert", "mode": case["mode"],
                    "values": {k: v for k, v in case["values"].items() if k != n}} for n in names]
        still = _fly_cases(pool, reverts, nominal, settings)
        culprits = {n: case["all_sides"][n] for n, r in zip(names, reverts, strict=True) if r not in still}
        if culprits:
            case["sides"] = culprits
        case["culprits"] = sorted(culprits)


def run(settings: Settings, confirm: Settings, jobs: int, log=print) -> dict:
    t0 = time.monotonic()
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        nominal = _nominals(pool, settings, CHECK_POINTS)
        log(f"1. nominal done, {time.monotonic() - t0:.0f} s")

        searches: dict[str, dict[str, dict[str, dict]]] = {n: {"lo": {}, "hi": {}} for n in FLIGHT_PARAMS}
        tasks = [(n, s, p, nominal[mode_of(n)][p], settings) for n in FLIGHT_PARAMS for s in ("lo", "hi")
                 for p in SEARCH_POINTS]
        for name, side, pid, res in pool.map(_search_task, tasks):
            searches[name][side][pid] = res
            log(f"  {name} {side} @ {pid}: limit {res['limit']:g} (first fail {res['first_fail']}), "
                f"{len(res['trail'])} runs")
        log(f"2. limits done, {time.monotonic() - t0:.0f} s")

        end_tasks = []
        for name in FLIGHT_PARAMS:
            for side in ("lo", "hi"):
                per_point = searches[name][side]
                limits = [r["limit"] for r in per_point.values()]
                limit = max(limits) if side == "lo" else min(limits)
                at_bound = all(r["first_fail"] is None for r in per_point.values())
                end_tasks.append((name, side, limit, at_bound, nominal, settings))
        ends: dict[str, dict[str, dict]] = {n: {} for n in FLIGHT_PARAMS}
        for name, side, res in pool.map(_end_task, end_tasks):
            ends[name][side] = res
            log(f"  {name} {side}: end {res['end']:g} after {len(res['tried'])} check(s)")
        log(f"3. ends done, {time.monotonic() - t0:.0f} s")

        ranges = {n: (ends[n]["lo"]["end"], ends[n]["hi"]["end"]) for n in FLIGHT_PARAMS}
        rounds = []
        for _ in range(8):
            cases = corner_cases(ranges) + lhs_cases(ranges, settings.seed)
            failed = _fly_cases(pool, cases, nominal, settings)
            rounds.append({"ranges": dict(ranges), "cases": cases, "failed": len(failed)})
            log(f"4. combinations: {len(cases)} cases x {len(SEARCH_POINTS)} points, {len(failed)} failed, "
                f"{time.monotonic() - t0:.0f} s")
            if not failed:
                break
            _find_culprits(pool, failed, nominal, settings)
            ranges = _tighten(ranges, failed)

        nominal_confirm = _nominals(pool, confirm, SEARCH_POINTS)
        confirm_rounds = []
        for _ in range(6):
            tasks = [(n, s, ranges[n][s == "hi"], nominal_confirm, confirm, SEARCH_POINTS)
                     for n in FLIGHT_PARAMS for s in ("lo", "hi")]
            checks = {(n, s): res for n, s, res in pool.map(_check_task, tasks)}
            failed = [{"sides": {n: s}} for (n, s), res in checks.items() if not res["accepted"]]
            confirm_rounds.append({"ranges": dict(ranges), "ends": {f"{n} {s}": r for (n, s), r in checks.items()},
                                   "failed": len(failed)})
            log(f"5. confirmation ({confirm.runs} runs): {len(checks)} ends, "
                f"{len(failed)} failed, {time.monotonic() - t0:.0f} s")
            if not failed:
                break
            ranges = _tighten(ranges, failed)
    return {"nominal_rms_deg": nominal, "nominal_confirm_rms_deg": nominal_confirm, "searches": searches,
            "ends": ends, "combination_rounds": rounds, "confirm_rounds": confirm_rounds, "ranges": ranges,
            "elapsed_s": time.monotonic() - t0}


def _tighten(ranges: dict[str, tuple[float, float]], failed: list[dict]) -> dict[str, tuple[float, float]]:
    out = dict(ranges)
    pulled: set[tuple[str, str]] = set()
    for case in failed:
        for name, side in case["sides"].items():
            if (name, side) in pulled:
                continue
            pulled.add((name, side))
            lo, hi = out[name]
            default = PARAM_BY_NAME[name].default
            if side == "lo":
                out[name] = (round_toward(way(default, lo, WAY), default), hi)
            else:
                out[name] = (lo, round_toward(way(default, hi, WAY), default))
    return out


def summarise(res: dict, settings: Settings, confirm: Settings, jobs: int) -> dict:
    """The JSON document: settings, nominal, and per parameter its limits, range and checks."""
    final_round = res["combination_rounds"][-1]
    final_confirm = res["confirm_rounds"][-1]
    params = {}
    for name in FLIGHT_PARAMS:
        spec = PARAM_BY_NAME[name]
        sides = {}
        for side in ("lo", "hi"):
            per_point = res["searches"][name][side]
            end_checks = [t for t in res["ends"][name][side]["tried"]]
            sides[side] = {
                "search_limit": SEARCH_LIMITS[name][side == "hi"],
                "measured": {p: {"limit": r["limit"], "first_fail": r["first_fail"],
                                 "fail_reason": _reason(r["trail"]), "trail": r["trail"]}
                             for p, r in per_point.items()},
                "end_checks": end_checks,
                "one_at_a_time_end": res["ends"][name][side]["end"],
                "confirmed": final_confirm["ends"][f"{name} {side}"],
            }
        lo, hi = res["ranges"][name]
        params[name] = {"default": spec.default, "unit": spec.unit, "mode": mode_of(name),
                        "range": [lo, hi], "lo": sides["lo"], "hi": sides["hi"]}
    combos = [{"kind": c["kind"], "mode": c["mode"], "values": c["values"], "points": c["points"]}
              for c in final_round["cases"]]
    history = [{"failed": [{"kind": c["kind"], "mode": c["mode"], "values": c["values"], "points": c["points"],
                            "pulled": c["sides"]} for c in r["cases"]
                           if any(p["diverged_runs"] for p in c["points"].values())]}
               for r in res["combination_rounds"]]
    return {
        "command": (f"python -m bench.param_ranges --runs {settings.runs} --confirm-runs {confirm.runs} "
                    f"--seed {settings.seed} --jobs {jobs}"),
        "code": git_rev(),
        "python": platform.python_version(),
        "settings": {"runs": settings.runs, "confirm_runs": confirm.runs, "seed": settings.seed,
                     "search_points": list(SEARCH_POINTS),
                     "check_points": list(CHECK_POINTS), "scenario": "paper, 10 s", "noise": "paper-mc",
                     "fail_ratio": FAIL_RATIO, "accept_ratio": ACCEPT_RATIO, "way": WAY,
                     "bisections": BISECTIONS, "max_halvings": MAX_HALVINGS, "lhs_samples": LHS_SAMPLES,
                     "pairs": [list(p) for p in PAIRS]},
        "nominal_rms_deg": res["nominal_rms_deg"],
        "nominal_confirm_rms_deg": res["nominal_confirm_rms_deg"],
        "params": params,
        "combinations": {"rounds": len(res["combination_rounds"]),
                         "failed_per_round": [r["failed"] for r in res["combination_rounds"]],
                         "tightened": _tightened(res),
                         "max_rms_ratio": max(r["rms_ratio"] for c in combos for r in c["points"].values()),
                         "final": combos, "failures_per_round": history},
        "confirmation": {"rounds": len(res["confirm_rounds"]),
                         "failed_per_round": [r["failed"] for r in res["confirm_rounds"]]},
        "elapsed_s": round(res["elapsed_s"], 1),
    }


def _reason(trail: list[dict]) -> str | None:
    fails = [t for t in trail if not t["pass"]]
    if not fails:
        return None
    first = fails[-1]
    return "diverged" if first["diverged_runs"] else f"RMS >= {FAIL_RATIO:g} x nominal"


def _tightened(res: dict) -> dict:
    first = res["combination_rounds"][0]["ranges"]
    return {n: {"before": list(first[n]), "after": list(res["ranges"][n])}
            for n in FLIGHT_PARAMS if tuple(first[n]) != tuple(res["ranges"][n])}


def print_table(doc: dict) -> None:
    print(f"{'name':16s} {'default':>8s} {'limit lo (a; b)':>22s} {'limit hi (a; b)':>22s} {'range':>20s}")
    for name, p in doc["params"].items():
        lim = {s: "; ".join(f"{p[s]['measured'][pt]['limit']:.3g}" for pt in SEARCH_POINTS) for s in ("lo", "hi")}
        print(f"{name:16s} {p['default']:8g} {lim['lo']:>22s} {lim['hi']:>22s} "
              f"{'[' + format(p['range'][0], 'g') + ', ' + format(p['range'][1], 'g') + ']':>20s}")
    c, k = doc["combinations"], doc["confirmation"]
    print(f"confirmation: failed per round {k['failed_per_round']}")
    print(f"combinations: {len(c['final'])} cases at {len(SEARCH_POINTS)} points, failed per round "
          f"{c['failed_per_round']}, worst RMS ratio {c['max_rms_ratio']:.2f}; {doc['elapsed_s']:.0f} s in all")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=1, help="runs per value in steps 1 to 4")
    ap.add_argument("--confirm-runs", type=int, default=20, help="runs per value in step 5")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--json", type=Path, default=Path("docs/param_ranges.json"))
    args = ap.parse_args(argv)
    settings, confirm = Settings(args.runs, args.seed), Settings(args.confirm_runs, args.seed)
    res = run(settings, confirm, args.jobs, log=lambda s: print(s, flush=True))
    doc = summarise(res, settings, confirm, args.jobs)
    args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print_table(doc)
    print(f"written to {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
