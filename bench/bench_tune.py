"""A tuning run's two timings on the default objective and budget: from an empty cache, then again with
the cache in place (targets: <= 30 min and <= 1 min for one law on Delilah, 2 cores).

Each invocation is a fresh ``pitchloop tune`` process (its LocalCluster included), timed by wall clock
from outside; the held-out test is part of the run. Run from the repository root (about 25 min a law):
    python -m bench.bench_tune --law hybrid [--out DIR] [--extra ARGS...]
The results (tuned set, every evaluation, the test) stay in DIR/LAW (default out/tune).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path


def timed_tune(law: str, out: Path, extra: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "tools.cli", "tune", "--law", law, "--out", str(out), *extra], check=True)
    return time.monotonic() - t0, json.loads((out / law / "tune.json").read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--law", required=True, help="the law to tune (pitchloop tune --law)")
    p.add_argument("--out", type=Path, default=Path("out/tune"), help="tune directory (default out/tune)")
    p.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="further `pitchloop tune` arguments")
    args = p.parse_args(argv)
    shutil.rmtree(args.out / args.law / "cache", ignore_errors=True)
    cold_s, cold = timed_tune(args.law, args.out, args.extra)
    warm_s, warm = timed_tune(args.law, args.out, args.extra)
    if warm["best"] != cold["best"]:
        raise SystemExit(f"the cached rerun chose another set: {warm['best']} against {cold['best']}")
    print(f"cpus {os.cpu_count()}; {args.law}: {cold['evaluations']} sets, {cold['flown_cells']} cells flown; "
          f"best training cost {cold['best_cost']:.4f}")
    print(f"| {args.law} | empty cache | {cold_s:.0f} s ({cold_s / 60:.1f} min) | {cold['flown_cells']} cells flown |")
    print(f"| {args.law} | cache in place | {warm_s:.1f} s | {warm['flown_cells']} cells flown |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
