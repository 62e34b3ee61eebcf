"""Tune the PID baseline once, at a mid-envelope point: ``python -m tools.tune_pid``.

The procedure is deterministic (fixed seed, fixed grids) and prints the chosen gains:

1. Tuning point: the grid point nearest the middle of the envelope in (p, M), each axis
   normalised by its envelope span (p 200..900 psf, M 0.40..0.85). PID_REF_EAS is set to
   that point's ISA equivalent airspeed sqrt(2 p / rho0), so the airspeed scaler is 1 there.
2. Cost of a gain set: mean over runs of the RMS theta error over t in [5, 10] s [deg]
   plus ``reversal_weight`` [deg per reversal/s] times the mean servo reversals per second;
   infinite if any run diverges. Paper scenario, paper-mc noise, rate sensors on.
3. Coarse grid over PID_TCONST x PID_RATE_P x PID_RATE_I x PID_RATE_D x PID_RATE_FF.
4. Local refinement from the best grid point: compass search, each gain multiplied and
   divided by a factor (1.5, then 1.2); move to the best neighbour while it lowers the cost.
   A gain at 0 steps up to its smallest non-zero grid value; below it, it steps to 0.
5. Envelope check: candidates in order of cost until one has no diverged run at any of
   the 42 grid points (``runs`` runs each); that one is printed.

Evaluations are independent closed-loop runs, spread over ``--workers`` processes.
"""

from __future__ import annotations

import argparse
import itertools
import math
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor

from autopilot.core import units
from autopilot.core.air_data import dynamic_pressure_pa, equivalent_airspeed_m_s
from autopilot.core.atmosphere import isa
from autopilot.params import PARAM_BY_NAME, ParamTable
from sim_bridge.envelope import ENVELOPE_MACH, ENVELOPE_P_PSF, FlightPoint, get_point, grid_points
from tools.closed_loop import run_closed_loop

GAINS = ("PID_TCONST", "PID_RATE_P", "PID_RATE_I", "PID_RATE_D", "PID_RATE_FF")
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


def mid_envelope_point() -> FlightPoint:
    """The grid point nearest the middle of the envelope in normalised (p, M)."""
    (p_lo, p_hi), (m_lo, m_hi) = ENVELOPE_P_PSF, ENVELOPE_MACH

    def distance(pt: FlightPoint) -> float:
        return math.hypot((pt.p_psf - (p_lo + p_hi) / 2) / (p_hi - p_lo),
                          (pt.mach - (m_lo + m_hi) / 2) / (m_hi - m_lo))

    return min(grid_points(), key=distance)


def reference_eas_m_s(point: FlightPoint) -> float:
    """ISA equivalent airspeed at the point [m/s], rounded to 0.1 m/s (at sea level EAS = TAS)."""
    static_pa = isa(units.ft_to_m(point.altitude_ft)).pressure_pa
    return round(float(equivalent_airspeed_m_s(dynamic_pressure_pa(static_pa, point.mach))), 1)


def params_for(gains: Gains, ref_eas_m_s: float) -> ParamTable:
    return ParamTable({**dict(zip(GAINS, gains, strict=True)), "PID_REF_EAS": ref_eas_m_s})


def evaluate(point_id: str, gains: Gains, ref_eas_m_s: float, runs: int, seed: int,
             reversal_weight: float) -> float:
    """The cost of ``gains`` at one point (infinite on any diverged run)."""
    s = run_closed_loop(get_point(point_id), runs=runs, seed=seed, controller="pid",
                        params=params_for(gains, ref_eas_m_s)).metrics.summary()
    if s["diverged_runs"]:
        return math.inf
    return s["rms_error_deg"]["mean"] + reversal_weight * s["servo_reversals_per_s"]["mean"]


def diverged_runs(point_id: str, gains: Gains, ref_eas_m_s: float, runs: int, seed: int) -> int:
    s = run_closed_loop(get_point(point_id), runs=runs, seed=seed, controller="pid",
                        params=params_for(gains, ref_eas_m_s)).metrics.summary()
    return int(s["diverged_runs"])


