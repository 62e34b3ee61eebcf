"""``pitchloop modes``: the flight computer's modes, and pymavlink's custom mode map for them.

pymavlink names a fixed wing's custom modes from ArduPlane's table (``autopilot/vehicle/modes.py``), and
extends that table from ``~/.pymavlink/custom_mode_map.json`` when the file exists. ``--pymavlink-map
FILE`` writes that file: ArduPlane's fixed-wing modes as pymavlink has them, plus pitchloop's (100
and up, numbers no ArduPlane mode uses), so MAVProxy and mavlogdump show both kinds of vehicle by
name and MAVProxy's ``mode`` lists them and sets STANDBY and ENGAGED (the vehicle refuses the others).
MAVProxy can have the names without the file: ``--load-module tools.mavproxy_pitchloop``.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from autopilot.vehicle.modes import REQUESTABLE, Mode, custom_mode, pymavlink_mode_names

DEFAULT_MAP = Path("~/.pymavlink/custom_mode_map.json")


def custom_mode_map() -> dict[str, dict[str, str]]:
    """{"MAV_TYPE": {"custom_mode": "NAME"}}: pymavlink's fixed-wing names with pitchloop's beside them."""
    from pymavlink import mavutil

    fixed_wing = mavutil.mavlink.MAV_TYPE_FIXED_WING
    names = dict(mavutil.AP_MAV_TYPE_MODE_MAP_DEFAULT.get(fixed_wing, {}))
    clash = set(names) & set(pymavlink_mode_names())
    if clash:
        raise ValueError(f"custom modes {sorted(clash)} are ArduPlane's too: pitchloop's would hide them")
    names.update(pymavlink_mode_names())
    return {str(fixed_wing): {str(k): v for k, v in sorted(names.items())}}


def cmd_modes(args: argparse.Namespace) -> int:
    for m in Mode:
        how = "a ground station may ask for it" if m in REQUESTABLE else "entered by the vehicle only"
        print(f"{custom_mode(m):4d} {m.name:<13} {how}")
    if args.pymavlink_map:
        path = args.pymavlink_map.expanduser()
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(custom_mode_map(), indent=1) + "\n")
        os.replace(tmp, path)
        print(f"pymavlink custom mode map written to {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("modes", help="list the flight modes; write pymavlink's custom mode map for MAVProxy")
    p.add_argument("--pymavlink-map", type=Path, nargs="?", const=DEFAULT_MAP, metavar="FILE",
                   help=f"write the custom mode map (default {DEFAULT_MAP}, where pymavlink reads it)")
    p.set_defaults(func=cmd_modes)
