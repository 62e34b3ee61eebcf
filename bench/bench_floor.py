"""The lockstep frame as a ratio to the floor pymavlink sets, all measured in one run.

Alternated, ``--repeat`` times, on this machine in this run:

- **floor**: bare pymavlink, one thread, two sockets on loopback: ATTITUDE + SCALED_PRESSURE one
  way in one datagram, HIL_ACTUATOR_CONTROLS back, the sim link's dialect and MAVLink 2, each
  message built, packed (``pack``) and parsed (``parse_buffer``, one call a datagram); the
  verdict's floor. A second floor adds the sim link's display-rate messages at their rates
  (HEARTBEAT, VFR_HUD, SERVO_OUTPUT_RAW both ways), so that it carries every message the frame does;
- **frame**: pitchloop's lockstep frame, both ends in this one thread over loopback UDP (the
  bridge with its world and the flight computer with its pitch loop, as ``pitchloop sim`` and
  ``pitchloop autopilot`` run them), for Delilah's point a and for the T-38 on JSBSim;
- **JSBSim hot loop**: the eight ``FGFDMExec.run`` calls of a frame with the elevator set
  before each, back to back, nothing else: JSBSim's own cost of a frame;
- **two processes**: the lockstep loop with the autopilot as its own process
  (``pitchloop autopilot``), wall time a frame (a long flight minus a short one).

The one-thread figures are CPU time (``process_time``) a frame, so the other process of a shared
machine costs them little; the two-process figure is wall time. Ratios are to the floor of
the same repeat; the verdicts use the median of the repeats.

    python -m bench.bench_floor [--repeat 3] [--frames 3000] [--json FILE]     # from the repository root
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import socket
import sys
import time
from collections.abc import Callable

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.scheduler import load_schedule
from autopilot.params import ParamTable, schedule_specs
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.wire.dialect import MAVLINK
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, Link
from autopilot.wire.sim_link import (
    SIM_COMPONENT_ID,
    SIM_HEARTBEAT_RATE_HZ,
    SIM_HUD_RATE_HZ,
    SIM_SERVO_RAW_RATE_HZ,
    SIM_SYSTEM_ID,
    SensorTimeRate,
)
from bench.provenance import git_rev
from sim_bridge.bridge import Bridge
from sim_bridge.jsbsim_plant import Airframe
from sim_bridge.plant_choice import plant_point
from sim_bridge.servo import SERVO_RATE_HZ
from sim_bridge.world import SUBSTEPS, SimWorld
from tools.demo import free_udp_port
from tools.schedule_choice import schedule_for

FRAME_GOAL = 2.0
"""The one-thread Delilah frame's goal, as a multiple of the floor."""
T38_GOAL = 1.3
"""The T-38 frame's goal, as a multiple of Delilah's frame plus JSBSim's hot loop."""


