"""Where the hybrid law's tuning stops: K1 and K2 swept at every point against the tuned PID.

The tuner's search (``pitchloop tune``, CMA-ES) found a hybrid set that leads in 9 of 12 families with an
undisturbed worst point of 0.0247 deg (differential evolution's, before it: 9 of 12, 0.0278 deg). This study
asks whether a better search could do more:
it flies the law at the defaults with PTCH_K1_SCALE swept over its range, at PTCH_K2_SCALE 1
and at its lower end, on the held-out seed at every Delilah point, in the cells that decide
(the gust's and the turbulence's harshest levels, the servo's 1/8 s stop, the undisturbed
scenario), beside the shipped tuned sets, and on the T-38's family. It also scores a K1 chosen
per point (the largest that loses no run at the servo's stop): what a K1 scheduled on the
flight condition could give at best. The swept set that meets the undisturbed target and loses no
run then flies the whole campaign (20 runs, seed 0) beside the tuned PID, for the verdict per family.
It writes docs/tuning_limits.md. From the repository root:
    python -m bench.tuning_limits [--runs 8] [--out out/tuning_limits] [--workers 2]   # about 25 min
"""

from __future__ import annotations

import argparse
import contextlib
import math
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from autopilot.params import PARAM_BY_NAME, ParamTable
from tools.campaign import ResultStore, campaign_grid, campaign_summary, engine, flown_of, run_campaign
from tools.campaign_grid import FAMILY_BY_NAME, Flown, cells
from tools.tuning_report import family_verdict

K1_SWEEP = (1.0, 1.3, 1.6, 1.9, 2.2, 2.4)
K2_LOW = PARAM_BY_NAME["PTCH_K2_SCALE"].lo
CELLS = (("gust", "30 ft/s over 0.5 s"), ("turbulence", "severe"), ("servo", "stop x4"), ("gust", "nominal"))
"""The deciding cells: (family, level). The gust family's nominal level is the undisturbed scenario."""
T38_K1 = (1.2, 1.4, 1.6, 1.8)
T38_SETS = {"defaults": {}, **{f"K1 x {k:g}": {"PTCH_K1_SCALE": k} for k in T38_K1},
            f"K2 x {K2_LOW:g}": {"PTCH_K2_SCALE": K2_LOW}, "lambda 9": {"PTCH_LAMBDA": 9.0}}
DOC = Path("docs/tuning_limits.md")
NOMINAL_WORST_DEG = 0.025
"""The tuning's target for the undisturbed scenario's worst point (mean RMS e over its runs)."""


def swept() -> list[Flown]:
    out = []
    for k2 in (1.0, K2_LOW):
        for k1 in K1_SWEEP:
            values = {"PTCH_K1_SCALE": k1, **({"PTCH_K2_SCALE": k2} if k2 != 1.0 else {})}
            out.append(Flown("hybrid", tuple(sorted(values.items())), f"K1 x {k1:g}, K2 x {k2:g}"))
    return out


def in_region(flown: Flown) -> bool:
    try:
        ParamTable(dict(flown.params))
    except ValueError:
        return False
    return True


def fly(grid, out: Path, submitter) -> list[dict]:
    store = ResultStore(out)
    try:
        return run_campaign(grid, store, submitter)
    finally:
        store.close()


def by_cell(rows: list[dict]) -> dict:
    return {(r["controller"], r["family"], r["level"], r["point"]): r for r in rows}


def _mean(values) -> float:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else math.nan


def delilah_table(rows: list[dict], labels: list[str], region: dict[str, bool]) -> tuple[list[str], dict]:
    cell = by_cell(rows)
    points = sorted({r["point"] for r in rows})
    lines = ["| set | in the region | gust 30 ft/s 0.5 s | severe turbulence | stop x4 | runs lost at stop x4 "
             "| undisturbed: mean | undisturbed: worst point | rev/s, undisturbed |",
             "|---|:---:|---:|---:|---:|---:|---:|---:|---:|"]
    summary = {}
    for label in labels:
        means = [_mean(cell[(label, f, lv, p)]["rms_mean"] for p in points) for f, lv in CELLS]
        lost = sum(cell[(label, "servo", "stop x4", p)]["diverged"] or 0 for p in points)
        nominal = {p: cell[(label, "gust", "nominal", p)]["rms_mean"] for p in points}
        worst = max(nominal, key=lambda p: nominal[p])
        rev = _mean(cell[(label, "gust", "nominal", p)]["rev_per_s"] for p in points)
        summary[label] = {"gust": means[0], "turbulence": means[1], "lost": lost, "worst": nominal[worst]}
        lines.append(f"| {label} | {'yes' if region.get(label, True) else 'no'} | {means[0]:.4f} | {means[1]:.4f} "
                     f"| {means[2]:.3f} | {lost} | {means[3]:.4f} | {nominal[worst]:.4f} ({worst}) | {rev:.2f} |")
    return lines, summary


