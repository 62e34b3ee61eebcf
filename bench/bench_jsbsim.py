"""Benchmark of the JSBSim plant: in-process flight speed and the two-process demo over UDP.

- in process: ``run_closed_loop`` of the 10 s paper scenario on the T-38 trimmed at
  15,000 ft, Mach 0.6 (one run), wall time and x real time;
- over UDP: ``pitchloop demo --plant jsbsim --aircraft T38`` (lockstep, unpaced; both
  processes real, with the demo's ``--truth``, tlogs and true-state CSV), x real time of the
  loop as the simulator logs it ("N frames in S s (X x real time)" in ``sim.log``), and
  whether its true state equals the in-process run bit for bit;
- the same two figures for Delilah's point a, flown alternately, so that a run on a
  shared machine says how far the JSBSim plant is from the linear one on the same day.

Run from the repository root (a T-38 schedule must ship, or give one with --schedule):

    python -m bench.bench_jsbsim [--repeat 5] [--schedule T38] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.core.scenario import PAPER
from autopilot.loop.scheduler import PAPER_SCHEDULE, load_schedule
from autopilot.params import ParamTable, schedule_specs
from bench.provenance import git_rev
from sim_bridge.bridge import read_true_log
from sim_bridge.envelope import get_point
from sim_bridge.jsbsim_plant import JsbsimPoint
from sim_bridge.plant_choice import PlantPoint
from tools.closed_loop import RunResult, run_closed_loop
from tools.demo import run_demo
from tools.flight_setup import FlightSetup
from tools.schedule_choice import aircraft_schedule

_LOOP = re.compile(r"sim: (\d+) frames in ([0-9.]+) s \(([0-9.]+) x real time\)")


def in_process(point: PlantPoint, schedule: str) -> tuple[float, RunResult]:
    """One in-process flight with the schedule's gains and airframe parameters, as the demo's
    autopilot takes them from the same ``--schedule``."""
    gains, params = load_schedule(schedule), ParamTable(specs=schedule_specs(schedule))
    t0 = time.perf_counter()
    result = run_closed_loop(point, seed=0, schedule=gains, params=params)
    return time.perf_counter() - t0, result


def over_udp(point: PlantPoint, schedule_arg: str, reference: RunResult, out: Path) -> dict:
    """One demo flight: the loop's x real time from sim.log and the bit-for-bit verdict."""
    t0 = time.perf_counter()
    run_demo(out, FlightSetup(point, schedule_name=schedule_arg))
    wall = time.perf_counter() - t0
    match = _LOOP.search((out / "sim.log").read_text())
    if match is None:
        raise RuntimeError(f"no loop figure in {out / 'sim.log'}")
    log = read_true_log(out / "true_state.csv")
    x = np.stack([log[c] for c in ("x1_ft_s", "x2_ft_s", "x3_ft", "x4_rad", "x5_rad_s")], axis=1)
    identical = bool(np.array_equal(log["theta_rad"], reference.theta_rad[0])
                     and np.array_equal(log["q_rad_s"], reference.q_rad_s[0])
                     and np.array_equal(log["v_rad"], reference.v_rad[0]) and np.array_equal(x, reference.x[0]))
    return {"x_real_time": float(match.group(3)), "loop_s": float(match.group(2)), "demo_wall_s": wall,
            "bit_identical": identical}


def cpu_jiffies() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from /proc/stat (None elsewhere): how much of the
    machine its hypervisor gave to others while the benchmark ran."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _median(values: list[float]) -> float:
    return float(np.median(values))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeat", type=int, default=5, help="flights of each kind (median reported)")
    ap.add_argument("--schedule", help="the T-38's schedule (default: the shipped T38)")
    ap.add_argument("--no-delilah", action="store_true", help="skip the Delilah reference flights")
    ap.add_argument("--json", help="write the figures here")
    args = ap.parse_args()
    schedule_arg = args.schedule or aircraft_schedule("T38")
    cases = {"jsbsim": (JsbsimPoint("T38", 15000.0, 0.6), schedule_arg)}
    if not args.no_delilah:
        cases["delilah"] = (get_point("a"), PAPER_SCHEDULE.name)
    out: dict = {"machine": {"nproc": os.cpu_count(), "python": platform.python_version(),
                             "load_average_1min_start": os.getloadavg()[0]},
                 "code": git_rev(), "scenario_s": PAPER.duration_s, "schedule": schedule_arg}
    figures: dict[str, dict[str, list]] = {k: {"in_process_s": [], "udp": []} for k in cases}
    references = {}
    jiffies0 = cpu_jiffies()
    with tempfile.TemporaryDirectory() as tmp:
        for point, schedule in cases.values():
            in_process(point, schedule)  # warm-up (imports, JSBSim's model files)
        for i in range(args.repeat):
            for name, (point, schedule) in cases.items():
                wall, result = in_process(point, schedule)
                figures[name]["in_process_s"].append(wall)
                references.setdefault(name, result)
                figures[name]["udp"].append(over_udp(point, schedule, references[name], Path(tmp) / f"{name}{i}"))
    out["machine"]["load_average_1min_end"] = os.getloadavg()[0]
    jiffies1 = cpu_jiffies()
    if jiffies0 is not None and jiffies1 is not None and jiffies1[1] > jiffies0[1]:
        out["machine"]["cpu_steal_percent"] = 100.0 * (jiffies1[0] - jiffies0[0]) / (jiffies1[1] - jiffies0[1])
    for name, f in figures.items():
        udp = f["udp"]
        rec = out[name] = {
            "point": cases[name][0].id,
            "in_process_wall_s_median": _median(f["in_process_s"]),
            "in_process_x_real_time_median": PAPER.duration_s / _median(f["in_process_s"]),
            "in_process_wall_s_all": f["in_process_s"],
            "udp_x_real_time_median": _median([u["x_real_time"] for u in udp]),
            "udp_x_real_time_all": [u["x_real_time"] for u in udp],
            "udp_demo_wall_s_median": _median([u["demo_wall_s"] for u in udp]),
            "udp_bit_identical": all(u["bit_identical"] for u in udp),
        }
        print(f"{name} {rec['point']}: in process {rec['in_process_wall_s_median']:.3f} s "
              f"({rec['in_process_x_real_time_median']:.1f} x real time); demo over UDP, lockstep unpaced: "
              f"{rec['udp_x_real_time_median']:.1f} x real time (runs: "
              f"{', '.join(f'{x:.1f}' for x in rec['udp_x_real_time_all'])}), demo wall "
              f"{rec['udp_demo_wall_s_median']:.2f} s with start-up; bit for bit with in process: "
              f"{'yes' if rec['udp_bit_identical'] else 'NO'}")
    m = out["machine"]
    steal = f", CPU steal {m['cpu_steal_percent']:.1f} %" if "cpu_steal_percent" in m else ""
    print(f"load average {m['load_average_1min_start']:.2f} at start, {m['load_average_1min_end']:.2f} at end "
          f"({m['nproc']} cores){steal}")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0 if all(out[name]["udp_bit_identical"] for name in cases) else 1


if __name__ == "__main__":
    sys.exit(main())
