"""The robustness campaign on Dask distributed, cached and streamed: the grid of cells
(``campaign_grid``), the engine that flies them (``engine``), the cache and the streamed results
(``ResultStore``, ``run_campaign``) and their summary (``campaign_summary``).
Details: docs/design_notes.md, section "Module notes: tools/campaign.py".
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import importlib.metadata
import json
import logging
import math
import os
import warnings
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from autopilot.loop.pitch_loop import CONTROLLERS
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.params import PARAM_BY_NAME, schedule_specs
from autopilot.vehicle.param_file import flight_params, shipped_set, shipped_sets
from tools.campaign_grid import (
    DEFAULT_CONTROLLERS,
    FAMILIES,
    FAMILY_BY_NAME,
    JSBSIM_AIRCRAFT,
    QUICK,
    Cell,
    Flown,
    batch_key,
    cells,
    run_batch,
)

ROOT = Path(__file__).resolve().parent.parent
CODE_DIRS = ("autopilot", "sim_bridge")
CODE_FILES = ("tools/closed_loop.py", "tools/metrics.py", "tools/campaign_grid.py")
NOT_CODE = ("autopilot/param_region.json",)
"""Data under CODE_DIRS that no cell's numbers depend on: the validated region decides which
parameter sets may be set, and a cell flies its own (bench/param_region.py rewrites it)."""
COLUMNS = ("family", "level", "series", "x", "controller", "point", "mach", "altitude_ft", "p_psf", "runs",
           "seed", "rms_mean", "rms_worst", "max_e_worst", "rev_per_s", "convergence_s", "diverged", "rms_peak_kept",
           "error", "wall_s", "key")
RESULTS_FORMAT = "pitchloop-campaign-1"
RECORD_FIELDS = ("rms_mean", "rms_worst", "max_e_worst", "rev_per_s", "convergence_s", "diverged", "rms_peak_kept",
                 "p_psf", "mach",
                 "altitude_ft", "point_id", "error")
"""What ``run_batch`` returns of a cell (and ``wall_s``): a cached record missing one is flown again."""
BATCH_CELLS = 12
"""Cells per task at most: 12 x 20 runs fly in about 1.6 x the time of one cell alone."""


LIBRARIES = ("numpy", "scipy", "jsbsim")
"""Libraries whose version a cell's numbers depend on (the JSBSim aircraft data ship with jsbsim)."""


def _library_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return "absent"


def code_fingerprint(root: Path = ROOT) -> str:
    """A hash of the code and data a cell's numbers depend on (and of ``LIBRARIES``' versions)."""
    h = hashlib.sha256()
    for name in LIBRARIES:
        h.update(f"{name}=={_library_version(name)};".encode())
    files = [p for d in CODE_DIRS for p in sorted((root / d).rglob("*"))
             if p.suffix in (".py", ".json") and p.relative_to(root).as_posix() not in NOT_CODE]
    files += [root / f for f in CODE_FILES]
    for path in files:
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def cell_key(cell: Cell, fingerprint: str) -> str:
    text = json.dumps(cell.spec, sort_keys=True) + fingerprint
    return hashlib.sha256(text.encode()).hexdigest()[:24]


RMS_MAX_DEG = 180.0
"""No pitch error (RMS or peak) can exceed this: a cached record that says more is damaged."""


def record_problem(rec: dict, spec: dict) -> str | None:
    """Why a cell's record holds values the cell cannot have (None: it can): metrics finite and in
    range, the runs lost at most the cell's runs, the point the cell's."""
    runs = spec.get("runs")
    lost = rec.get("diverged")
    if not (isinstance(lost, int) and not isinstance(lost, bool) and isinstance(runs, int) and 0 <= lost <= runs):
        return f"runs lost {lost!r} of {runs!r} runs"
    for name in ("rms_mean", "rms_worst", "max_e_worst", "rms_peak_kept", "rev_per_s", "convergence_s"):
        v = rec.get(name)
        if v is None and (lost or name == "convergence_s"):
            continue  # no figure of a cell whose runs were all lost; no convergence
        top = RMS_MAX_DEG if name != "convergence_s" and name != "rev_per_s" else math.inf
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) and 0.0 <= v <= top):
            return f"{name} {v!r}"
    for name in ("p_psf", "mach", "altitude_ft"):
        v = rec.get(name)
        if not (isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)):
            return f"{name} {v!r}"
    want = spec.get("point", {}).get("id")
    if want is not None and rec.get("point_id") != want:
        return f"point {rec.get('point_id')!r}, not the cell's {want!r}"
    return None


