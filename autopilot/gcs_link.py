"""The ground-station side of the flight computer: MAVLink protocol logic over one ``Link``.

No sockets of its own, no threads, no clock: the flight-computer process calls
``handle(now_s)`` to drain the link and answer the protocols (parameters, commands,
mission, FTP, mode and attitude-target requests), and ``publish(now_s)`` to send
HEARTBEAT, SYS_STATUS and telemetry at their rates; ``now_s`` is a monotonic clock
value the caller passes. Requests that change the vehicle (``SetMode``,
``SetAttitudeTarget``) are returned to the caller, which decides; this module only
reads ``VehicleState`` and writes the ``ParamTable`` through its validation.

The message contract as built is tabulated in ``docs/gcs.md``.

Signing: with ``require_signed`` the caller sets up MAVLink 2 signing on the link
with ``allow_unsigned=station.allow_unsigned``. pymavlink 2.4.50 then raises
``MAVError("Invalid signature")`` inside ``MAVLink.decode`` for a rejected packet;
with ``robust_parsing`` (as ``Link`` sets it) the parser turns that into a BAD_DATA
message, which ``Link.recv_all`` counts in ``rx_bad`` and drops, so a rejected
packet never reaches ``handle``. The callback is also consulted for packets whose
signature is wrong or replayed, not only for unsigned ones. ``handle`` checks
``msg.get_signed()`` again for the signed-only types, so nothing unsigned is acted
on even if the link was not set up for signing. ``Link`` parses with
``autopilot.wire.signing.VerifyingMAVLink``, which verifies a signature before it
records the packet's timestamp (pymavlink records it first).

Control: requests that change the flight (``CONTROL_TYPES``, and every command but
the read-only ``READ_ONLY_COMMANDS``) are taken only from the system ids in
``gcs_sysids`` (default 255); others are refused as MAVLink says and counted in
``gcs_denied_sysid``. A system id is no authentication: anyone can claim one, so a
link reachable from beyond this host needs signing (``unsigned_control_warning``).
"""

from __future__ import annotations

import ipaddress
import math
import struct
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cache
from importlib import metadata

import numpy as np

from autopilot.core import units
from autopilot.core.atmosphere import (
    LAPSE_K_M,
    P0_PA,
    P_TROPOPAUSE_PA,
    R_AIR_J_KG_K,
    T0_K,
    T_TROPOPAUSE_K,
    TROPOPAUSE_M,
)
from autopilot.modes import Mode, custom_mode, mode_from_custom
from autopilot.params import ParamTable
from autopilot.vehicle import SetAttitudeTarget, SetMode, VehicleState
from autopilot.wire.frames import command_to_pwm_us
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, MAVLINK, Link
from autopilot.wire.statustext import StatusTexts

M = MAVLINK

HEARTBEAT_PERIOD_S = 1.0
DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 10.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_TARGET": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "NAMED_VALUE_FLOAT": 10.0,
}
"""Telemetry rates [Hz]; override per message with ``rates_hz`` (0 disables)."""
MAX_RATE_HZ = 100.0
UNIX_2020_S = 1_577_836_800.0

TELEMETRY_IDS: dict[int, str] = {
    M.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    M.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: "ATTITUDE_TARGET",
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "SERVO_OUTPUT_RAW",
    M.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: "NAMED_VALUE_FLOAT",
}

SIGNED_ONLY_IDS = frozenset({
    M.MAVLINK_MSG_ID_PARAM_SET,
    M.MAVLINK_MSG_ID_COMMAND_LONG,
    M.MAVLINK_MSG_ID_COMMAND_INT,
    M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET,
    M.MAVLINK_MSG_ID_SET_MODE,
    M.MAVLINK_MSG_ID_MISSION_COUNT,
    M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
})
"""With ``require_signed``, these are acted on only when validly signed: the ids of ``CONTROL_TYPES``."""

DEFAULT_GCS_SYSIDS = frozenset({255})
"""Ground-station system ids allowed to control by default: MAVProxy's and QGroundControl's."""

CONTROL_TYPES = frozenset({"PARAM_SET", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_ATTITUDE_TARGET",
                           "MISSION_COUNT", "MISSION_CLEAR_ALL"})
