"""One tuning procedure for every law (``tune``, ``held_out_report``; ``pitchloop tune`` parses and
prints in ``tools/cli/tune.py``): the objective file, CMA-ES over the validated region from the defaults,
campaign cells as evaluations, a test on held-out seeds.
Details: docs/design_notes.md, section "Module notes: tools/tune.py".
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from autopilot.laws import LAWS
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.param_region import from_unit, judged, region_rules
from autopilot.params import PARAM_BY_NAME, ParamTable, schedule_specs
from autopilot.vehicle.param_file import format_param_file
from sim_bridge.envelope import grid_points, point_ids
from tools.campaign import ResultStore, run_campaign
from tools.campaign_grid import FAMILY_BY_NAME, Flown, cells, jsbsim_points, point_spec
from tools.schedule_choice import aircraft_schedule

OBJECTIVES = Path(__file__).with_name("objectives")
OBJECTIVE_FILE = OBJECTIVES / "default.json"
AIRFRAMES = {"delilah": ("delilah", "bias", OBJECTIVE_FILE), "T38": ("jsbsim", "jsbsim", OBJECTIVES / "T38.json")}
"""``--aircraft``: (its campaign families' plant, the family whose nominal level is ``nominal``, its
default objective)."""
OBJECTIVE_FORMAT = "pitchloop-objective-1"
LOST_COST = 1e6
"""The cost of a candidate that loses a run, times 1 + the share of runs lost (a cell that failed
counts all its runs): any set that keeps control is better, and of two that lose, the one losing fewer."""
MAX_RUNS = 1000
"""Largest runs a cell of an objective: the held-out test flies 20, and 1000 already makes a tune of
hours; a billion was taken, and failed every cell."""
LIMIT_WEIGHT = 10.0
"""The cost of a term's worst point over its limit (``limits``), per unit of the excess ratio: 1 % over costs 0.1."""
NOMINAL = "nominal"
"""The objective's name for the paper's scenario itself, undisturbed: the nominal level every family shares."""
SIGMA0 = 0.3
"""CMA-ES's first step size in normalised coordinates (the range's ends at +/-1): its first generation
spreads about a third of the way from the defaults, where the validated region is."""
MIN_POPULATION = 4
REFERENCE = Flown("hybrid", (), "reference")
"""What every law's RMS e is measured against: the hybrid law at its defaults (on Delilah, the paper's)."""


def objective_terms(objective: dict) -> dict[str, tuple[str, str]]:
    """Each term of the objective as the campaign's (family, level label): ``nominal``, the
    undisturbed scenario; ``FAMILY``, the family at its harshest level; ``FAMILY:LEVEL``, that level."""
    aircraft = objective.get("aircraft", "delilah")
    if aircraft not in AIRFRAMES:
        raise ValueError(f"aircraft {aircraft!r}: choose from {', '.join(AIRFRAMES)}")
    plant, nominal_family, _ = AIRFRAMES[aircraft]
    fams = objective.get("families")
    if not isinstance(fams, dict) or not fams:
        raise ValueError("\"families\" must map campaign families to weights")
    out: dict[str, tuple[str, str]] = {}
    for name, w in fams.items():
        if name == NOMINAL:
            fam_name, label = nominal_family, NOMINAL
        else:
            fam_name, _, label = name.partition(":")
        fam = FAMILY_BY_NAME.get(fam_name)
        if fam is None or fam.plant != plant:
            raise ValueError(f"{name!r} is not a family of the {aircraft} campaign, nor {NOMINAL!r} "
                             f"({', '.join(f.name for f in FAMILY_BY_NAME.values() if f.plant == plant)})")
        label = label or fam.harsh_level.label
        if label not in {lv.label for lv in fam.levels}:
            raise ValueError(f"{name!r}: {fam_name} has no level {label!r} "
                             f"({', '.join(dict.fromkeys(lv.label for lv in fam.levels))})")
        level = next(lv for lv in fam.levels if lv.label == label)
        same = [k for k, (f, lab) in out.items() if _setup(FAMILY_BY_NAME[f], lab) == _setup(fam, label)]
        if same:
            raise ValueError(f"{name!r}: the same cells as {same[0]!r} ({level.label}: one setup)")
        if not _positive_number(w):
            raise ValueError(f"the weight of {name} must be a positive number")
        out[name] = (fam_name, label)
    return out