def scheduled_best(rows: list[dict], labels: list[str]) -> tuple[dict[str, str], dict[str, float]]:
    """Per point, the swept set of largest K1 (at K2's lower end) that loses no run at the servo's stop:
    what a K1 scheduled on the flight condition could give, at best, in the deciding cells."""
    cell = by_cell(rows)
    points = sorted({r["point"] for r in rows})
    low = [lb for lb in labels if lb.endswith(f"K2 x {K2_LOW:g}")]
    choice = {}
    for p in points:
        safe = [lb for lb in low if not cell[(lb, "servo", "stop x4", p)]["diverged"]]
        choice[p] = safe[-1] if safe else low[0]
    means = {f"{f} {lv}": _mean(cell[(choice[p], f, lv, p)]["rms_mean"] for p in points) for f, lv in CELLS}
    means["worst undisturbed"] = max(cell[(choice[p], "gust", "nominal", p)]["rms_mean"] for p in points)
    return choice, means


def t38_by_point(rows: list[dict], a: str, b: str) -> list[str]:
    """The T-38's family point by point (by dynamic pressure): each set's mean RMS e over the levels."""
    mine = [r for r in rows if r["family"] == "jsbsim" and r["rms_mean"] is not None]
    points = sorted({(float(r["p_psf"]), r["point"]) for r in mine})
    out = ["The T-38's family point by point, mean RMS e [deg] over its three levels, the T-38's tuned sets:", "",
           "| point | p [psf] | tuned hybrid | tuned PID |", "|---|---:|---:|---:|"]
    for p_psf, point in points:
        ma, mb = (_mean(r["rms_mean"] for r in mine if r["point"] == point and r["controller"] == c) for c in (a, b))
        out.append(f"| {point} | {p_psf:.0f} | {ma:.5f} | {mb:.5f} |")
    return out


