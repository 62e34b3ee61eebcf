"""Benchmark of the MAVLink loop: lockstep speed and real-time latency and jitter.

The autopilot runs as its own OS process (`pitchloop autopilot`); the bridge runs in this
process so it can time every frame. Loopback UDP.

    python bench/bench_loop.py [--lockstep-runs 3] [--realtime-s 20] [--cpu] [--truth] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import time

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.wire.link import Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from sim_bridge.bridge import Bridge
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port


def fly(duration_s: float, realtime: bool, cpu: dict | None = None, truth: bool = False,
        log=print) -> tuple[float, Bridge]:
    port = free_udp_port()
    ap = subprocess.Popen([sys.executable, "-m", "tools.cli", "autopilot", "--sim", f"udpout:127.0.0.1:{port}"],
                          stderr=subprocess.DEVNULL)
    link = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    scenario = Scenario(duration_s=duration_s)
    world = SimWorld(get_point("a"), 1, "paper-mc", 0, x0=scenario.initial_state()[None, :], keep_log=False)
    bridge = Bridge(link, world, scenario, realtime=realtime, send_truth=truth, keep_timing=True, log=log)
    try:
        bridge.wait_for_autopilot(30.0)
        t0, c0 = time.perf_counter(), time.process_time()
        bridge.run()
        wall = time.perf_counter() - t0
        if cpu is not None:
            cpu["bridge_s"] = time.process_time() - c0
    finally:
        ap.send_signal(signal.SIGINT)
        _, _, usage = os.wait4(ap.pid, 0)
        link.close()
    if cpu is not None:
        cpu["autopilot_s"] = usage.ru_utime + usage.ru_stime
    return wall, bridge


def cpu_split(short_s: float = 2.0, long_s: float = 32.0) -> dict[str, float]:
    """CPU per lockstep frame of each process: a long flight minus a short one (start-up cancels)."""
    a: dict = {}
    b: dict = {}
    wall_a, _ = fly(short_s, False, a)
    wall_b, _ = fly(long_s, False, b)
    frames = (long_s - short_s) * 64
    return {"wall_us": (wall_b - wall_a) / frames * 1e6,
            "bridge_cpu_us": (b["bridge_s"] - a["bridge_s"]) / frames * 1e6,
            "autopilot_cpu_us": (b["autopilot_s"] - a["autopilot_s"]) / frames * 1e6}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lockstep-runs", type=int, default=3)
    ap.add_argument("--lockstep-s", type=float, default=10.0, help="simulated seconds per lockstep run")
    ap.add_argument("--realtime-s", type=float, default=20.0)
    ap.add_argument("--json", help="write the figures here")
    ap.add_argument("--cpu", action="store_true", help="also split the lockstep frame time into each process's CPU")
    ap.add_argument("--truth", action="store_true",
                    help="lockstep also with SIM_STATE + ACTUATOR_OUTPUT_STATUS each frame (as the demo flies)")
    args = ap.parse_args()
    out: dict = {"machine": {"nproc": os.cpu_count(), "python": platform.python_version(),
                             "numpy": np.__version__}}
    factors = []
    for _ in range(args.lockstep_runs):
        wall, bridge = fly(args.lockstep_s, realtime=False)
        factors.append(args.lockstep_s / wall)
        rtt = np.array(bridge.stats.latency_s) * 1e6
    out["lockstep"] = {"simulated_s": args.lockstep_s, "x_real_time_median": float(np.median(factors)),
                       "x_real_time_all": factors, "round_trip_us_p50": float(np.percentile(rtt, 50)),
                       "round_trip_us_p99": float(np.percentile(rtt, 99))}
    print(f"lockstep unpaced: {np.median(factors):.1f} x real time (runs: {', '.join(f'{f:.1f}' for f in factors)}); "
          f"sensor->command round trip p50 {np.percentile(rtt, 50):.0f} us, p99 {np.percentile(rtt, 99):.0f} us")
    if args.truth:
        truth = [args.lockstep_s / fly(args.lockstep_s, realtime=False, truth=True)[0]
                 for _ in range(args.lockstep_runs)]
        out["lockstep_truth"] = {"x_real_time_median": float(np.median(truth)), "x_real_time_all": truth}
        print(f"lockstep unpaced with --truth: {np.median(truth):.1f} x real time "
              f"(runs: {', '.join(f'{f:.1f}' for f in truth)})")
    _, bridge = fly(args.realtime_s, realtime=True)
    lat = np.array(bridge.stats.latency_s) * 1e3
    period = np.diff(bridge.stats.answer_times_s) * 1e3
    jitter = np.abs(period - 1000.0 / 64.0)
    out["realtime"] = {"seconds": args.realtime_s, "frames": len(lat),
                       "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p99": float(np.percentile(lat, 99)),
                       "latency_ms_max": float(lat.max()), "period_jitter_ms_p99": float(np.percentile(jitter, 99)),
                       "stale_commands": bridge.stats.stale_commands}
    r = out["realtime"]
    print(f"real time 64 Hz, {r['frames']} frames: latency p50 {r['latency_ms_p50']:.3f} ms, "
          f"p99 {r['latency_ms_p99']:.3f} ms, max {r['latency_ms_max']:.3f} ms; "
          f"output period jitter p99 {r['period_jitter_ms_p99']:.3f} ms; stale commands {r['stale_commands']}")
    if args.cpu:
        out["cpu_per_frame"] = c = cpu_split()
        print(f"lockstep per frame: wall {c['wall_us']:.0f} us, bridge CPU {c['bridge_cpu_us']:.0f} us, "
              f"autopilot CPU {c['autopilot_cpu_us']:.0f} us")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
