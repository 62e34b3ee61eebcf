"""What the robust differentiator costs or buys against a model-based rate observer.

    python -m bench.rate_observer [--runs 20] [--seed 0] [--json docs/rate_observer.json]

Run it from the repository root (``-m`` puts the working tree first on ``sys.path``).
Every row is one call of the in-process runner (``tools/closed_loop.py``): the paper
scenario (10 s, engaged at 2 s, ramp to 2 deg), ``paper-mc`` noise, ``--runs`` Monte Carlo
runs with one seed, so every row of a point sees the same noise. Rows, at points a and b,
for the hybrid law and the PID baseline:

- ``rate sensors``: q measured (the paper's secondary problem);
- ``differentiator``: ``--no-rate-sensors``, q from the flown ``DifferentiatorRate``;
- ``kalman exact``: ``KalmanRate`` (``tools/rate_observer.py``) with the flown point's model;
- ``kalman model <id>``: with another point's model: the nearest grid point (what a schedule
  over the 42 reconstructed models would pick) and the grid point nearest the envelope's
  centre (p 550 psf, M 0.625) flown everywhere;
- ``kalman G+-30% s<seed>``: the flown point's aerodynamic derivatives each scaled by a seeded
  1 +/- 0.3 (``perturbed_point``); ``G,H+-30%`` scales the control derivatives too;
- ``... bias 0.5``: a pitching-moment bias of 0.5 rad/s^2 (``--bias 0.5``);
- ``kalman servo replica``: the model driven by a replica of the stepper servo.

Figures, from ``RunResult.metrics.summary()`` over t in [5, 10] s: mean (and worst) RMS
tracking error [deg], mean RMS q tracking error q - dtheta_c/dt [deg/s], mean servo reversals
per second, diverged runs; and the RMS error of the q the loop used against the true q
[deg/s] over the same window (the estimator's own accuracy, measured q for rate sensors).

A design block flies the hybrid law with the exact model and one choice changed: the
disturbance random walk, the modelled delay, the sensor error as white noise instead of a
Gauss-Markov state. Last, the median cost of one ``step`` (float, and 20-run arrays).
This is a benchmark, not a test: nothing here asserts.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.core.timing import FRAME_PERIOD_S
from autopilot.loop.rate_estimate import DifferentiatorRate
from autopilot.loop.scheduler import fitted_gains
from autopilot.params import ParamTable
from bench.provenance import git_rev
from sim_bridge.envelope import FlightPoint, get_point, grid_points
from tools.closed_loop import run_closed_loop
from tools.metrics import WINDOW_S, estimate_rms_error
from tools.rate_observer import KalmanRate, ObserverNoise, perturbed_point

POINTS = ("a", "b")
CONTROLLERS = ("hybrid", "pid")
CENTRE = (550.0, 0.625)
"""Centre of the design envelope: p [psf], Mach."""
SEEDS = (1, 2, 3)
BIAS_RAD_S2 = 0.5


@dataclass(frozen=True)
class Case:
    label: str
    estimator: Callable[[], KalmanRate] | None  # None: the default differentiator
    rate_sensors: bool = False
    bias_rad_s2: float = 0.0


def nearest_grid_point(p_psf: float, mach: float, exclude: str = "") -> FlightPoint:
    """The grid point nearest (p, M), each axis scaled by the envelope's span (700 psf, 0.45)."""
    return min((g for g in grid_points() if g.id != exclude),
               key=lambda g: ((g.p_psf - p_psf) / 700.0) ** 2 + ((g.mach - mach) / 0.45) ** 2)


def _kalman(model: FlightPoint, **kw) -> Callable[[], KalmanRate]:
    return lambda: KalmanRate(model, **kw)


def cases(point: FlightPoint) -> list[Case]:
    near = nearest_grid_point(point.p_psf, point.mach, exclude=point.id)
    centre = nearest_grid_point(*CENTRE)
    return [
        Case("rate sensors", None, rate_sensors=True),
        Case("differentiator", None),
        Case("kalman exact", _kalman(point)),
        Case(f"kalman model {near.id} (nearest)", _kalman(near)),
        Case(f"kalman model {centre.id} (centre)", _kalman(centre)),
        *(Case(f"kalman G+-30% s{s}", _kalman(perturbed_point(point, s))) for s in SEEDS),
        *(Case(f"kalman G,H+-30% s{s}", _kalman(perturbed_point(point, s, control=True))) for s in SEEDS),
        Case("rate sensors, bias 0.5", None, rate_sensors=True, bias_rad_s2=BIAS_RAD_S2),
        Case("differentiator, bias 0.5", None, bias_rad_s2=BIAS_RAD_S2),
        Case("kalman exact, bias 0.5", _kalman(point), bias_rad_s2=BIAS_RAD_S2),
        Case("kalman servo replica", _kalman(point, servo_replica=True)),
    ]