def _setup(fam, label: str) -> str:
    """What a level flies, as the campaign keys it: each family's nominal level is the same cells."""
    return json.dumps(next(lv for lv in fam.levels if lv.label == label).setup, sort_keys=True)


def airframe_specs(aircraft: str) -> dict:
    """The parameter ranges the aircraft flies with: its schedule file's (Delilah: the table's own)."""
    return {**PARAM_BY_NAME, **schedule_specs(PAPER_SCHEDULE.name if aircraft == "delilah"
                                              else aircraft_schedule(aircraft))}


def run_name(law: str, aircraft: str) -> str:
    """A tuning run's folder and result: LAW on Delilah, AIRCRAFT-LAW on another airframe."""
    return law if aircraft == "delilah" else f"{aircraft}-{law}"


def airframe_points(aircraft: str) -> list:
    """The campaign's points of the aircraft: Delilah's 42 grid points, or eight T-38 design points."""
    return list(grid_points()) if AIRFRAMES[aircraft][0] == "delilah" else jsbsim_points()


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    keys = [k for k, _ in pairs]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise ValueError(f"{twice[0]!r} given twice")
    return dict(pairs)


def _positive_number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def read_objective(path: Path) -> dict:
    """The objective file, checked: families of the campaign with positive weights, the training and test sets."""
    try:
        obj = json.loads(Path(path).read_text(encoding="utf-8"), object_pairs_hook=_unique_keys)
    except (OSError, ValueError) as e:
        raise ValueError(f"--objective {path}: {e}") from None
    if not isinstance(obj, dict) or obj.get("format") != OBJECTIVE_FORMAT:
        raise ValueError(f"--objective {path}: not a {OBJECTIVE_FORMAT} file")
    if not isinstance(obj.get("aircraft", "delilah"), str):
        raise ValueError(f"--objective {path}: \"aircraft\" must be one of {', '.join(AIRFRAMES)}")
    try:
        objective_terms(obj)
    except ValueError as e:
        raise ValueError(f"--objective {path}: {e}") from None
    rw = obj.get("reversal_weight", 0.0)
    if not (rw == 0 or _positive_number(rw)):
        raise ValueError(f"--objective {path}: reversal_weight must be a number >= 0")
    limits = obj.get("limits", {})
    if not isinstance(limits, dict):
        raise ValueError(f"--objective {path}: \"limits\" must map terms of the objective to a largest mean RMS e")
    for k, v in limits.items():
        if k not in obj["families"] or not _positive_number(v):
            raise ValueError(f"--objective {path}: limits: {k!r} must be a term of \"families\" with a largest mean "
                             "RMS e [deg] > 0")
    aircraft = obj.get("aircraft", "delilah")
    ids = point_ids() if AIRFRAMES[aircraft][0] == "delilah" else [p.id for p in airframe_points(aircraft)]
    for part in ("train", "test"):
        sec = obj.get(part)
        ok = isinstance(sec, dict) and isinstance(sec.get("seeds"), list) and sec["seeds"] \
            and all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in sec["seeds"]) \
            and isinstance(sec.get("runs"), int) and not isinstance(sec["runs"], bool) \
            and 1 <= sec["runs"] <= MAX_RUNS
        if not ok:
            raise ValueError(f"--objective {path}: \"{part}\" needs \"seeds\" (a list of integers >= 0) and "
                             f"\"runs\" (an integer in 1..{MAX_RUNS})")
        if "points" in sec:
            points = sec["points"]
            if not isinstance(points, list) or not points:
                raise ValueError(f"--objective {path}: {part} \"points\" must be a list of point ids (leave it out "
                                 "for every point)")
            bad = [p for p in points if p not in ids]
            if bad:
                raise ValueError(f"--objective {path}: {part} point {bad[0]!r} is not one of the aircraft's "
                                 f"({', '.join(ids)})")
    if set(obj["train"]["seeds"]) & set(obj["test"]["seeds"]):
        raise ValueError(f"--objective {path}: the test seeds must not be training seeds")
    return obj


def tuned_names(law: str) -> tuple[str, ...]:
    """The parameters a law is tuned in: its group of the validated region."""
    group = LAWS[law].region_group
    return next(rule.names for rule in region_rules() if rule.group == group)


