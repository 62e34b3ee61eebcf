"""Benchmark of ``pitchloop report`` on long logs: peak memory and time against a bare pymavlink read.

Two pitchloop tlogs made by ``bench/bench_replay.py``'s generator (the two processes' own
senders, real pymavlink encoding, 64 Hz, 7 records a frame): one hour and five minutes. For
each, in fresh child processes, alternated and repeated (median of ``--repeat``):

- ``report``: the command, ``python -m tools.cli report TLOG --plot FILE --json FILE`` as its own
  process (``pitchloop report``: the front door imported, the figure drawn and saved), its peak RSS
  from ``wait4``;
- ``bare``: ``mavutil.mavlink_connection(path)`` and a ``recv_match()`` loop to the end, the
  issue's "bare pymavlink read", what pymavlink's documentation shows for reading a log (for a
  ``.tlog`` it returns ``mavmmaplog``, which indexes the file on open);
- ``mavlogfile``: ``mavutil.mavlogfile(path)`` and the same loop, pymavlink's streaming tlog
  reader, for reference.

Each child reports its peak RSS (``ru_maxrss``); the parent times the whole child process, start-up
and imports included, and the child its own work. ``pitchloop --version`` (the front door's imports)
gives the memory baseline.

    python bench/bench_report.py [--repeat 3] [--regenerate] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_replay import DEFAULT_TLOG, SHORT_TLOG, ensure_tlog  # noqa: E402

LOGS = (("1h", DEFAULT_TLOG, 1.0), ("5min", SHORT_TLOG, 5 / 60))
KINDS = ("report", "bare", "mavlogfile")
RSS_LIMIT_MIB = 150.0
RSS_GROWTH_LIMIT = 1.2
TIME_RATIO_LIMIT = 2.0


def child(kind: str, path: str) -> dict:
    out: dict = {"kind": kind}
    t0 = time.perf_counter()
    if kind in ("bare", "mavlogfile"):
        from pymavlink import mavutil

        out["import_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        log = mavutil.mavlink_connection(path) if kind == "bare" else mavutil.mavlogfile(path)
        n = 0
        while log.recv_match() is not None:
            n += 1
        out.update(records=n, reader=type(log).__name__)
    else:
        raise SystemExit(f"unknown child {kind!r}")
    out["work_s"] = time.perf_counter() - t0
    out["rss_peak_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def run_command(args: list[str]) -> tuple[float, float]:
    """``pitchloop ARGS`` as its own process (``python -m tools.cli``): wall time [s] and peak RSS [MiB]."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", *args], stdout=subprocess.DEVNULL, cwd=ROOT)
    _, status, usage = os.wait4(proc.pid, 0)
    seconds = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"pitchloop {' '.join(args)} exited {os.waitstatus_to_exitcode(status)}")
    return seconds, usage.ru_maxrss / 1024.0


def run_report(path: Path) -> dict:
    """``pitchloop report TLOG --plot FILE --json FILE``: wall time, peak RSS and what it read."""
    with tempfile.TemporaryDirectory() as tmp:
        seconds, rss = run_command(["report", str(path), "--plot", str(Path(tmp) / "report.png"),
                                    "--json", str(Path(tmp) / "report.json")])
        rep = json.loads((Path(tmp) / "report.json").read_text())
    return {"kind": "report", "process_s": seconds, "work_s": math.nan, "rss_peak_mib": rss,
            "samples": rep["samples"], "records": rep["log"]["records"], "engaged": rep["engaged_segments"]}


def run_child(kind: str, path: Path) -> dict:
    if kind == "report":
        return run_report(path)
    if kind == "baseline":  # the front door's imports: what every command starts from
        seconds, rss = run_command(["--version"])
        return {"kind": kind, "process_s": seconds, "rss_peak_mib": rss}
    t0 = time.perf_counter()
    res = subprocess.run([sys.executable, __file__, "--child", kind, "--tlog", str(path)], capture_output=True,
                         text=True, check=True, cwd=ROOT)
    out = json.loads(res.stdout.strip().splitlines()[-1])
    out["process_s"] = time.perf_counter() - t0
    return out