def neighbours(gains: Gains, factor: float) -> list[Gains]:
    """Each gain times and divided by ``factor``, within its parameter range (see step 4)."""
    out: list[Gains] = []
    for i, name in enumerate(GAINS):
        spec = PARAM_BY_NAME[name]
        floor = min((v for v in COARSE_GRID[name] if v > 0), default=spec.lo)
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

    def __init__(self, pool: ProcessPoolExecutor, point_id: str, ref_eas_m_s: float, runs: int,
                 seed: int, reversal_weight: float) -> None:
        self.pool = pool
        self.point_id, self.ref_eas_m_s, self.runs, self.seed = point_id, ref_eas_m_s, runs, seed
        self.reversal_weight = reversal_weight
        self.costs: dict[Gains, float] = {}

    def costs_of(self, candidates: Iterable[Gains]) -> list[float]:
        todo = [g for g in dict.fromkeys(candidates) if g not in self.costs]
        n = len(todo)
        results = self.pool.map(evaluate, [self.point_id] * n, todo, [self.ref_eas_m_s] * n,
                                [self.runs] * n, [self.seed] * n, [self.reversal_weight] * n)
        self.costs.update(zip(todo, results, strict=True))
        return [self.costs[g] for g in candidates]

    def coarse(self) -> Gains:
        grid = list(itertools.product(*(COARSE_GRID[name] for name in GAINS)))
        self.costs_of(grid)
        return min(grid, key=self.costs.__getitem__)

    def refine(self, start: Gains) -> Gains:
        best = start
        for factor in REFINE_FACTORS:
            for _ in range(MAX_MOVES_PER_FACTOR):
                cands = neighbours(best, factor)
                costs = self.costs_of(cands)
                i = min(range(len(cands)), key=costs.__getitem__)
                if costs[i] >= self.costs[best]:
                    break
                best = cands[i]
                print(f"  x{factor}: {fmt(best)}  cost {self.costs[best]:.5f}", flush=True)
        print(f"refined ({len(self.costs)} sets in all): {fmt(best)}  cost {self.costs[best]:.5f}", flush=True)
        return best

    def envelope_diverged(self, gains: Gains) -> int:
        ids = [pt.id for pt in grid_points()]
        n = len(ids)
        return sum(self.pool.map(diverged_runs, ids, [gains] * n, [self.ref_eas_m_s] * n,
                                 [self.runs] * n, [self.seed] * n))


def fmt(gains: Gains) -> str:
    return ", ".join(f"{name}={v:g}" for name, v in zip(GAINS, gains, strict=True))


def tune(runs: int = 5, seed: int = 0, workers: int = 2,
         reversal_weight: float = REVERSAL_WEIGHT) -> tuple[FlightPoint, float, Gains]:
    """Steps 1-5 of the module docstring; returns (tuning point, PID_REF_EAS, gains)."""
    point = mid_envelope_point()
    ref_eas = reference_eas_m_s(point)
    print(f"tuning point {point.id}: p = {point.p_psf:.0f} psf, M = {point.mach:.2f}, "
          f"h = {point.altitude_ft:.0f} ft; PID_REF_EAS = {ref_eas} m/s", flush=True)
    with ProcessPoolExecutor(max_workers=workers) as pool:
        tuner = Tuner(pool, point.id, ref_eas, runs, seed, reversal_weight)
        best = tuner.coarse()
        print(f"coarse grid ({len(tuner.costs)} sets): {fmt(best)}  cost {tuner.costs[best]:.5f}", flush=True)
        best = tuner.refine(best)
        ranked = sorted(tuner.costs, key=tuner.costs.__getitem__)
        for gains in ranked[:MAX_ENVELOPE_TRIES]:
            if not math.isfinite(tuner.costs[gains]):
                break
            bad = tuner.envelope_diverged(gains)
            print(f"envelope check {fmt(gains)}: {bad} diverged run(s) over 42 points", flush=True)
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
    args = parser.parse_args(argv)
    point, ref_eas, gains = tune(args.runs, args.seed, args.workers, args.reversal_weight)
    print(f"chosen gains (tuned at {point.id}):")
    for name, v in (*zip(GAINS, gains, strict=True), ("PID_REF_EAS", ref_eas)):
        print(f"  {name:12s} {v:g}")
    print("pitchloop flags: " + " ".join(f"--param {n}={v:g}"
                                         for n, v in (*zip(GAINS, gains, strict=True), ("PID_REF_EAS", ref_eas))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
