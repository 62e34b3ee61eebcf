"""Named signals from MAVLink messages: the one place the tools decode a vehicle's flight.

``report``, ``replay refly`` and the monitor all read a flight through this module.
Details: docs/user_guide.md, section "Module notes: tools/logs/signals.py".
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

from pymavlink import mavutil

from autopilot.core.geometry import pitch_from_quaternion
from autopilot.gcs.params import INTEGER_TYPES, wire_to_int
from autopilot.vehicle.modes import Mode, mode_from_custom
from autopilot.wire.dialect import MAVLINK
from autopilot.wire.frames import SERVO_LIMIT_RAD, PwmMap
from autopilot.wire.sim_link import CONTROL_DTHETA_C, CONTROL_THETA_C, CONTROL_U, SIM_SYSTEM_ID
from tools.logs.reader import (
    NOT_VEHICLE_TYPES,
    TIME_FIELDS,
    BootClock,
    TlogReader,
    TlogSummary,
    enum_name,
    is_vehicle_heartbeat,
)

ARMED = MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED
HOLDS_ATTITUDE = (MAVLINK.MAV_MODE_FLAG_STABILIZE_ENABLED | MAVLINK.MAV_MODE_FLAG_GUIDED_ENABLED
                  | MAVLINK.MAV_MODE_FLAG_AUTO_ENABLED)
"""base_mode flags that say the autopilot, not the pilot, holds the attitude."""
PILOT_MODES = frozenset({"MANUAL", "ACRO", "TRAINING"})
"""Modes in which the pilot, not an attitude loop, flies the pitch, whatever base_mode says
(ArduSub sets STABILIZE_ENABLED in MANUAL)."""
PWM_UNUSED = (0, 65535)
"""SERVO_OUTPUT_RAW values of a channel not in use."""
ELEVATOR_FUNCTION = 19
"""ArduPilot's SERVOn_FUNCTION of the elevator."""
DEFAULT_CHANNEL = 2
SERVO_OUTPUT_CHANNELS = 16
"""SERVO_OUTPUT_RAW's servo1_raw..servo16_raw: an elevator on ArduPilot's SERVO17..32 is not in it."""
"""The elevator's output on ArduPlane's default layout, and pitchloop's."""
NAMED = ("sigma", "K1", "K2", "p_psf", "mach")
"""NAMED_VALUE_FLOAT names that are signals (what pitchloop's ground-station link sends)."""
UNKNOWN_MODE = "(no HEARTBEAT yet)"
REBOOT_BACK_US = 1_000_000
"""A sender's boot clock going back by more than this is a reboot (less is reordering)."""


# --- vehicle types ---------------------------------------------------------------------------
def _mav_types(*names: str) -> frozenset[int]:
    """The MAV_TYPE values of these names the dialect has (MAVLink renamed some VTOL types)."""
    return frozenset(getattr(MAVLINK, "MAV_TYPE_" + n) for n in names if hasattr(MAVLINK, "MAV_TYPE_" + n))


VTOL_TYPES = _mav_types("VTOL_DUOROTOR", "VTOL_QUADROTOR", "VTOL_TILTROTOR", "VTOL_RESERVED2", "VTOL_RESERVED3",
                        "VTOL_RESERVED4", "VTOL_RESERVED5", "VTOL_TAILSITTER_DUOROTOR", "VTOL_TAILSITTER_QUADROTOR",
                        "VTOL_FIXEDROTOR", "VTOL_TAILSITTER", "VTOL_TILTWING")
"""MAV_TYPE_VTOL_* 19-25 by their names old and new: wings that also hover (not the gyrodyne, a rotorcraft)."""
FIXED_WING_TYPES = VTOL_TYPES | {MAVLINK.MAV_TYPE_FIXED_WING}
UNSAID_TYPES = frozenset({MAVLINK.MAV_TYPE_GENERIC})
"""A type that says nothing of the airframe: judged as a fixed wing, as a log without a HEARTBEAT is."""
HOVER_MODES = frozenset(n for n, name in mavutil.mode_mapping_apm.items() if name.startswith("Q"))
"""ArduPlane's Q-modes (QSTABILIZE 17 .. QACRO 23, from pymavlink's table): a quadplane on its lift motors."""
_FAMILIES = ((mavutil.mode_mapping_acm, "a copter or helicopter"), (mavutil.mode_mapping_rover, "a rover or boat"),
             (mavutil.mode_mapping_sub, "a submarine"), (mavutil.mode_mapping_tracker, "an antenna tracker"),
             (mavutil.mode_mapping_blimp, "a blimp"))
