"""The flight computer's modes as ``pitchloop modes`` lists them (``mode_lines``), and pymavlink's
custom mode map for them (``custom_mode_map``, ``write_custom_mode_map``); the command is
``tools/cli/modes.py``'s.

pymavlink names a fixed wing's custom modes from ArduPlane's table (``autopilot/vehicle/modes.py``), and
extends that table from ``~/.pymavlink/custom_mode_map.json`` when the file exists. ``--pymavlink-map
FILE`` writes that file: ArduPlane's fixed-wing modes as pymavlink has them, plus pitchloop's (100
and up, numbers no ArduPlane mode uses), so MAVProxy and mavlogdump show both kinds of vehicle by
name and MAVProxy's ``mode`` lists them and sets STANDBY and ENGAGED (the vehicle refuses the others).
MAVProxy can have the names without the file: ``--load-module tools.mavproxy_pitchloop``.
"""

from __future__ import annotations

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


def mode_lines() -> list[str]:
    """One line per flight mode: its custom mode number, its name, and who may enter it."""
    lines = []
    for m in Mode:
        how = "a ground station may ask for it" if m in REQUESTABLE else "entered by the vehicle only"
        lines.append(f"{custom_mode(m):4d} {m.name:<13} {how}")
    return lines


def write_custom_mode_map(path: Path) -> Path:
    """Write ``custom_mode_map()`` to ``path`` (``~`` expanded) atomically; returns the path written."""
    path = path.expanduser()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(custom_mode_map(), indent=1) + "\n")
    os.replace(tmp, path)
    return path
