"""``pitchloop tune``: one tuning procedure for every law (issue 20).

The same objective, budget, conditions and seeds for each law:

- **Objective** (``--objective FILE``, default ``tools/objectives/default.json``, a small JSON file
  to copy and edit): the campaign's families at their harshest level and the undisturbed scenario
  (``nominal``), on the training points and seeds. A candidate's cost is the weighted mean over families of its RMS e relative to the paper's
  hybrid law on the same cell (one reference for every law, so the costs of two laws compare), plus
  ``reversal_weight`` per servo reversal per second (chattering); a run lost anywhere costs
  ``LOST_COST``.
- **Search**: ``scipy.optimize.differential_evolution`` over the box of the normalised
  coordinates of ``autopilot/param_region.py`` (0 the default, +/-1 the range ends), mapped onto
  the validated region (``region_map``), the defaults in its first population; a population is
  evaluated at once.
- **Evaluations** are campaign cells on the campaign's engine (a Dask LocalCluster by default,
  ``--scheduler``), cached in ``OUT/cache`` by their values: a rerun with the same seed and objective
  takes every evaluation from the cache and resumes where an interrupted run stopped.
- **Train and test apart**: the search sees only the training points and seeds; the result is then
  flown on all 42 points with the objective's test seeds (``--no-test`` skips it).

The law's parameters: the PID's group of the region for ``pid``, the sliding laws' (``PTCH_*``)
for the others. The output is a parameter file (``--write``) that ``--params`` and the campaign's
``--controllers LAW@FILE`` take.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution
from scipy.stats import qmc

from autopilot.core import cli_args
from autopilot.laws import LAWS
from autopilot.param_file import format_param_file
from autopilot.param_region import from_unit, region_rules
from autopilot.params import PARAM_BY_NAME, ParamTable
from autopilot.pitch_loop import CONTROLLERS
from tools.campaign import ResultStore, add_engine_arguments, engine_from_args, run_campaign
from tools.campaign_grid import FAMILY_BY_NAME, Flown, cells
from tools.progress import progress

OBJECTIVE_FILE = Path(__file__).with_name("objectives") / "default.json"
OBJECTIVE_FORMAT = "pitchloop-objective-1"
LOST_COST = 1e6
"""The cost of a candidate that loses a run, times 1 + the share of runs lost (a cell that failed
counts all its runs): any set that keeps control is better, and of two that lose, the one losing fewer."""
NOMINAL = "nominal"
"""The objective's name for the paper's scenario itself, undisturbed: the nominal level every family shares."""
NOMINAL_FAMILY = "bias"
"""The family whose nominal level stands for it (one cell, whichever family shows it)."""
REFERENCE = Flown("hybrid", (), "reference")
"""What every law's RMS e is measured against: the paper's hybrid law at its defaults."""


def read_objective(path: Path) -> dict:
    """The objective file, checked: families of the campaign with positive weights, the training and test sets."""
    try:
        obj = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise ValueError(f"--objective {path}: {e}") from None
    if not isinstance(obj, dict) or obj.get("format") != OBJECTIVE_FORMAT:
        raise ValueError(f"--objective {path}: not a {OBJECTIVE_FORMAT} file")
    fams = obj.get("families")
    if not isinstance(fams, dict) or not fams:
        raise ValueError(f"--objective {path}: \"families\" must map campaign families to weights")
    for name, w in fams.items():
        fam = FAMILY_BY_NAME.get(name if name != NOMINAL else NOMINAL_FAMILY)
        if fam is None or fam.plant != "delilah":
            raise ValueError(f"--objective {path}: {name!r} is not a Delilah family of the campaign, nor {NOMINAL!r} "
                             f"({', '.join(f.name for f in FAMILY_BY_NAME.values() if f.plant == 'delilah')})")
        if not (isinstance(w, int | float) and math.isfinite(w) and w > 0):
            raise ValueError(f"--objective {path}: the weight of {name} must be a positive number")
    rw = obj.get("reversal_weight", 0.0)
    if not (isinstance(rw, int | float) and math.isfinite(rw) and rw >= 0):
        raise ValueError(f"--objective {path}: reversal_weight must be a number >= 0")
    for part in ("train", "test"):
        sec = obj.get(part)
        if not isinstance(sec, dict) or not sec.get("seeds") or not isinstance(sec.get("runs"), int) \
                or sec["runs"] < 1 or not all(isinstance(s, int) and s >= 0 for s in sec["seeds"]):
            raise ValueError(f"--objective {path}: \"{part}\" needs seeds (integers >= 0) and runs (>= 1)")
    if set(obj["train"]["seeds"]) & set(obj["test"]["seeds"]):
        raise ValueError(f"--objective {path}: the test seeds must not be training seeds")
    return obj


def tuned_names(law: str) -> tuple[str, ...]:
    """The parameters a law is tuned in: its group of the validated region."""
    group = LAWS[law].region_group
    return next(rule.names for rule in region_rules() if rule.group == group)


def values_of(names: tuple[str, ...], z: np.ndarray) -> dict[str, float]:
    """z -> values, at 6 significant digits (what a parameter file keeps), defaults left out."""
    out = {}
    for name, zi in zip(names, z, strict=True):
        spec = PARAM_BY_NAME[name]
        v = float(f"{from_unit(spec, float(np.clip(zi, -1.0, 1.0))):.6g}")
        if v != spec.default:
            out[name] = min(max(v, spec.lo), spec.hi)
    return out


def region_map(names: tuple[str, ...]):
    """The box [-1, 1]^d onto the validated region, continuously, 0 to 0: a point u goes along its ray
    to where the region's score equals the box's max-norm of u (both gauges of star-shaped sets around
    the defaults), or stays where it is if the region reaches further than the box along that ray.
    The search then moves freely in the box and every point it tries is a valid set: the region is
    0.12 % of the hybrid law's box, so a search constrained in the box would try almost nothing valid."""
    rule = next(rule for rule in region_rules() if rule.names == names)
    w_up, w_down = np.array(rule.up), np.array(rule.down)

    def to_region(u: np.ndarray) -> np.ndarray:
        u = np.clip(np.asarray(u, dtype=float), -1.0, 1.0)
        r = float(np.max(np.abs(u))) if u.size else 0.0
        s = float(w_up @ np.maximum(u, 0.0) + w_down @ np.maximum(-u, 0.0))
        return u if s <= r else u * (r / s)
    return to_region


