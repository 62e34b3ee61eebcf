"""``pitchloop campaign``: the robustness campaign on Dask distributed, cached and streamed.

Every cell of the grid (``tools/campaign_grid.py``) is a task. By default a ``LocalCluster`` of
one single-threaded worker process per core runs them; ``--scheduler tcp://HOST:PORT`` sends them
to an existing cluster instead (its workers need pitchloop installed, the same version).
``--in-process`` flies the same cells through the same ``run_cell`` in this process, one after
the other, for debugging (with ``--families``, ``--points``, ``--levels`` to pick one).

Cache: a finished cell is stored as ``OUT/cache/KEY.json``, KEY a hash of the cell's spec (point,
controller, runs, seed, setup) and of the code that flies it (every ``.py`` file of
``autopilot/`` and ``sim_bridge/``, the schedules, the runner and the metrics): a re-run flies only
what is missing or what a code change made stale, and an interrupted campaign resumes. A cell
that failed is reported, not cached.

Results stream as cells finish to ``OUT/results.csv`` (one row per family, level, controller and
point; cached rows first), and at the end to ``OUT/results.json`` with the grid's description.
``--doc`` then writes ``docs/robustness.md`` and its figures from them (``tools/campaign_report.py``).
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import hashlib
import importlib.metadata
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path

from autopilot.core import cli_args
from autopilot.loop.pitch_loop import CONTROLLERS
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
from tools.metrics import WINDOW_S
from tools.progress import console, progress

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


class ResultStore:
    """The cache directory and the streamed CSV of one campaign output directory."""

    def __init__(self, out_dir: Path, use_cache: bool = True) -> None:
        self.out_dir = out_dir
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

    @staticmethod
    def _refuse(path: Path, why: str) -> None:
        print(f"campaign: warning: cache record {path.name}: {why}: flown again", file=sys.stderr, flush=True)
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


def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """Where cells fly: --scheduler, --in-process or a LocalCluster of --workers (campaign, tune)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler to run on")
    where.add_argument("--in-process", action="store_true", help="fly the cells here, one by one, without Dask")
    p.add_argument("--workers", type=cli_args.positive_int, default=os.cpu_count() or 1,
                   help="LocalCluster worker processes (default: one per core)")


def engine_from_args(stack: contextlib.ExitStack, args: argparse.Namespace) -> Callable[[], Callable] | None:
    """``run_campaign``'s submitter for the engine arguments: None in process, else a factory that starts
    one Dask client (closed with ``stack``) the first time a cell is to fly and returns it every time."""
    if args.in_process:
        return None
    engine: list = []

    def submitter():
        if not engine:
            engine.append(dask_submitter(stack.enter_context(dask_client(args.scheduler, args.workers))))
        return engine[0]
    return submitter


def grid_from_args(args: argparse.Namespace) -> list[Cell]:
    if args.quick:
        given = [name for name in ("families", "levels", "points") if getattr(args, name)]
        if given:
            raise ValueError(f"--quick is its own grid: it takes no --{', --'.join(given)}")
        families = tuple(FAMILY_BY_NAME[f] for f in QUICK["families"])
        return cells(families, args.controllers or DEFAULT_CONTROLLERS, args.runs or QUICK["runs"], args.seed,
                     QUICK["points"], QUICK["levels"])
    families = FAMILIES if not args.families else tuple(FAMILY_BY_NAME[f] for f in args.families)
    levels = None
    if args.levels:
        valid = list(dict.fromkeys(lv.label for f in families for lv in f.levels))
        bad = [label for label in args.levels if label not in valid]
        if bad:
            raise ValueError(f"unknown level {', '.join(repr(b) for b in bad)} of the chosen families: "
                             f"choose from {', '.join(repr(v) for v in valid)}")
        levels = {f.name: tuple(args.levels) for f in families}
    return cells(families, args.controllers or DEFAULT_CONTROLLERS, args.runs or 20, args.seed,
                 tuple(args.points) if args.points else None, levels)


def _names(valid: Iterable[str], what: str):
    valid = tuple(valid)

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in valid]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(bad) or '(none)'}: "
                                             f"choose from {', '.join(valid)}")
        return names
    return parse


