"""Commands and modes: COMMAND_LONG / COMMAND_INT, SET_MODE and SET_ATTITUDE_TARGET.

Every command is answered by a COMMAND_ACK (then, for a request for a message, that
message). Requests that change the vehicle (``SetMode``: a mode or arm/disarm;
``SetAttitudeTarget``) are returned to the caller, the flight computer, which decides;
this module only reads ``VehicleState``. Telemetry intervals and requested messages are
the ``Telemetry``'s; AUTOPILOT_VERSION is answered here.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from importlib import metadata

from autopilot.core.geometry import pitch_from_quaternion
from autopilot.gcs.telemetry import (
    BEAT_IDS,
    DEFAULT_RATES_HZ,
    HEARTBEAT_PERIOD_S,
    MAX_RATE_HZ,
    TELEMETRY_IDS,
    Telemetry,
    available_modes,
)
from autopilot.vehicle.modes import REQUESTABLE, Mode, mode_from_custom
from autopilot.vehicle.state import SetAttitudeTarget, SetMode, VehicleState
from autopilot.wire.link import MAVLINK, Link

INT32_MAX = 2**31 - 1

Request = SetMode | SetAttitudeTarget
"""What a ground-station message can ask of the vehicle; the flight computer decides."""
CommandResult = tuple[int, list, Request | None]
"""(MAV_RESULT, messages to send after the ACK, request) of one command."""

CAPABILITIES = (MAVLINK.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | MAVLINK.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | MAVLINK.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | MAVLINK.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET)
"""AUTOPILOT_VERSION capabilities; no FTP and no mission bits: those protocols are answered empty."""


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
    kind = MAVLINK.FIRMWARE_VERSION_TYPE_OFFICIAL if release else MAVLINK.FIRMWARE_VERSION_TYPE_DEV
    return numbers[0] << 24 | numbers[1] << 16 | numbers[2] << 8 | kind


def autopilot_version():
    return MAVLINK.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18)


def _int_param(x: float) -> int | None:
    """A command parameter that must hold a whole number (message id, mode), else None."""
    x = float(x)
    if not math.isfinite(x) or x != round(x):
        return None
    return int(x)


def mode_from(base_mode: float, requested: float) -> Mode | None:
    """A mode request is valid only with CUSTOM_MODE_ENABLED and the custom mode of STANDBY or
    ENGAGED (``autopilot/vehicle/modes.py``): FAILSAFE and LOST_CONTROL are the vehicle's verdicts, never a
    request, and a number the vehicle has no mode for is refused."""
    base, custom = _int_param(base_mode), _int_param(requested)
    if base is None or custom is None or not 0 <= base <= 255 or not base & MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return None  # base_mode is a uint8 of MAV_MODE_FLAG bits
    mode = mode_from_custom(custom)
    return mode if mode in REQUESTABLE else None


class CommandProtocol:
    """COMMAND_LONG, COMMAND_INT, SET_MODE and SET_ATTITUDE_TARGET for one link."""

    def __init__(self, link: Link, vehicle: VehicleState, telemetry: Telemetry) -> None:
        self.link = link
        self.vehicle = vehicle
        self.telemetry = telemetry
        self._commands: dict[int, Callable[[float, float], CommandResult]] = {
            MAVLINK.MAV_CMD_REQUEST_MESSAGE: self._request_message,
            MAVLINK.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._capabilities,
            MAVLINK.MAV_CMD_COMPONENT_ARM_DISARM: self._arm_disarm,
            MAVLINK.MAV_CMD_DO_SET_MODE: self._do_set_mode,
            MAVLINK.MAV_CMD_SET_MESSAGE_INTERVAL: self._set_message_interval,
            MAVLINK.MAV_CMD_GET_MESSAGE_INTERVAL: self._get_message_interval,
        }

    def handlers(self) -> dict[str, Callable[[object], Request | None]]:
        return {"COMMAND_LONG": self.on_command, "COMMAND_INT": self.on_command, "SET_MODE": self.on_set_mode,
                "SET_ATTITUDE_TARGET": self.on_set_attitude_target}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {"COMMAND_LONG": self.refuse_command, "COMMAND_INT": self.refuse_command,
                "SET_MODE": self.refuse_set_mode,
                "SET_ATTITUDE_TARGET": lambda msg: None}  # the protocol has no answer

    # --- commands ------------------------------------------------------------------
    def on_command(self, msg) -> Request | None:
        result, followups, request = self.command(msg.command, msg.param1, msg.param2)
        self.vehicle.count({MAVLINK.MAV_RESULT_ACCEPTED: "gcs_cmd_accepted",
                            MAVLINK.MAV_RESULT_UNSUPPORTED: "gcs_cmd_unsupported"}.get(result, "gcs_cmd_denied"))
        self._ack(msg, msg.command, result)
        for m in followups:
            self.link.send(m)
        return request

    def command(self, command: int, param1: float, param2: float) -> CommandResult:
        """(MAV_RESULT, messages to send after the ACK, request) for one command."""
        run = self._commands.get(command)
        if run is None:
            return MAVLINK.MAV_RESULT_UNSUPPORTED, [], None
        return run(param1, param2)

    def _request_message(self, param1: float, param2: float) -> CommandResult:
        msg_id = _int_param(param1)
        if msg_id is None:
            return MAVLINK.MAV_RESULT_DENIED, [], None
        if msg_id == MAVLINK.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return MAVLINK.MAV_RESULT_ACCEPTED, [autopilot_version()], None
        if msg_id == MAVLINK.MAVLINK_MSG_ID_AVAILABLE_MODES:  # param2: the mode's 1-based index, 0 (or unused) all
            index = _int_param(0.0 if math.isnan(param2) else param2)
            modes = available_modes(index) if index is not None else []
            return (MAVLINK.MAV_RESULT_ACCEPTED, modes, None) if modes else (MAVLINK.MAV_RESULT_DENIED, [], None)
        messages = self.telemetry.requested(msg_id)
        if messages is None:
            return MAVLINK.MAV_RESULT_DENIED, [], None
        if not messages:
            return MAVLINK.MAV_RESULT_TEMPORARILY_REJECTED, [], None
        return MAVLINK.MAV_RESULT_ACCEPTED, messages, None

    def _capabilities(self, param1: float, param2: float) -> CommandResult:
        return MAVLINK.MAV_RESULT_ACCEPTED, [autopilot_version()], None

    def _arm_disarm(self, param1: float, param2: float) -> CommandResult:
        # Armed is ENGAGED (the heartbeat's SAFETY_ARMED flag): arm and disarm are mode requests,
        # with a mode change's checks (``FlightComputer.apply``); param2 (force) changes nothing.
        arm = _int_param(param1)
        if arm not in (0, 1):
            return MAVLINK.MAV_RESULT_DENIED, [], None
        mode = Mode.ENGAGED if arm else Mode.STANDBY
        return self._mode_result(mode), [], SetMode(mode, self.vehicle.mode_refusal(mode))

    def _do_set_mode(self, param1: float, param2: float) -> CommandResult:
        mode = mode_from(param1, param2)
        if mode is None:
            self.vehicle.count("gcs_mode_rejected")
            return MAVLINK.MAV_RESULT_DENIED, [], None
        return self._mode_result(mode), [], SetMode(mode, self.vehicle.mode_refusal(mode))

    def _get_message_interval(self, param1: float, param2: float) -> CommandResult:
        msg_id = _int_param(param1)
        if msg_id is None or (msg_id not in TELEMETRY_IDS and msg_id not in BEAT_IDS):
            return MAVLINK.MAV_RESULT_DENIED, [], None
        interval = MAVLINK.MAVLink_message_interval_message(msg_id, self.telemetry.interval_us(msg_id))
        return MAVLINK.MAV_RESULT_ACCEPTED, [interval], None

    def _set_message_interval(self, param1: float, param2: float) -> CommandResult:
        """MAV_CMD_SET_MESSAGE_INTERVAL: interval_us > 0, 0 = default rate, -1 = off. The beat's
        messages (HEARTBEAT, SYS_STATUS, ...) keep 1 Hz: asking for that (or the default) is
        accepted, any other interval DENIED; a message the vehicle does not send is DENIED."""
        msg_id, interval = _int_param(param1), _int_param(param2)
        if interval == INT32_MAX + 1:
            interval = INT32_MAX  # the largest interval a sender can mean: 2^31 - 1 travels as float32 2^31
        if msg_id in BEAT_IDS:
            keeps = interval in (0, int(HEARTBEAT_PERIOD_S * 1e6))
            return (MAVLINK.MAV_RESULT_ACCEPTED if keeps else MAVLINK.MAV_RESULT_DENIED), [], None
        if msg_id not in TELEMETRY_IDS or interval is None or not -1 <= interval <= INT32_MAX:
            return MAVLINK.MAV_RESULT_DENIED, [], None
        name = TELEMETRY_IDS[msg_id]
        if interval == 0:
            rate = DEFAULT_RATES_HZ[name]
        elif interval == -1:
            rate = 0.0
        else:
            rate = min(1e6 / interval, MAX_RATE_HZ)
        self.telemetry.set_rate(name, rate)
        return MAVLINK.MAV_RESULT_ACCEPTED, [], None

    # --- modes and attitude targets --------------------------------------------------
    def on_set_mode(self, msg) -> Request | None:
        mode = mode_from(msg.base_mode, msg.custom_mode)
        # ArduPilot answers SET_MODE with a COMMAND_ACK whose command is the message id (11).
        self._ack(msg, MAVLINK.MAVLINK_MSG_ID_SET_MODE,
                  MAVLINK.MAV_RESULT_DENIED if mode is None else self._mode_result(mode))
        if mode is None:
            self.vehicle.count("gcs_mode_rejected")
            return None
        return SetMode(mode, self.vehicle.mode_refusal(mode))

    def _mode_result(self, mode: Mode) -> int:
        """The ACK of a valid mode request, as the flight computer will decide it
        (``VehicleState.mode_refusal``; it says why in a STATUSTEXT): ENGAGED before a loss of control
        has cleared is TEMPORARILY_REJECTED, the rest ACCEPTED."""
        if self.vehicle.mode_refusal(mode):
            return MAVLINK.MAV_RESULT_TEMPORARILY_REJECTED
        return MAVLINK.MAV_RESULT_ACCEPTED

    def on_set_attitude_target(self, msg) -> Request | None:
        """Pitch command from the quaternion; bounding is the pitch loop's (it clips to PTCH_CMD_*)."""
        if msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            self.vehicle.count("gcs_attitude_target_rejected")
            return None
        theta_c = pitch_from_quaternion(msg.q)
        rate = None
        if not msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE:
            rate = float(msg.body_pitch_rate)
            if not math.isfinite(rate):
                theta_c = None
        if theta_c is None:
            self.vehicle.count("gcs_attitude_target_rejected")
            return None
        return SetAttitudeTarget(theta_c, rate)

    # --- refusals: from a system id that may not control ------------------------------
    def refuse_command(self, msg) -> None:
        self._ack(msg, msg.command, MAVLINK.MAV_RESULT_DENIED)

    def refuse_set_mode(self, msg) -> None:
        # Answered as an invalid SET_MODE is: a COMMAND_ACK for command 11, DENIED.
        self._ack(msg, MAVLINK.MAVLINK_MSG_ID_SET_MODE, MAVLINK.MAV_RESULT_DENIED)

    def _ack(self, msg, command: int, result: int) -> None:
        self.link.send(MAVLINK.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(),
                                                     msg.get_srcComponent()))
