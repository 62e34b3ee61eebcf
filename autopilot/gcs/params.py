"""The MAVLink parameter protocol (https://mavlink.io/en/services/parameter.html) over the ``ParamTable``:
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET, with bytewise encoding of INT32 values
(and a REAL32 PARAM_SET read as the value, as MAVProxy sends it).
Details: docs/gcs.md, section "Module notes: autopilot/gcs/params.py".
"""

from __future__ import annotations

import struct
from collections.abc import Callable

import numpy as np

from autopilot.params import ParamTable
from autopilot.vehicle.state import VehicleState
from autopilot.wire.link import MAVLINK, Link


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
    for the rest (INT32 holds every integer range in the table)."""
    return MAVLINK.MAV_PARAM_TYPE_INT32 if integer else MAVLINK.MAV_PARAM_TYPE_REAL32


INTEGER_TYPES = {MAVLINK.MAV_PARAM_TYPE_UINT8: "<B", MAVLINK.MAV_PARAM_TYPE_INT8: "<b",
                 MAVLINK.MAV_PARAM_TYPE_UINT16: "<H", MAVLINK.MAV_PARAM_TYPE_INT16: "<h",
                 MAVLINK.MAV_PARAM_TYPE_UINT32: "<I", MAVLINK.MAV_PARAM_TYPE_INT32: "<i"}
"""Integer MAV_PARAM_TYPEs -> their struct format: under PARAM_ENCODE_BYTEWISE the value is in the
first bytes of the float field, little-endian (the 64-bit types do not fit a PARAM_SET)."""


BYTEWISE_SAFE = 1 << 22
"""Integers of magnitude below 2^22 pass bytewise through a Python float: the float32 bit patterns of
some others are signalling NaNs (0xFF800001-0xFFBFFFFF: -8388607 to -4194305; 0x7F800001-0x7FBFFFFF),
which the float32 -> double -> float32 of pymavlink's packing quiets, changing the integer. Every
integer range of the table is inside (``tests/autopilot/gcs/test_params_wire.py``)."""


SET_TYPES = frozenset({MAVLINK.MAV_PARAM_TYPE_REAL32, *INTEGER_TYPES})
"""The MAV_PARAM_TYPEs a PARAM_SET may carry: a 64-bit value does not fit its float field."""


def int_to_wire(value: float) -> float:
    """An INT32 value as PARAM_VALUE's float field carries it bytewise: the float whose bytes are the integer's."""
    v = int(value)
    if not -BYTEWISE_SAFE < v < BYTEWISE_SAFE:
        raise ValueError(f"{v} is outside +/-2^22, which a bytewise INT32 parameter carries exactly")
    return struct.unpack("<f", struct.pack("<i", v))[0]


def wire_to_int(x: float, kind: int) -> int:
    """The integer a bytewise float field of MAV_PARAM_TYPE ``kind`` carries; ValueError when the bytes
    beyond a short type's are not zero (not that type's encoding)."""
    raw = struct.pack("<f", x)
    fmt = INTEGER_TYPES[kind]
    size = struct.calcsize(fmt)
    if any(raw[size:]):
        raise ValueError(f"a {size}-byte integer with bytes beyond it ({raw.hex()}): not bytewise")
    return struct.unpack(fmt, raw[:size])[0]


def wire_value(x: float, kind: int, bytewise: bool = True) -> float:
    """The value a PARAM_VALUE's or PARAM_SET's float field of MAV_PARAM_TYPE ``kind`` stands for: an
    integer type's bytes (``bytewise``: this vehicle, PX4) or the value itself (C cast: ArduPilot);
    REAL32 its shortest decimal (``wire_to_value``)."""
    if bytewise and kind in INTEGER_TYPES:
        return float(wire_to_int(x, kind))
    return wire_to_value(x)


class ParamProtocol:
    """PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET for one link; a refused PARAM_SET is
    answered with the unchanged value."""

    def __init__(self, link: Link, params: ParamTable, vehicle: VehicleState,
                 statustext: Callable[[int, str], None]) -> None:
        self.link = link
        self.params = params
        self.vehicle = vehicle
        self.statustext = statustext
        self._told_version = params.version
        self._told = dict(params.items())
        """The values this link has been told (by an echo or an announcement) as of ``_told_version``."""

    def handlers(self) -> dict[str, Callable[[object], None]]:
        return {"PARAM_REQUEST_LIST": self.on_request_list, "PARAM_REQUEST_READ": self.on_request_read,
                "PARAM_SET": self.on_set}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {"PARAM_SET": self.refuse_set}

    def param_value(self, name: str, value: float | None = None):
        """PARAM_VALUE of one parameter: REAL32 with the value, or INT32 with the integer's bytes
        (``PARAM_ENCODE_BYTEWISE``, as AUTOPILOT_VERSION says)."""
        names = list(self.params)
        v = self.params[name] if value is None else value
        integer = self.params.spec(name).integer
        return MAVLINK.MAVLink_param_value_message(name.encode("ascii"), int_to_wire(v) if integer else v,
                                             param_type(integer), len(names), names.index(name))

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
            self.statustext(MAVLINK.MAV_SEVERITY_WARNING, f"PARAM_SET: unknown parameter {name!r}")
            return
        try:
            if msg.param_type not in SET_TYPES:
                raise ValueError(f"{name}: param_type {msg.param_type} is not one a float field carries "
                                 "(REAL32 or an 8 to 32-bit integer)")
            try:
                value = wire_value(msg.param_value, msg.param_type)
            except ValueError as e:
                raise ValueError(f"{name}: {e}") from None
            stored = self.params.set(name, value)
        except (KeyError, ValueError) as e:
            self.vehicle.count("gcs_param_rejected")
            self.link.send(self.param_value(name))
            self.statustext(MAVLINK.MAV_SEVERITY_WARNING, f"PARAM_SET rejected: {e.args[0] if e.args else e}")
            return
        self.vehicle.count("gcs_param_set")
        self.link.send(self.param_value(name))
        self._told[name] = self.params[name]
        if stored != value:
            # An integer parameter keeps the whole number (ArduPilot's cast); say so, since the
            # sender compares the echo with what it sent and reports a mismatch without a reason.
            self.statustext(MAVLINK.MAV_SEVERITY_NOTICE, f"{name} is a whole number: {value:g} stored as {stored:g}")

    def announce_changes(self) -> None:
        """PARAM_VALUE of each parameter changed since this link was last told, by another link's
        PARAM_SET or anything else: every station sees a change, as ArduPilot's and PX4's send it on
        every channel (a second station would otherwise show, and may write back, the old value)."""
        params = self.params
        if params.version == self._told_version:
            return
        self._told_version = params.version
        for name, value in params.items():
            if self._told.get(name) != value:
                self._told[name] = value
                self.link.send(self.param_value(name))
                self.vehicle.count("gcs_param_announced")

    def refuse_set(self, msg) -> None:
        """The protocol's answer to a PARAM_SET from a station that may not control: PARAM_VALUE with
        the unchanged value (nothing for an unknown name)."""
        name = decode_param_id(msg.param_id)
        if name in self.params:
            self.link.send(self.param_value(name))