def _warn(text: str) -> None:
    warnings.warn(text, RuntimeWarning, stacklevel=3)


class ResultStore:
    """The cache directory and the streamed CSV of one campaign output directory."""

    def __init__(self, out_dir: Path, use_cache: bool = True, warn: Callable[[str], None] | None = None) -> None:
        """``warn``: where a refused cache record is said (default: a ``RuntimeWarning``)."""
        self.out_dir = out_dir
        self.warn = warn if warn is not None else _warn
        self.cache_dir = out_dir / "cache"
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        self.use_cache = use_cache
        self.rows: list[dict] = []
        self._csv_file = (out_dir / "results.csv").open("w", newline="")
        self._csv = csv.DictWriter(self._csv_file, fieldnames=COLUMNS)
        self._csv.writeheader()

    def cached(self, key: str, spec: dict | None = None) -> dict | None:
        """A cell's stored record, None if absent or unreadable (then it is flown again): a record
        must hold every metric (``RECORD_FIELDS``), be of that cell (given ``spec``) and hold values
        such a cell can have (``record_problem``); one that does not is flown again with a warning."""
        if not self.use_cache:
            return None
        path = self.cache_dir / f"{key}.json"
        try:
            rec = json.loads(path.read_text())
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as e:
            return self._refuse(path, f"unreadable ({e})")
        if not isinstance(rec, dict) or rec.get("key") != key or rec.get("error"):
            return None if isinstance(rec, dict) and rec.get("error") else self._refuse(path, "not this cell's record")
        if any(name not in rec for name in RECORD_FIELDS) or (spec is not None and rec.get("spec") != spec):
            return self._refuse(path, "not this cell's record")
        why = record_problem(rec, rec["spec"] if spec is None else spec)
        return self._refuse(path, why) if why else rec

    def _refuse(self, path: Path, why: str) -> None:
        self.warn(f"cache record {path.name}: {why}: flown again")
        return None

    def store(self, key: str, spec: dict, rec: dict) -> None:
        if rec.get("error"):
            return
        path = self.cache_dir / f"{key}.json"
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps({**rec, "key": key, "spec": spec}, sort_keys=True))
        os.replace(tmp, path)  # a reader sees the whole record or none

    def add(self, cell: Cell, key: str, rec: dict, cached: bool) -> dict:
        row = {"family": cell.family, "level": cell.level.label, "series": cell.level.series, "x": cell.level.x,
               "controller": cell.controller, "point": rec.get("point_id", ""), "runs": cell.runs,
               "seed": cell.seed, "key": key,
               **{k: rec.get(k) for k in COLUMNS if k in rec and k not in ("key", "point")}, "cached": cached}
        self.rows.append(row)
        self._csv.writerow({k: ("" if row.get(k) is None else row.get(k)) for k in COLUMNS})
        self._csv_file.flush()
        return row

    def close(self) -> None:
        self._csv_file.close()


def run_campaign(grid: list[Cell], store: ResultStore, submitter: Callable[[], Callable] | None,
                 on_row: Callable[[dict], None] = lambda row: None) -> list[dict]:
    """Fly every cell not in the cache and stream all rows to ``store``.

    ``submitter``: ``None`` to fly the cells here, in order; else a factory, called only if a
    cell is to be flown, of a function taking the batches to fly and yielding (key, record) as
    they finish (``dask_submitter``).
    """
    fingerprint = code_fingerprint()
    by_key: dict[str, list[Cell]] = {}
    for cell in grid:
        by_key.setdefault(cell_key(cell, fingerprint), []).append(cell)
    todo = []
    for key, group in by_key.items():
        rec = store.cached(key, group[0].spec)
        if rec is None:
            todo.append((key, group[0].spec))
        else:
            for cell in group:
                on_row(store.add(cell, key, rec, True))
    batches = batched(todo)
    if not batches:
        finished = iter(())
    elif submitter is None:
        finished = (pair for batch in batches for pair in _fly_batch(batch))
    else:
        finished = submitter()(batches)
    specs = dict(todo)
    for key, rec in finished:
        store.store(key, specs[key], rec)
        for cell in by_key[key]:
            on_row(store.add(cell, key, rec, False))
    return store.rows


