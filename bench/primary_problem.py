"""The paper's primary problem (no q, no dtheta_c/dt measured), measured for docs/primary_problem.md.

Three parts, all in the in-process Monte Carlo (tools/closed_loop.py), paper scenario,
paper-mc noise, seed 0:
1. **Choices**: the hybrid law at points a and b with each variant of the estimation
   (discretisation, order, L fixed or scheduled, delay compensation, the command's
   differentiator), one change at a time from the flown default.
2. **Laws**: hybrid, super-twisting and PID at a and b with rate sensors, with the flown
   differentiator, and with the model-based alternative (a steady-state Kalman filter on
   the flown point's exact linear model, tools/rate_observer.py); with the estimate's own
   errors against the truth and the servo reversals.
3. **Envelope**: the same laws over the 42 points, with rate sensors and without.

Every figure is written to docs/primary_problem.json, and the tables between the
``<!-- primary:NAME -->`` markers of docs/primary_problem.md are regenerated from it, so
the document's numbers are the benchmark's, not retyped. Run from the repository root:
    python -m bench.primary_problem [--runs 20] [--envelope-runs 10] [--quick]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.loop.differentiator import RobustDifferentiator
from autopilot.loop.rate_estimate import K1_TIMES_H5
from autopilot.loop.scheduler import ScheduledGains
from autopilot.params import ParamTable
from bench.doc_tables import write_marked
from bench.provenance import git_rev
from sim_bridge.envelope import FlightPoint, get_point, grid_points
from tools.closed_loop import RunResult, run_closed_loop
from tools.metrics import estimate_rms_error
from tools.rate_observer import KalmanRate

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "primary_problem.md"
JSON = ROOT / "docs" / "primary_problem.json"
FIGURES = ROOT / "docs" / "figures"
POINTS = ("a", "b")
LAWS = ("hybrid", "super-twisting", "pid")


class VariantRate:
    """The flown estimator's structure with one choice changed: method, order, L, delay."""

    def __init__(self, params: ParamTable, *, order: int = 2, method: str = "implicit",
                 fixed_L: float | None = None, u_rate: float | None = None,
                 delay_s: float | None = None) -> None:
        self.fixed_L = fixed_L
        self.u_rate = params["DIFF_U_RATE"] if u_rate is None else u_rate
        self.delay_s = params["DIFF_DELAY_S"] if delay_s is None else delay_s
        self.differentiator = RobustDifferentiator(order=order, method=method)

    def reset(self) -> None:
        self.differentiator.reset()

    def step(self, theta_rad, u_prev_rad, gains: ScheduledGains, dt_s: float):
        L = self.fixed_L if self.fixed_L is not None else self.u_rate * K1_TIMES_H5 / gains.K1
        z = self.differentiator.step(theta_rad, dt_s, L)
        q, term = z[1], 1.0
        for j in range(2, len(z)):  # the Taylor step over the delay, as far as the order allows
            term = term * self.delay_s / (j - 1)
            q = q + term * z[j]
        return q


@dataclass(frozen=True)
class Variant:
    """One row of the choices table: how the loop estimates q and dtheta_c/dt."""

    label: str
    rate: Callable[[ParamTable], object] | None = None
    command: Callable[[], RobustDifferentiator] | None = None


