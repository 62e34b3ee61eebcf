"""What a ground station is sent unasked: HEARTBEAT, SYS_STATUS, SYSTEM_TIME, the modes and the
loop's telemetry at their rates, with the same builders answering MAV_CMD_REQUEST_MESSAGE;
no clock of its own (``publish(now_s)`` takes the caller's time).
Details: docs/gcs.md, section "Module notes: autopilot/gcs/telemetry.py".
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping

from autopilot.core.atmosphere import pressure_altitude_m
from autopilot.core.geometry import quaternion_from_pitch
from autopilot.vehicle.modes import REQUESTABLE, Mode, custom_mode
from autopilot.vehicle.state import VehicleState
from autopilot.wire.frames import command_to_pwm_us
from autopilot.wire.link import MAVLINK, Link

HEARTBEAT_PERIOD_S = 1.0
DEFAULT_RATES_HZ: dict[str, float] = {
    "ATTITUDE": 10.0,
    "VFR_HUD": 4.0,
    "ATTITUDE_TARGET": 10.0,
    "SERVO_OUTPUT_RAW": 10.0,
    "NAMED_VALUE_FLOAT": 10.0,
    "EXTENDED_SYS_STATE": 0.0,
}
"""Telemetry rates [Hz]; override per message with ``rates_hz`` (0 disables). EXTENDED_SYS_STATE is
off until a ground station sets its interval (MAVSDK does)."""
MAX_RATE_HZ = 100.0
MIN_RATE_HZ = 1e6 / (2**31 - 1)
"""The slowest rate but 0 (off): MESSAGE_INTERVAL's interval_us is an int32 (2147 s)."""
UNIX_2020_S = 1_577_836_800.0

TELEMETRY_IDS: dict[int, str] = {
    MAVLINK.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    MAVLINK.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
    MAVLINK.MAVLINK_MSG_ID_ATTITUDE_TARGET: "ATTITUDE_TARGET",
    MAVLINK.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: "SERVO_OUTPUT_RAW",
    MAVLINK.MAVLINK_MSG_ID_NAMED_VALUE_FLOAT: "NAMED_VALUE_FLOAT",
    MAVLINK.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: "EXTENDED_SYS_STATE",
}

BEAT_IDS = frozenset({MAVLINK.MAVLINK_MSG_ID_HEARTBEAT, MAVLINK.MAVLINK_MSG_ID_SYS_STATUS,
                      MAVLINK.MAVLINK_MSG_ID_SYSTEM_TIME, MAVLINK.MAVLINK_MSG_ID_CURRENT_MODE,
                      MAVLINK.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR})
"""The messages sent at 1 Hz and on each mode change (``Telemetry._beat``)."""

NAME_MAX = 10  # NAMED_VALUE_FLOAT name length

# SYS_STATUS sensor bits: what the vehicle has (docs/gcs.md, "Health"). The pitch rate gyro (not with
# the differentiators in its place), the static and pitot pressures and the attitude source (AHRS)
# are the sensor frame's; attitude stabilisation is the pitch loop, motor outputs the servo command,
# the pre-arm check whether an arm would engage the loop (``VehicleState.armable``). No
# accelerometer, magnetometer, GPS or position estimate: never claimed.
SENSOR_BITS = (MAVLINK.MAV_SYS_STATUS_SENSOR_3D_GYRO | MAVLINK.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
               | MAVLINK.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | MAVLINK.MAV_SYS_STATUS_AHRS)
PRESENT_BITS = (SENSOR_BITS | MAVLINK.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                | MAVLINK.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | MAVLINK.MAV_SYS_STATUS_PREARM_CHECK)

SYSTEM_STATUS = {Mode.STANDBY: MAVLINK.MAV_STATE_STANDBY, Mode.ENGAGED: MAVLINK.MAV_STATE_ACTIVE,
                 Mode.FAILSAFE: MAVLINK.MAV_STATE_CRITICAL, Mode.LOST_CONTROL: MAVLINK.MAV_STATE_CRITICAL}


def vehicle_heartbeat(v: VehicleState):
    """The vehicle's HEARTBEAT, the same on every link: mode as custom_mode, armed while ENGAGED."""
    base = MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if v.hil:
        base |= MAVLINK.MAV_MODE_FLAG_HIL_ENABLED
    if v.mode == Mode.ENGAGED:
        base |= MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED
    return MAVLINK.MAVLink_heartbeat_message(MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_GENERIC, base,
                                             custom_mode(v.mode), SYSTEM_STATUS[Mode(v.mode)], 3)


def available_modes(index: int = 0) -> list:
    """AVAILABLE_MODES of the mode with 1-based ``index``, or of every mode (0); [] for no such index.
    None is a standard mode (MAV_STANDARD_MODE_NON_STANDARD); the modes a ground station may not
    request are NOT_USER_SELECTABLE."""
    modes = list(Mode)
    if not 0 <= index <= len(modes):
        return []
    chosen = modes if index == 0 else [modes[index - 1]]
    return [MAVLINK.MAVLink_available_modes_message(
        len(modes), modes.index(m) + 1, MAVLINK.MAV_STANDARD_MODE_NON_STANDARD, custom_mode(m),
        0 if m in REQUESTABLE else MAVLINK.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE, m.name.encode("ascii"))
        for m in chosen]