def _controllers(text: str) -> tuple[Flown, ...]:
    """``LAW`` or ``LAW@FILE`` (a parameter file, MAVProxy's format, judged by the validated region)
    or ``LAW@NAME`` (a shipped set: the T-38's family flies the T-38's set of that name where one
    ships): that law flown with those values, named LAW@STEM in the results."""
    from autopilot.loop.scheduler import PAPER_SCHEDULE
    from autopilot.params import PARAM_BY_NAME, schedule_specs
    from autopilot.vehicle.param_file import flight_params, shipped_set, shipped_sets

    out = []
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        law, _, path = item.partition("@")
        if law not in CONTROLLERS:
            raise argparse.ArgumentTypeError(f"unknown controller {law!r}: choose from {', '.join(CONTROLLERS)}")
        if not path:
            out.append(Flown(law))
            continue
        try:
            _, values = flight_params(path, None, PARAM_BY_NAME, PAPER_SCHEDULE.name)
            jsbsim = (flight_params(path, None, schedule_specs(JSBSIM_AIRCRAFT), JSBSIM_AIRCRAFT)[1]
                      if shipped_set(path, JSBSIM_AIRCRAFT) else None)
        except ValueError as e:
            raise argparse.ArgumentTypeError(f"{item}: {e}") from None
        shipped = shipped_set(path, PAPER_SCHEDULE.name) is not None
        # a file is named by its stem, unless that is a shipped set's name: then by its path
        label = f"{law}@{path}" if not shipped and Path(path).stem in shipped_sets() else f"{law}@{Path(path).stem}"
        out.append(Flown(law, tuple(sorted(values.items())), label, item,
                         None if jsbsim is None else tuple(sorted(jsbsim.items()))))
    if not out:
        raise argparse.ArgumentTypeError("no controller given")
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a controller named twice: {', '.join(names)}")
    return tuple(out)


def _point_ids(text: str) -> tuple[str, ...]:
    from sim_bridge.envelope import point_ids

    return _names(point_ids(), "point")(text)


def command_line(args: argparse.Namespace) -> str:
    """The ``pitchloop campaign`` command that selects this grid (what the report says to run)."""
    parts = ["pitchloop campaign"]
    if args.quick:
        parts.append("--quick")
    if args.families:
        parts.append("--families " + ",".join(args.families))
    if args.levels:
        parts.append('--levels "' + ",".join(args.levels) + '"')
    if args.controllers and tuple(c.name for c in args.controllers) != DEFAULT_CONTROLLERS:
        parts.append("--controllers " + ",".join(c.given or c.law for c in args.controllers))
    if args.points:
        parts.append("--points " + ",".join(args.points))
    if args.runs:
        parts.append(f"--runs {args.runs}")
    if args.seed:
        parts.append(f"--seed {args.seed}")
    return " ".join(parts + ["--doc"])


def _check_t38_sets(args: argparse.Namespace, grid: list[Cell]) -> None:
    """A shipped set flies the T-38's family only with the T-38's own set of that name."""
    from autopilot.vehicle.param_file import shipped_set

    if not any(cell.family == "jsbsim" for cell in grid):
        return
    for c in args.controllers or ():
        name = c.given.partition("@")[2]
        if name and shipped_set(name) is not None and shipped_set(name, JSBSIM_AIRCRAFT) is None:
            raise ValueError(f"--controllers {c.given}: no set {name} ships for the {JSBSIM_AIRCRAFT}, whose family "
                             f"is in the grid (--families without jsbsim, or ship one in "
                             f"autopilot/param_sets/{JSBSIM_AIRCRAFT}/)")


def print_verdict(summary: dict) -> None:
    """The short verdict on the terminal: per family each controller's mean RMS e over the family's
    cells, the lower one, and the runs each lost (``--doc`` writes the long one)."""
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from tools.campaign_report import family_verdicts

    verdicts = family_verdicts(summary)
    if not verdicts:
        return
    names = list(verdicts[0]["controllers"])
    table = Table(box=box.SIMPLE_HEAD, title="mean RMS e over each family's cells (levels x points), t in "
                  f"[{WINDOW_S[0]:g}, {WINDOW_S[1]:g}] s", title_justify="left")
    table.add_column("family")
    for name in names:
        table.add_column(escape(f"{name} [deg]"), justify="right")
    table.add_column("lower")
    for name in names:
        table.add_column(f"{name} runs lost", justify="right")
    for v in verdicts:
        stats = v["controllers"]
        means = [("n/a" if stats[n]["rms_mean"] is None else f"{stats[n]['rms_mean']:.4f}")
                 + ("*" if stats[n]["incomplete"] else "") for n in names]
        lost = [f"{stats[n]['lost']}/{stats[n]['runs']}" for n in names]
        table.add_row(escape(v["title"]), *means, v["lower"] or "n/a", *lost)
    console().print(table)
    if any(st["incomplete"] for v in verdicts for st in v["controllers"].values()):
        print("* some cell's runs ended non-finite: its mean is left out")