def values_of(names: tuple[str, ...], z: np.ndarray, specs=PARAM_BY_NAME) -> dict[str, float]:
    """z -> values, at 6 significant digits (what a parameter file keeps), defaults left out; ``specs``:
    the airframe's ranges (``schedule_specs``)."""
    out = {}
    for name, zi in zip(names, z, strict=True):
        spec = specs[name]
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


class Evaluator:
    """Costs of candidate parameter sets, each flown as campaign cells on one engine with one cache."""

    def __init__(self, law: str, objective: dict, out: Path, submitter, points: tuple[str, ...] | None,
                 seeds: list[int], runs: int, warn: Callable[[str], None] | None = None) -> None:
        """``warn``: where the cache's refused records are said (``ResultStore``)."""
        self.law, self.objective, self.out = law, objective, out
        self.warn = warn
        self.submitter, self.points, self.seeds, self.runs = submitter, points, seeds, runs
        self.aircraft = objective.get("aircraft", "delilah")
        self.terms = objective_terms(objective)
        self.term_of = {cell: name for name, cell in self.terms.items()}
        fams = list(dict.fromkeys(f for f, _ in self.terms.values()))
        self.families = tuple(FAMILY_BY_NAME[f] for f in fams)
        self.levels = {f: tuple(lv for g, lv in self.terms.values() if g == f) for f in fams}
        self.evaluations = 0
        self.flown_cells = 0
        """Cells flown, not read from the cache (0 on a rerun of a finished search)."""

    @classmethod
    def of(cls, law: str, objective: dict, part: str, out: Path, submitter,
           warn: Callable[[str], None] | None = None) -> Evaluator:
        """The evaluator of the objective's ``train`` or ``test`` part: its points (None: every point
        of the aircraft), seeds and runs."""
        sec = objective[part]
        return cls(law, objective, out, submitter, tuple(sec["points"]) if sec.get("points") else None,
                   list(sec["seeds"]), int(sec["runs"]), warn)

    def term(self, row: dict) -> str:
        """The objective's term a campaign row counts in."""
        return self.term_of[(row["family"], row["level"])]

    def _grid(self, flown: list[Flown]) -> list:
        delilah = AIRFRAMES[self.aircraft][0] == "delilah"
        grid = [c for seed in self.seeds for c in cells(self.families, (REFERENCE, *flown), self.runs, seed,
                                                        self.points if delilah else None, self.levels)]
        if self.points and not delilah:
            wanted = [point_spec(p) for p in airframe_points(self.aircraft) if p.id in self.points]
            grid = [c for c in grid if c.point in wanted]
        return grid

    def costs(self, sets: list[dict[str, float]], advance=lambda n: None) -> list[dict]:
        """Each set's cost and its parts: per family the mean over cells of RMS e / reference, and rev/s."""
        flown = [Flown(self.law, tuple(sorted(v.items())), f"candidate {i}") for i, v in enumerate(sets)]
        store = ResultStore(self.out, warn=self.warn)
        try:
            rows = run_campaign(self._grid(flown), store, self.submitter, lambda row: advance(1))
        finally:
            store.close()
        self.flown_cells += len({r["key"] for r in rows if not r["cached"]})
        _check_flown(rows)
        ref = {(r["family"], r["level"], r["point"], r["seed"]): r for r in rows
               if r["controller"] == REFERENCE.label}
        weights = self.objective["families"]
        out = []
        for f in flown:
            mine = [r for r in rows if r["controller"] == f.name]
            failed = [r for r in mine if r.get("error") or r.get("diverged")]
            ratios: dict[str, list[float]] = {}
            for r in mine:
                if r.get("error") or r["rms_mean"] is None:
                    continue
                base = ref[(r["family"], r["level"], r["point"], r["seed"])]
                if base["rms_mean"]:
                    ratios.setdefault(self.term(r), []).append(r["rms_mean"] / base["rms_mean"])
            rel = {fam: float(np.mean(v)) for fam, v in ratios.items()}
            rev = float(np.mean([r["rev_per_s"] for r in mine if r.get("rev_per_s") is not None] or [math.inf]))
            runs_lost = sum(r.get("diverged") or 0 for r in mine) + self.runs * sum(bool(r.get("error")) for r in mine)
            worst = {k: max((r["rms_mean"] for r in mine if self.term(r) == k and r.get("rms_mean") is not None),
                            default=math.inf) for k in self.objective.get("limits", {})}
            if failed or len(rel) != len(weights):
                cost = LOST_COST * (1.0 + runs_lost / (self.runs * len(mine)))
            else:
                cost = sum(weights[k] * rel[k] for k in weights) / sum(weights.values())
                cost += self.objective.get("reversal_weight", 0.0) * rev
                cost += sum(LIMIT_WEIGHT * max(worst[k] / lim - 1.0, 0.0)
                            for k, lim in self.objective.get("limits", {}).items())
            out.append({"values": dict(f.params), "cost": cost, "rms_ratio": rel, "rev_per_s": rev, "worst_deg": worst,
                        "lost": runs_lost, "failed_cells": len(failed)})
        self.evaluations += len(sets)
        return out


