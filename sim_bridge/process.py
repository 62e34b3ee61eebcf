"""The simulator process's work from plain values (``pitchloop sim`` parses and prints them in
``tools/cli/sim.py``): ``run_sim`` builds the world (plant, sensors, disturbances, faults), opens
the sim link and its logs, and flies one scenario against the autopilot through a ``Bridge``;
``SimRun`` is what it counted. ``check_pacing`` refuses lockstep and real-time options that clash.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from autopilot.core.scenario import Scenario
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from autopilot.wire.tlog import TlogWriter
from sim_bridge.bridge import Bridge, BridgeStats, TrueStateLog
from sim_bridge.disturbances import no_gust
from sim_bridge.faults import NOMINAL, WorldFaults
from sim_bridge.plant_choice import PlantPoint, describe
from sim_bridge.world import SimWorld


@dataclass(frozen=True)
class SimRun:
    """What one flight of the simulator counted."""

    stats: BridgeStats
    loop_s: float
    """Wall time of the flight, from the autopilot's first answer to the last frame."""
    simulated_s: float


def check_pacing(realtime: bool, speed: float | None, drop: float) -> None:
    """Refuse a drop rate without real time, and a lockstep pace with it (ValueError naming the options)."""
    if drop and not realtime:
        raise ValueError("--drop needs --realtime: a lockstep bridge resends what is lost")
    if speed is not None and realtime:
        raise ValueError("--speed paces the lockstep; --realtime runs at 1 x: give one of them")


def run_sim(listen: str, point: PlantPoint, scenario: Scenario | None = None, *, seed: int = 0,
            noise: str = "paper-mc", bias_rad_s2: float = 0.0, gust: Callable[[float], float] = no_gust,
            faults: WorldFaults = NOMINAL, realtime: bool = False, speed: float | None = None, drop: float = 0.0,
            true_log: Path | None = None, tlog: Path | None = None, autopilot_sysid: int = AUTOPILOT_SYSTEM_ID,
            truth: bool = False, log: Callable[[str], None] = lambda text: None) -> SimRun:
    """Fly ``point`` through ``scenario`` (default the paper's, 10 s) against the autopilot at the other
    end of ``listen``; the bridge's events go to ``log``. Raises ``BridgeError`` when the autopilot never
    answers or stops answering."""
    check_pacing(realtime, speed, drop)
    scenario = scenario if scenario is not None else Scenario(profile="paper")
    world = SimWorld(point, 1, noise, seed, bias_rad_s2, gust, scenario.initial_state()[None, :],
                     keep_log=False, faults=faults)
    tlog_writer = TlogWriter(tlog) if tlog else None
    link = Link(listen, SIM_SYSTEM_ID, SIM_COMPONENT_ID, tlog_writer, "sim", peers={autopilot_sysid})
    true_state = TrueStateLog(true_log) if true_log else None
    bridge = Bridge(link, world, scenario, realtime=realtime, speed=speed, drop_rate=drop,
                    drop_seed=seed + 1, true_log=true_state, send_truth=truth, log=log,
                    autopilot_ids=(autopilot_sysid, AUTOPILOT_COMPONENT_ID))
    log(f"{describe(point)}, {'real time' if realtime else 'lockstep'}, listening on {listen}")
    try:
        bridge.wait_for_autopilot()
        t0 = time.monotonic()
        stats = bridge.run()
        loop_s = time.monotonic() - t0
    finally:
        link.close()
        if true_state:
            true_state.close()
    return SimRun(stats, loop_s, world.time_s)
