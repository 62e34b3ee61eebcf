"""``pitchloop tune``: one tuning procedure for every law (``tools.tune``): its options, the progress
bars, the best set's and the held-out test's lines, and ``--doc``, which flies each tuned law's front
on the test seeds and writes docs/tuning.md (``tools.tuning_report``).
"""

from __future__ import annotations

import argparse
import contextlib
import json
from pathlib import Path

import tools.cli.options as options
from autopilot.loop.pitch_loop import CONTROLLERS
from tools.campaign import ROOT
from tools.cli.campaign import warn_cache
from tools.progress import progress
from tools.tune import (
    AIRFRAMES,
    CellsNotFlownError,
    held_out_report,
    objective_for,
    run_name,
    tune,
    tuned_runs,
    write_tuning,
)


def cmd_tune_doc(args: argparse.Namespace) -> int:
    """``--doc``: fly each tuned law's front on the test seeds (cached) and write docs/tuning.md."""
    from tools.tuning_report import held_out_front, write_tuning_doc

    docs = tuned_runs(args.out, CONTROLLERS)
    with contextlib.ExitStack() as stack:
        sub = options.engine_from_args(stack, args)
        fronts = {r: held_out_front(doc, args.out / r, sub, warn_cache) for r, doc in docs.items()}
    results = args.campaign / "results.json"
    campaign = json.loads(results.read_text()) if results.is_file() else None
    page = write_tuning_doc(docs, fronts, campaign, "pitchloop tune --doc", ROOT / "docs")
    print(f"report written to {page}")
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    if args.doc:
        return cmd_tune_doc(args)
    if args.law is None:
        raise ValueError("--law is required (or --doc, to write docs/tuning.md from earlier runs)")
    path, objective = objective_for(args.aircraft, args.objective)
    out = args.out / run_name(args.law, args.aircraft)
    out.mkdir(parents=True, exist_ok=True)
    with contextlib.ExitStack() as stack:
        sub = options.engine_from_args(stack, args)  # one cluster for the whole search
        try:
            result = tune(args.law, objective, out, sub, population=args.population, maxiter=args.maxiter,
                          seed=args.seed, log=print, progress=progress, warn=warn_cache)
            if not args.no_test:
                result["test"] = held_out_report(args.law, result["best"], objective, out, sub, progress=progress,
                                                 warn=warn_cache)
        except CellsNotFlownError as exc:
            raise ValueError(str(exc)) from None
        result["objective_file"] = str(path)
    write = write_tuning(result, objective, out, args.write)
    print(f"best {args.law} set ({len(result['best'])} parameters off their defaults) written to {write}; "
          f"every evaluation in {out / 'tune.json'}")
    if "test" in result:
        t, d = result["test"]["tuned"], result["test"]["defaults"]
        print(f"test ({', '.join(objective['test'].get('points') or ['all points'])}, seeds "
              f"{objective['test']['seeds']}): cost {t['cost']:.4f} against the defaults' "
              f"{d['cost']:.4f}; runs lost {t['lost']} against {d['lost']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="tune a law's parameters in the validated region: CMA-ES from the defaults "
                                    "over campaign cells (Dask, cached), then a test on the held-out seeds")
    p.add_argument("--law", choices=CONTROLLERS, help="the law to tune")
    p.add_argument("--aircraft", choices=AIRFRAMES, default="delilah",
                   help="delilah: the paper's 42 models; T38: the JSBSim T-38 at the campaign's eight design points "
                        "(its campaign family; results in DIR/T38-LAW)")
    p.add_argument("--objective", type=Path, default=None, metavar="FILE",
                   help="the objective (JSON: families and weights, reversal weight, train and test sets; default "
                        "tools/objectives/default.json, for the T-38 tools/objectives/T38.json)")
    p.add_argument("--population", type=options.positive_int, default=12,
                   help="parameter sets a CMA-ES generation, the same for every law (default 12, at least 4)")
    p.add_argument("--maxiter", type=options.non_negative_int, default=9,
                   help="generations after the first (default 9: 120 sets)")
    p.add_argument("--seed", type=options.non_negative_int, default=0, help="the search's seed")
    p.add_argument("--out", type=Path, default=Path("out/tune"), metavar="DIR",
                   help="cache and results, in DIR/LAW or DIR/AIRCRAFT-LAW (default out/tune)")
    p.add_argument("--write", type=options.output_file, default=None, metavar="FILE",
                   help="the tuned parameter file (default DIR/LAW/tuned-LAW.parm)")
    p.add_argument("--no-test", action="store_true", help="skip the test on all points and the test seeds")
    p.add_argument("--doc", action="store_true",
                   help="instead of tuning, write docs/tuning.md from every run in DIR: each law's Pareto front "
                        "flown on the test seeds, and the campaign's verdict")
    p.add_argument("--campaign", type=Path, default=Path("out/campaign"), metavar="DIR",
                   help="--doc: the campaign of the tuned sets to count the verdict from (default out/campaign)")
    options.add_engine_arguments(p)
    p.set_defaults(func=cmd_tune)