def term(row: dict) -> str:
    """The objective's term a campaign row counts in: its family, or ``nominal``."""
    return NOMINAL if row["level"] == NOMINAL else row["family"]


class Evaluator:
    """Costs of candidate parameter sets, each flown as campaign cells on one engine with one cache."""

    def __init__(self, law: str, objective: dict, out: Path, submitter, points: tuple[str, ...] | None,
                 seeds: list[int], runs: int) -> None:
        self.law, self.objective, self.out = law, objective, out
        self.submitter, self.points, self.seeds, self.runs = submitter, points, seeds, runs
        wanted = [f for f in objective["families"] if f != NOMINAL]
        if NOMINAL in objective["families"] and NOMINAL_FAMILY not in wanted:
            wanted.append(NOMINAL_FAMILY)
        self.families = tuple(FAMILY_BY_NAME[f] for f in wanted)
        self.levels = {f.name: tuple(lv for lv, keep in ((f.harsh_level.label, f.name in objective["families"]),
                                                         (NOMINAL, f.name == NOMINAL_FAMILY
                                                          and NOMINAL in objective["families"])) if keep)
                       for f in self.families}
        self.evaluations = 0
        self.flown_cells = 0
        """Cells flown, not read from the cache (0 on a rerun of a finished search)."""

    def _grid(self, flown: list[Flown]) -> list:
        return [c for seed in self.seeds
                for c in cells(self.families, (REFERENCE, *flown), self.runs, seed, self.points, self.levels)]

    def costs(self, sets: list[dict[str, float]], advance=lambda n: None) -> list[dict]:
        """Each set's cost and its parts: per family the mean over cells of RMS e / reference, and rev/s."""
        flown = [Flown(self.law, tuple(sorted(v.items())), f"candidate {i}") for i, v in enumerate(sets)]
        store = ResultStore(self.out)
        try:
            rows = run_campaign(self._grid(flown), store, self.submitter, lambda row: advance(1))
        finally:
            store.close()
        self.flown_cells += len({r["key"] for r in rows if not r["cached"]})
        ref = {(r["family"], r["level"], r["point"], r["seed"]): r for r in rows
               if r["controller"] == REFERENCE.label}
        weights = self.objective["families"]
        out = []
        for f in flown:
            mine = [r for r in rows if r["controller"] == f.name]
            failed = [r for r in mine if r.get("error") or r.get("diverged")]
            ratios: dict[str, list[float]] = {}
            for r in mine:
                base = ref[(r["family"], r["level"], r["point"], r["seed"])]
                if not r.get("error") and r["rms_mean"] is not None and base["rms_mean"]:
                    ratios.setdefault(term(r), []).append(r["rms_mean"] / base["rms_mean"])
            rel = {fam: float(np.mean(v)) for fam, v in ratios.items()}
            rev = float(np.mean([r["rev_per_s"] for r in mine if r.get("rev_per_s") is not None] or [math.inf]))
            runs_lost = sum(r.get("diverged") or 0 for r in mine) + self.runs * sum(bool(r.get("error")) for r in mine)
            if failed or len(rel) != len(weights):
                cost = LOST_COST * (1.0 + runs_lost / (self.runs * len(mine)))
            else:
                cost = sum(weights[k] * rel[k] for k in weights) / sum(weights.values())
                cost += self.objective.get("reversal_weight", 0.0) * rev
            out.append({"values": dict(f.params), "cost": cost, "rms_ratio": rel, "rev_per_s": rev,
                        "lost": runs_lost, "failed_cells": len(failed)})
        self.evaluations += len(sets)
        return out