"""What pymavlink's mode table of a MAV_TYPE (``AP_MAV_TYPE_MODE_MAP_DEFAULT``) says the vehicle is."""


@dataclass(frozen=True)
class VehicleType:
    """What a vehicle's HEARTBEAT says it is (``type``, ``autopilot``; None: no HEARTBEAT), and
    whether a fixed-wing pitch loop's metrics can apply to it."""

    mav_type: int | None = None
    autopilot: int | None = None

    @property
    def fixed_wing(self) -> bool:
        """A fixed wing or VTOL (judged in its fixed-wing modes), or a type that says nothing (judged)."""
        return self.mav_type is None or self.mav_type in FIXED_WING_TYPES or self.mav_type in UNSAID_TYPES

    def describe(self) -> str:
        if self.mav_type is None:
            return "type unknown (no HEARTBEAT)"
        return (f"MAV_TYPE_{enum_name('MAV_TYPE', self.mav_type)} ({self.mav_type}), "
                f"MAV_AUTOPILOT_{enum_name('MAV_AUTOPILOT', self.autopilot)} ({self.autopilot})")

    def not_fixed_wing(self) -> str:
        """Why nothing of this vehicle is judged (empty when its fixed-wing flight may be)."""
        if self.fixed_wing:
            return ""
        table = mavutil.AP_MAV_TYPE_MODE_MAP_DEFAULT.get(self.mav_type)
        family = next((words for t, words in _FAMILIES if t is table), "")
        if self.mav_type in NOT_VEHICLE_TYPES:
            family = "not a vehicle (a ground station or a peripheral)"
        what = f"MAV_TYPE_{enum_name('MAV_TYPE', self.mav_type)}" + (f", {family}" if family else "")
        return f"not a fixed-wing pitch loop: {what}"

    def hovers_in(self, custom_mode: int | None) -> bool:
        """A quadplane's Q-mode: ArduPilot on a fixed wing or VTOL in one of ``HOVER_MODES``."""
        return (self.mav_type in FIXED_WING_TYPES and self.autopilot == MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA
                and custom_mode in HOVER_MODES)

    def not_judged(self, custom_mode: int | None) -> str:
        """Why a mode of this vehicle is no pitch control to judge (empty: it is, when engaged)."""
        if self.hovers_in(custom_mode):
            return "hover/VTOL: a quadplane's Q-mode, flown on its lift motors, not by the fixed-wing pitch loop"
        return self.not_fixed_wing()


def vehicle_type(summary: TlogSummary, sysid: int) -> VehicleType:
    """The type a log's system sent in its (latest vehicle) HEARTBEAT (``SystemInfo``)."""
    info = summary.systems.get(sysid)
    return VehicleType() if info is None else VehicleType(info.mav_type, info.autopilot)


# --- modes -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class FlightMode:
    """A vehicle's mode as the tools show it, and whether a pitch loop flies in it."""

    name: str
    armed: bool
    engaged: bool
    not_judged: str = ""
    """Why no pitch loop is judged in this mode whatever it holds (``VehicleType.not_judged``)."""


def is_pitchloop_heartbeat(autopilot: int | None, custom_mode: int | None) -> bool:
    """pitchloop's HEARTBEAT: MAV_AUTOPILOT_GENERIC with one of its custom modes (autopilot/vehicle/modes.py)."""
    return (autopilot == MAVLINK.MAV_AUTOPILOT_GENERIC and custom_mode is not None
            and mode_from_custom(custom_mode) is not None)


def mode_name(mav_type: int, autopilot: int, base_mode: int, custom_mode: int) -> str:
    """pitchloop's mode names for a pitchloop vehicle; else pymavlink's (ArduPilot's, PX4's) names,
    or ``custom N`` where it has none."""
    if is_pitchloop_heartbeat(autopilot, custom_mode):
        return mode_from_custom(custom_mode).name
    hb = MAVLINK.MAVLink_heartbeat_message(mav_type, autopilot, base_mode, custom_mode, 0, 3)
    try:
        name = str(mavutil.mode_string_v10(hb))
    except Exception:  # noqa: BLE001 - pymavlink's tables raise on odd types; a name is a nicety
        name = ""
    if name.startswith("Mode(") and autopilot == MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA and mav_type in VTOL_TYPES:
        name = mavutil.mode_mapping_apm.get(custom_mode, name)  # pymavlink's table has VTOL 19-21 only
    return f"custom {custom_mode}" if not name or name.startswith("Mode(") else name