def t38_per_point_k1(rows: list[dict], pid: str) -> list[str]:
    """On the T-38, per point the K1 of the sweep (defaults included) of lowest mean RMS e over the
    family's levels: what a K1 scheduled on the flight condition could give there, at best."""
    sweep = ["hybrid defaults", *(f"hybrid K1 x {k:g}" for k in T38_K1)]
    points = sorted({(float(r["p_psf"]), r["point"]) for r in rows})

    def mean(c: str, point: str) -> float:
        return _mean(r["rms_mean"] for r in rows if r["point"] == point and r["controller"] == c)
    out = ["Per point, the K1 of lowest mean RMS e (the defaults and K1 x " + ", ".join(f"{k:g}" for k in T38_K1)
           + "): what a K1 scheduled on the flight condition could give on the T-38, at best.", "",
           "| point | p [psf] | best K1 | its mean RMS e | tuned PID |", "|---|---:|---|---:|---:|"]
    best_all, pid_all = [], []
    for p_psf, point in points:
        best = min(sweep, key=lambda c: mean(c, point))
        best_all.append(mean(best, point))
        pid_all.append(mean(pid, point))
        name = best.removeprefix("hybrid ")
        out.append(f"| {point} | {p_psf:.0f} | {name} | {best_all[-1]:.5f} | {pid_all[-1]:.5f} |")
    out += ["", f"Over the points: {np.mean(best_all):.5f} against the tuned PID's {np.mean(pid_all):.5f}."]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8, help="Monte Carlo runs a cell (default 8)")
    ap.add_argument("--seed", type=int, default=2, help="noise seed (default 2: the tuner's held-out seed)")
    ap.add_argument("--out", type=Path, default=Path("out/tuning_limits"), help="cache and results directory")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster workers (default 2)")
    ap.add_argument("--doc", type=Path, default=DOC, help=f"the page to write (default {DOC})")
    args = ap.parse_args(argv)

    shipped = (flown_of("hybrid@tuned-hybrid"), flown_of("pid@tuned-pid"))
    sweep = swept()
    region = {f.label: in_region(f) for f in sweep}
    levels = defaultdict(tuple)
    for f, lv in CELLS:
        levels[f] += (lv,)
    fams = tuple(FAMILY_BY_NAME[f] for f in dict.fromkeys(f for f, _ in CELLS))
    t38 = [Flown("hybrid", tuple(sorted(v.items())), f"hybrid {k}") for k, v in T38_SETS.items()]
    with contextlib.ExitStack() as stack:
        submitter = engine(stack, False, None, args.workers)
        rows = fly(cells(fams, (*sweep, *shipped), args.runs, args.seed, None, dict(levels)), args.out / "delilah",
                   submitter)
        t38_rows = fly(cells((FAMILY_BY_NAME["jsbsim"],), (*t38, *shipped), args.runs, args.seed),
                       args.out / "T38", submitter)
        labels = [f.label for f in (*sweep, *shipped)]
        table, summary = delilah_table(rows, labels, region)
        meets = [f for f in sweep if summary[f.label]["worst"] <= NOMINAL_WORST_DEG and summary[f.label]["lost"] == 0]
        verdict = ["No swept set meets it: nothing to fly on the whole campaign."]
        if meets:
            # the best of them undisturbed, on the T-38's family with the T-38's tuned set, as a shipped name is
            chosen = min(meets, key=lambda f: summary[f.label]["worst"])
            flown = replace(shipped[0], params=chosen.params, label=chosen.label, given=chosen.label)
            grid = campaign_grid(controllers=(flown, shipped[1]))
            whole = fly(grid, args.out / "campaign", submitter)
            verdict = family_verdict(campaign_summary(grid, whole, command="bench.tuning_limits", wall_s=0.0,
                                                      workers=args.workers), chosen.label, shipped[1].label)[0]
            verdict += ["", *t38_by_point(whole, chosen.label, shipped[1].label)]
    choice, best = scheduled_best(rows, labels)
    pid = summary[shipped[1].label]
    t38_mean = {lb: _mean(r["rms_mean"] for r in t38_rows if r["controller"] == lb)
                for lb in [f.label for f in (*t38, *shipped)]}
    t38_lost = {lb: sum(r["diverged"] or 0 for r in t38_rows if r["controller"] == lb) for lb in t38_mean}
    beats = {k: best[f"{k} {lv}"] < pid[k] for k, lv in (("gust", "30 ft/s over 0.5 s"), ("turbulence", "severe"))}
    counts = defaultdict(int)
    for label in choice.values():
        counts[label] += 1
    text = [
        "# Where the hybrid law's tuning stops",
        "",
        f"Generated by `python -m bench.tuning_limits --runs {args.runs} --seed {args.seed}`: do not edit by hand. "
        "The hybrid law at the defaults with PTCH_K1_SCALE swept over its range, at PTCH_K2_SCALE 1 and at its "
        f"lower end ({K2_LOW:g}), and the shipped tuned sets, in the cells that decide the tuning's verdict, at "
        f"all 42 Delilah points, seed {args.seed} (the tuner's held-out seed), {args.runs} runs a cell. "
        "Mean RMS e in deg over the points; a run lost is one the watchdog calls lost control.",
        "",
        *table,
        "",
        f"Undisturbed worst point at most {NOMINAL_WORST_DEG} deg with no run lost at the stop: "
        + (", ".join(f.label for f in meets) if meets else "none of these sets") + ".",
        "",
        "## The set that meets it, on the whole campaign",
        "",
        "Every family at every level and point, 20 runs a cell, seed 0, as `docs/tuning.md`'s verdict is counted "
        "(on the T-38's family, the T-38's tuned set):",
        "",
        *verdict,
        "",
        "## A K1 scheduled on the flight condition, at best",
        "",
        f"Per point, the swept set at K2 x {K2_LOW:g} of the largest K1 that loses no run at the servo's 1/8 s "
        "stop: an upper bound on what scheduling K1 on (p, M) could give in these cells, with every other "
        "parameter at its default. Chosen: "
        + ", ".join(f"{lb} at {n} points" for lb, n in sorted(counts.items())) + ".",
        "",
        "| cell | K1 per point | tuned PID |",
        "|---|---:|---:|",
        f"| gust 30 ft/s over 0.5 s | {best['gust 30 ft/s over 0.5 s']:.4f} | {pid['gust']:.4f} |",
        f"| severe turbulence | {best['turbulence severe']:.4f} | {pid['turbulence']:.4f} |",
        f"| undisturbed, worst point | {best['worst undisturbed']:.4f} | {pid['worst']:.4f} |",
        "",
        "Against the tuned PID, the per-point K1 " + " and ".join(
            f"{'beats' if v else 'does not beat'} it in the {k}" for k, v in beats.items()) + ".",
        "",
        "## The JSBSim T-38",
        "",
        f"Its family (undisturbed, moderate turbulence, the 30 ft/s gust) at its 8 design points, seed {args.seed}, "
        f"{args.runs} runs a cell; the hybrid sets are the T-38's defaults with one parameter moved.",
        "",
        "| set | mean RMS e [deg] | runs lost |",
        "|---|---:|---:|",
        *(f"| {lb} | {v:.4f} | {t38_lost[lb]} |" for lb, v in t38_mean.items()),
        "",
        "Lower than the tuned PID's: "
        + (", ".join(lb for lb, v in t38_mean.items() if v < t38_mean[shipped[1].label]) or "none") + ".",
        "",
        *t38_per_point_k1(t38_rows, shipped[1].label),
        "",
    ]
    args.doc.write_text("\n".join(text))
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