AVAILABLE_MODES_SEQ = 0
"""AVAILABLE_MODES_MONITOR's sequence: the set of modes never changes in flight."""


def _float_or_nan(x) -> float:
    """A telemetry value as a float (NaN when it is not a scalar)."""
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")


def _uint32_ms(t_s: float) -> int:
    return int(max(t_s, 0.0) * 1000.0) & 0xFFFFFFFF


class Telemetry:
    """The periodic messages of one link, their rates and rate timers."""

    def __init__(self, link: Link, vehicle: VehicleState, rates_hz: Mapping[str, float] | None = None,
                 wall_clock_s: Callable[[], float] = time.time) -> None:
        """``wall_clock_s``: Unix time [s] for SYSTEM_TIME (the flight computer's clock; no GPS)."""
        self.link = link
        self.vehicle = vehicle
        self.wall_clock_s = wall_clock_s
        self._next_due: dict[str, float] = {}
        self._announced_mode: Mode | None = None
        self.rates_hz = dict(DEFAULT_RATES_HZ)
        for name, rate in (rates_hz or {}).items():
            self.set_rate(name, rate)
        self._t0_s: float | None = None
        self._builders: dict[str, Callable[[float], list]] = {
            "ATTITUDE": self._attitude,
            "VFR_HUD": self._vfr_hud,
            "ATTITUDE_TARGET": self._attitude_target,
            "SERVO_OUTPUT_RAW": self._servo_output_raw,
            "NAMED_VALUE_FLOAT": self._named_values,
            "EXTENDED_SYS_STATE": self._extended_sys_state,
        }
        self._beat: dict[int, Callable[[], object]] = {
            MAVLINK.MAVLINK_MSG_ID_HEARTBEAT: self.heartbeat,
            MAVLINK.MAVLINK_MSG_ID_SYS_STATUS: self.sys_status,
            MAVLINK.MAVLINK_MSG_ID_SYSTEM_TIME: self.system_time,
            MAVLINK.MAVLINK_MSG_ID_CURRENT_MODE: self.current_mode,
            MAVLINK.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: self.available_modes_monitor,
        }
        """The messages of the 1 Hz beat, sent on each mode change too."""
        assert set(self._beat) == BEAT_IDS
        self._on_request: dict[int, Callable[[], object]] = dict(self._beat)
        """What MAV_CMD_REQUEST_MESSAGE may ask for besides telemetry. Not HOME_POSITION: the vehicle
        has no position source, and a home of 0, 0 would read as one (MAVSDK's is_home_position_ok)."""

    # --- rates -----------------------------------------------------------------------
    def set_rate(self, name: str, rate_hz: float) -> None:
        """Telemetry rate of one message [Hz]; 0 disables it."""
        if name not in DEFAULT_RATES_HZ:
            raise ValueError(f"telemetry rate for unknown message {name!r}; one of {', '.join(DEFAULT_RATES_HZ)}")
        r = float(rate_hz)
        if not math.isfinite(r) or not (r == 0.0 or MIN_RATE_HZ <= r <= MAX_RATE_HZ):
            raise ValueError(f"telemetry rate of {name} must be 0 (off) or in [{MIN_RATE_HZ:.2g}, {MAX_RATE_HZ:g}] Hz, "
                             f"got {rate_hz!r}")
        self.rates_hz[name] = r
        self._next_due.pop(name, None)

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL of a message of the beat or a telemetry message: [us], -1 when off."""
        if msg_id in self._beat:
            return int(HEARTBEAT_PERIOD_S * 1e6)
        rate = self.rates_hz[TELEMETRY_IDS[msg_id]]
        return int(round(1e6 / rate)) if rate > 0 else -1

    # --- output ----------------------------------------------------------------------
    def publish(self, now_s: float) -> None:
        """HEARTBEAT, SYS_STATUS and SYSTEM_TIME at 1 Hz and on each mode change, telemetry at
        ``rates_hz``; call it often (e.g. each poll)."""
        if self._t0_s is None:
            self._t0_s = now_s
        # A mode change is announced at once: a ground station (and a log) sees it before the next 1 Hz beat.
        changed = self.vehicle.mode != self._announced_mode
        if self._due("HEARTBEAT", now_s, HEARTBEAT_PERIOD_S) or changed:
            self._announced_mode = self.vehicle.mode
            for build in self._beat.values():
                self.link.send(build())
        for name, rate in self.rates_hz.items():
            if rate > 0.0 and self._due(name, now_s, 1.0 / rate):
                for m in self._builders[name](self._time_s(now_s)):
                    self.link.send(m)

    def requested(self, msg_id: int) -> list | None:
        """MAV_CMD_REQUEST_MESSAGE of one of ours: the messages, [] if not available now, None if not ours."""
        build = self._on_request.get(msg_id)
        if build is not None:
            return [build()]
        name = TELEMETRY_IDS.get(msg_id)
        if name is None:
            return None
        return self._builders[name](self._time_s(None))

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
            return _float_or_nan(loop.time_s)
        if now_s is None or self._t0_s is None:
            return 0.0
        return now_s - self._t0_s

    # --- the 1 Hz messages --------------------------------------------------------------
    def heartbeat(self):
        return vehicle_heartbeat(self.vehicle)

    def sys_status(self):
        v = self.vehicle
        present = PRESENT_BITS if v.rate_sensors else PRESENT_BITS & ~MAVLINK.MAV_SYS_STATUS_SENSOR_3D_GYRO
        health = present
        if not v.sensors_healthy:
            health &= ~SENSOR_BITS
        if v.mode in (Mode.FAILSAFE, Mode.LOST_CONTROL):
            health &= ~MAVLINK.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
        if not v.armable:
            health &= ~MAVLINK.MAV_SYS_STATUS_PREARM_CHECK
        c = self.link.counters
        received = c.rx_messages + c.rx_bad
        drop_c_pct = int(round(10000 * c.rx_bad / received)) if received else 0
        # No fence, but MAVProxy (like ArduPilot's own SYS_STATUS) reads a clear GEOFENCE health
        # bit as a breach whether or not a fence is present: report the fence healthy.
        health |= MAVLINK.MAV_SYS_STATUS_GEOFENCE
        shed = min(v.counters.get("gcs_shed", 0), 0xFFFF)  # errors_count1: requests over their rate, not answered
        return MAVLINK.MAVLink_sys_status_message(present, present, health, 0, 0xFFFF, -1, -1,
                                            drop_c_pct, min(c.rx_bad, 0xFFFF), shed, 0, 0, 0)

    def current_mode(self):
        """CURRENT_MODE: the mode as HEARTBEAT's custom_mode, and the one last asked for (0: none yet)."""
        v = self.vehicle
        intended = custom_mode(v.intended_mode) if v.intended_mode is not None else 0
        return MAVLINK.MAVLink_current_mode_message(MAVLINK.MAV_STANDARD_MODE_NON_STANDARD, custom_mode(v.mode),
                                                    intended)

    def available_modes_monitor(self):
        return MAVLINK.MAVLink_available_modes_monitor_message(AVAILABLE_MODES_SEQ)

    def system_time(self):
        """SYSTEM_TIME: the host's Unix time (0 if it reads before 2020: a clock never set) and the boot time."""
        unix_s = self.wall_clock_s()
        unix_us = int(unix_s * 1e6) if math.isfinite(unix_s) and unix_s > UNIX_2020_S else 0
        return MAVLINK.MAVLink_system_time_message(unix_us, _uint32_ms(self._time_s(None)))

    # --- telemetry builders: each returns the messages to send ([] when there is nothing) -------
    def _attitude(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        return [MAVLINK.MAVLink_attitude_message(_uint32_ms(t_s), 0.0, _float_or_nan(loop.theta_rad), 0.0, 0.0,
                                           _float_or_nan(loop.q_rad_s), 0.0)]

    def _vfr_hud(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        tas = _float_or_nan(loop.air.true_airspeed_m_s)
        altitude_m = pressure_altitude_m(_float_or_nan(loop.air.static_pa))
        return [MAVLINK.MAVLink_vfr_hud_message(tas, tas, 0, 0, altitude_m, 0.0)]

    def _attitude_target(self, t_s: float) -> list:
        loop = self.vehicle.loop
        if loop is None:
            return []
        mask = (MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
                | MAVLINK.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        return [MAVLINK.MAVLink_attitude_target_message(_uint32_ms(t_s), mask,
                                                  quaternion_from_pitch(_float_or_nan(loop.theta_c_rad)),
                                                  0.0, _float_or_nan(loop.dtheta_c_rad_s), 0.0, 0.0)]

    def _servo_output_raw(self, t_s: float) -> list:
        # Channel 2 is the stabiliser (as on the sim link); unused channels report 0 (= not in use).
        t_us = int(max(t_s, 0.0) * 1e6) & 0xFFFFFFFF
        return [MAVLINK.MAVLink_servo_output_raw_message(t_us, 0, 0, command_to_pwm_us(self.vehicle.u_rad),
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
        return {name: _float_or_nan(value) for name, value in out.items()}

    def _extended_sys_state(self, t_s: float) -> list:
        """Not a VTOL, and no landing detector: both states UNDEFINED, as MAVLink says for those."""
        return [MAVLINK.MAVLink_extended_sys_state_message(MAVLINK.MAV_VTOL_STATE_UNDEFINED,
                                                           MAVLINK.MAV_LANDED_STATE_UNDEFINED)]

    def _named_values(self, t_s: float) -> list:
        ms = _uint32_ms(t_s)
        return [MAVLINK.MAVLink_named_value_float_message(ms, name.encode("ascii")[:NAME_MAX], value)
                for name, value in self.named_values().items()]