def batched(todo: list[tuple[str, dict]], size: int = BATCH_CELLS) -> list[list[tuple[str, dict]]]:
    """The cells to fly as tasks: those of one ``batch_key`` together, at most ``size`` a task."""
    groups: dict[str, list[tuple[str, dict]]] = {}
    for key, spec in todo:
        groups.setdefault(batch_key(spec), []).append((key, spec))
    return [group[i:i + size] for group in groups.values() for i in range(0, len(group), size)]


def _fly_batch(batch: list[tuple[str, dict]]) -> list[tuple[str, dict]]:
    return list(zip([k for k, _ in batch], run_batch([s for _, s in batch]), strict=True))


def _fly_with_code(specs: list[dict]) -> tuple[str, list[dict]]:
    """On a worker: the code that flies the cells, and their records."""
    return code_fingerprint(), run_batch(specs)


def dask_submitter(client) -> Callable[[list[list[tuple[str, dict]]]], Iterable[tuple[str, dict]]]:
    """Submit batches of cells to a Dask client; yield (key, record) per cell as batches finish.

    A task that dies with its worker (killed, out of memory) comes back as error records, and so
    do the cells of a worker whose code is not this client's (its ``code_fingerprint``): the cache
    keys them by this client's code, so they would be stored as results of code that did not fly them.
    """
    from distributed import as_completed

    fingerprint = code_fingerprint()

    def submit(batches: list[list[tuple[str, dict]]]) -> Iterable[tuple[str, dict]]:
        futures = {client.submit(_fly_with_code, [s for _, s in batch], key=f"pitchloop-cells-{batch[0][0]}",
                                 pure=False): batch for batch in batches}
        for future in as_completed(futures):
            batch = futures[future]
            try:
                worker_code, records = future.result()
                if worker_code != fingerprint:
                    raise RuntimeError(f"its code (fingerprint {worker_code[:12]}) is not this client's "
                                       f"({fingerprint[:12]}): install the same pitchloop on the workers")
            except Exception as exc:  # noqa: BLE001 - the worker's failure, not the cells'
                records = [{"error": f"worker: {type(exc).__name__}: {exc}", "wall_s": None,
                            "point_id": spec["point"].get("id", "")} for _, spec in batch]
            yield from zip([k for k, _ in batch], records, strict=True)
            future.release()
    return submit


@contextlib.contextmanager
def dask_client(scheduler: str | None, workers: int) -> Iterator:
    """A Dask client of ``scheduler``, or of a new LocalCluster; both closed on leaving."""
    from distributed import Client, LocalCluster

    if scheduler:
        with Client(scheduler, timeout="20s") as client:
            yield client
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.CRITICAL) as cluster, Client(cluster) as client:
        yield client


def flown_of(item: str) -> Flown:
    """``LAW``, ``LAW@FILE`` (a parameter file, MAVProxy's format, judged by the validated region) or
    ``LAW@NAME`` (a shipped set: the T-38's family flies the T-38's set of that name where one ships):
    that law flown with those values, named LAW@STEM in the results. ValueError says what is wrong."""
    law, _, path = item.partition("@")
    if law not in CONTROLLERS:
        raise ValueError(f"unknown controller {law!r}: choose from {', '.join(CONTROLLERS)}")
    if not path:
        return Flown(law)
    try:
        _, values = flight_params(path, None, PARAM_BY_NAME, PAPER_SCHEDULE.name)
        jsbsim = (flight_params(path, None, schedule_specs(JSBSIM_AIRCRAFT), JSBSIM_AIRCRAFT)[1]
                  if shipped_set(path, JSBSIM_AIRCRAFT) else None)
    except ValueError as e:
        raise ValueError(f"{item}: {e}") from None
    shipped = shipped_set(path, PAPER_SCHEDULE.name) is not None
    # a file is named by its stem, unless that is a shipped set's name: then by its path
    label = f"{law}@{path}" if not shipped and Path(path).stem in shipped_sets() else f"{law}@{Path(path).stem}"
    return Flown(law, tuple(sorted(values.items())), label, item,
                 None if jsbsim is None else tuple(sorted(jsbsim.items())))


def engine(stack: contextlib.ExitStack, in_process: bool, scheduler: str | None,
           workers: int) -> Callable[[], Callable] | None:
    """``run_campaign``'s submitter: None in process, else a factory that starts one Dask client of
    ``scheduler`` (or of a LocalCluster of ``workers``), closed with ``stack``, the first time a cell
    is to fly and returns it every time."""
    if in_process:
        return None
    started: list = []

    def submitter():
        if not started:
            started.append(dask_submitter(stack.enter_context(dask_client(scheduler, workers))))
        return started[0]
    return submitter