class CellsNotFlownError(RuntimeError):
    """Cells the engine could not fly (a worker died or runs other code; the reference failed): no cost
    can be told from them, so the search stops; the same command resumes from the cache. Not a
    ValueError: a caller that catches the objective's errors would take it for a bad objective."""


def _check_flown(rows: list[dict]) -> None:
    """A worker's failure is not the candidate's (it would be scored as losing every run), and without
    the reference's RMS e no candidate has a cost."""
    broken = [r for r in rows if str(r.get("error") or "").startswith("worker:")]
    if broken:
        raise CellsNotFlownError(f"{len(broken)} cells not flown ({broken[0]['error']}); run the same "
                                 "command again to resume from the cache")
    ref_failed = [r for r in rows if r["controller"] == REFERENCE.label and r.get("error")]
    if ref_failed:
        raise CellsNotFlownError(f"the reference (the hybrid law at its defaults) failed in {len(ref_failed)} "
                                 f"cells ({ref_failed[0]['error']}): no candidate can be scored against it")


def check_population(size: int) -> None:
    """CMA-ES ranks a generation and recombines its better half: at least 4 sets a generation."""
    if size < MIN_POPULATION:
        raise ValueError(f"--population {size}: CMA-ES needs at least {MIN_POPULATION} sets a generation")


@contextlib.contextmanager
def no_progress(description: str, total: int, unit: str = "") -> Iterator[Callable[[int], None]]:
    """The default ``progress``: a bar that shows nothing (``tools.progress.progress`` has this signature)."""
    yield lambda n=1: None


def tune(law: str, objective: dict, out: Path, submitter, *, population: int, maxiter: int, seed: int,
         log: Callable[[str], None] = lambda text: None, progress=no_progress,
         warn: Callable[[str], None] | None = None) -> dict:
    """CMA-ES (``cmaes``) over the law's parameters in the validated region, from the defaults; the best
    set flown and the history.

    The budget is counted in parameter sets, the same for every law whatever its number of parameters:
    ``population`` sets a generation, ``maxiter`` generations after the first; the defaults are the first
    generation's first set. ``log``: the outcome's lines; ``progress(description, total, unit)``: a context
    giving ``advance(n)`` over the cells; ``warn``: the cache's refused records."""
    check_population(population)
    from cmaes import CMA  # here, not at the top: only the tuner needs it

    names = tuned_names(law)
    specs = airframe_specs(objective.get("aircraft", "delilah"))
    ev = Evaluator.of(law, objective, "train", out, submitter, warn)
    history: list[dict] = []
    per_eval = len(ev._grid([Flown(law)])) // 2
    total = population * (maxiter + 1)
    dims = len(names)
    to_region = (region_map(names) if judged(names, specs, PARAM_BY_NAME)
                 else (lambda u: np.clip(u, -1.0, 1.0)))
    search = CMA(mean=np.zeros(dims), sigma=SIGMA0, bounds=np.tile([-1.0, 1.0], (dims, 1)), seed=seed,
                 population_size=population)
    # each generation's batch also carries the reference's cells (flown once, then read from the cache)
    with progress(f"tune {law}: up to {total} sets x {per_eval} cells", (total + maxiter + 1) * per_eval,
                  "cells") as advance:
        for generation in range(maxiter + 1):
            us = [search.ask() for _ in range(population)]
            if generation == 0:
                us[0] = np.zeros(dims)
            zs = [to_region(u) for u in us]
            results = ev.costs([values_of(names, z, specs) for z in zs], advance)
            for z, r in zip(zs, results, strict=True):
                history.append({"z": [round(float(x), 6) for x in z], "generation": generation, **r})
            search.tell([(u, r["cost"]) for u, r in zip(us, results, strict=True)])
    ranked = sorted(history, key=lambda h: h["cost"])
    best = ranked[0]["values"]
    ParamTable(best, specs=specs)  # inside the validated region, or the error says why
    defaults = next((h["cost"] for h in history if not h["values"]), math.nan)
    log(f"{ev.evaluations} sets ({ev.flown_cells} cells flown, the rest from the cache); "
        f"best cost {ranked[0]['cost']:.4f} (the defaults: {defaults:.4f})")
    if ranked[0]["cost"] >= LOST_COST:
        log(f"WARNING: every set tried lost runs (the best lost {ranked[0]['lost']}): the set written is the one "
            "that lost fewest, not one that keeps control")
    return {"law": law, "aircraft": objective.get("aircraft", "delilah"), "names": list(names), "best": best,
            "best_cost": ranked[0]["cost"], "history": history,
            "evaluations": ev.evaluations, "flown_cells": ev.flown_cells,
            "search": {"optimizer": "CMA-ES", "population": population, "maxiter": maxiter, "seed": seed,
                       "sigma0": SIGMA0, "generations": maxiter + 1}}