def heartbeat_mode(msg) -> FlightMode:
    """The mode a vehicle's HEARTBEAT reports."""
    armed = bool(msg.base_mode & ARMED)
    if is_pitchloop_heartbeat(msg.autopilot, msg.custom_mode):
        mode = mode_from_custom(msg.custom_mode)
        return FlightMode(mode.name, armed, mode == Mode.ENGAGED)
    name = mode_name(msg.type, msg.autopilot, msg.base_mode, msg.custom_mode)
    holds = bool(msg.base_mode & HOLDS_ATTITUDE) and name not in PILOT_MODES
    why = VehicleType(msg.type, msg.autopilot).not_judged(msg.custom_mode)
    return FlightMode(name, armed, armed and holds and not why, why)


# --- the servo channel -------------------------------------------------------------------------
@dataclass(frozen=True)
class ServoChannel:
    """Which SERVO_OUTPUT_RAW channel is the stabiliser, its PWM map, and where both came from."""

    number: int = DEFAULT_CHANNEL
    pwm: PwmMap = field(default_factory=PwmMap)
    how: str = "the default channel 2, PWM 1000 / 1500 / 2000 us"

    @property
    def field_name(self) -> str:
        return f"servo{self.number}_raw"


def servo_channel(params: dict[str, float], number: int | None = None, min_us: float | None = None,
                  max_us: float | None = None, trim_us: float | None = None,
                  reversed: bool = False) -> ServoChannel:
    """The stabiliser's channel: flags first, then the log's parameters (ArduPilot's
    SERVOn_FUNCTION = 19 for the elevator, SERVOn_MIN/TRIM/MAX/REVERSED), then the defaults.

    ``min_us``/``max_us`` are the PWM at -/+SERVO_LIMIT_RAD: given high to low they reverse the
    channel; ``reversed`` (``--reversed``) reverses it again on top of the log's setting."""
    how: list[str] = []
    if number is None:
        elevators = sorted(int(name[5:-9]) for name, v in params.items()
                           if name.startswith("SERVO") and name.endswith("_FUNCTION") and name[5:-9].isdecimal()
                           and int(v) == ELEVATOR_FUNCTION and 1 <= int(name[5:-9]) <= SERVO_OUTPUT_CHANNELS)
        number = elevators[0] if elevators else DEFAULT_CHANNEL
        how.append(f"channel {number} (SERVO{number}_FUNCTION = {ELEVATOR_FUNCTION}, elevator, in the log)"
                   if elevators else f"channel {number} (the default)")
    else:
        how.append(f"channel {number} (--channel)")
    prefix = f"SERVO{number}_"
    if not any(name.startswith("SERVO") for name in params) and f"RC{number}_MIN" in params:
        prefix = f"RC{number}_"  # ArduPilot before 3.8 (Plane) / 3.5 (Copter): outputs set by RCn_*, RCn_REV = -1
    log_min, log_max, log_trim = (params.get(prefix + k) for k in ("MIN", "MAX", "TRIM"))
    log_reversed = (bool(params.get(prefix + "REVERSED", 0.0)) if prefix.startswith("SERVO")
                    else params.get(prefix + "REV", 1.0) < 0.0)
    if (log_min, log_max, log_trim) != (None, None, None) or log_reversed:
        how.append(f"{prefix}MIN/TRIM/MAX/{'REVERSED' if prefix.startswith('SERVO') else 'REV'} from the log")
    lo = min_us if min_us is not None else (log_min if log_min is not None else 1000.0)
    hi = max_us if max_us is not None else (log_max if log_max is not None else 2000.0)
    trim = trim_us if trim_us is not None else log_trim
    if trim is not None and not min(lo, hi) < trim < max(lo, hi):
        trim = None if trim_us is None else trim  # a log trim outside a flag's range: midway instead
    if min_us is not None or max_us is not None or trim_us is not None:
        how.append("PWM range from the flags")
    if reversed:
        how.append("--reversed")
    try:
        pwm = PwmMap.from_range(lo, hi, trim, reversed=log_reversed != reversed)
    except ValueError as exc:
        if not (min_us is None and log_min is not None or max_us is None and log_max is not None):
            raise  # the flags' own range, refused before any log is read
        raise ValueError(f"{exc} ({', '.join(how)}; the log's {prefix}MIN = {_us(log_min)}, {prefix}MAX = "
                         f"{_us(log_max)}): give the range with --pwm-min and --pwm-max") from None
    return ServoChannel(number, pwm, ", ".join(how) + f": {pwm.describe()}")