"""Messages that can change the flight: taken only from ``gcs_sysids`` (commands: see ``READ_ONLY_COMMANDS``)."""

READ_ONLY_COMMANDS = frozenset({M.MAV_CMD_REQUEST_MESSAGE, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                M.MAV_CMD_GET_MESSAGE_INTERVAL})
"""Commands answered for any system id: they only read. Every other command needs control
(SET_MESSAGE_INTERVAL too: it could silence the controlling station's telemetry)."""

LOOPBACK_NAMES = frozenset({"localhost", "localhost.localdomain", "ip6-localhost"})
NETWORK_SCHEMES = frozenset({"udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin"})

CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
"""AUTOPILOT_VERSION capabilities; no FTP and no mission bits: those protocols are answered empty."""

NAME_MAX = 10  # NAMED_VALUE_FLOAT name length

# SYS_STATUS sensor bits. Gyro and pressures are the sim's (or real) sensors, attitude
# stabilisation is the pitch loop, motor outputs the stepper-servo command.
SENSOR_BITS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE)
PRESENT_BITS = SENSOR_BITS | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS

SYSTEM_STATUS = {Mode.STANDBY: M.MAV_STATE_STANDBY, Mode.ENGAGED: M.MAV_STATE_ACTIVE,
                 Mode.FAILSAFE: M.MAV_STATE_CRITICAL, Mode.LOST_CONTROL: M.MAV_STATE_CRITICAL}

# MAVLink FTP (https://mavlink.io/en/services/ftp.html): payload header
# seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251
FTP_OP_NAK = 129
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10
FTP_PATH_OPCODES = frozenset({3, 4, 8, 10, 11, 12, 13, 14})
"""ListDirectory, OpenFileRO, RemoveFile, RemoveDirectory, OpenFileWO, TruncateFile, Rename, CalcFileCRC32."""

Request = SetMode | SetAttitudeTarget


@cache
def flight_sw_version() -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | FIRMWARE_VERSION_TYPE."""
    try:
        version = metadata.version("pitchloop")
    except metadata.PackageNotFoundError:
        version = "0.0.0.dev"
    numbers = []
    for part in version.split(".")[:3]:
        digits = "".join(c for c in part if c.isdigit())
        numbers.append(int(digits or 0) & 0xFF)
    numbers += [0] * (3 - len(numbers))
    release = all(p.isdigit() for p in version.split("."))
    kind = M.FIRMWARE_VERSION_TYPE_OFFICIAL if release else M.FIRMWARE_VERSION_TYPE_DEV
    return numbers[0] << 24 | numbers[1] << 16 | numbers[2] << 8 | kind


def vehicle_heartbeat(v: VehicleState):
    """The vehicle's HEARTBEAT, the same on every link: mode as custom_mode, armed while ENGAGED."""
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if v.hil:
        base |= M.MAV_MODE_FLAG_HIL_ENABLED
    if v.mode == Mode.ENGAGED:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, base, custom_mode(v.mode),
                                       SYSTEM_STATUS[Mode(v.mode)], 3)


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


def pitch_from_quaternion(q: Sequence[float]) -> float | None:
    """Pitch of a (w, x, y, z) attitude quaternion, ZYX (yaw-pitch-roll) Euler; None if invalid."""
    w, x, y, z = (float(c) for c in q)
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2) or n2 < 1e-12:
        return None
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z) / n2)))


def quaternion_from_pitch(theta_rad: float) -> list[float]:
    return [math.cos(theta_rad / 2.0), 0.0, math.sin(theta_rad / 2.0), 0.0]


def pressure_altitude_m(static_pa: float) -> float:
    """ISA pressure altitude (troposphere and lower stratosphere), the VFR_HUD alt."""
    if not math.isfinite(static_pa) or static_pa <= 0.0:
        return float("nan")
    if static_pa >= P_TROPOPAUSE_PA:
        exponent = R_AIR_J_KG_K * LAPSE_K_M / units.G0_M_S2
        return T0_K / LAPSE_K_M * (1.0 - (static_pa / P0_PA) ** exponent)
    return TROPOPAUSE_M + R_AIR_J_KG_K * T_TROPOPAUSE_K / units.G0_M_S2 * math.log(P_TROPOPAUSE_PA / static_pa)


