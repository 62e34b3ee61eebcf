"""The flight computer's modes as ``pitchloop modes`` lists them (``mode_lines``), and pymavlink's
custom mode map for them (``custom_mode_map``, ``write_custom_mode_map``) so MAVProxy and
mavlogdump name pitchloop's modes; the command is ``tools/cli/modes.py``'s.
Details: docs/user_guide.md, section "Module notes: tools/modes.py".
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from autopilot.vehicle.modes import REQUESTABLE, Mode, custom_mode, pymavlink_mode_names

DEFAULT_MAP = Path("~/.pymavlink/custom_mode_map.json")


def custom_mode_map(existing: dict | None = None) -> dict[str, dict[str, str]]:
    """{"MAV_TYPE": {"custom_mode": "NAME"}}: pymavlink's fixed-wing names with pitchloop's beside them,
    merged into ``existing`` (a map already in the file: its other vehicle types and names are kept;
    ValueError where it gives one of pitchloop's numbers another name)."""
    from pymavlink import mavutil

    fixed_wing = str(mavutil.mavlink.MAV_TYPE_FIXED_WING)
    ours = {str(k): v for k, v in pymavlink_mode_names().items()}
    arduplane = {str(k): v for k, v in mavutil.AP_MAV_TYPE_MODE_MAP_DEFAULT.get(int(fixed_wing), {}).items()}
    clash = set(arduplane) & set(ours)
    if clash:
        raise ValueError(f"custom modes {sorted(clash)} are ArduPlane's too: pitchloop's would hide them")
    out = {str(t): {str(k): str(v) for k, v in names.items()} for t, names in (existing or {}).items()}
    theirs = out.get(fixed_wing, {})
    taken = {k: theirs[k] for k in ours if k in theirs and theirs[k] != ours[k]}
    if taken:
        raise ValueError(f"the map already names custom modes {taken} of a fixed wing otherwise: pitchloop's "
                         f"{', '.join(f'{k} {ours[k]}' for k in taken)} would replace them; edit the file")
    out[fixed_wing] = dict(sorted({**arduplane, **theirs, **ours}.items(), key=lambda kv: int(kv[0])))
    return out


def mode_lines() -> list[str]:
    """One line per flight mode: its custom mode number, its name, and who may enter it."""
    lines = []
    for m in Mode:
        how = "a ground station may ask for it" if m in REQUESTABLE else "entered by the vehicle only"
        lines.append(f"{custom_mode(m):4d} {m.name:<13} {how}")
    return lines


def write_custom_mode_map(path: Path) -> Path:
    """Merge ``custom_mode_map()`` into the map at ``path`` (``~`` expanded; created if absent) and write it
    atomically; returns the path written. A file that is not a JSON object of objects is refused, not
    overwritten."""
    path = path.expanduser()
    existing = None
    if path.exists():
        try:
            existing = json.loads(path.read_text())
        except (UnicodeDecodeError, json.JSONDecodeError) as e:
            raise ValueError(f"{path} is not valid JSON ({e}): fix or move it, it is not overwritten") from None
        if not isinstance(existing, dict) or not all(isinstance(v, dict) for v in existing.values()):
            raise ValueError(f"{path} is not pymavlink's map of MAV_TYPE to {{mode: name}}: it is not overwritten")
    merged = custom_mode_map(existing)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(merged, indent=1) + "\n")
    os.replace(tmp, path)
    return path
