"""Flight-computer modes, reported as HEARTBEAT custom_mode (STANDBY 100, ENGAGED 101,
FAILSAFE 102, LOST_CONTROL 103), with their servo output, system status and arming.
Numbered from 100 so pymavlink never names them as ArduPlane's modes.
Details: docs/gcs.md, section "Module notes: autopilot/vehicle/modes.py".
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    STANDBY = 0
    ENGAGED = 1
    FAILSAFE = 2
    LOST_CONTROL = 3


MODE_BY_NAME = {m.name.lower(): m for m in Mode}
CUSTOM_MODE_BASE = 100


def custom_mode(mode: Mode) -> int:
    """HEARTBEAT custom_mode of a mode."""
    return CUSTOM_MODE_BASE + int(mode)


REQUESTABLE = (Mode.STANDBY, Mode.ENGAGED)
"""The modes a ground station may ask for; FAILSAFE and LOST_CONTROL are entered by the vehicle only."""


def mode_from_custom(custom: int) -> Mode | None:
    """The mode a custom_mode number names (100-103), or None."""
    if CUSTOM_MODE_BASE <= custom < CUSTOM_MODE_BASE + len(Mode):
        return Mode(custom - CUSTOM_MODE_BASE)
    return None


def pymavlink_mode_names() -> dict[int, str]:
    """custom_mode -> name, as pymavlink's custom mode map (``~/.pymavlink/custom_mode_map.json``) takes them."""
    return {custom_mode(m): m.name for m in Mode}