def first_population(size: int, dims: int, seed: int) -> np.ndarray:
    """Differential evolution's first population: the defaults (0), then a scrambled Halton sample of the box."""
    if size < 5:
        raise ValueError(f"--population {size}: differential evolution needs at least 5")
    rest = qmc.scale(qmc.Halton(dims, seed=seed).random(size - 1), -np.ones(dims), np.ones(dims))
    return np.vstack([np.zeros(dims), rest])


def tune(law: str, objective: dict, out: Path, submitter, *, population: int, maxiter: int, seed: int,
         log=print) -> dict:
    """Differential evolution over the law's parameters in the validated region; the best set and the history.

    The budget is counted in parameter sets, the same for every law whatever its number of parameters:
    ``population`` sets a generation, ``maxiter`` generations after the first."""
    names = tuned_names(law)
    train = objective["train"]
    ev = Evaluator(law, objective, out, submitter, tuple(train["points"]) if train.get("points") else None,
                   list(train["seeds"]), int(train["runs"]))
    history: list[dict] = []
    per_eval = len(ev._grid([Flown(law)])) // 2
    total = population * (maxiter + 1)
    with progress(f"tune {law}: up to {total} sets x {per_eval} cells", total * per_eval, "cells") as advance:
        to_region = region_map(names)

        def evaluate(func, us) -> list[float]:
            zs = [to_region(u) for u in us]
            results = ev.costs([values_of(names, z) for z in zs], advance)
            for z, r in zip(zs, results, strict=True):
                history.append({"z": [round(float(x), 6) for x in z], **r})
            return [r["cost"] for r in results]

        res = differential_evolution(
            lambda u: math.nan, [(-1.0, 1.0)] * len(names), maxiter=maxiter, seed=seed,
            init=first_population(population, len(names), seed), workers=evaluate, updating="deferred",
            polish=False, tol=0.0)
    best = values_of(names, to_region(res.x))
    ParamTable(best)  # inside the validated region, or the error says why
    ranked = sorted(history, key=lambda h: h["cost"])
    defaults = next((h["cost"] for h in history if not h["values"]), math.nan)
    log(f"{ev.evaluations} sets ({ev.flown_cells} cells flown, the rest from the cache); "
        f"best cost {ranked[0]['cost']:.4f} (the defaults: {defaults:.4f})")
    return {"law": law, "names": list(names), "best": best, "best_cost": ranked[0]["cost"], "history": history,
            "evaluations": ev.evaluations, "flown_cells": ev.flown_cells,
            "de": {"population": population, "maxiter": maxiter, "seed": seed, "nit": int(res.nit),
                   "nfev": int(res.nfev)}}