def campaign_grid(quick: bool = False, families: tuple[str, ...] | None = None,
                  levels: tuple[str, ...] | None = None, controllers: tuple[Flown, ...] | None = None,
                  points: tuple[str, ...] | None = None, runs: int | None = None, seed: int = 0) -> list[Cell]:
    """The cells a campaign flies: the ``quick`` grid, or the chosen families (default all) at the
    chosen level labels, controllers, Delilah points and runs (None: the defaults)."""
    if quick:
        given = [name for name, value in (("families", families), ("levels", levels), ("points", points)) if value]
        if given:
            raise ValueError(f"--quick is its own grid: it takes no --{', --'.join(given)}")
        chosen = tuple(FAMILY_BY_NAME[f] for f in QUICK["families"])
        return cells(chosen, controllers or DEFAULT_CONTROLLERS, runs or QUICK["runs"], seed,
                     QUICK["points"], QUICK["levels"])
    chosen = FAMILIES if not families else tuple(FAMILY_BY_NAME[f] for f in families)
    by_family = None
    if levels:
        valid = list(dict.fromkeys(lv.label for f in chosen for lv in f.levels))
        bad = [label for label in levels if label not in valid]
        if bad:
            raise ValueError(f"unknown level {', '.join(repr(b) for b in bad)} of the chosen families: "
                             f"choose from {', '.join(repr(v) for v in valid)}")
        by_family = {f.name: tuple(levels) for f in chosen}
    return cells(chosen, controllers or DEFAULT_CONTROLLERS, runs or 20, seed,
                 tuple(points) if points else None, by_family)


def command_line(quick: bool = False, families: tuple[str, ...] | None = None,
                 levels: tuple[str, ...] | None = None, controllers: tuple[Flown, ...] | None = None,
                 points: tuple[str, ...] | None = None, runs: int | None = None, seed: int = 0) -> str:
    """The ``pitchloop campaign`` command that selects this grid (what the report says to run)."""
    parts = ["pitchloop campaign"]
    if quick:
        parts.append("--quick")
    if families:
        parts.append("--families " + ",".join(families))
    if levels:
        parts.append('--levels "' + ",".join(levels) + '"')
    if controllers and tuple(c.name for c in controllers) != DEFAULT_CONTROLLERS:
        parts.append("--controllers " + ",".join(c.given or c.law for c in controllers))
    if points:
        parts.append("--points " + ",".join(points))
    if runs:
        parts.append(f"--runs {runs}")
    if seed:
        parts.append(f"--seed {seed}")
    return " ".join(parts + ["--doc"])


def check_t38_sets(controllers: tuple[Flown, ...] | None, grid: list[Cell]) -> None:
    """A shipped set flies the T-38's family only with the T-38's own set of that name."""
    from autopilot.vehicle.param_file import shipped_set

    if not any(cell.family == "jsbsim" for cell in grid):
        return
    for c in controllers or ():
        name = c.given.partition("@")[2]
        if name and shipped_set(name) is not None and shipped_set(name, JSBSIM_AIRCRAFT) is None:
            raise ValueError(f"--controllers {c.given}: no set {name} ships for the {JSBSIM_AIRCRAFT}, whose family "
                             f"is in the grid (--families without jsbsim, or ship one in "
                             f"autopilot/param_sets/{JSBSIM_AIRCRAFT}/)")


def campaign_summary(grid: list[Cell], rows: list[dict], *, command: str, wall_s: float,
                     workers: int | None) -> dict:
    """``OUT/results.json``: the grid's description (its families and levels), every row, and how it ran
    (``workers``: None in process)."""
    flown = len({r["key"] for r in rows if not r["cached"]})
    failed = [r for r in rows if r.get("error")]
    return {"format": RESULTS_FORMAT, "command": command, "wall_s": wall_s, "cells": len(rows),
            "controllers": list(dict.fromkeys(cell.controller for cell in grid)),
            "flown": flown,
            "failed": len(failed), "workers": workers,
            "families": [{"name": f.name, "title": f.title, "x_label": f.x_label, "why": f.why, "plant": f.plant,
                          "x_ticks": list(f.x_ticks), "harsh": f.harsh_level.label,
                          "levels": [{"label": lv.label, "x": lv.x, "series": lv.series, "setup": lv.setup}
                                     for lv in f.levels]}
                         for f in FAMILIES if any(r["family"] == f.name for r in rows)],
            "rows": rows}