def _us(value: float | None) -> str:
    return "(none)" if value is None else f"{value:g} us"


@dataclass(frozen=True)
class ServoFlags:
    """What the command line says of the stabiliser's SERVO_OUTPUT_RAW channel (None: the log's
    parameters, else the default; the flags are ``tools/cli/options.py``'s); see ``servo_channel``."""

    channel: int | None = None
    min_us: float | None = None
    max_us: float | None = None
    trim_us: float | None = None
    reversed: bool = False

    def __post_init__(self) -> None:
        if self.channel is not None and not 1 <= self.channel <= 16:
            raise ValueError(f"--channel must be in 1..16, got {self.channel}")
        self.channel_for({})  # a bad PWM range is refused before any log is read

    @property
    def explicit(self) -> bool:
        """A flag was given: the command is read from SERVO_OUTPUT_RAW even where actuator frames are."""
        return self != ServoFlags()

    def channel_for(self, params: dict[str, float]) -> ServoChannel:
        return servo_channel(params, self.channel, self.min_us, self.max_us, self.trim_us, self.reversed)


def plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def param_value(msg, autopilot: int | None = None) -> float:
    """A PARAM_VALUE's value as its sender encoded it: an integer type's float field holds the integer's
    bytes (PARAM_ENCODE_BYTEWISE: PX4, and pitchloop since it says so) or the value itself (C cast:
    ArduPilot, and pitchloop before). Another or no autopilot: a finite whole number is taken as the
    value (a bytewise integer below 2^23 is a denormal, never whole but 0), anything else as bytes."""
    x = float(msg.param_value)
    if msg.param_type not in INTEGER_TYPES or autopilot == MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA:
        return x
    if autopilot != MAVLINK.MAV_AUTOPILOT_PX4 and math.isfinite(x) and x == round(x):
        return x
    return float(wire_to_int(x, msg.param_type))


class ParamLog:
    """The last value of each parameter one system sent (PARAM_VALUE), decoded for its ``autopilot``
    (``param_value``), kept as the messages come (``values``)."""

    def __init__(self, sysid: int, autopilot: int | None = None) -> None:
        self.sysid, self.autopilot = sysid, autopilot
        self.values: dict[str, float] = {}

    def add(self, msg) -> None:
        """A PARAM_VALUE (of any system: only ``sysid``'s count)."""
        if msg.get_srcSystem() != self.sysid:
            return
        name = msg.param_id
        name = name.decode("ascii", "replace") if isinstance(name, bytes) else str(name)
        value = param_value(msg, self.autopilot)
        if math.isfinite(value):
            self.values[name.rstrip("\x00")] = value


def log_params(path, sysid: int, autopilot: int | None = None) -> dict[str, float]:
    """The last value of each parameter ``sysid`` sent in the log (PARAM_VALUE), decoded for its
    ``autopilot`` (``param_value``)."""
    params = ParamLog(sysid, autopilot)
    for _, msg in TlogReader(path, types=("PARAM_VALUE",), sysids=(sysid,)):
        params.add(msg)
    return params.values


# --- which message each signal comes from -----------------------------------------------------------
@dataclass(frozen=True)
class Source:
    """One signal's message type and sender, and the words the report and refly print for it."""

    message: str
    sysid: int
    how: str


def live_sources(vehicle: int, airframe: bool = True) -> dict[str, Source]:
    """What a ground station shows of ``vehicle`` (the monitor): no log summary to choose from.
    ``airframe``: the elevator's SERVO_OUTPUT_RAW channel too (``SourceChoice.airframe``)."""
    wanted = {"attitude": "ATTITUDE", "target": "ATTITUDE_TARGET", "hud": "VFR_HUD", "mode": "HEARTBEAT",
              "param": "PARAM_VALUE"}
    if airframe:
        wanted |= {"pwm": "SERVO_OUTPUT_RAW", "command": "SERVO_OUTPUT_RAW"}
    return {signal: Source(message, vehicle, f"{message} of system {vehicle}") for signal, message in wanted.items()}


def pick_sender(summary: TlogSummary, names: Iterable[str], vehicle: int, sim_sysid: int = SIM_SYSTEM_ID) -> int | None:
    """Who sends any of ``names``: the vehicle if it does, else the simulator, else the busiest sender."""
    names = tuple(names)
    for sysid in (vehicle, sim_sysid):
        if any(summary.count(n, sysid) for n in names):
            return sysid
    senders = [s for n in names for s in summary.senders(n)]
    return senders[0] if senders else None