def _median(runs: list[dict], key: str) -> float:
    return statistics.median(r[key] for r in runs)


def measure(path: Path, repeat: int) -> dict:
    runs: dict[str, list[dict]] = {k: [] for k in KINDS}
    for _ in range(repeat):
        for kind in KINDS:  # alternated: a slow spell of the machine falls on all three
            runs[kind].append(run_child(kind, path))
    out = {"bytes": path.stat().st_size, "runs": runs}
    for kind in KINDS:
        out[kind] = {key: _median(runs[kind], key) for key in ("process_s", "work_s", "rss_peak_mib")}
    out["time_report_over_bare"] = out["report"]["process_s"] / out["bare"]["process_s"]
    out["time_report_over_mavlogfile"] = out["report"]["process_s"] / out["mavlogfile"]["process_s"]
    return out


def _verdict(ok: bool) -> str:
    return "pass" if ok else "FAIL"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--regenerate", action="store_true")
    ap.add_argument("--json", type=Path)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--tlog", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.child, str(args.tlog))))
        return 0
    for _, path, hours in LOGS:
        info = ensure_tlog(path, hours, args.regenerate)
        if info:
            print(f"generated {info['frames']} frames, {info['bytes'] / 2**20:.1f} MiB in {info['generate_s']:.1f} s: "
                  f"{path}")
    report: dict = {"machine": {"python": platform.python_version(), "nproc": os.cpu_count(),
                                "load_before": os.getloadavg(), "platform": platform.platform()}}
    report["baseline"] = run_child("baseline", LOGS[0][1])
    for name, path, _ in LOGS:
        report[name] = measure(path, max(1, args.repeat))
    report["machine"]["load_after"] = os.getloadavg()
    base = report["baseline"]["rss_peak_mib"]
    print(f"pitchloop --version (the front door's imports): peak RSS {base:.0f} MiB")
    for name, _, _ in LOGS:
        r = report[name]
        print(f"{name} ({r['bytes'] / 2**20:.1f} MiB, {r['runs']['report'][0]['records']} records): "
              f"report {r['report']['process_s']:.1f} s, "
              f"peak RSS {r['report']['rss_peak_mib']:.0f} MiB; bare read {r['bare']['process_s']:.1f} s "
              f"(RSS {r['bare']['rss_peak_mib']:.0f} MiB); mavlogfile {r['mavlogfile']['process_s']:.1f} s; "
              f"report / bare {r['time_report_over_bare']:.2f}, / mavlogfile {r['time_report_over_mavlogfile']:.2f}")
    rss_1h, rss_5 = report["1h"]["report"]["rss_peak_mib"], report["5min"]["report"]["rss_peak_mib"]
    growth = rss_1h / rss_5
    ratio = report["1h"]["time_report_over_bare"]
    report["verdicts"] = {"rss_1h_mib": rss_1h, "rss_1h_over_5min": growth, "time_1h_report_over_bare": ratio,
                          "rss_ok": rss_1h <= RSS_LIMIT_MIB, "growth_ok": growth <= RSS_GROWTH_LIMIT,
                          "time_ok": ratio <= TIME_RATIO_LIMIT}
    v = report["verdicts"]
    print(f"peak RSS one hour {rss_1h:.0f} MiB <= {RSS_LIMIT_MIB:g}: {_verdict(v['rss_ok'])}; "
          f"rss_1h / rss_5min {growth:.3f} <= {RSS_GROWTH_LIMIT:g}: {_verdict(v['growth_ok'])}; "
          f"time_report / time_bare (one hour) {ratio:.2f} <= {TIME_RATIO_LIMIT:g}: {_verdict(v['time_ok'])}")
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")
    return 0 if v["rss_ok"] and v["growth_ok"] and v["time_ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
