"""Core speed benchmark: Monte Carlo wall time and scalar controller step latency.

    python bench/bench_core.py [--repeat N] [--json FILE]

Measures
  (a) wall time of ``run_closed_loop(point a, runs=R)`` for R = 1, 100, 1000 (the 10 s
      paper scenario: 640 frames at 64 Hz, 8 servo/plant substeps per frame); one
      warm-up call, then N timed repeats; median and min reported;
  (b) one scalar ``Hybrid().step(inputs, dt_s)`` on floats: median and p99 over
      >= 100k calls, each timed with ``time.perf_counter_ns``; the inputs are the
      ``ControlInputs`` and dt a float pitch loop actually passed while
      flying the paper scenario at point a (several noise seeds), so the law takes
      every branch it takes in flight. A batch mean (total / calls, no per-call timer)
      and the timer's own overhead are reported alongside;
  (c) one ``PitchLoop.step`` on float ``SensorFrame``s (air data + schedule +
      differentiator + controller), recorded from the same flights: median over all
      frames and over the engaged frames only;
  (d) without rate sensors: the controller step of that mode, i.e. what replaces
      the two rate sensors plus the law, ``DifferentiatorRate.step`` (q from theta) +
      the command differentiator's step (dtheta_c/dt from theta_c) + ``Hybrid.step``,
      timed together per engaged frame on floats recorded from no-rate-sensor flights;
      and (c) again in that mode.

Targets: (a) runs=100 <= 2 s wall; (b) and (d) median <= 20 us.
This is a benchmark, not a test: nothing here asserts; the verdict is printed.
It does not change OPENBLAS_CORETYPE or any thread setting; it reports what it found.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time

import numpy as np

from autopilot.core.scenario import PAPER
from autopilot.laws.base import ControlInputs
from autopilot.laws.pitch import Hybrid
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.differentiator import RobustDifferentiator
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.rate_estimate import DifferentiatorRate
from autopilot.params import ParamTable
from autopilot.wire.frames import ActuatorCommand, SensorFrame
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.closed_loop import run_closed_loop

MC_TARGET_S = 2.0
STEP_TARGET_US = 20.0
MC_RUNS = (1, 100, 1000)
SCALAR_CALLS = 120_000
TRACE_SEEDS = (0, 1, 2, 3)
POINT = "a"


# --------------------------------------------------------------------------- environment

def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def environment() -> dict:
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = None
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    return {
        "nproc": affinity if affinity is not None else os.cpu_count(),
        "cpu_count": os.cpu_count(),
        "cpu_model": cpu_model(),
        "python": platform.python_version(),
        "implementation": platform.python_implementation(),
        "numpy": np.__version__,
        "OPENBLAS_CORETYPE": os.environ.get("OPENBLAS_CORETYPE"),
        "loadavg_at_start": load,
        "platform": platform.platform(),
    }


# --------------------------------------------------------------------------- (a) Monte Carlo

def bench_monte_carlo(point, runs: int, repeat: int) -> dict:
    run_closed_loop(point, runs=runs, seed=0)  # warm-up (imports, caches, first allocations)
    wall = []
    for _ in range(repeat):
        gc.collect()
        t0 = time.perf_counter()
        run_closed_loop(point, runs=runs, seed=0)
        wall.append(time.perf_counter() - t0)
    return {"runs": runs, "repeat": repeat, "median_s": statistics.median(wall), "min_s": min(wall),
            "max_s": max(wall), "all_s": wall}


# --------------------------------------------------------------------------- traces for (b), (c)

def record_flight(point, seed: int, rate_sensors: bool = True) -> tuple[list[tuple[SensorFrame, bool]], list[tuple]]:
    """Fly the paper scenario once with a float pitch loop; return its frames and controller inputs.

    Without rate sensors each input also carries what the estimators were given: the measured
    pitch, the previous servo command and the scheduled gains."""
    world = SimWorld(point, 1, "paper-mc", seed, 0.0, x0=np.broadcast_to(PAPER.initial_state(), (1, 5)))
    loop = PitchLoop(None, "hybrid", make_profile(PAPER.profile), rate_sensors)
    u_prev = 0.0
    frames: list[tuple[SensorFrame, bool]] = []
    inputs: list[tuple] = []
    n = PAPER.n_frames
    for k in range(n + 1):
        frame = world.sensor_frame()  # one run: Python floats, as the flight computer receives them
        engaged = PAPER.engaged(frame.time_s)
        command = loop.step(frame, engaged)
        frames.append((frame, engaged))
        s = loop.status
        if s.engaged:
            x = ControlInputs(s.theta_rad, s.q_rad_s, s.theta_c_rad, s.dtheta_c_used_rad_s, s.air, s.gains)
            inputs.append((x, s.dt_s) if rate_sensors else (x, s.dt_s, u_prev))
        u_prev = command.u_rad
        if k < n:
            world.advance(ActuatorCommand.from_controls(*command.to_controls()))
    return frames, inputs


def percentile(sorted_values: list[float], p: float) -> float:
    i = min(len(sorted_values) - 1, max(0, math.ceil(p / 100.0 * len(sorted_values)) - 1))
    return sorted_values[i]


def timer_overhead_ns(n: int = 200_000) -> float:
    clock = time.perf_counter_ns
    samples = []
    for _ in range(n):
        t0 = clock()
        samples.append(clock() - t0)
    return statistics.median(samples)


# --------------------------------------------------------------------------- (b) scalar controller step

def bench_controller_step(flights: list[list[tuple]], calls: int) -> dict:
    """Per-call latency of Hybrid.step over the recorded flights, cycled to ``calls`` calls."""
    for inputs in flights:
        for x, dt in inputs:
            values = (x.theta_rad, x.q_rad_s, x.theta_c_rad, x.dtheta_c_rad_s, x.gains.K1, x.gains.K2, dt)
            if not all(type(v) is float for v in values):
                raise TypeError(f"controller inputs must be Python floats, got {[type(v) for v in values]}")
    ctrl = Hybrid()
    step = ctrl.step
    clock = time.perf_counter_ns
    per_call: list[int] = []
    # warm-up: one flight untimed
    for x, dt in flights[0]:
        step(x, dt)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        done = 0
        while done < calls:
            for inputs in flights:
                ctrl.reset()  # every flight starts at engagement, as in the loop
                for x, dt in inputs:
                    t0 = clock()
                    step(x, dt)
                    per_call.append(clock() - t0)
                done += len(inputs)
                if done >= calls:
                    break
        # batch: the same calls, no per-call timer
        batch_calls = 0
        t0 = clock()
        while batch_calls < calls:
            for inputs in flights:
                ctrl.reset()
                for x, dt in inputs:
                    step(x, dt)
                batch_calls += len(inputs)
        batch_ns = clock() - t0
    finally:
        if gc_was_enabled:
            gc.enable()
    per_call.sort()
    us = [v / 1000.0 for v in per_call]
    return {"calls": len(us), "distinct_inputs": sum(len(f) for f in flights),
            "median_us": statistics.median(us), "p99_us": percentile(us, 99.0),
            "p999_us": percentile(us, 99.9), "max_us": us[-1], "min_us": us[0],
            "batch_calls": batch_calls, "batch_mean_us": batch_ns / batch_calls / 1000.0}


# --------------------------------------------------------------------------- (c) PitchLoop.step

def bench_estimated_step(flights: list[list[tuple]], calls: int) -> dict:
    """(d): q estimate + command-rate estimate + law per engaged frame, as the loop steps them."""
    params = ParamTable()
    rate, cmd, law = DifferentiatorRate(params), RobustDifferentiator(order=1), Hybrid(params)
    L_cmd = params["DIFF_CMD_L"]
    clock = time.perf_counter_ns
    per_call: list[int] = []

    def fly(inputs, timed: bool) -> None:
        rate.reset()
        cmd.reset()
        law.reset()
        for x, dt, u_prev in inputs:
            t0 = clock()
            q = rate.step(x.theta_rad, u_prev, x.gains, dt)
            dtheta_c = cmd.step(x.theta_c_rad, dt, L_cmd)[1]
            law.step(ControlInputs(x.theta_rad, q, x.theta_c_rad, dtheta_c, x.air, x.gains), dt)
            if timed:
                per_call.append(clock() - t0)

    fly(flights[0], False)  # warm-up
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        while len(per_call) < calls:
            for inputs in flights:
                fly(inputs, True)
    finally:
        if gc_was_enabled:
            gc.enable()
    us = sorted(v / 1000.0 for v in per_call)
    return {"calls": len(us), "median_us": statistics.median(us), "p99_us": percentile(us, 99.0),
            "max_us": us[-1]}


def bench_pitch_loop(flight_frames: list[list[tuple[SensorFrame, bool]]], min_calls: int,
                     rate_sensors: bool = True) -> dict:
    loop = PitchLoop(None, "hybrid", make_profile(PAPER.profile), rate_sensors)
    clock = time.perf_counter_ns
    all_ns: list[int] = []
    engaged_ns: list[int] = []
    for frame, engaged in flight_frames[0]:  # warm-up
        loop.step(frame, engaged)
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        while len(all_ns) < min_calls:
            for frames in flight_frames:
                loop.reset()
                loop.profile = make_profile(PAPER.profile)
                for frame, engaged in frames:
                    t0 = clock()
                    loop.step(frame, engaged)
                    dt = clock() - t0
                    all_ns.append(dt)
                    if engaged:
                        engaged_ns.append(dt)
    finally:
        if gc_was_enabled:
            gc.enable()
    all_us = sorted(v / 1000.0 for v in all_ns)
    eng_us = sorted(v / 1000.0 for v in engaged_ns)
    return {"calls": len(all_us), "median_us": statistics.median(all_us), "p99_us": percentile(all_us, 99.0),
            "engaged_calls": len(eng_us), "engaged_median_us": statistics.median(eng_us),
            "engaged_p99_us": percentile(eng_us, 99.0)}


# --------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5, help="timed repeats per Monte Carlo size (default 5)")
    ap.add_argument("--json", metavar="FILE", help="also write the results as JSON to FILE")
    ap.add_argument("--calls", type=int, default=SCALAR_CALLS,
                    help=f"scalar controller calls to time (default {SCALAR_CALLS}; at least 100000 for a steady "
                         "figure)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")

    env = environment()
    point = get_point(POINT)
    print(f"pitchloop core benchmark: point {POINT}, paper scenario {PAPER.duration_s:g} s, "
          f"{PAPER.n_frames} frames")
    print(f"  CPU {env['cpu_model']} x {env['nproc']} | Python {env['python']} | numpy {env['numpy']} | "
          f"OPENBLAS_CORETYPE={'unset' if env['OPENBLAS_CORETYPE'] is None else env['OPENBLAS_CORETYPE']} | "
          f"load {env['loadavg_at_start']}")
    sys.stdout.flush()

    mc = []
    for runs in MC_RUNS:
        r = bench_monte_carlo(point, runs, args.repeat)
        mc.append(r)
        print(f"  run_closed_loop runs={runs:<5d} median {r['median_s']:.3f} s  min {r['min_s']:.3f} s")
        sys.stdout.flush()

    traces = [record_flight(point, seed) for seed in TRACE_SEEDS]
    ctrl = bench_controller_step([inputs for _, inputs in traces], args.calls)
    loop = bench_pitch_loop([frames for frames, _ in traces], 20_000)
    traces_nr = [record_flight(point, seed, rate_sensors=False) for seed in TRACE_SEEDS]
    est = bench_estimated_step([inputs for _, inputs in traces_nr], args.calls // 2)
    loop_nr = bench_pitch_loop([frames for frames, _ in traces_nr], 20_000, rate_sensors=False)
    overhead = timer_overhead_ns()

    mc100 = next(r for r in mc if r["runs"] == 100)
    verdict_mc = "PASS" if mc100["median_s"] <= MC_TARGET_S else "FAIL"
    verdict_step = "PASS" if ctrl["median_us"] <= STEP_TARGET_US else "FAIL"
    verdict_est = "PASS" if est["median_us"] <= STEP_TARGET_US else "FAIL"

    print()
    print(f"{'measure':<46} {'median':>10} {'min/p99':>10} {'target':>10} {'':>5}")
    print("-" * 85)
    for r in mc:
        target = f"<= {MC_TARGET_S:g} s" if r["runs"] == 100 else ""
        mark = verdict_mc if r["runs"] == 100 else ""
        print(f"{'Monte Carlo runs=' + str(r['runs']) + ' wall [s] (min)':<46} {r['median_s']:>10.3f} "
              f"{r['min_s']:>10.3f} {target:>10} {mark:>5}")
    print(f"{'Hybrid.step scalar [us] (p99)':<46} {ctrl['median_us']:>10.2f} {ctrl['p99_us']:>10.2f} "
          f"{'<= ' + format(STEP_TARGET_US, 'g') + ' us':>10} {verdict_step:>5}")
    print(f"{'  batch mean, no per-call timer [us]':<46} {ctrl['batch_mean_us']:>10.2f}")
    print(f"{'PitchLoop.step float frame, all [us] (p99)':<46} {loop['median_us']:>10.2f} {loop['p99_us']:>10.2f}")
    print(f"{'PitchLoop.step float frame, engaged [us] (p99)':<46} {loop['engaged_median_us']:>10.2f} "
          f"{loop['engaged_p99_us']:>10.2f}")
    print(f"{'no rate sensors: estimators + Hybrid.step [us]':<46} {est['median_us']:>10.2f} {est['p99_us']:>10.2f} "
          f"{'<= ' + format(STEP_TARGET_US, 'g') + ' us':>10} {verdict_est:>5}")
    print(f"{'no rate sensors: PitchLoop.step, engaged [us]':<46} {loop_nr['engaged_median_us']:>10.2f} "
          f"{loop_nr['engaged_p99_us']:>10.2f}")
    print("-" * 85)
    print(f"scalar step: {ctrl['calls']} timed calls over {ctrl['distinct_inputs']} distinct recorded inputs "
          f"({len(TRACE_SEEDS)} flights); perf_counter_ns overhead {overhead:.0f} ns per call (included)")
    print(f"Monte Carlo: {args.repeat} timed repeats after one warm-up per size")

    result = {"environment": env, "point": POINT, "repeat": args.repeat,
              "targets": {"mc_runs100_wall_s": MC_TARGET_S, "controller_step_median_us": STEP_TARGET_US},
              "monte_carlo": mc, "controller_step": ctrl, "pitch_loop_step": loop,
              "no_rate_sensors_controller_step": est, "no_rate_sensors_pitch_loop_step": loop_nr,
              "timer_overhead_ns": overhead,
              "verdict": {"mc_runs100": verdict_mc, "controller_step": verdict_step,
                          "no_rate_sensors_controller_step": verdict_est}}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