def is_pitchloop_log(summary: TlogSummary, vehicle: int, sim_sysid: int = SIM_SYSTEM_ID) -> bool:
    """A pitchloop sim-link log: sensor frames from the simulator, HIL_ACTUATOR_CONTROLS from the vehicle."""
    return (vehicle != sim_sysid and summary.count("HIL_ACTUATOR_CONTROLS", vehicle) > 0
            and summary.count("ATTITUDE", sim_sysid) > 0 and summary.count("SCALED_PRESSURE", sim_sysid) > 0)


@dataclass(frozen=True)
class SourceChoice:
    """What the caller wants where a log offers several sources."""

    truth: bool = True
    """The true state (SIM_STATE) when the log has it."""
    servo: ServoChannel | None = None
    """Read the command from SERVO_OUTPUT_RAW on this channel even if HIL_ACTUATOR_CONTROLS is there."""
    target: str = "auto"
    """"auto" (HIL controls[3..4] of a pitchloop log, else ATTITUDE_TARGET, else NAV_CONTROLLER_OUTPUT),
    "recorded" (the same, and an error if there is none) or "none"."""
    air_data: str = "auto"
    """"auto" (SCALED_PRESSURE, else VFR_HUD), "pressure" or "vfr"."""
    actuator_frames: bool = True
    """In a pitchloop sim-link log, theta_c and engagement from its HIL_ACTUATOR_CONTROLS (per frame)."""
    airframe: bool = True
    """Read an elevator (command, PWM, servo) and air data. False for a vehicle that is not a fixed
    wing (``VehicleType.fixed_wing``): its outputs drive thrusters or rotors, its pressure is no air data."""


def choose_sources(summary: TlogSummary, vehicle: int, sim_sysid: int = SIM_SYSTEM_ID,
                   choice: SourceChoice | None = None) -> dict[str, Source]:
    """Signal -> its source in this log (signals the log does not have are left out)."""
    choice = choice or SourceChoice()
    pitchloop = is_pitchloop_log(summary, vehicle, sim_sysid)
    out: dict[str, Source] = {}

    def add(signal: str, message: str, sysid: int | None, how: str) -> None:
        if sysid is not None and summary.count(message, sysid):
            out[signal] = Source(message, sysid, how.format(sysid=sysid))

    add("attitude", "ATTITUDE", pick_sender(summary, ("ATTITUDE",), vehicle, sim_sysid),
        "ATTITUDE pitch, pitchspeed from system {sysid}")
    if choice.truth:
        add("truth", "SIM_STATE", pick_sender(summary, ("SIM_STATE",), vehicle, sim_sysid),
            "true state: SIM_STATE pitch, ygyro from system {sysid}")
    if choice.airframe:
        _choose_airframe(summary, vehicle, sim_sysid, choice, out, add)
    if choice.target != "none":
        if pitchloop and choice.actuator_frames:
            add("target", "HIL_ACTUATOR_CONTROLS", vehicle, "HIL_ACTUATOR_CONTROLS controls[3], controls[4]")
        add("target", "ATTITUDE_TARGET", vehicle, "ATTITUDE_TARGET quaternion pitch, body_pitch_rate")
        if "target" not in out:
            add("target", "NAV_CONTROLLER_OUTPUT", vehicle, "NAV_CONTROLLER_OUTPUT nav_pitch (rate 0)")
        if choice.target == "recorded" and "target" not in out:
            raise ValueError(f"{summary.path}: --target recorded, but system {vehicle} sends no ATTITUDE_TARGET "
                             "or NAV_CONTROLLER_OUTPUT")
    add("mode", "HEARTBEAT", vehicle, "HEARTBEAT of system {sysid}")
    if pitchloop and choice.actuator_frames:
        out["engagement"] = Source("HIL_ACTUATOR_CONTROLS", vehicle,
                                   f"SAFETY_ARMED in each HIL_ACTUATOR_CONTROLS of system {vehicle}")
    for name in NAMED:
        add(name, "NAMED_VALUE_FLOAT", vehicle, f"NAMED_VALUE_FLOAT {name}")
    add("param", "PARAM_VALUE", vehicle, "PARAM_VALUE of system {sysid}")
    return out