def variants() -> list[Variant]:
    u_rate = ParamTable()["DIFF_U_RATE"]
    L_a = u_rate * K1_TIMES_H5 / 1.887  # the flown schedule's L at a and at b [rad/s^3] (K1 there, eq. 19)
    L_b = u_rate * K1_TIMES_H5 / 0.389
    return [
        Variant(f"flown: implicit, order 2, L = {u_rate:g} * 44/K1, q carried over 16 ms"),
        Variant("explicit (homogeneous Euler with Taylor terms) discretisation of both differentiators",
                lambda p: VariantRate(p, method="explicit"),
                lambda: RobustDifferentiator(order=1, method="explicit")),
        Variant("explicit pitch differentiator only", lambda p: VariantRate(p, method="explicit")),
        Variant("explicit command differentiator only", None,
                lambda: RobustDifferentiator(order=1, method="explicit")),
        Variant("no delay compensation (q = z1)", lambda p: VariantRate(p, delay_s=0.0)),
        Variant(f"L fixed at point a's value ({L_a:.0f} rad/s^3)", lambda p: VariantRate(p, fixed_L=L_a)),
        Variant(f"L fixed at point b's value ({L_b:.0f} rad/s^3)", lambda p: VariantRate(p, fixed_L=L_b)),
        Variant("L scheduled with DIFF_U_RATE = 0.15 rad/s (too small)", lambda p: VariantRate(p, u_rate=0.15)),
        Variant("L scheduled with DIFF_U_RATE = 0.7 rad/s", lambda p: VariantRate(p, u_rate=0.7)),
        Variant("L scheduled with DIFF_U_RATE = 10 rad/s", lambda p: VariantRate(p, u_rate=10.0)),
        Variant("order 1, L = 4 rad/s^2 (issue 8's L), lag-free", lambda p: VariantRate(p, order=1, fixed_L=4.0)),
        Variant("order 3, L = 30 * 44/K1 rad/s^4", lambda p: VariantRate(p, order=3, u_rate=30.0)),
    ]


def summarise(result: RunResult, wall_s: float) -> dict:
    """The metrics over runs plus the estimates' own RMS errors against the truth."""
    s = result.metrics.summary()
    q_err = np.degrees(estimate_rms_error(result.time_s, result.q_used_rad_s, result.q_rad_s))
    # the command's rate is constant over the metric window (the hold), where the implicit
    # estimate is exact: its error shows over the engaged flight, ramp corners included
    engaged = (result.scenario.engage_s, result.scenario.duration_s)
    c_err = np.degrees(estimate_rms_error(result.time_s, result.dtheta_c_used_rad_s, result.dtheta_c_rad_s,
                                          window_s=engaged))
    return {
        "rms_e_mean_deg": s["rms_error_deg"]["mean"], "rms_e_worst_deg": s["rms_error_deg"]["worst"],
        "max_e_worst_deg": s["max_error_deg"]["worst"],
        "q_metric_deg_s": s["q_rms_error_deg_s"]["mean"],
        "q_estimate_error_deg_s": float(q_err.mean()), "dtheta_c_estimate_error_deg_s": float(c_err.mean()),
        "reversals_per_s": s["servo_reversals_per_s"]["mean"], "diverged_runs": s["diverged_runs"],
        "runs": int(result.theta_rad.shape[0]), "wall_s": round(wall_s, 2),
    }


def fly(point: FlightPoint, runs: int, controller: str = "hybrid", mode: str = "differentiator",
        variant: Variant | None = None, bias: float = 0.0) -> dict:
    """One Monte Carlo cell. ``mode``: rate sensors, the flown differentiator, or the Kalman filter."""
    params = ParamTable()
    options: dict = {}
    if mode == "kalman":
        options["rate_estimator"] = lambda: KalmanRate(point)
    elif variant is not None:
        if variant.rate is not None:
            options["rate_estimator"] = lambda: variant.rate(params)
        if variant.command is not None:
            options["command_differentiator"] = variant.command
    t0 = time.perf_counter()
    result = run_closed_loop(point, runs=runs, seed=0, controller=controller, params=params,
                             rate_sensors=mode == "rate sensors", bias_rad_s2=bias, **options)
    return summarise(result, time.perf_counter() - t0)


def envelope(runs: int, controller: str, mode: str) -> dict:
    rows = [dict(id=p.id, **fly(p, runs, controller, mode)) for p in grid_points()]
    means = np.array([r["rms_e_mean_deg"] for r in rows])
    worst = rows[int(np.argmax(means))]
    return {"points": rows, "worst_mean_deg": float(means.max()), "worst_id": worst["id"],
            "median_deg": float(np.median(means)), "diverged_runs": sum(r["diverged_runs"] for r in rows),
            "q_estimate_error_median_deg_s": float(np.median([r["q_estimate_error_deg_s"] for r in rows]))}


