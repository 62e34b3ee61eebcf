"""``pitchloop sim``: the simulator bridge as a process (``sim_bridge.process.run_sim``) on a sim
link: its options, and its log lines and final counts on stderr, each prefixed ``sim:``.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from pathlib import Path

import tools.cli.options as options
from autopilot.core.scenario import Scenario
from autopilot.wire.link import AUTOPILOT_SYSTEM_ID
from sim_bridge.bridge import BridgeError
from sim_bridge.process import check_pacing, run_sim


def _log(text: str) -> None:
    print(f"sim: {text}", file=sys.stderr, flush=True)


class _TerminatedError(Exception):
    """SIGTERM (``kill PID``, a service manager's stop): unwinds the flight so that the link, its tlog
    and the true-state log are closed with all they hold, as Ctrl-C does."""


def _terminate(signum, _frame) -> None:
    raise _TerminatedError


def cmd_sim(args: argparse.Namespace) -> int:
    check_pacing(args.realtime, args.speed, args.drop)
    point = options.point_from_args(args)
    scenario = Scenario(profile="paper", duration_s=args.duration)
    gust = options.gust_from_args(args)
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _terminate) if main_thread else None
    try:
        run = run_sim(args.listen, point, scenario, seed=args.seed, noise=args.noise, bias_rad_s2=args.bias,
                      gust=gust, faults=options.faults_from_args(args), realtime=args.realtime,
                      speed=args.speed, drop=args.drop, true_log=args.true_log, tlog=args.tlog,
                      autopilot_sysid=args.autopilot_sysid, truth=args.truth, log=_log)
    except BridgeError as exc:
        _log(f"error: {exc}")
        return 1
    except _TerminatedError:
        _log("terminated (SIGTERM); logs closed")
        return 128 + signal.SIGTERM
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    stats, loop_s = run.stats, run.loop_s
    print(f"sim: {stats.frames} frames in {loop_s:.3f} s ({run.simulated_s / max(loop_s, 1e-9):.1f} x real time), "
          f"{stats.commands} commands, dropped {stats.sent_dropped} sent / "
          f"{stats.received_dropped} received, {stats.stale_commands} stale, {stats.neutral_commands} neutral, "
          f"{stats.resends} resends, {sum(stats.refused.values())} refused {dict(stats.refused) or ''}",
          file=sys.stderr, flush=True)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="run the simulator bridge (plant, servo, sensors) on a sim link")
    p.add_argument("--listen", default="udpin:127.0.0.1:14560", type=options.link_url,
                   help="sim link connection string or DEV,BAUD")
    options.add_plant_arguments(p)
    p.add_argument("--seed", type=options.non_negative_int, default=0,
                   help="seed of the sensor noise and, in real time, of the dropped frames (default 0)")
    options.add_world_arguments(p)
    p.add_argument("--duration", type=options.positive_float, default=10.0,
                   help="simulated time to fly [s]; then the bridge tells the autopilot and exits (default 10)")
    p.add_argument("--realtime", action="store_true", help="free-running at 64 Hz on the wall clock")
    p.add_argument("--speed", type=options.positive_float, help="lockstep paced at N x real time (default unpaced)")
    p.add_argument("--drop", type=options.fraction, default=0.0,
                   help="real-time mode: drop this fraction of frames each way")
    p.add_argument("--true-log", type=Path, help="CSV of the true state per frame")
    p.add_argument("--tlog", type=Path, help="tlog of the sim link")
    p.add_argument("--autopilot-sysid", type=options.sysid, default=AUTOPILOT_SYSTEM_ID,
                   help="system id of the autopilot: actuator frames from any other are refused")
    p.add_argument("--truth", action="store_true",
                   help="also send the true state each frame (SIM_STATE, ACTUATOR_OUTPUT_STATUS), so the "
                        "tlogs hold it for `pitchloop report`")
    p.set_defaults(func=cmd_sim)
