"""A MAVProxy module that names pitchloop's modes: ``mavproxy.py --load-module tools.mavproxy_pitchloop``
(or ``module load tools.mavproxy_pitchloop`` at MAVProxy's prompt), with pitchloop installed where
MAVProxy runs.

Why a module: MAVProxy 1.8.75 takes mode names only from pymavlink's tables by MAV_TYPE
(``mavproxy_mode.py``: ``self.master.mode_mapping()``), ArduPlane's for a fixed wing, and does not
read the standard modes protocol (AVAILABLE_MODES) the vehicle answers. Loaded, this module adds
STANDBY, ENGAGED, FAILSAFE and LOST_CONTROL (custom modes 100-103) beside ArduPlane's names in that
MAVProxy's memory, so ``mode STANDBY`` and ``mode ENGAGED`` work and heartbeats show the names;
nothing is written to disk (``pitchloop modes --pymavlink-map`` writes the same names to pymavlink's
file instead, for every pymavlink tool). ArduPlane's names stay, and the vehicle refuses them
(``mode MANUAL`` is custom mode 0: DENIED).
"""

from __future__ import annotations

from MAVProxy.modules.lib import mp_module
from pymavlink import mavutil

from autopilot.vehicle.modes import pymavlink_mode_names


def add_mode_names() -> dict[int, str]:
    """pymavlink's fixed-wing mode table in this process, with pitchloop's modes added; the table."""
    fixed_wing = mavutil.mavlink.MAV_TYPE_FIXED_WING
    table = dict(mavutil.AP_MAV_TYPE_MODE_MAP.get(fixed_wing, {}))
    ours = pymavlink_mode_names()
    clash = {k: table[k] for k in ours if k in table and table[k] != ours[k]}
    if clash:
        raise ValueError(f"custom modes {sorted(clash)} have other names already: {clash}")
    table.update(ours)
    mavutil.AP_MAV_TYPE_MODE_MAP[fixed_wing] = table
    return table


class PitchloopModule(mp_module.MPModule):
    def __init__(self, mpstate) -> None:
        super().__init__(mpstate, "pitchloop", "pitchloop's mode names")
        add_mode_names()


def init(mpstate) -> PitchloopModule:
    return PitchloopModule(mpstate)