def held_out_report(law: str, best: dict[str, float], objective: dict, out: Path, submitter, *,
                    progress=no_progress, warn: Callable[[str], None] | None = None) -> dict:
    """The tuned set and the law's defaults on every point of the aircraft with the test seeds (never tuned
    on); ``progress`` and ``warn`` as ``tune``'s."""
    ev = Evaluator.of(law, objective, "test", out, submitter, warn)
    with progress(f"test {law}: {', '.join(ev.points or ['all points'])}, seeds {ev.seeds}",
                  3 * len(ev._grid([Flown(law)])) // 2, "cells") as advance:
        tuned, default = ev.costs([best, {}], advance)
    return {"tuned": tuned, "defaults": default}


def objective_for(aircraft: str, path: Path | None = None) -> tuple[Path, dict]:
    """The objective file to tune with (``path``, else the aircraft's default) and its checked content;
    ValueError if it is an objective for another aircraft."""
    path = path or AIRFRAMES[aircraft][2]
    objective = read_objective(path)
    if objective.get("aircraft", "delilah") != aircraft:
        raise ValueError(f"--objective {path}: an objective for the {objective.get('aircraft', 'delilah')}, "
                         f"not --aircraft {aircraft}")
    return path, objective


def write_tuning(result: dict, objective: dict, out: Path, write: Path | None = None) -> Path:
    """The tuned parameter file (``write``, default ``out/tuned-LAW.parm``) and ``out/tune.json`` with every
    evaluation; returns the parameter file's path."""
    write = write or out / f"tuned-{result['law']}.parm"
    write.write_text(format_param_file(result["best"]))
    (out / "tune.json").write_text(json.dumps({"objective": objective, **result}, indent=1) + "\n")
    return write


def tuned_runs(out: Path, laws: tuple[str, ...]) -> dict[str, dict]:
    """Every tuning run in ``out`` (``out/RUN/tune.json``, RUN as ``run_name``), by run; ValueError if there
    is none, or if the runs of one airframe were not tuned with the same objective and budget (one
    procedure: the laws of an airframe are compared only if tuned alike)."""
    runs = [run_name(law, aircraft) for aircraft in AIRFRAMES for law in laws]
    runs = [r for r in runs if (out / r / "tune.json").is_file()]
    if not runs:
        raise ValueError(f"--doc: no tuning run in {out}/LAW/tune.json: run `pitchloop tune --law hybrid` first")
    docs = {r: json.loads((out / r / "tune.json").read_text()) for r in runs}
    older = [r for r, d in docs.items() if "search" not in d]
    if older:
        raise ValueError(f"--doc: {', '.join(older)} in {out} were tuned by an older pitchloop (differential "
                         "evolution, not CMA-ES): tune them again")
    for aircraft in AIRFRAMES:
        mine = {r: d for r, d in docs.items() if d.get("aircraft", "delilah") == aircraft}
        budget = ("optimizer", "population", "maxiter", "seed")
        alike = {json.dumps([d["objective"], {k: d["search"][k] for k in budget}], sort_keys=True)
                 for d in mine.values()}
        if len(alike) > 1:
            raise ValueError(f"--doc: the {aircraft} runs in {out} ({', '.join(mine)}) were not tuned with the "
                             "same objective and budget: tune them again alike")
    return docs