def held_out_report(law: str, best: dict[str, float], objective: dict, out: Path, submitter) -> dict:
    """The tuned set and the law's defaults on every Delilah point with the test seeds (never tuned on)."""
    test = objective["test"]
    ev = Evaluator(law, objective, out, submitter, None, list(test["seeds"]), int(test["runs"]))
    with progress(f"test {law}: all points, seeds {test['seeds']}", 3 * len(ev._grid([Flown(law)])) // 2,
                  "cells") as advance:
        tuned, default = ev.costs([best, {}], advance)
    return {"tuned": tuned, "defaults": default}


def cmd_tune(args: argparse.Namespace) -> int:
    objective = read_objective(args.objective)
    out = args.out / args.law
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        sub = engine_from_args(stack, args)  # one cluster for the whole search
        result = tune(args.law, objective, out, sub, population=args.population, maxiter=args.maxiter,
                      seed=args.seed)
        if not args.no_test:
            result["test"] = held_out_report(args.law, result["best"], objective, out, sub)
    write = args.write or out / f"tuned-{args.law}.parm"
    write.write_text(format_param_file(result["best"]))
    (out / "tune.json").write_text(json.dumps({"objective": objective, **result}, indent=1) + "\n")
    print(f"best {args.law} set ({len(result['best'])} parameters off their defaults) written to {write}; "
          f"every evaluation in {out / 'tune.json'}")
    if "test" in result:
        t, d = result["test"]["tuned"], result["test"]["defaults"]
        print(f"test (all points, seeds {objective['test']['seeds']}): cost {t['cost']:.4f} against the defaults' "
              f"{d['cost']:.4f}; runs lost {t['lost']} against {d['lost']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="tune a law's parameters in the validated region: differential evolution "
                                    "over campaign cells (Dask, cached), then a test on the held-out seeds")
    p.add_argument("--law", choices=CONTROLLERS, required=True, help="the law to tune")
    p.add_argument("--objective", type=Path, default=OBJECTIVE_FILE, metavar="FILE",
                   help="the objective (JSON: families and weights, reversal weight, train and test sets; "
                        "default tools/objectives/default.json)")
    p.add_argument("--population", type=cli_args.positive_int, default=28,
                   help="parameter sets a generation, the same for every law (default 28, at least 5)")
    p.add_argument("--maxiter", type=cli_args.non_negative_int, default=6,
                   help="generations after the first (default 6: 196 sets)")
    p.add_argument("--seed", type=cli_args.non_negative_int, default=0, help="the search's seed")
    p.add_argument("--out", type=Path, default=Path("out/tune"), metavar="DIR",
                   help="cache and results, in DIR/LAW (default out/tune)")
    p.add_argument("--write", type=Path, default=None, metavar="FILE",
                   help="the tuned parameter file (default DIR/LAW/tuned-LAW.parm)")
    p.add_argument("--no-test", action="store_true", help="skip the test on all points and the test seeds")
    add_engine_arguments(p)
    p.set_defaults(func=cmd_tune)

