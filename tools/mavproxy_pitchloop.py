"""A MAVProxy module for pitchloop vehicles: their mode names, and their integer parameters read and set
bytewise. ``mavproxy.py --load-module tools.mavproxy_pitchloop`` (or ``module load
tools.mavproxy_pitchloop`` at MAVProxy's prompt), with pitchloop installed where MAVProxy runs.
Details: docs/gcs.md, section "Module notes: tools/mavproxy_pitchloop.py".
"""

from __future__ import annotations

from MAVProxy.modules.lib import mp_module
from pymavlink import mavutil

from autopilot.vehicle.modes import mode_from_custom, pymavlink_mode_names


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


def is_pitchloop(msg) -> bool:
    """A pitchloop vehicle's HEARTBEAT: a generic fixed wing in one of pitchloop's custom modes, from component 1."""
    m = mavutil.mavlink
    return (msg.get_srcComponent() == 1 and msg.type == m.MAV_TYPE_FIXED_WING
            and msg.autopilot == m.MAV_AUTOPILOT_GENERIC and mode_from_custom(msg.custom_mode) is not None)


class PitchloopModule(mp_module.MPModule):
    def __init__(self, mpstate) -> None:
        super().__init__(mpstate, "pitchloop", "pitchloop's mode names and bytewise integer parameters")
        add_mode_names()
        self.vehicles: set[tuple[int, int]] = set()
        """(system, component) of the pitchloop vehicles heard."""

    def mavlink_packet(self, m) -> None:
        source = (m.get_srcSystem(), m.get_srcComponent())
        kind = m.get_type()
        if kind == "HEARTBEAT" and is_pitchloop(m):
            self.vehicles.add(source)
        if source not in self.vehicles or kind not in ("HEARTBEAT", "PARAM_VALUE"):
            return
        # Loaded with --load-module, this module sees each packet before the param module (which then
        # takes the HEARTBEAT's autopilot again), loaded at the prompt after it: so both, each time.
        params = next((mod for mod, _ in self.mpstate.modules if mod.name == "param"), None)
        state = getattr(params, "pstate", {}).get(source)
        if state is not None:
            state.autopilot_type_by_sysid[source[0]] = mavutil.mavlink.MAV_AUTOPILOT_PX4


def init(mpstate) -> PitchloopModule:
    return PitchloopModule(mpstate)