def _cell(rec: dict) -> str:
    mark = f", **{rec['diverged_runs']} diverged**" if rec["diverged_runs"] else ""
    return f"{rec['rms_e_mean_deg']:.4f} / {rec['rms_e_worst_deg']:.4f}{mark}"


def tables(doc: dict) -> dict[str, str]:
    """The markdown tables of the document, from the JSON."""
    out = {}
    lines = ["| variant | RMS e at a: mean / worst [deg] | at b | q estimate error a / b [deg/s] | reversals/s a / b |",
             "|---|---:|---:|---:|---:|"]
    for row in doc["choices"]:
        a, b = row["a"], row["b"]
        lines.append(f"| {row['label']} | {_cell(a)} | {_cell(b)} | {a['q_estimate_error_deg_s']:.3f} / "
                     f"{b['q_estimate_error_deg_s']:.3f} | {a['reversals_per_s']:.1f} / {b['reversals_per_s']:.1f} |")
    out["choices"] = "\n".join(lines)
    lines = ["| law | q from | point | RMS e mean / worst [deg] | max e [deg] | q estimate error [deg/s] "
             "| dtheta_c/dt estimate error, engaged [deg/s] | reversals/s |", "|---|---|---|---:|---:|---:|---:|---:|"]
    for row in doc["laws"]:
        r = row["result"]
        lines.append(f"| {row['law']} | {row['mode']} | {row['point']}{' + bias 0.5' if row['bias'] else ''} "
                     f"| {_cell(r)} | {r['max_e_worst_deg']:.3f} | {r['q_estimate_error_deg_s']:.3f} "
                     f"| {r['dtheta_c_estimate_error_deg_s']:.3f} | {r['reversals_per_s']:.1f} |")
    out["laws"] = "\n".join(lines)
    lines = ["| law | q from | worst point: mean RMS e [deg] | median over 42 [deg] | diverged runs "
             "| median q estimate error [deg/s] |", "|---|---|---:|---:|---:|---:|"]
    for row in doc["envelope"]:
        e = row["result"]
        lines.append(f"| {row['law']} | {row['mode']} | {e['worst_mean_deg']:.4f} ({e['worst_id']}) "
                     f"| {e['median_deg']:.4f} | {e['diverged_runs']} | {e['q_estimate_error_median_deg_s']:.3f} |")
    out["envelope"] = "\n".join(lines)
    return out


def write_tables(doc: dict, path: Path = DOC) -> None:
    """Replace the text between each ``<!-- primary:NAME -->`` and ``<!-- /primary:NAME -->``."""
    write_marked(path, "primary", tables(doc))


