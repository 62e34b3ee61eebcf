"""The MAVLink parameter protocol (https://mavlink.io/en/services/parameter.html) over the ``ParamTable``.

PARAM_REQUEST_LIST sends every parameter, PARAM_REQUEST_READ one (by name or index),
PARAM_SET writes one through the table's validation and echoes the stored value. Values
travel under ``PARAM_ENCODE_C_CAST``: the float field carries the value itself, INT32
parameters as a whole number (an integer one keeps the whole number of what was sent,
as ArduPilot casts it, and a STATUSTEXT says so).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from autopilot.params import ParamTable
from autopilot.vehicle import VehicleState
from autopilot.wire.link import MAVLINK, Link

M = MAVLINK


def decode_param_id(raw: bytes | bytearray | str) -> str:
    """A param_id as sent: bytes or str, NUL-terminated or NUL-padded, any case -> canonical name."""
    if isinstance(raw, bytes | bytearray):
        raw = bytes(raw).split(b"\0", 1)[0].decode("ascii", errors="replace")
    return str(raw).split("\0", 1)[0].strip().upper()


def wire_to_value(x: float) -> float:
    """The double a float32 on the wire stands for: its shortest round-tripping decimal.

    A ground station that shows 0.446 sends float32(0.446) = 0.44600000977; taken
    literally it would exceed an upper bound of 0.446. The shortest decimal that
    rounds to the same float32 is what the user typed, and re-encodes identically.
    """
    f32 = np.float32(x)
    if not np.isfinite(f32):
        return float(f32)
    return float(np.format_float_scientific(f32, unique=True))


def param_type(integer: bool) -> int:
    """The MAV_PARAM_TYPE a parameter travels as: INT32 for counts, times in ms and switches, REAL32
    for the rest. ArduPilot would pick INT8/INT16 for small ones; INT32 holds every range in the
    table, and the float field carries the value, not its bits, under PARAM_ENCODE_C_CAST."""
    return M.MAV_PARAM_TYPE_INT32 if integer else M.MAV_PARAM_TYPE_REAL32


class ParamProtocol:
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET for one link; a refused PARAM_SET is
    answered with the unchanged value."""

    def __init__(self, link: Link, params: ParamTable, vehicle: VehicleState,
                 statustext: Callable[[int, str], None]) -> None:
        self.link = link
        self.params = params
        self.vehicle = vehicle
        self.statustext = statustext

    def handlers(self) -> dict[str, Callable[[object], None]]:
        return {"PARAM_REQUEST_LIST": self.on_request_list, "PARAM_REQUEST_READ": self.on_request_read,
                "PARAM_SET": self.on_set}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {"PARAM_SET": self.refuse_set}

    def param_value(self, name: str, value: float | None = None):
        """PARAM_VALUE of one parameter: INT32 for an integer one, REAL32 otherwise; the float field
        carries the value itself either way (``PARAM_ENCODE_C_CAST``, as AUTOPILOT_VERSION says)."""
        names = list(self.params)
        v = self.params[name] if value is None else value
        return M.MAVLink_param_value_message(name.encode("ascii"), v, param_type(self.params.spec(name).integer),
                                             len(names), names.index(name))

    def on_request_list(self, msg) -> None:
        for name in self.params:
            self.link.send(self.param_value(name))
        self.vehicle.count("gcs_param_lists")

    def on_request_read(self, msg) -> None:
        names = list(self.params)
        if msg.param_index == -1:
            name = decode_param_id(msg.param_id)
            if name not in self.params:
                self.vehicle.count("gcs_param_unknown")
                return
        elif 0 <= msg.param_index < len(names):
            name = names[msg.param_index]
        else:
            self.vehicle.count("gcs_param_unknown")
            return
        self.link.send(self.param_value(name))

    def on_set(self, msg) -> None:
        name = decode_param_id(msg.param_id)
        if name not in self.params:
            # No PARAM_VALUE can name a parameter that does not exist; say why instead.
            self.vehicle.count("gcs_param_unknown")
            self.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name!r}")
            return
        value = wire_to_value(msg.param_value)
        try:
            stored = self.params.set(name, value)
        except (KeyError, ValueError) as e:
            self.vehicle.count("gcs_param_rejected")
            self.link.send(self.param_value(name))
            self.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET rejected: {e.args[0] if e.args else e}")
            return
        self.vehicle.count("gcs_param_set")
        self.link.send(self.param_value(name))
        if stored != value:
            # An integer parameter keeps the whole number (ArduPilot's cast); say so, since the
            # sender compares the echo with what it sent and reports a mismatch without a reason.
            self.statustext(M.MAV_SEVERITY_NOTICE, f"{name} is a whole number: {value:g} stored as {stored:g}")

    def refuse_set(self, msg) -> None:
        """The protocol's answer to a PARAM_SET from a station that may not control: PARAM_VALUE with
        the unchanged value (nothing for an unknown name)."""
        name = decode_param_id(msg.param_id)
        if name in self.params:
            self.link.send(self.param_value(name))