def _choose_airframe(summary: TlogSummary, vehicle: int, sim_sysid: int, choice: SourceChoice,
                     out: dict[str, Source], add: Callable[[str, str, int | None, str], None]) -> None:
    """A fixed wing's air data, servo and elevator command."""
    sensor = out["attitude"].sysid if "attitude" in out else vehicle
    _choose_air_data(summary, sensor, vehicle, choice.air_data, add)
    add("servo", "ACTUATOR_OUTPUT_STATUS", pick_sender(summary, ("ACTUATOR_OUTPUT_STATUS",), vehicle, sim_sysid),
        "ACTUATOR_OUTPUT_STATUS actuator[0] from system {sysid}")
    if choice.servo is None:
        add("command", "HIL_ACTUATOR_CONTROLS", vehicle,
            f"HIL_ACTUATOR_CONTROLS controls[1] x {SERVO_LIMIT_RAD} rad from system {{sysid}}")
    if "command" not in out:
        channel = choice.servo or ServoChannel()
        add("command", "SERVO_OUTPUT_RAW", vehicle, f"SERVO_OUTPUT_RAW {channel.field_name}, {channel.how}, "
                                                    "from system {sysid}")
        add("pwm", "SERVO_OUTPUT_RAW", vehicle, f"SERVO_OUTPUT_RAW {channel.field_name}")


def _choose_air_data(summary: TlogSummary, sensor: int, vehicle: int, want: str,
                     add: Callable[[str, str, int | None, str], None]) -> None:
    has_press = summary.count("SCALED_PRESSURE", sensor) > 0
    hud_sender = sensor if summary.count("VFR_HUD", sensor) else vehicle
    has_hud = summary.count("VFR_HUD", hud_sender) > 0
    if want == "pressure" and not has_press:
        raise ValueError(f"{summary.path}: --air-data pressure, but system {sensor} sends no SCALED_PRESSURE")
    if want == "vfr" and not has_hud:
        raise ValueError(f"{summary.path}: --air-data vfr, but the log has no VFR_HUD")
    if has_press and want != "vfr":
        add("pressure", "SCALED_PRESSURE", sensor,
            "SCALED_PRESSURE press_abs, press_diff, temperature from system {sysid}")
    if has_hud:
        add("hud", "VFR_HUD", hud_sender, "VFR_HUD airspeed, alt, climb from system {sysid}")


# --- decoding ---------------------------------------------------------------------------------
Sample = tuple[int, str, object]
"""(sender's boot time us, signal name, value)."""


