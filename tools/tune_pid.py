"""Tune the PID baseline once, at a mid-envelope point: ``python -m tools.tune_pid``.

The procedure is deterministic (fixed seed, fixed grids) and prints the chosen gains. It
tunes for Delilah's 42 models, or with ``--plant jsbsim --aircraft T38`` for a JSBSim
aircraft over the points of its design file (``pitchloop design``):

1. Tuning point: the grid point nearest the middle of the envelope in (p, M), each axis
   normalised by its envelope span (Delilah: p 200..900 psf, M 0.40..0.85; an aircraft: its
   schedule's). PID_REF_EAS is set to that point's ISA equivalent airspeed
   sqrt(2 p / rho0), so the airspeed scaler is 1 there.
2. Cost of a gain set: mean over runs of the RMS theta error over t in [5, 10] s [deg]
   plus ``reversal_weight`` [deg per reversal/s] times the mean servo reversals per second;
   infinite if any run diverges. Paper scenario, paper-mc noise, rate sensors on.
3. Coarse grid over PID_TCONST x PID_RATE_P x PID_RATE_I x PID_RATE_D x PID_RATE_FF. For
   another airframe the rate gains' grid (P, I, D, FF, in rad of servo per rad/s) is
   multiplied by the control-power ratio h5(Delilah) / h5(aircraft) at the two tuning points,
   so that it spans the same loop bandwidths; TCONST (s) is not scaled.
4. Local refinement from the best grid point: compass search, each gain multiplied and
   divided by a factor (1.5, then 1.2); move to the best neighbour while it lowers the cost.
   A gain at 0 steps up to its smallest non-zero grid value; below it, it steps to 0. Gains
   stay within their parameter ranges (for another airframe, the ranges scaled as the grid).
5. Envelope check: candidates in order of cost until one has no diverged run at any of
   the envelope points (``runs`` runs each); that one is printed.

Evaluations are independent closed-loop runs, spread over ``--workers`` processes.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import math
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.core import units
from autopilot.core.air_data import dynamic_pressure_pa, equivalent_airspeed_m_s
from autopilot.core.atmosphere import isa
from autopilot.params import PARAM_BY_NAME, ParamSpec, ParamTable
from autopilot.scheduler import PAPER_SCHEDULE, load_schedule, read_schedule_file
from sim_bridge.envelope import ENVELOPE_MACH, ENVELOPE_P_PSF, grid_points
from sim_bridge.jsbsim_plant import aircraft_config
from sim_bridge.world import PlantPoint
from tools.closed_loop import run_closed_loop
from tools.schedule_choice import design_points

GAINS = ("PID_TCONST", "PID_RATE_P", "PID_RATE_I", "PID_RATE_D", "PID_RATE_FF")
RATE_GAINS = GAINS[1:]
"""Gains in rad of servo per unit of rate error: what the control power sets."""
COARSE_GRID: dict[str, tuple[float, ...]] = {
    "PID_TCONST": (0.2, 0.35, 0.6, 1.0),
    "PID_RATE_P": (0.03, 0.1, 0.2, 0.4),
    "PID_RATE_I": (0.0, 0.5, 2.0, 5.0),
    "PID_RATE_D": (0.0, 0.003),
    "PID_RATE_FF": (0.0, 0.05),
}
REFINE_FACTORS = (1.5, 1.2)
MAX_MOVES_PER_FACTOR = 8
REVERSAL_WEIGHT = 0.002  # deg of RMS error per servo reversal/s: 10 reversals/s cost 0.02 deg
MAX_ENVELOPE_TRIES = 5

Gains = tuple[float, ...]  # values in the order of GAINS


def mid_envelope_point(points: Sequence[PlantPoint] | None = None,
                       envelope: tuple[tuple[float, float], tuple[float, float]] = (ENVELOPE_P_PSF, ENVELOPE_MACH),
                       ) -> PlantPoint:
    """The point nearest the middle of the envelope in normalised (p, M) (default: Delilah's grid)."""
    (p_lo, p_hi), (m_lo, m_hi) = envelope

    def distance(pt: PlantPoint) -> float:
        return math.hypot((pt.p_psf - (p_lo + p_hi) / 2) / (p_hi - p_lo),
                          (pt.mach - (m_lo + m_hi) / 2) / (m_hi - m_lo))

    return min(points if points is not None else grid_points(), key=distance)


def reference_eas_m_s(point: PlantPoint) -> float:
    """ISA equivalent airspeed at the point [m/s], rounded to 0.1 m/s (at sea level EAS = TAS)."""
    static_pa = isa(units.ft_to_m(point.altitude_ft)).pressure_pa
    return round(float(equivalent_airspeed_m_s(dynamic_pressure_pa(static_pa, point.mach))), 1)


@dataclass(frozen=True)
class Airframe:
    """What the tuner flies: the envelope points, the flight computer's schedule and parameter ranges."""

    name: str
    points: tuple[PlantPoint, ...]
    schedule: str = PAPER_SCHEDULE.name
    specs: dict[str, ParamSpec] = field(default_factory=dict)
    """Parameter ranges replacing Delilah's (rate gains scaled by ``gain_scale``)."""
    gain_scale: float = 1.0
    envelope: tuple[tuple[float, float], tuple[float, float]] = (ENVELOPE_P_PSF, ENVELOPE_MACH)

    def spec(self, name: str) -> ParamSpec:
        return self.specs.get(name, PARAM_BY_NAME[name])

    def search_spec(self, name: str) -> ParamSpec:
        """The range the search may use: the parameter's, widened to cover the coarse grid."""
        spec = self.spec(name)
        grid = coarse_grid(self).get(name, ())
        return dataclasses.replace(spec, lo=min(spec.lo, *grid), hi=max(spec.hi, *grid))

    def search_specs(self) -> dict[str, ParamSpec]:
        return {**self.specs, **{name: self.search_spec(name) for name in GAINS}}


DELILAH = Airframe("delilah", grid_points())


def jsbsim_airframe(aircraft: str, schedule: str) -> Airframe:
    """A JSBSim aircraft over its design file's points, the rate-gain grid and ranges scaled by
    h5(Delilah) / h5(aircraft) at the two tuning points (step 3)."""
    data = read_schedule_file(schedule)
    points = tuple(design_points(schedule))
    if points[0].aircraft != aircraft_config(aircraft).name:
        raise ValueError(f"{schedule} is a design for the {points[0].aircraft}, not the {aircraft}")
    sched = load_schedule(schedule)
    h5 = {p.id: r["h5"] for p, r in zip(points, data["points"], strict=True)}
    envelope = (sched.p_range_psf, sched.mach_range)
    tuning = mid_envelope_point(points, envelope)
    scale = float(f"{mid_envelope_point().H[4] / h5[tuning.id]:.3g}")
    specs = {name: dataclasses.replace(spec, default=_sig(spec.default * scale), lo=_sig(spec.lo * scale),
                                       hi=_sig(spec.hi * scale))
             for name, spec in ((n, PARAM_BY_NAME[n]) for n in RATE_GAINS)}
    return Airframe(points[0].aircraft, points, schedule, specs, scale, envelope)


def _sig(x: float) -> float:
    """Four significant digits: a scaled range or grid value as a person would write it."""
    return float(f"{x:.4g}")


def params_for(gains: Gains, ref_eas_m_s: float, airframe: Airframe = DELILAH) -> ParamTable:
    """The table a candidate flies with; its ranges are the search's (``Airframe.search_spec``)."""
    return ParamTable({**dict(zip(GAINS, gains, strict=True)), "PID_REF_EAS": ref_eas_m_s}, airframe.search_specs())


def _summary(point: PlantPoint, gains: Gains, ref_eas_m_s: float, runs: int, seed: int, airframe: Airframe) -> dict:
    params = params_for(gains, ref_eas_m_s, airframe)
    return run_closed_loop(point, runs=runs, seed=seed, controller="pid", params=params,
                           schedule=load_schedule(airframe.schedule)).metrics.summary()


def evaluate(point: PlantPoint, gains: Gains, ref_eas_m_s: float, runs: int, seed: int,
             reversal_weight: float, airframe: Airframe = DELILAH) -> float:
    """The cost of ``gains`` at one point (infinite on any diverged run)."""
    s = _summary(point, gains, ref_eas_m_s, runs, seed, airframe)
    if s["diverged_runs"]:
        return math.inf
    return s["rms_error_deg"]["mean"] + reversal_weight * s["servo_reversals_per_s"]["mean"]


def diverged_runs(point: PlantPoint, gains: Gains, ref_eas_m_s: float, runs: int, seed: int,
                  airframe: Airframe = DELILAH) -> int:
    return int(_summary(point, gains, ref_eas_m_s, runs, seed, airframe)["diverged_runs"])


def coarse_grid(airframe: Airframe = DELILAH) -> dict[str, tuple[float, ...]]:
    """Step 3's grid; the rate gains' values times the airframe's ``gain_scale``."""
    return {name: tuple(_sig(v * airframe.gain_scale) if name in RATE_GAINS else v for v in values)
            for name, values in COARSE_GRID.items()}


def neighbours(gains: Gains, factor: float, airframe: Airframe = DELILAH) -> list[Gains]:
    """Each gain times and divided by ``factor``, within its parameter range (see step 4)."""
    out: list[Gains] = []
    grid = coarse_grid(airframe)
    for i, name in enumerate(GAINS):
        spec = airframe.search_spec(name)
        floor = min((v for v in grid[name] if v > 0), default=spec.lo)
        v = gains[i]
        down = v / factor if v / factor >= floor else 0.0
        up = v * factor if v > 0 else floor
        for w in (down, up):
            w = float(f"{min(max(w, spec.lo), spec.hi):.3g}")
            if w != v:
                out.append(gains[:i] + (w,) + gains[i + 1:])
    return out


class Tuner:
    """Caches costs at the tuning point and runs the closed loops on a process pool."""

    def __init__(self, pool: ProcessPoolExecutor, point: PlantPoint, ref_eas_m_s: float, runs: int,
                 seed: int, reversal_weight: float, airframe: Airframe = DELILAH) -> None:
        self.pool = pool
        self.point, self.ref_eas_m_s, self.runs, self.seed = point, ref_eas_m_s, runs, seed
        self.airframe = airframe
        self.reversal_weight = reversal_weight
        self.costs: dict[Gains, float] = {}

    def costs_of(self, candidates: Iterable[Gains]) -> list[float]:
        todo = [g for g in dict.fromkeys(candidates) if g not in self.costs]
        n = len(todo)
        results = self.pool.map(evaluate, [self.point] * n, todo, [self.ref_eas_m_s] * n,
                                [self.runs] * n, [self.seed] * n, [self.reversal_weight] * n, [self.airframe] * n)
        self.costs.update(zip(todo, results, strict=True))
        return [self.costs[g] for g in candidates]

    def coarse(self) -> Gains:
        values = coarse_grid(self.airframe)
        grid = list(itertools.product(*(values[name] for name in GAINS)))
        self.costs_of(grid)
        return min(grid, key=self.costs.__getitem__)

    def refine(self, start: Gains) -> Gains:
        best = start
        for factor in REFINE_FACTORS:
            for _ in range(MAX_MOVES_PER_FACTOR):
                cands = neighbours(best, factor, self.airframe)
                costs = self.costs_of(cands)
                i = min(range(len(cands)), key=costs.__getitem__)
                if costs[i] >= self.costs[best]:
                    break
                best = cands[i]
                print(f"  x{factor}: {fmt(best)}  cost {self.costs[best]:.5f}", flush=True)
        print(f"refined ({len(self.costs)} sets in all): {fmt(best)}  cost {self.costs[best]:.5f}", flush=True)
        return best

    def envelope_diverged(self, gains: Gains) -> int:
        points = self.airframe.points
        n = len(points)
        return sum(self.pool.map(diverged_runs, points, [gains] * n, [self.ref_eas_m_s] * n,
                                 [self.runs] * n, [self.seed] * n, [self.airframe] * n))


def fmt(gains: Gains) -> str:
    return ", ".join(f"{name}={v:g}" for name, v in zip(GAINS, gains, strict=True))


def tune(runs: int = 5, seed: int = 0, workers: int = 2, reversal_weight: float = REVERSAL_WEIGHT,
         airframe: Airframe = DELILAH) -> tuple[PlantPoint, float, Gains]:
    """Steps 1-5 of the module docstring; returns (tuning point, PID_REF_EAS, gains)."""
    point = mid_envelope_point(airframe.points, airframe.envelope)
    ref_eas = reference_eas_m_s(point)
    print(f"{airframe.name}: tuning point {point.id}: p = {point.p_psf:.0f} psf, M = {point.mach:.2f}, "
          f"h = {point.altitude_ft:.0f} ft; PID_REF_EAS = {ref_eas} m/s; rate-gain scale {airframe.gain_scale:g}",
          flush=True)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        tuner = Tuner(pool, point, ref_eas, runs, seed, reversal_weight, airframe)
        best = tuner.coarse()
        print(f"coarse grid ({len(tuner.costs)} sets): {fmt(best)}  cost {tuner.costs[best]:.5f}", flush=True)
        best = tuner.refine(best)
        ranked = sorted(tuner.costs, key=tuner.costs.__getitem__)
        for gains in ranked[:MAX_ENVELOPE_TRIES]:
            if not math.isfinite(tuner.costs[gains]):
                break
            bad = tuner.envelope_diverged(gains)
            print(f"envelope check {fmt(gains)}: {bad} diverged run(s) over {len(airframe.points)} points",
                  flush=True)
            if bad == 0:
                return point, ref_eas, gains
    raise RuntimeError(f"no candidate among the best {MAX_ENVELOPE_TRIES} passed the envelope check")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.tune_pid", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="Monte Carlo runs per evaluation")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--workers", type=int, default=2, help="processes")
    parser.add_argument("--reversal-weight", type=float, default=REVERSAL_WEIGHT,
                        help="cost of one servo reversal/s, in deg of RMS error")
    parser.add_argument("--plant", choices=("delilah", "jsbsim"), default="delilah")
    parser.add_argument("--aircraft", default="T38", help="JSBSim aircraft (with --plant jsbsim)")
    parser.add_argument("--schedule", help="its design file (default: the shipped one named after the aircraft)")
    parser.add_argument("--write", type=Path, metavar="FILE",
                        help="store the tuned gains with their ranges as the design file's \"params\"")
    args = parser.parse_args(argv)
    airframe = DELILAH
    if args.plant == "jsbsim":
        airframe = jsbsim_airframe(args.aircraft, args.schedule or args.aircraft)
    point, ref_eas, gains = tune(args.runs, args.seed, args.workers, args.reversal_weight, airframe)
    print(f"chosen gains (tuned at {point.id}):")
    for name, v in (*zip(GAINS, gains, strict=True), ("PID_REF_EAS", ref_eas)):
        print(f"  {name:12s} {v:g}")
    print("pitchloop flags: " + " ".join(f"--param {n}={v:g}"
                                         for n, v in (*zip(GAINS, gains, strict=True), ("PID_REF_EAS", ref_eas))))
    if args.write:
        write_params(args.write, airframe, point, ref_eas, gains)
        print(f"gains and ranges written to {args.write} (\"params\")")
    return 0


def write_params(path: Path, airframe: Airframe, point: PlantPoint, ref_eas_m_s: float, gains: Gains) -> None:
    """The tuned PID as the design file's airframe parameters (``autopilot.params.airframe_specs``)."""
    data = json.loads(path.read_text())
    values = {**dict(zip(GAINS, gains, strict=True)), "PID_REF_EAS": ref_eas_m_s}
    params = {}
    for name, value in values.items():
        spec = airframe.search_spec(name) if name in GAINS else airframe.spec(name)
        params[name] = {"default": value, "lo": spec.lo, "hi": spec.hi}
    data["params"] = params
    data["params_source"] = (
        f"python -m tools.tune_pid --plant jsbsim --aircraft {airframe.name}: tuned at {point.id}; ranges: the "
        f"tuner's search box (Delilah's measured ranges with the rate gains' times {airframe.gain_scale:g}, the h5 "
        "ratio, widened to the coarse grid), not measured on this airframe")
    path.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