def ftp_nak_payload(request_payload: Sequence[int], error: int) -> bytes:
    """The NAK answering a MAVLink FTP request: seq + 1, same session, req_opcode = request opcode."""
    head = bytes(bytearray(request_payload[:FTP_HEADER.size])).ljust(FTP_HEADER.size, b"\0")
    seq, session, opcode, _size, _req, _burst, _pad, offset = FTP_HEADER.unpack(head)
    header = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_OP_NAK, 1, opcode, 0, 0, offset)
    return (header + bytes([error])).ljust(FTP_PAYLOAD_LEN, b"\0")


def link_host(url: str) -> str | None:
    """The host part of a network connection string (``udpin:0.0.0.0:14550`` -> ``0.0.0.0``); None for a
    serial device or a file. A bracketed IPv6 address loses its brackets."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme.lower() not in NETWORK_SCHEMES:
        return None
    host = rest.rsplit(":", 1)[0] if ":" in rest else rest
    return host.strip().strip("[]")


def is_loopback_host(host: str) -> bool:
    """127.0.0.0/8, ::1 or a loopback name; an empty host (every interface) or any other name is not."""
    if host.lower() in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def unsigned_control_warning(url: str, signed: bool) -> str | None:
    """The warning due for a ground-station link ``url``: None when signed or on loopback only.

    Unsigned control is accepted from any peer that claims an allowed system id, so it is
    safe only where no one else can send: this host. A serial device is warned about too,
    since a ground-station serial link is usually a telemetry radio.
    """
    if signed:
        return None
    host = link_host(url)
    if host is None:
        return f"unsigned control on serial link {url}: anyone on the radio can command; use --gcs-key"
    if is_loopback_host(host):
        return None
    return f"unsigned control on {url}: anyone who can reach it can command; use --gcs-key"


def _sysids(ids: Iterable[int] | None) -> frozenset[int]:
    """The control allowlist: system ids 1..255, at least one."""
    if ids is None:
        return DEFAULT_GCS_SYSIDS
    out = frozenset(int(i) for i in ids)
    bad = sorted(i for i in out if not 1 <= i <= 255)
    if not out or bad:
        raise ValueError(f"ground-station system ids must be 1..255 (at least one), got {sorted(out) or 'none'}")
    return out


def _f(x) -> float:
    """A telemetry value as a float (NaN when it is not a scalar)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _int_param(x: float) -> int | None:
    """A command parameter that must hold a whole number (message id, mode), else None."""
    x = float(x)
    if not math.isfinite(x) or x != round(x):
        return None
    return int(x)


