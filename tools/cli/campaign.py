"""``pitchloop campaign``: the robustness campaign (``tools.campaign``): its options, the progress
bar, the cell count and failures it prints, the short verdict per family, and ``--doc``'s report;
exit code 1 when a cell failed.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import time
from pathlib import Path

import tools.cli.options as options
from autopilot.loop.pitch_loop import CONTROLLERS
from tools.campaign import (
    ROOT,
    ResultStore,
    campaign_grid,
    campaign_summary,
    check_t38_sets,
    command_line,
    run_campaign,
)
from tools.campaign_grid import DEFAULT_CONTROLLERS, FAMILIES, FAMILY_BY_NAME
from tools.metrics import WINDOW_S
from tools.progress import console, progress


def warn_cache(text: str) -> None:
    """A refused cache record, on stderr (``campaign`` and ``tune`` alike)."""
    print(f"campaign: warning: {text}", file=sys.stderr, flush=True)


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
    selection = {"quick": args.quick, "families": args.families, "levels": args.levels,
                 "controllers": args.controllers, "points": args.points, "runs": args.runs, "seed": args.seed}
    grid = campaign_grid(**selection)
    check_t38_sets(args.controllers, grid)
    if not grid:
        raise ValueError("the selection leaves no cell to fly (check --levels against --list)")
    if args.list:
        for fam in FAMILIES:
            print(f"{fam.name:14s} {fam.title}: " + "; ".join(lv.label for lv in fam.levels))
        print(f"{len(grid)} cells selected")
        return 0
    store = ResultStore(args.out, use_cache=not args.fresh, warn=warn_cache)
    t0 = time.monotonic()
    with contextlib.ExitStack() as stack:
        stack.callback(store.close)

        where = "in process" if args.in_process else (args.scheduler or f"LocalCluster, {args.workers} workers")
        with progress(f"campaign, {len(grid)} cells ({where})", len(grid), "cells") as advance:
            rows = run_campaign(grid, store, options.engine_from_args(stack, args), lambda row: advance(1))
    wall_s = time.monotonic() - t0
    summary = campaign_summary(grid, rows, command=command_line(**selection), wall_s=wall_s,
                               workers=None if args.in_process else args.workers)
    flown = summary["flown"]
    failed = [r for r in rows if r.get("error")]
    (args.out / "results.json").write_text(json.dumps(summary, indent=1) + "\n")
    cached = len(rows) - flown
    print(f"{len(rows)} cells ({flown} flown, {cached} from the cache) in {wall_s:.1f} s; "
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
    p.add_argument("--families", type=options.names_of(FAMILY_BY_NAME, "family"), metavar="A,B",
                   help="families to fly (default: all; --list shows them)")
    p.add_argument("--levels", type=options.labels, metavar="LABEL,...",
                   help="only these level labels of the chosen families")
    p.add_argument("--controllers", type=options.controllers, metavar="A,B",
                   help=f"controllers (default: {','.join(DEFAULT_CONTROLLERS)}; any of {', '.join(CONTROLLERS)}), "
                        "each LAW or LAW@FILE: the law with a parameter file's values (`--params` format)")
    p.add_argument("--points", type=options.point_ids, metavar="ID,...",
                   help="Delilah point ids (default: the 42 envelope points; the JSBSim family flies its own)")
    p.add_argument("--runs", type=options.positive_int, default=None,
                   help="Monte Carlo runs per cell (default 20, --quick 5)")
    p.add_argument("--seed", type=options.non_negative_int, default=0,
                   help="seed of every cell's sensor noise, so that controllers and levels meet the same noise "
                        "records (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/campaign"), metavar="DIR",
                   help="results and cache directory (default out/campaign)")
    p.add_argument("--fresh", action="store_true", help="ignore the cache (cells are still stored in it)")
    options.add_engine_arguments(p)
    p.add_argument("--list", action="store_true", help="list the families and their levels, fly nothing")
    p.add_argument("--doc", action="store_true", help="then write docs/robustness.md and its figures")
    p.set_defaults(func=cmd_campaign)
