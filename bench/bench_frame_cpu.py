"""CPU a lockstep frame costs both ends together, measured in one process.

The bridge and the flight computer run in this one thread over real loopback UDP, one frame
each in turn, so ``process_time`` over N frames is the CPU of a frame without the scheduling
noise of two processes on a shared machine. Compare two versions of the code back to back:

    python -m bench.bench_frame_cpu [--frames 3000] [--plant jsbsim]     # from the repository root
"""

from __future__ import annotations

import argparse
import time

from autopilot.core.scenario import Scenario
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.scheduler import load_schedule
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from sim_bridge.bridge import Bridge
from sim_bridge.plant_choice import PLANTS, plant_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port
from tools.schedule_choice import schedule_for


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--plant", choices=PLANTS, default="delilah", help="as pitchloop sim's (default delilah)")
    parser.add_argument("--point", help="Delilah point (default a)")
    parser.add_argument("--aircraft", type=str.upper, help="JSBSim aircraft (default T38)")
    parser.add_argument("--altitude-ft", type=float, help="JSBSim trim altitude (default 15000)")
    parser.add_argument("--mach", type=float, help="JSBSim trim Mach (default 0.6)")
    parser.add_argument("--schedule", help="gain schedule file or name (default: the plant's own)")
    args = parser.parse_args()
    point = plant_point(args.plant, args.point, args.aircraft, args.altitude_ft, args.mach)
    n, schedule = args.frames, load_schedule(schedule_for(args.schedule, args.plant, args.aircraft))
    port = free_udp_port()
    sim = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID, peers={AUTOPILOT_SYSTEM_ID})
    ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    scenario = Scenario(duration_s=(n + 200) / 64.0)
    params = ParamTable()
    fc = FlightComputer(ap, PitchLoop(params, "hybrid", make_profile(scenario.profile), schedule=schedule),
                        scenario, params, log=lambda text: None)
    world = SimWorld(point, 1, "paper-mc", 0, x0=scenario.initial_state()[None, :], keep_log=False)
    bridge = Bridge(sim, world, scenario, log=lambda text: None)
    fc.poll(0.0)
    bridge.wait_for_autopilot(5.0)

    def frames(count: int) -> None:
        for _ in range(count):
            frame = bridge._send_frame()
            fc.poll(0.0)
            sim.wait(0.01)
            bridge._take_commands(frame.time_boot_ms)
            world.advance(bridge._latest.command)

    frames(100)
    c0 = time.process_time()
    frames(n)
    cpu_us = 1e6 * (time.process_time() - c0) / n
    print(f"{point.id}, {n} lockstep frames: {cpu_us:.1f} us CPU a frame, both ends "
          f"(at most {1e6 / 64 / cpu_us:.1f} x real time on one core)")
    sim.close()
    ap.close()


if __name__ == "__main__":
    main()