def plot_traces(path: Path) -> None:
    """q and dtheta_c/dt at a and b: the truth, the differentiator's and the Kalman filter's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for col, pid in enumerate(POINTS):
        point = get_point(pid)
        diff = run_closed_loop(point, runs=1, seed=0, rate_sensors=False)
        kal = run_closed_loop(point, runs=1, seed=0, rate_sensors=False, rate_estimator=lambda p=point: KalmanRate(p))
        t, d = diff.time_s, np.degrees
        ax = axes[0, col]
        ax.plot(t, d(diff.q_rad_s[0]), label="q, true")
        ax.plot(t, d(diff.q_used_rad_s[0]), ":", label="q, differentiator")
        ax.plot(t, d(kal.q_used_rad_s[0]), "--", lw=0.8, label="q, Kalman (exact model)")
        ax.set_title(f"point {pid}, hybrid law, no rate sensors")
        ax.set_ylabel("deg/s")
        ax.legend(fontsize=8)
        ax = axes[1, col]
        ax.plot(t, d(diff.dtheta_c_rad_s[0]), label="dtheta_c/dt, true")
        ax.plot(t, d(diff.dtheta_c_used_rad_s[0]), ":", label="dtheta_c/dt, differentiator")
        ax.set_ylabel("deg/s")
        ax.set_xlabel("time [s]")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_envelope(doc: dict, path: Path) -> None:
    """Mean RMS error at each of the 42 points, each law with rate sensors and without, from the JSON."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(12, 4.5))
    styles = {"rate sensors": "-", "differentiator": "--"}
    for row in doc["envelope"]:
        pts = row["result"]["points"]
        ax.semilogy(range(len(pts)), [p["rms_e_mean_deg"] for p in pts], styles[row["mode"]], marker=".",
                    label=f"{row['law']}, q from {row['mode']}")
    pts = doc["envelope"][0]["result"]["points"]
    ax.set_xticks(range(len(pts)), [p["id"] for p in pts], rotation=90, fontsize=7)
    ax.set_ylabel("mean RMS e [deg]")
    ax.set_title(f"the 42 envelope points, {doc['envelope_runs']} runs each: with rate sensors and without")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, ncol=3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20, help="Monte Carlo runs per cell at a and b")
    ap.add_argument("--envelope-runs", type=int, default=10, help="runs per envelope point")
    ap.add_argument("--quick", action="store_true", help="2 runs, no envelope, no document update")
    ap.add_argument("--from-json", action="store_true",
                    help=f"fly nothing: rewrite the tables and the figure from {JSON.relative_to(ROOT)}")
    args = ap.parse_args(argv)
    if args.from_json:
        doc = json.loads(JSON.read_text())
        write_tables(doc)
        plot_envelope(doc, FIGURES / "primary_envelope.png")
        plot_traces(FIGURES / "primary_rates.png")
        print(f"rewrote the tables of {DOC.relative_to(ROOT)} and the figures docs/figures/primary_*.png")
        return 0
    runs = 2 if args.quick else args.runs
    t_start = time.perf_counter()
    options = " --quick" if args.quick else f" --runs {args.runs} --envelope-runs {args.envelope_runs}"
    doc: dict = {"command": "python -m bench.primary_problem" + options,
                 "code": git_rev(),
                 "runs": runs, "envelope_runs": args.envelope_runs}
    doc["choices"] = []
    for v in variants():
        row = {"label": v.label}
        for pid in POINTS:
            row[pid] = fly(get_point(pid), runs, variant=v)
        print(f"{v.label:70s} a {_cell(row['a'])}  b {_cell(row['b'])}", flush=True)
        doc["choices"].append(row)
    doc["laws"] = []
    for law in LAWS:
        for mode in ("rate sensors", "differentiator", "kalman"):
            for pid in POINTS:
                for bias in (0.0, 0.5):
                    if bias and mode != "differentiator":
                        continue
                    rec = fly(get_point(pid), runs, law, mode, bias=bias)
                    doc["laws"].append({"law": law, "mode": mode, "point": pid, "bias": bias, "result": rec})
                    print(f"{law:15s} {mode:15s} {pid} bias {bias:g}: {_cell(rec)}", flush=True)
    doc["envelope"] = []
    if not args.quick:
        for law in LAWS:
            for mode in ("rate sensors", "differentiator"):
                e = envelope(args.envelope_runs, law, mode)
                doc["envelope"].append({"law": law, "mode": mode, "result": e})
                print(f"envelope {law:15s} {mode:15s} worst {e['worst_mean_deg']:.4f} ({e['worst_id']}) "
                      f"median {e['median_deg']:.4f} diverged {e['diverged_runs']}", flush=True)
    doc["elapsed_s"] = round(time.perf_counter() - t_start, 1)
    if args.quick:
        print(json.dumps(doc["choices"][0], indent=1))
        return 0
    JSON.write_text(json.dumps(doc, indent=1) + "\n")
    write_tables(doc)
    FIGURES.mkdir(exist_ok=True)
    plot_envelope(doc, FIGURES / "primary_envelope.png")
    plot_traces(FIGURES / "primary_rates.png")
    print(f"written {JSON.relative_to(ROOT)}, the tables of {DOC.relative_to(ROOT)} and "
          f"docs/figures/primary_*.png ({doc['elapsed_s']} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