class GroundStation:
    """One ground-station link: protocol answers, telemetry and the requests it carries."""

    def __init__(self, link: Link, params: ParamTable, vehicle: VehicleState,
                 rates_hz: Mapping[str, float] | None = None, require_signed: bool = False,
                 gcs_sysids: Iterable[int] | None = None, connect_warning: str | None = None,
                 wall_clock_s: Callable[[], float] = time.time) -> None:
        """``gcs_sysids``: the system ids whose requests may change the flight (default 255).
        ``connect_warning``: a STATUSTEXT WARNING sent once to each new peer system id.
        ``wall_clock_s``: Unix time [s] for SYSTEM_TIME (the flight computer's clock; no GPS)."""
        self.wall_clock_s = wall_clock_s
        self.link = link
        self.params = params
        self.vehicle = vehicle
        self.require_signed = require_signed
        self.gcs_sysids = _sysids(gcs_sysids)
        self.connect_warning = connect_warning
        self._warned: set[int] = set()
        self.last_heard_s: float | None = None
        """``now_s`` of the last message from a peer (for a link-loss monitor)."""
        self._next_due: dict[str, float] = {}
        self._announced_mode: Mode | None = None
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        for name, rate in (rates_hz or {}).items():
            self.set_rate(name, rate)
        self._t0_s: float | None = None
        self._texts = StatusTexts()
        self._badsig_seen = 0
        self._handlers: dict[str, Callable[[object], Request | None]] = {
            "HEARTBEAT": lambda msg: None,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "COMMAND_LONG": self._on_command,
            "COMMAND_INT": self._on_command,
            "SET_MODE": self._on_set_mode,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_COUNT": self._on_mission_upload,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "TIMESYNC": self._on_timesync,
        }
        self._refusals: dict[str, Callable[[object], None]] = {
            "PARAM_SET": self._refuse_param_set,
            "COMMAND_LONG": self._refuse_command,
            "COMMAND_INT": self._refuse_command,
            "SET_MODE": self._refuse_set_mode,
            "SET_ATTITUDE_TARGET": lambda msg: None,  # the protocol has no answer
            "MISSION_COUNT": self._refuse_mission,
            "MISSION_CLEAR_ALL": self._refuse_mission,
        }
        assert set(self._refusals) == CONTROL_TYPES == {M.mavlink_map[i].msgname for i in SIGNED_ONLY_IDS}
        self._builders: dict[str, Callable[[float], list]] = {
            "ATTITUDE": self._attitude,
            "VFR_HUD": self._vfr_hud,
            "ATTITUDE_TARGET": self._attitude_target,
            "SERVO_OUTPUT_RAW": self._servo_output_raw,
            "NAMED_VALUE_FLOAT": self._named_values,
        }

    # --- configuration -----------------------------------------------------------
    def set_rate(self, name: str, rate_hz: float) -> None:
        """Telemetry rate of one message [Hz]; 0 disables it."""
        if name not in DEFAULT_RATES_HZ:
            raise ValueError(f"telemetry rate for unknown message {name!r}; one of {', '.join(DEFAULT_RATES_HZ)}")
        r = float(rate_hz)
        if not math.isfinite(r) or not 0.0 <= r <= MAX_RATE_HZ:
            raise ValueError(f"telemetry rate of {name} must be in [0, {MAX_RATE_HZ:g}] Hz, got {rate_hz!r}")
        self.rates_hz[name] = r
        self._next_due.pop(name, None)

    # --- signing ---------------------------------------------------------------
    def allow_unsigned(self, mav, msg_id: int) -> bool:
        """pymavlink's allow_unsigned_callback: called for unsigned, badly signed and replayed packets.

        Returning False makes pymavlink drop the packet (BAD_DATA "Invalid signature").
        """
        if not self.require_signed or msg_id not in SIGNED_ONLY_IDS:
            return True
        self.vehicle.count("unsigned_rejected")
        self.link.counters.rx_rejected += 1
        return False

    def _sync_signing_counters(self) -> None:
        bad = self.link.mav.signing.badsig_count
        if bad > self._badsig_seen:
            self.vehicle.count("gcs_bad_signatures", bad - self._badsig_seen)
        self._badsig_seen = bad

    # --- input -------------------------------------------------------------------
    def handle(self, now_s: float) -> list[Request]:
        """Drain the link, answer every protocol request, and return the vehicle requests."""
        requests: list[Request] = []
        for msg in self.link.recv_all():
            request = self._dispatch(msg, now_s)
            if request is not None:
                requests.append(request)
        self._sync_signing_counters()
        return requests

    def _dispatch(self, msg, now_s: float) -> Request | None:
        kind = msg.get_type()
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID):
            self.vehicle.count("gcs_own_echo")
            return None
        self.last_heard_s = now_s
        self.vehicle.count("gcs_rx_unknown" if kind.startswith("UNKNOWN_") else f"gcs_rx_{kind}")
        self._warn_new_peer(msg.get_srcSystem())
        if not self._addressed_to_us(msg):
            self.vehicle.count("gcs_not_for_us")
            return None
        if self.require_signed and msg.get_msgId() in SIGNED_ONLY_IDS and not msg.get_signed():
            self.vehicle.count("unsigned_rejected")
            return None
        if not self.may_control(msg):
            self.vehicle.count("gcs_denied_sysid")
            self._refusals[kind](msg)
            return None
        handler = self._handlers.get(kind)
        if handler is None:
            self.vehicle.count(f"gcs_ignored_{kind}")
            return None
        return handler(msg)

    def may_control(self, msg) -> bool:
        """False for a request that would change the flight from a system id not in ``gcs_sysids``."""
        kind = msg.get_type()
        if kind not in CONTROL_TYPES or msg.get_srcSystem() in self.gcs_sysids:
            return True
        return kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command in READ_ONLY_COMMANDS

    def _warn_new_peer(self, system: int) -> None:
        if self.connect_warning and system not in self._warned:
            self._warned.add(system)
            self.statustext(M.MAV_SEVERITY_WARNING, self.connect_warning)

    # --- refusals: a request from a system id that may not control --------------------------
    def _refuse_param_set(self, msg) -> None:
        """The parameter protocol's answer to a rejected PARAM_SET: PARAM_VALUE with the unchanged value."""
        name = decode_param_id(msg.param_id)
        if name in self.params:
            self._send(self._param_value(name))

    def _refuse_command(self, msg) -> None:
        self._send(M.MAVLink_command_ack_message(msg.command, M.MAV_RESULT_DENIED, 0, 0,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))

    def _refuse_set_mode(self, msg) -> None:
        # Answered as an invalid SET_MODE is: a COMMAND_ACK for command 11, DENIED.
        self._send(M.MAVLink_command_ack_message(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED, 0, 0,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))

    def _refuse_mission(self, msg) -> None:
        self._send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                 M.MAV_MISSION_DENIED, msg.mission_type))

    @staticmethod
    def _addressed_to_us(msg) -> bool:
        system = getattr(msg, "target_system", None)
        component = getattr(msg, "target_component", None)
        return system in (None, 0, AUTOPILOT_SYSTEM_ID) and component in (None, 0, AUTOPILOT_COMPONENT_ID)

    def _send(self, msg) -> None:
        self.link.send(msg)

    # --- parameters ----------------------------------------------------------------
    def _param_value(self, name: str, value: float | None = None):
        """PARAM_VALUE of one parameter: INT32 for an integer one, REAL32 otherwise; the float field
        carries the value itself either way (``PARAM_ENCODE_C_CAST``, as ``CAPABILITIES`` says)."""
        names = list(self.params)
        v = self.params[name] if value is None else value
        return M.MAVLink_param_value_message(name.encode("ascii"), v, param_type(self.params.spec(name).integer),
                                             len(names), names.index(name))

    def _on_param_request_list(self, msg) -> None:
        for name in self.params:
            self._send(self._param_value(name))
        self.vehicle.count("gcs_param_lists")

    def _on_param_request_read(self, msg) -> None:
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
        self._send(self._param_value(name))

    def _on_param_set(self, msg) -> None:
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
            self._send(self._param_value(name))
            self.statustext(M.MAV_SEVERITY_WARNING, f"PARAM_SET rejected: {e.args[0] if e.args else e}")
            return
        self.vehicle.count("gcs_param_set")
        self._send(self._param_value(name))
        if stored != value:
            # An integer parameter keeps the whole number (ArduPilot's cast); say so, since the
            # sender compares the echo with what it sent and reports a mismatch without a reason.
            self.statustext(M.MAV_SEVERITY_NOTICE, f"{name} is a whole number: {value:g} stored as {stored:g}")

    # --- commands ------------------------------------------------------------------
    def _on_command(self, msg) -> Request | None:
        result, followups, request = self._command(msg.command, msg.param1, msg.param2)
        self.vehicle.count({M.MAV_RESULT_ACCEPTED: "gcs_cmd_accepted", M.MAV_RESULT_UNSUPPORTED: "gcs_cmd_unsupported"}
                           .get(result, "gcs_cmd_denied"))
        self._send(M.MAVLink_command_ack_message(msg.command, result, 0, 0,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))
        for m in followups:
            self._send(m)
        return request

    def _command(self, command: int, param1: float, param2: float) -> tuple[int, list, Request | None]:
        """(MAV_RESULT, messages to send after the ACK, request) for one command."""
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            msg_id = _int_param(param1)
            if msg_id is None:
                return M.MAV_RESULT_DENIED, [], None
            messages = self._requested_message(msg_id)
            if messages is None:
                return M.MAV_RESULT_DENIED, [], None
            if not messages:
                return M.MAV_RESULT_TEMPORARILY_REJECTED, [], None
            return M.MAV_RESULT_ACCEPTED, messages, None
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return M.MAV_RESULT_ACCEPTED, [self._autopilot_version()], None
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            # Armed is ENGAGED (the heartbeat's SAFETY_ARMED flag): arm and disarm are mode requests,
            # with a mode change's checks (``FlightComputer.apply``); param2 (force) changes nothing.
            arm = _int_param(param1)
            if arm not in (0, 1):
                return M.MAV_RESULT_DENIED, [], None
            return M.MAV_RESULT_ACCEPTED, [], SetMode(Mode.ENGAGED if arm else Mode.STANDBY)
        if command == M.MAV_CMD_GET_HOME_POSITION:
            return M.MAV_RESULT_ACCEPTED, [self._home_position()], None
        if command == M.MAV_CMD_DO_SET_MODE:
            mode = self._mode_from(param1, param2)
            if mode is None:
                self.vehicle.count("gcs_mode_rejected")
                return M.MAV_RESULT_DENIED, [], None
            return M.MAV_RESULT_ACCEPTED, [], SetMode(mode)
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(param1, param2), [], None
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            msg_id = _int_param(param1)
            if msg_id is None or (msg_id not in TELEMETRY_IDS and msg_id != M.MAVLINK_MSG_ID_HEARTBEAT):
                return M.MAV_RESULT_DENIED, [], None
            return M.MAV_RESULT_ACCEPTED, [M.MAVLink_message_interval_message(msg_id, self._interval_us(msg_id))], None
        return M.MAV_RESULT_UNSUPPORTED, [], None

    def _requested_message(self, msg_id: int) -> list | None:
        """MAV_CMD_REQUEST_MESSAGE: the messages to send, [] if not available now, None if unsupported."""
        if msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return [self._autopilot_version()]
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return [self._heartbeat()]
        if msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
            return [self._sys_status()]
        if msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
            return [self._home_position()]
        if msg_id == M.MAVLINK_MSG_ID_SYSTEM_TIME:
            return [self._system_time()]
        name = TELEMETRY_IDS.get(msg_id)
        if name is None:
            return None
        return self._builders[name](self._time_s(None))

    @staticmethod
    def _mode_from(base_mode: float, requested: float) -> Mode | None:
        """A mode request is valid only with CUSTOM_MODE_ENABLED and the custom mode of STANDBY,
        ENGAGED or FAILSAFE (``autopilot/modes.py``; not LOST_CONTROL)."""
        base, custom = _int_param(base_mode), _int_param(requested)
        if base is None or custom is None or not base & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return None
        mode = mode_from_custom(custom)
        # LOST_CONTROL is the watchdog's verdict, never a request.
        return None if mode == Mode.LOST_CONTROL else mode

    def _interval_us(self, msg_id: int) -> int:
        if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
            return int(HEARTBEAT_PERIOD_S * 1e6)
        rate = self.rates_hz[TELEMETRY_IDS[msg_id]]
        return int(round(1e6 / rate)) if rate > 0 else -1

    def _set_message_interval(self, param1: float, param2: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: interval_us > 0, 0 = default rate, -1 = off."""
        msg_id, interval = _int_param(param1), _int_param(param2)
        if msg_id not in TELEMETRY_IDS or interval is None or interval < -1:
            return M.MAV_RESULT_DENIED
        name = TELEMETRY_IDS[msg_id]
        if interval == 0:
            rate = DEFAULT_RATES_HZ[name]
        elif interval == -1:
            rate = 0.0
        else:
            rate = min(1e6 / interval, MAX_RATE_HZ)
        self.set_rate(name, rate)
        return M.MAV_RESULT_ACCEPTED

    def _autopilot_version(self):
        return M.MAVLink_autopilot_version_message(
            CAPABILITIES, flight_sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)

    # --- modes and attitude targets --------------------------------------------------
    def _on_set_mode(self, msg) -> Request | None:
        mode = self._mode_from(msg.base_mode, msg.custom_mode)
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id (11).
        result = M.MAV_RESULT_DENIED if mode is None else M.MAV_RESULT_ACCEPTED
        self._send(M.MAVLink_command_ack_message(M.MAVLINK_MSG_ID_SET_MODE, result, 0, 0,
                                                 msg.get_srcSystem(), msg.get_srcComponent()))
        if mode is None:
            self.vehicle.count("gcs_mode_rejected")
            return None
        return SetMode(mode)

    def _on_set_attitude_target(self, msg) -> Request | None:
        """Pitch command from the quaternion; bounding is the pitch loop's (it clips to PTCH_CMD_*)."""
        if msg.type_mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self.vehicle.count("gcs_attitude_target_rejected")
            return None
        theta_c = pitch_from_quaternion(msg.q)
        rate = None
        if not msg.type_mask & M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE:
            rate = float(msg.body_pitch_rate)
            if not math.isfinite(rate):
                theta_c = None
        if theta_c is None:
            self.vehicle.count("gcs_attitude_target_rejected")
            return None
        return SetAttitudeTarget(theta_c, rate)

    # --- mission and FTP: answered empty so ground stations move on ---------------------
    def _on_mission_request_list(self, msg) -> None:
        self._send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                   msg.mission_type))

    def _on_mission_upload(self, msg) -> None:
        self._send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                 M.MAV_MISSION_UNSUPPORTED, msg.mission_type))

    def _on_mission_clear_all(self, msg) -> None:
        self._send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(),
                                                 M.MAV_MISSION_ACCEPTED, msg.mission_type))

    def _on_ftp(self, msg) -> None:
        opcode = msg.payload[3] if len(msg.payload) > 3 else 0
        error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPCODES else FTP_ERR_FAIL
        self._send(M.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), ftp_nak_payload(msg.payload, error)))
        self.vehicle.count("gcs_ftp_nak")

    # --- output --------------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT in <= 50-char chunks; a multi-chunk text shares one nonzero id, chunk_seq 0, 1, ..."""
        for msg in self._texts.messages(severity, text):
            self._send(msg)

    def publish(self, now_s: float) -> None:
        """HEARTBEAT, SYS_STATUS and SYSTEM_TIME at 1 Hz and on each mode change, telemetry at
        ``rates_hz``; call it often (e.g. each poll)."""
        if self._t0_s is None:
            self._t0_s = now_s
        # A mode change is announced at once: a ground station (and a log) sees it before the next 1 Hz beat.
        changed = self.vehicle.mode != self._announced_mode
        if self._due("HEARTBEAT", now_s, HEARTBEAT_PERIOD_S) or changed:
            self._announced_mode = self.vehicle.mode
            self._send(self._heartbeat())
            self._send(self._sys_status())
            self._send(self._system_time())
        for name, rate in self.rates_hz.items():
            if rate > 0.0 and self._due(name, now_s, 1.0 / rate):
                for m in self._builders[name](self._time_s(now_s)):
                    self._send(m)

    def _due(self, key: str, now_s: float, period_s: float) -> bool:
        """True when ``key`` is due; keeps the average rate, resynchronises after a stall."""
        due = self._next_due.get(key)
        if due is not None and now_s < due:
            return False
        self._next_due[key] = now_s + period_s if due is None or now_s - due >= period_s else due + period_s
        return True

    def _time_s(self, now_s: float | None) -> float:
        """Telemetry timestamps: the loop's sensor time when there is one, else time since the first publish."""
        loop = self.vehicle.loop
        if loop is not None:
            return _f(loop.time_s)
        if now_s is None or self._t0_s is None:
            return 0.0
        return now_s - self._t0_s

    def _heartbeat(self):
        return vehicle_heartbeat(self.vehicle)

    def _sys_status(self):
        v = self.vehicle
        health = PRESENT_BITS
        if not v.sensors_healthy:
            health &= ~SENSOR_BITS
        if v.mode == Mode.FAILSAFE:
            health &= ~M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        c = self.link.counters
        received = c.rx_messages + c.rx_bad
        drop_c_pct = int(round(10000 * c.rx_bad / received)) if received else 0
        # No fence, but MAVProxy (like ArduPilot's own SYS_STATUS) reads a clear GEOFENCE health
        # bit as a breach whether or not a fence is present: report the fence healthy.
        health |= M.MAV_SYS_STATUS_GEOFENCE
        return M.MAVLink_sys_status_message(PRESENT_BITS, PRESENT_BITS, health, 0, 0xFFFF, -1, -1,
                                            drop_c_pct, min(c.rx_bad, 0xFFFF), 0, 0, 0, 0)

    def _system_time(self):
        """SYSTEM_TIME: the host's Unix time (0 if it reads before 2020: a clock never set) and the boot time."""
        unix_s = self.wall_clock_s()
        unix_us = int(unix_s * 1e6) if math.isfinite(unix_s) and unix_s > UNIX_2020_S else 0
        return M.MAVLink_system_time_message(unix_us, self._ms(self._time_s(None)))

    def _home_position(self):
        """HOME_POSITION: pitchloop has no position source, so latitude and longitude are 0 (unknown)
        and the altitude is the pressure altitude of the current air data (0 before any); a ground
        station that asks for home (MAVProxy every 2 s until it has one) gets an answer."""
        loop = self.vehicle.loop
        alt_m = pressure_altitude_m(_f(loop.air.static_pa)) if loop is not None else 0.0
        alt_mm = int(round(alt_m * 1000.0)) if math.isfinite(alt_m) else 0
        return M.MAVLink_home_position_message(0, 0, alt_mm, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                                               int(max(self._time_s(None), 0.0) * 1e6))

    def _on_timesync(self, msg) -> None:
        """TIMESYNC: a request (tc1 = 0) is answered with our time in tc1 and the request's ts1
        (the MAVLink timesync protocol, as MAVProxy's ``ping`` uses it); answers are not ours to answer."""
        if msg.tc1 != 0:
            return
        self._send(M.MAVLink_timesync_message(int(self.wall_clock_s() * 1e9), msg.ts1))

    # --- telemetry builders: each returns the messages to send ([] when there is nothing) -------
    @staticmethod
    def _ms(t_s: float) -> int:
        return int(max(t_s, 0.0) * 1000.0) & 0xFFFFFFFF

    def _attitude(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        return [M.MAVLink_attitude_message(self._ms(t_s), 0.0, _f(loop.theta_rad), 0.0, 0.0, _f(loop.q_rad_s), 0.0)]

    def _vfr_hud(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        tas = _f(loop.air.true_airspeed_m_s)
        return [M.MAVLink_vfr_hud_message(tas, tas, 0, 0, pressure_altitude_m(_f(loop.air.static_pa)), 0.0)]

    def _attitude_target(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        mask = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                | M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        return [M.MAVLink_attitude_target_message(self._ms(t_s), mask, quaternion_from_pitch(_f(loop.theta_c_rad)),
                                                  0.0, _f(loop.dtheta_c_rad_s), 0.0, 0.0)]

    def _servo_output_raw(self, t_s: float) -> list:
        # Channel 2 is the stabiliser (as on the sim link); unused channels report 0 (= not in use).
        t_us = int(max(t_s, 0.0) * 1e6) & 0xFFFFFFFF
        return [M.MAVLink_servo_output_raw_message(t_us, 0, 0, command_to_pwm_us(self.vehicle.u_rad),
                                                   0, 0, 0, 0, 0, 0)]

    def named_values(self) -> dict[str, float]:
        """What NAMED_VALUE_FLOAT carries now (names <= 10 chars): the engaged law's own terms
        (``ControlStatus.terms``, whichever law it is), then the loop's gain schedule K1, K2
        (eqs. 19-20) and air data, engaged or not."""
        loop = self.vehicle.loop
        if loop is None:
            return {}
        out = dict(loop.controller.terms) if loop.controller is not None else {}
        out.update(K1=loop.gains.K1, K2=loop.gains.K2, p_psf=loop.air.p_psf, mach=loop.air.mach)
        return {name: _f(value) for name, value in out.items()}

    def _named_values(self, t_s: float) -> list:
        ms = self._ms(t_s)
        return [M.MAVLink_named_value_float_message(ms, name.encode("ascii")[:NAME_MAX], value)
                for name, value in self.named_values().items()]