def interleaved_cpu_us(steps: dict[str, Callable[[], None]], frames: int, chunk: int = 250) -> dict[str, float]:
    """CPU time a call of each step [us], the mean over ``frames`` calls, taken in alternating chunks
    of ``chunk`` calls: a shared machine whose speed drifts within a run (other work, a VM's steal)
    slows every step alike, so their ratios hold better than figures measured one after another."""
    for step in steps.values():  # warm-up
        for _ in range(chunk):
            step()
    total = dict.fromkeys(steps, 0.0)
    clock = time.process_time
    for _ in range(max(1, frames // chunk)):
        for name, step in steps.items():
            c0 = clock()
            for _ in range(chunk):
                step()
            total[name] += clock() - c0
    return {name: 1e6 * t / (max(1, frames // chunk) * chunk) for name, t in total.items()}


class Floor:
    """Bare pymavlink ping-pong of the sim link's per-frame messages, one thread.

    ``display``: also its display-rate messages at their rates, as the sim link sends them (the
    simulator's HEARTBEAT 1 Hz, VFR_HUD 4 Hz, SERVO_OUTPUT_RAW 10 Hz each way), so that the
    floor carries every message the frame does."""

    def __init__(self, display: bool = False) -> None:
        self.sim_sock, self.ap_sock = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        for s in (self.sim_sock, self.ap_sock):
            s.bind(("127.0.0.1", 0))
        self.sim_addr, self.ap_addr = self.sim_sock.getsockname(), self.ap_sock.getsockname()
        self.sim = MAVLINK.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)
        self.ap = MAVLINK.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
        self.sim.robust_parsing = self.ap.robust_parsing = True
        self.display = display
        self.rates = {name: SensorTimeRate(hz) for name, hz in (
            ("heartbeat", SIM_HEARTBEAT_RATE_HZ), ("hud", SIM_HUD_RATE_HZ), ("servo", SIM_SERVO_RAW_RATE_HZ),
            ("ap_servo", SIM_SERVO_RAW_RATE_HZ))}
        self.k = 0

    def step(self) -> None:
        self.k += 1
        ms = self.k * 1000 // 64
        sim, ap = self.sim, self.ap
        msgs = []
        if self.display:
            if self.rates["heartbeat"].due(ms):
                msgs.append(MAVLINK.MAVLink_heartbeat_message(0, 8, 32, 1, 4, 3))
            if self.rates["servo"].due(ms):
                msgs.append(MAVLINK.MAVLink_servo_output_raw_message(ms * 1000, 0, *([1500] * 8)))
        msgs.append(MAVLINK.MAVLink_scaled_pressure_message(ms, 800.0 + 1e-3 * (self.k % 100), 50.0, 1500, 0))
        if self.display and self.rates["hud"].due(ms):
            msgs.append(MAVLINK.MAVLink_vfr_hud_message(200.0, 200.0, 0, 0, 3000.0, 0.1))
        msgs.append(MAVLINK.MAVLink_attitude_message(ms, 0.0, 0.01, 0.0, 0.0, 0.001, 0.0))
        self.sim_sock.sendto(b"".join(m.pack(sim) for m in msgs), self.ap_addr)
        attitude = ap.parse_buffer(self.ap_sock.recvfrom(65535)[0])[-1]
        controls = [0.0] * 16
        controls[1] = attitude.pitch
        answer = [MAVLINK.MAVLink_hil_actuator_controls_message(attitude.time_boot_ms * 1000, controls, 0, 1)]
        if self.display and self.rates["ap_servo"].due(ms):
            answer.append(MAVLINK.MAVLink_servo_output_raw_message(ms * 1000, 0, *([1500] * 8)))
        self.ap_sock.sendto(b"".join(m.pack(ap) for m in answer), self.sim_addr)
        sim.parse_buffer(self.sim_sock.recvfrom(65535)[0])

    def close(self) -> None:
        self.sim_sock.close()
        self.ap_sock.close()


class OneThreadLoop:
    """The bridge and the flight computer in one thread over loopback UDP, a lockstep frame a step."""

    def __init__(self, plant: str = "delilah", frames: int = 3000, point: str | None = None,
                 aircraft: str | None = None, altitude_ft: float | None = None, mach: float | None = None,
                 schedule: str | None = None) -> None:
        self.point = plant_point(plant, point, aircraft, altitude_ft, mach)
        schedule_name = schedule_for(schedule, plant, aircraft)
        port = free_udp_port()
        self.sim = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID, peers={AUTOPILOT_SYSTEM_ID})
        self.ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
        scenario = Scenario(duration_s=(frames + 1000) / 64.0)
        params = ParamTable(specs=schedule_specs(schedule_name))
        loop = PitchLoop(params, "hybrid", make_profile(scenario.profile), schedule=load_schedule(schedule_name))
        self.fc = FlightComputer(self.ap, loop, scenario, params, log=lambda text: None)
        self.world = SimWorld(self.point, 1, "paper-mc", 0, x0=scenario.initial_state()[None, :], keep_log=False)
        self.bridge = Bridge(self.sim, self.world, scenario, log=lambda text: None)
        self.fc.poll(0.0)
        self.bridge.wait_for_autopilot(5.0)

    def step(self) -> None:
        bridge = self.bridge
        frame = bridge._send_frame()
        self.fc.poll(0.0)
        self.world.advance(bridge._await_answer(frame).command)  # as Bridge.run's lockstep frame

    def close(self) -> None:
        self.sim.close()
        self.ap.close()


class JsbsimHotLoop:
    """JSBSim's own cost of a frame: a trimmed T-38's eight steps, the elevator set before each."""

    def __init__(self) -> None:
        self.airframe = Airframe(plant_point("jsbsim", None, None, None, None), 1.0 / SERVO_RATE_HZ)
        self.k = 0

    def step(self) -> None:
        a = self.airframe
        set_elevator, run = a._elevator.set_double_value, a.fdm.run
        self.k += 1
        v = 0.001 * ((self.k % 64) - 32) / 32.0
        for _ in range(SUBSTEPS):
            set_elevator(v)
            run()


def two_process_wall_us(short_s: float = 2.0, long_s: float = 32.0) -> float:
    """Wall time of a lockstep frame with the autopilot as its own process (start-up cancels)."""
    from bench.bench_loop import fly

    wall_short, _ = fly(short_s, realtime=False, log=lambda text: None)
    wall_long, _ = fly(long_s, realtime=False, log=lambda text: None)
    return 1e6 * (wall_long - wall_short) / ((long_s - short_s) * 64)


def measure(repeat: int, frames: int, processes: bool = True) -> dict:
    loops = {"delilah": OneThreadLoop("delilah", frames * (repeat + 1)),
             "t38": OneThreadLoop("jsbsim", frames * (repeat + 1))}
    floor, display_floor, hot = Floor(), Floor(display=True), JsbsimHotLoop()
    runs: list[dict[str, float]] = []
    try:
        for _ in range(repeat):
            r = interleaved_cpu_us({"floor_us": floor.step, "display_floor_us": display_floor.step,
                                    "frame_us": loops["delilah"].step, "t38_frame_us": loops["t38"].step,
                                    "jsbsim_hot_us": hot.step}, frames)
            if processes:
                r["two_process_wall_us"] = two_process_wall_us()
            r["frame_ratio"] = r["frame_us"] / r["floor_us"]
            r["display_floor_ratio"] = r["frame_us"] / r["display_floor_us"]
            r["t38_ratio"] = r["t38_frame_us"] / (r["frame_us"] + r["jsbsim_hot_us"])
            runs.append(r)
            print("  " + ", ".join(f"{k} {v:.2f}" if k.endswith("ratio") else f"{k} {v:.1f}" for k, v in r.items()),
                  flush=True)
    finally:
        floor.close()
        display_floor.close()
        for loop in loops.values():
            loop.close()
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    return {"runs": runs, "median": median}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3, help="alternated rounds (default 3); medians are reported")
    parser.add_argument("--frames", type=int, default=3000, help="frames per measurement (default 3000)")
    parser.add_argument("--no-processes", action="store_true", help="skip the two-process loop")
    parser.add_argument("--json", help="write the figures here")
    args = parser.parse_args()
    load0 = os.getloadavg()[0]
    out = measure(args.repeat, args.frames, processes=not args.no_processes)
    m = out["median"]
    out.update(code=git_rev(), machine={"nproc": os.cpu_count(), "python": platform.python_version(),
                                        "load_average_1min": [load0, os.getloadavg()[0]]})
    print(f"floor (bare pymavlink) {m['floor_us']:.1f} us a frame; pitchloop's one-thread frame {m['frame_us']:.1f} us "
          f"= {m['frame_ratio']:.2f} x the floor (goal <= {FRAME_GOAL:g}: "
          f"{'pass' if m['frame_ratio'] <= FRAME_GOAL else 'fail'})")
    print(f"  the floor with the display-rate messages too {m['display_floor_us']:.1f} us: the frame is "
          f"{m['display_floor_ratio']:.2f} x that")
    print(f"T-38 frame {m['t38_frame_us']:.1f} us; JSBSim's hot loop {m['jsbsim_hot_us']:.1f} us; "
          f"{m['t38_ratio']:.2f} x (Delilah's frame + the hot loop) (goal <= {T38_GOAL:g}: "
          f"{'pass' if m['t38_ratio'] <= T38_GOAL else 'fail'})")
    if "two_process_wall_us" in m:
        print(f"two processes, lockstep: {m['two_process_wall_us']:.1f} us wall a frame "
              f"= {m['two_process_wall_us'] / m['floor_us']:.2f} x the floor "
              f"({1e6 / 64 / m['two_process_wall_us']:.0f} x real time)")
    print(f"load average {load0:.2f} at start, {os.getloadavg()[0]:.2f} at end ({os.cpu_count()} cores)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=2)
    return 0 if m["frame_ratio"] <= FRAME_GOAL and m["t38_ratio"] <= T38_GOAL else 1


if __name__ == "__main__":
    sys.exit(main())