class SignalDecoder:
    """Messages in, named samples out, for the sources chosen (``choose_sources``).

    Streaming and bounded: it keeps the boot clock of each sender, the vehicle's last mode, and
    a SIM_STATE waiting for the time of the ACTUATOR_OUTPUT_STATUS that follows it (a
    SIM_STATE carries no time; the simulator sends the pair for each servo step)."""

    def __init__(self, sources: dict[str, Source], channel: ServoChannel | None = None, live: bool = False) -> None:
        """``live``: a link, not a log: a message before the sender's first timed one is not held
        back but stamped 0 (the caller has its own receive clock)."""
        self.sources = sources
        self.live = live
        self.channel = channel or ServoChannel()
        self.clock = BootClock()
        self._wanted: dict[str, list[tuple[str, int]]] = {}
        for signal, src in sources.items():
            self._wanted.setdefault(src.message, []).append((signal, src.sysid))
        self._pending_truth: tuple[int, object] | None = None
        self._untimed: dict[int, tuple[object, list[str]]] = {}
        self._offset_us: dict[int, int] = {}
        self._last: dict[int, tuple[int, float | None]] = {}
        self._heartbeat_component: dict[int, int] = {}
        self._mode: FlightMode | None = None
        self._heartbeat_mode: FlightMode | None = None
        self._decoders = {"ATTITUDE": self._attitude, "SCALED_PRESSURE": self._pressure,
                          "VFR_HUD": self._hud, "HIL_ACTUATOR_CONTROLS": self._hil, "SERVO_OUTPUT_RAW": self._servo_raw,
                          "ATTITUDE_TARGET": self._attitude_target, "NAV_CONTROLLER_OUTPUT": self._nav,
                          "ACTUATOR_OUTPUT_STATUS": self._actuator_status, "HEARTBEAT": self._heartbeat,
                          "NAMED_VALUE_FLOAT": self._named, "PARAM_VALUE": self._param}

    @property
    def types(self) -> tuple[str, ...]:
        """The message types the sources need (for the reader's filter); with a HEARTBEAT source also
        every type that carries a boot time, so that a HEARTBEAT (which has none) gets the time of
        the vehicle's latest message, not of the latest one a source wanted."""
        clock = TIME_FIELDS if "HEARTBEAT" in self._wanted else ()
        return tuple(sorted({*self._wanted, *clock}))

    @property
    def sysids(self) -> set[int]:
        return {src.sysid for src in self.sources.values()}

    def decode(self, msg) -> list[Sample]:
        """The samples one message gives (none for a message no source wants)."""
        kind = msg.get_type()
        sysid = msg.get_srcSystem()
        out: list[Sample] = []
        pending = self._pending_truth
        if pending is not None and pending[0] == sysid and kind != "SIM_STATE":
            self._pending_truth = None
            if kind != "ACTUATOR_OUTPUT_STATUS":  # no servo report follows: the sender's latest time
                t_prev = self.clock.latest_us.get(sysid)
                if t_prev is not None:
                    out.append((t_prev + self._offset_us.get(sysid, 0), "truth", pending[1]))
        wanted = [signal for signal, s in self._wanted.get(kind, ()) if s == sysid]
        if kind == "SIM_STATE":
            if wanted:
                self._pending_truth = (sysid, (float(msg.pitch), float(msg.ygyro)))
            return out
        t_us = self.clock.stamp(msg)
        if not wanted:
            return out
        if t_us is not None:
            t_us = self._continuous(sysid, t_us, getattr(msg, "_timestamp", None))
        if t_us is None and self.live:
            t_us = 0
        if t_us is None:  # no time from this sender yet: a HEARTBEAT counts from its first timed message
            if kind == "HEARTBEAT":
                self._untimed[sysid] = (msg, wanted)
            return out
        early = self._untimed.pop(sysid, None) if self._untimed else None
        if early is not None:
            self._heartbeat(early[0], t_us, early[1], out)
        if kind == "ACTUATOR_OUTPUT_STATUS" and pending is not None and pending[0] == sysid:
            out.append((t_us, "truth", pending[1]))
        self._decoders[kind](msg, t_us, wanted, out)
        return out

    def _continuous(self, sysid: int, t_us: int, log_time_s: float | None) -> int:
        """The sender's boot time, continued across a reboot: a clock that goes back by more than
        ``REBOOT_BACK_US`` restarts where it stopped plus the log time that passed (the tlog's own
        timestamps), so a flight's timeline stays in order."""
        offset = self._offset_us.get(sysid, 0)
        t = t_us + offset
        last = self._last.get(sysid)
        if last is not None and t < last[0] - REBOOT_BACK_US:
            gap_us = 0 if log_time_s is None or last[1] is None else max(0, int((log_time_s - last[1]) * 1e6))
            offset += last[0] + gap_us - t
            self._offset_us[sysid] = offset
            t = t_us + offset
        if last is None or t >= last[0]:
            self._last[sysid] = (t, log_time_s)
        return t

    # one method per message type: (msg, t_us, the signals wanted from it, out)
    @staticmethod
    def _attitude(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        out.append((t_us, "attitude", (float(msg.pitch), float(msg.pitchspeed))))

    @staticmethod
    def _pressure(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        out.append((t_us, "pressure", (float(msg.press_abs), float(msg.press_diff), float(msg.temperature))))

    @staticmethod
    def _hud(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        out.append((t_us, "hud", (float(msg.airspeed), float(msg.alt), float(msg.climb))))

    def _hil(self, msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        c = msg.controls
        if "command" in wanted:
            out.append((t_us, "command", c[CONTROL_U] * SERVO_LIMIT_RAD))
        if "target" in wanted:
            out.append((t_us, "target", (float(c[CONTROL_THETA_C]), float(c[CONTROL_DTHETA_C]))))
        if "engagement" in wanted:
            engaged = bool(msg.mode & ARMED)
            last = self._heartbeat_mode
            if engaged:
                mode = FlightMode(Mode.ENGAGED.name, True, True)
            elif last is not None and not last.engaged:
                mode = last
            else:
                mode = FlightMode(Mode.STANDBY.name, False, False)
            self._set_mode(t_us, mode, out)

    def _servo_raw(self, msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        if msg.port != 0:
            return
        pwm = getattr(msg, self.channel.field_name)
        if "pwm" in wanted:
            out.append((t_us, "pwm", None if pwm in PWM_UNUSED else int(pwm)))
        if "command" in wanted:
            out.append((t_us, "command", None if pwm in PWM_UNUSED else self.channel.pwm.command_rad(pwm)))

    @staticmethod
    def _attitude_target(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        if msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
            return
        pitch = pitch_from_quaternion(msg.q)
        ignore_rate = msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
        rate = 0.0 if ignore_rate else float(msg.body_pitch_rate)
        if pitch is not None and math.isfinite(rate):
            out.append((t_us, "target", (pitch, rate)))

    @staticmethod
    def _nav(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        out.append((t_us, "target", (math.radians(msg.nav_pitch), 0.0)))

    @staticmethod
    def _actuator_status(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        out.append((t_us, "servo", float(msg.actuator[0])))

    def _heartbeat(self, msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        if not is_vehicle_heartbeat(msg.type, msg.autopilot, msg.get_srcComponent()):
            return  # a companion computer, gimbal or camera of the same system
        component = self._heartbeat_component.setdefault(msg.get_srcSystem(), msg.get_srcComponent())
        if msg.get_srcComponent() != component:
            return  # the vehicle's modes come from one component: the first that said it is the vehicle
        mode = heartbeat_mode(msg)
        self._heartbeat_mode = mode
        if "engagement" in self.sources and self._mode is not None:
            # Engagement comes from the actuator frames; the heartbeat names the modes in between.
            if not mode.engaged and not self._mode.engaged:
                self._set_mode(t_us, mode, out)
            return
        self._set_mode(t_us, mode, out)

    def _set_mode(self, t_us: int, mode: FlightMode, out: list[Sample]) -> None:
        if mode != self._mode:
            self._mode = mode
            out.append((t_us, "mode", mode))

    @staticmethod
    def _named(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
        name = name.rstrip("\x00")
        if name in wanted:
            out.append((t_us, name, float(msg.value)))

    @staticmethod
    def _param(msg, t_us: int, wanted: list[str], out: list[Sample]) -> None:
        name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
        out.append((t_us, "param", (name.rstrip("\x00"), param_value(msg))))


# --- segments -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Segment:
    """A stretch of the flight in one mode: ``[start_s, end_s]``, samples ``[first, stop)``."""

    index: int
    mode: str
    engaged: bool
    start_s: float
    end_s: float
    first: int
    stop: int
    not_judged: str = ""
    """Why its flight is no pitch control to judge (``FlightMode.not_judged``)."""

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def label(self) -> str:
        """Its mode, and why it is not engaged (not judged, or not holding the attitude) where it is not."""
        if self.engaged or self.mode.startswith("("):
            return self.mode
        return self.mode + (" (not judged)" if self.not_judged else " (not engaged)")

    def to_dict(self) -> dict:
        return {"index": self.index, "mode": self.mode, "engaged": self.engaged, "start_s": self.start_s,
                "end_s": self.end_s, "duration_s": self.duration_s, "not_judged": self.not_judged}


def segments(time_s, modes: list[FlightMode | None]) -> list[Segment]:
    """Cut a timeline (``time_s``, increasing) where the mode at each sample (``modes``), by name
    and engagement, changes."""
    out: list[Segment] = []
    n = len(modes)
    keys = [None if m is None else (m.name, m.engaged, m.not_judged) for m in modes]  # arming alone is none
    first = 0
    for k in range(1, n + 1):
        if k < n and keys[k] == keys[first]:
            continue
        mode = modes[first]
        end_s = float(time_s[k]) if k < n else float(time_s[n - 1])
        out.append(Segment(len(out), UNKNOWN_MODE if mode is None else mode.name,
                           mode is not None and mode.engaged, float(time_s[first]), end_s, first, k,
                           "" if mode is None else mode.not_judged))
        first = k
    return out


def not_judged_lines(segs: Iterable[Segment]) -> list[str]:
    """What was not judged and why: one line per reason, with its segments' modes and time."""
    by_why: dict[str, list[Segment]] = {}
    for seg in segs:
        if seg.not_judged:
            by_why.setdefault(seg.not_judged, []).append(seg)
    return [f"{plural(len(group), 'segment')} ({', '.join(dict.fromkeys(g.mode for g in group))}; "
            f"{sum(g.duration_s for g in group):.1f} s): {why}" for why, group in by_why.items()]


def check_passed(engaged: int, not_judged: list[str]) -> str:
    """The line a passing ``--check`` prints, and whether anything was set aside as not judged."""
    aside = "; what was not judged is listed above" if not_judged else ""
    return f"check: pass ({plural(engaged, 'engaged segment')}{aside})"
