"""``pitchloop sim``: command-line front of the bridge."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from autopilot.core import cli_args
from autopilot.core.scenario import Scenario
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from autopilot.wire.tlog import TlogWriter
from sim_bridge.bridge import Bridge, BridgeError, TrueStateLog
from sim_bridge.disturbances import add_gust_arguments, add_noise_argument, gust_from_args
from sim_bridge.faults import add_fault_arguments, faults_from_args
from sim_bridge.plant_choice import add_plant_arguments, describe, point_from_args
from sim_bridge.world import SimWorld


def cmd_sim(args: argparse.Namespace) -> int:
    if args.drop and not args.realtime:
        raise ValueError("--drop needs --realtime: a lockstep bridge resends what is lost")
    if args.speed is not None and args.realtime:
        raise ValueError("--speed paces the lockstep; --realtime runs at 1 x: give one of them")
    point = point_from_args(args)
    scenario = Scenario(profile="paper", duration_s=args.duration)
    gust = gust_from_args(args)
    world = SimWorld(point, 1, args.noise, args.seed, args.bias, gust, scenario.initial_state()[None, :],
                     keep_log=False, faults=faults_from_args(args))
    tlog = TlogWriter(args.tlog) if args.tlog else None
    link = Link(args.listen, SIM_SYSTEM_ID, SIM_COMPONENT_ID, tlog, "sim", peers={args.autopilot_sysid})
    true_log = TrueStateLog(args.true_log) if args.true_log else None

    def log(text: str) -> None:
        print(f"sim: {text}", file=sys.stderr, flush=True)

    bridge = Bridge(link, world, scenario, realtime=args.realtime, speed=args.speed, drop_rate=args.drop,
                    drop_seed=args.seed + 1, true_log=true_log, send_truth=args.truth, log=log,
                    autopilot_ids=(args.autopilot_sysid, AUTOPILOT_COMPONENT_ID))
    log(f"{describe(point)}, {'real time' if args.realtime else 'lockstep'}, listening on {args.listen}")
    try:
        bridge.wait_for_autopilot()
        t0 = time.monotonic()
        stats = bridge.run()
        loop_s = time.monotonic() - t0
    except BridgeError as exc:
        log(f"error: {exc}")
        return 1
    finally:
        link.close()
        if true_log:
            true_log.close()
    print(f"sim: {stats.frames} frames in {loop_s:.3f} s ({world.time_s / max(loop_s, 1e-9):.1f} x real time), "
          f"{stats.commands} commands, dropped {stats.sent_dropped} sent / "
          f"{stats.received_dropped} received, {stats.stale_commands} stale, {stats.neutral_commands} neutral, "
          f"{stats.resends} resends, {sum(stats.refused.values())} refused {dict(stats.refused) or ''}",
          file=sys.stderr, flush=True)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run the simulator bridge (plant, servo, sensors) on a sim link")
    p.add_argument("--listen", default="udpin:127.0.0.1:14560", type=cli_args.link_url,
                   help="sim link connection string or DEV,BAUD")
    add_plant_arguments(p)
    p.add_argument("--seed", type=cli_args.non_negative_int, default=0,
                   help="seed of the sensor noise and, in real time, of the dropped frames (default 0)")
    add_noise_argument(p)
    p.add_argument("--bias", type=cli_args.finite_float, default=0.0, metavar="RAD_S2",
                   help="pitching-moment bias on dq/dt (Delilah plant only)")
    add_gust_arguments(p)
    add_fault_arguments(p)
    p.add_argument("--duration", type=cli_args.positive_float, default=10.0,
                   help="simulated time to fly [s]; then the bridge tells the autopilot and exits (default 10)")
    p.add_argument("--realtime", action="store_true", help="free-running at 64 Hz on the wall clock")
    p.add_argument("--speed", type=cli_args.positive_float, help="lockstep paced at N x real time (default unpaced)")
    p.add_argument("--drop", type=cli_args.fraction, default=0.0,
                   help="real-time mode: drop this fraction of frames each way")
    p.add_argument("--true-log", type=Path, help="CSV of the true state per frame")
    p.add_argument("--tlog", type=Path, help="tlog of the sim link")
    p.add_argument("--autopilot-sysid", type=cli_args.sysid, default=AUTOPILOT_SYSTEM_ID,
                   help="system id of the autopilot: actuator frames from any other are refused")
    p.add_argument("--truth", action="store_true",
                   help="also send the true state each frame (SIM_STATE, ACTUATOR_OUTPUT_STATUS), so the "
                        "tlogs hold it for `pitchloop report`")
    p.set_defaults(func=cmd_sim)