def design_cases(point: FlightPoint) -> list[Case]:
    return [
        *(Case(f"disturbance rw {rw} rad/s^2/s", _kalman(point, noise=ObserverNoise(disturbance_rw_rad_s2=rw)))
          for rw in (0.05, 0.2, 1.0)),
        *(Case(f"delay modelled {d * 1e3:.2f} ms", _kalman(point, delay_s=d))
          for d in (0.0, 0.016, 2 * FRAME_PERIOD_S)),
        Case("sensor error white, no GM state", _kalman(point, noise=ObserverNoise(theta_gm_tau_s=0.0))),
        Case("servo sigma 2 steps", _kalman(point, noise=ObserverNoise(servo_sigma_rad=0.007))),
    ]


def fly(point: FlightPoint, controller: str, case: Case, runs: int, seed: int) -> dict:
    t0 = time.perf_counter()
    r = run_closed_loop(point, runs=runs, seed=seed, controller=controller, rate_sensors=case.rate_sensors,
                        bias_rad_s2=case.bias_rad_s2, rate_estimator=case.estimator)
    s = r.metrics.summary()
    q_est = float(np.degrees(estimate_rms_error(r.time_s, r.q_used_rad_s, r.q_rad_s)).mean())
    return {
        "point": point.id, "controller": controller, "case": case.label,
        "rms_error_deg": s["rms_error_deg"]["mean"], "rms_error_worst_deg": s["rms_error_deg"]["worst"],
        "q_rms_error_deg_s": s["q_rms_error_deg_s"]["mean"], "q_estimate_rms_error_deg_s": q_est,
        "servo_reversals_per_s": s["servo_reversals_per_s"]["mean"], "diverged_runs": s["diverged_runs"],
        "wall_s": round(time.perf_counter() - t0, 2),
    }


def step_cost_us() -> dict[str, float]:
    """Median microseconds of one ``step`` at point a: floats, and (20,) run arrays."""
    point = get_point("a")
    gains = fitted_gains(point.p_psf, point.mach)
    out = {}
    makers = {"kalman": lambda: KalmanRate(point), "kalman_replica": lambda: KalmanRate(point, servo_replica=True),
              "differentiator": lambda: DifferentiatorRate(ParamTable())}
    for name, make in makers.items():
        for label, theta in (("float", 0.05), ("array20", np.full(20, 0.05))):
            est = make()
            est.step(theta, 0.0 * theta, gains, FRAME_PERIOD_S)
            theta2, u = theta + 1e-4, 0.001 + 0.0 * theta
            number = 2000 if label == "float" else 200
            times = timeit.repeat(lambda est=est, th=theta2, u=u: est.step(th, u, gains, FRAME_PERIOD_S),
                                  number=number, repeat=7)
            out[f"{name}_{label}"] = round(float(np.median(times)) / number * 1e6, 2)
    return out


HEADER = (f"{'point':5} {'ctrl':6} {'case':34} {'rms deg':>8} {'worst':>7} {'q rms':>7} {'q est':>7} "
          f"{'rev/s':>6} {'div':>3}")


def _line(row: dict) -> str:
    return (f"{row['point']:5} {row['controller']:6} {row['case']:34} {row['rms_error_deg']:8.4f} "
            f"{row['rms_error_worst_deg']:7.4f} {row['q_rms_error_deg_s']:7.3f} "
            f"{row['q_estimate_rms_error_deg_s']:7.3f} {row['servo_reversals_per_s']:6.2f} {row['diverged_runs']:3d}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=Path("docs/rate_observer.json"))
    args = ap.parse_args()
    rows, design = [], []
    print(HEADER)
    for pid in POINTS:
        point = get_point(pid)
        for controller in CONTROLLERS:
            for case in cases(point):
                rows.append(fly(point, controller, case, args.runs, args.seed))
                print(_line(rows[-1]), flush=True)
    print("\ndesign choices (hybrid, exact model)\n" + HEADER)
    for pid in POINTS:
        point = get_point(pid)
        for case in design_cases(point):
            design.append(fly(point, "hybrid", case, args.runs, args.seed))
            print(_line(design[-1]), flush=True)
    cost = step_cost_us()
    print("\nstep cost, median us:", ", ".join(f"{k} {v}" for k, v in cost.items()))
    doc = {
        "what": "bench/rate_observer.py: KalmanRate against DifferentiatorRate and rate sensors",
        "code": git_rev(), "python": platform.python_version(), "numpy": np.__version__,
        "runs": args.runs, "seed": args.seed, "window_s": list(WINDOW_S), "noise": "paper-mc",
        "rows": rows, "design": design, "step_cost_us": cost,
    }
    args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"written to {args.json}")


if __name__ == "__main__":
    main()
