"""``pitchloop autopilot``: the flight-computer process (``autopilot.vehicle.flight_computer``):
its options, SIGINT/SIGTERM as a clean stop, and its events, start line and final counts on
stderr, each prefixed ``autopilot:``.
"""

from __future__ import annotations

import argparse
import signal
import sys

import tools.cli.options as options
from autopilot.loop.command_profiles import PROFILES
from autopilot.loop.pitch_loop import CONTROLLERS
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.vehicle.flight_computer import open_flight_computer
from autopilot.wire.sim_link import SIM_SYSTEM_ID


def _log(text: str) -> None:
    print(f"autopilot: {text}", file=sys.stderr, flush=True)


def cmd_autopilot(args: argparse.Namespace) -> int:
    fc = open_flight_computer(args.sim, args.gcs, rates=args.rate, gcs_key=args.gcs_key, gcs_sysids=args.gcs_sysid,
                              controller=args.controller, rate_sensors=not args.no_rate_sensors,
                              schedule=args.schedule, profile=args.profile, engage=args.engage, params=args.params,
                              param_overrides=args.param, allow_unvalidated=args.allow_unvalidated,
                              tlog_dir=args.tlog_dir, sim_sysid=args.sim_sysid, log=_log)
    stop = {"flag": False}

    def on_signal(signum, _frame) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    _log(f"sim {args.sim}, gcs {', '.join(args.gcs or []) or 'none'}, "
         f"controller {args.controller}, gain schedule {fc.loop.schedule.name}")
    try:
        fc.run(lambda: stop["flag"], args.exit_idle)
    finally:
        if fc.param_store is not None:
            fc.param_store.close()  # the last change on disk before the links go (a failure is said)
        for link in [fc.sim, *(g.link for g in fc.gcs)]:
            link.close()
    c = fc.vehicle.counters
    _log(f"{c.get('sensor_frames', 0)} sensor frames, {c.get('sensor_rejected', 0)} rejected, "
         f"{c.get('sim_bad_packets', 0)} bad packets, {c.get('gcs_shed', 0)} ground-station requests shed "
         f"(over their rate), final mode {fc.vehicle.mode.name}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("autopilot", help="run the flight computer on a sim link and ground-station links")
    p.add_argument("--sim", default="udpout:127.0.0.1:14560", type=options.link_url,
                   help="sim link: pymavlink connection string or DEV,BAUD for a serial device")
    p.add_argument("--gcs", action="append", metavar="URL", type=options.link_url,
                   help="ground-station link (repeatable)")
    p.add_argument("--rate", action="append", type=options.telemetry_rate, metavar="MSG=HZ",
                   help="telemetry rate of one message on the ground-station links, 0 off (repeatable): ATTITUDE, "
                        "VFR_HUD, ATTITUDE_TARGET, SERVO_OUTPUT_RAW, NAMED_VALUE_FLOAT, "
                        "EXTENDED_SYS_STATE (default off)")
    p.add_argument("--gcs-key", metavar="FILE", help="MAVLink 2 signing key: 32 bytes, or a passphrase")
    options.add_gcs_sysid_argument(p)
    p.add_argument("--controller", choices=CONTROLLERS, default="hybrid",
                   help="pitch control law (default hybrid: the paper's hybrid 2-sliding law)")
    p.add_argument("--no-rate-sensors", action="store_true",
                   help="q and dtheta_c/dt from differentiators, not the measured q (the paper's primary problem)")
    p.add_argument("--schedule", default=PAPER_SCHEDULE.name, metavar="FILE|NAME",
                   help="K1, K2 gain schedule: a `pitchloop design` file or a shipped name "
                        "(default: the paper's fits (19)-(20), levant2000)")
    p.add_argument("--profile", choices=PROFILES, default="paper",
                   help="pitch command profile from engagement (default paper: the paper's ramp and hold)")
    p.add_argument("--engage", choices=("scenario", "command"), default="scenario",
                   help="engage at the scenario's time (2 s) or only by ground-station command")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="set a parameter for this run (over --params); repeatable")
    p.add_argument("--allow-unvalidated", action="store_true",
                   help="fly a combination of in-range values outside the validated region (docs/parameters.md); "
                        "the loss-of-control watchdog still guards the flight; ground-station changes are then "
                        "not checked against the region either")
    p.add_argument("--params", metavar="FILE|NAME",
                   help="parameter store, NAME VALUE lines (MAVProxy's param save/load format): read at "
                        "start (a bad line stops the start, naming it), rewritten atomically after each "
                        "accepted PARAM_SET; a missing FILE starts from the defaults. Or a shipped set's "
                        "name (tuned-hybrid, tuned-pid: docs/tuning.md), read and never written")
    p.add_argument("--tlog-dir", metavar="DIR", help="write one tlog per link here")
    p.add_argument("--sim-sysid", type=options.sysid, default=SIM_SYSTEM_ID, help="system id of the simulator")
    p.add_argument("--exit-idle", type=options.positive_float, metavar="S",
                   help="exit when the sim link has been silent this long after frames arrived")
    p.set_defaults(func=cmd_autopilot)