def cmd_campaign(args: argparse.Namespace) -> int:
    grid = grid_from_args(args)
    _check_t38_sets(args, grid)
    if not grid:
        raise ValueError("the selection leaves no cell to fly (check --levels against --list)")
    if args.list:
        for fam in FAMILIES:
            print(f"{fam.name:14s} {fam.title}: " + "; ".join(lv.label for lv in fam.levels))
        print(f"{len(grid)} cells selected")
        return 0
    store = ResultStore(args.out, use_cache=not args.fresh)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        stack.callback(store.close)

        where = "in process" if args.in_process else (args.scheduler or f"LocalCluster, {args.workers} workers")
        with progress(f"campaign, {len(grid)} cells ({where})", len(grid), "cells") as advance:
            rows = run_campaign(grid, store, engine_from_args(stack, args), lambda row: advance(1))
    wall_s = time.monotonic() - t0
    flown = len({r["key"] for r in rows if not r["cached"]})
    failed = [r for r in rows if r.get("error")]
    summary = {"format": RESULTS_FORMAT, "command": command_line(args), "wall_s": wall_s, "cells": len(rows),
               "controllers": list(dict.fromkeys(cell.controller for cell in grid)),
               "flown": flown,
               "failed": len(failed), "workers": None if args.in_process else args.workers,
               "families": [{"name": f.name, "title": f.title, "x_label": f.x_label, "why": f.why, "plant": f.plant,
                             "x_ticks": list(f.x_ticks), "harsh": f.harsh_level.label,
                             "levels": [{"label": lv.label, "x": lv.x, "series": lv.series, "setup": lv.setup}
                                        for lv in f.levels]}
                            for f in FAMILIES if any(r["family"] == f.name for r in rows)],
               "rows": rows}
    (args.out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(f"{len(rows)} cells ({flown} flown, the others from the cache) in {wall_s:.1f} s; "
          f"results in {args.out / 'results.csv'} and results.json")
    for r in failed[:10]:
        print(f"FAILED {r['family']} / {r['level']} / {r['controller']} / {r['point']}: {r['error']}")
    print_verdict(summary)
    if args.doc:
        from tools.campaign_report import write_report

        page = write_report(summary, ROOT / "docs")
        print(f"report written to {page}")
    return 1 if failed else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("campaign", help="robustness campaign: scenario families x controllers x envelope points x "
                                        "Monte Carlo runs, on Dask distributed (cached, streamed)")
    p.add_argument("--quick", action="store_true",
                   help="a small grid: points a and b, hybrid and PID, three families, 5 runs")
    p.add_argument("--families", type=_names(FAMILY_BY_NAME, "family"), metavar="A,B",
                   help="families to fly (default: all; --list shows them)")
    p.add_argument("--levels", type=lambda s: tuple(x.strip() for x in s.split(",")), metavar="LABEL,...",
                   help="only these level labels of the chosen families")
    p.add_argument("--controllers", type=_controllers, metavar="A,B",
                   help=f"controllers (default: {','.join(DEFAULT_CONTROLLERS)}; any of {', '.join(CONTROLLERS)}), "
                        "each LAW or LAW@FILE: the law with a parameter file's values (`--params` format)")
    p.add_argument("--points", type=_point_ids, metavar="ID,...",
                   help="Delilah point ids (default: the 42 envelope points; the JSBSim family flies its own)")
    p.add_argument("--runs", type=cli_args.positive_int, default=None,
                   help="Monte Carlo runs per cell (default 20, --quick 5)")
    p.add_argument("--seed", type=cli_args.non_negative_int, default=0,
                   help="seed of every cell's sensor noise, so that controllers and levels meet the same noise "
                        "records (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/campaign"), metavar="DIR",
                   help="results and cache directory (default out/campaign)")
    p.add_argument("--fresh", action="store_true", help="ignore the cache (cells are still stored in it)")
    add_engine_arguments(p)
    p.add_argument("--list", action="store_true", help="list the families and their levels, fly nothing")
    p.add_argument("--doc", action="store_true", help="then write docs/robustness.md and its figures")
    p.set_defaults(func=cmd_campaign)
