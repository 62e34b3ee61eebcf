"""The robustness campaign's two timings: the full default grid from an empty cache, then again
with the cache in place (targets: <= 30 min and <= 1 min on the 2-core machine).

Each invocation is a fresh ``pitchloop campaign`` process (its LocalCluster included), timed by
wall clock from outside. Run from the repository root (about 20 min):
    python -m bench.bench_campaign [--out DIR] [--extra ARGS...]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def timed_campaign(out: Path, extra: list[str]) -> tuple[float, dict]:
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "tools.cli", "campaign", "--out", str(out), *extra], check=True)
    return time.monotonic() - t0, json.loads((out / "results.json").read_text())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=None, help="campaign directory (default: a temporary one, removed)")
    p.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="further `pitchloop campaign` arguments")
    args = p.parse_args(argv)
    out = args.out or Path(tempfile.mkdtemp(prefix="pitchloop-campaign-"))
    try:
        if args.out is not None and (out / "cache").exists():
            shutil.rmtree(out / "cache")
        cold_s, cold = timed_campaign(out, args.extra)
        warm_s, warm = timed_campaign(out, args.extra)
    finally:
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)
    print(f"cpus {os.cpu_count()}; {cold['cells']} rows, {cold['flown']} distinct cells flown, {cold['failed']} failed")
    print(f"| empty cache | {cold_s:.0f} s ({cold_s / 60:.1f} min) | {cold['flown']} cells flown |")
    print(f"| cache in place | {warm_s:.1f} s | {warm['flown']} cells flown |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
