"""The sim-link contract, both directions: the one place that encodes and decodes it.

Which messages make a sensor frame and an actuator frame, and which peer is believed;
the message-by-message layout is tabulated in docs/sim_link.md.
Details: docs/sim_link.md, section "Module notes: autopilot/wire/sim_link.py".
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field

from autopilot.wire.frames import SIM_PWM, ActuatorCommand, SensorFrame, command_to_pwm_us
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, MAVLINK

SIM_SYSTEM_ID = 2
SIM_COMPONENT_ID = 1

# HIL_ACTUATOR_CONTROLS.controls[] indices (normalised by SERVO_LIMIT_RAD where said)
CONTROL_U = 1
"""u(t_i) / SERVO_LIMIT_RAD, in [-1, 1]: the stabiliser command."""
CONTROL_DU = 2
"""du/dt / SERVO_LIMIT_RAD [1/s]: the command's ramp over the frame (eq. 15)."""
CONTROL_THETA_C = 3
"""theta_c [rad], for the bridge's true-state log."""
CONTROL_DTHETA_C = 4
"""dtheta_c/dt [rad/s], for the bridge's true-state log."""
FLAG_LOCKSTEP = 1
"""HIL_ACTUATOR_CONTROLS.flags bit 0, and the simulator HEARTBEAT's custom_mode bit 0."""

SIM_HUD_RATE_HZ = 4.0
"""VFR_HUD on the sim link (bridge -> autopilot): display data the loop does not read."""
SIM_SERVO_RAW_RATE_HZ = 10.0
"""SERVO_OUTPUT_RAW, both ways: PWM display (autopilot -> bridge) and the servo report (bridge -> autopilot)."""
SIM_HEARTBEAT_RATE_HZ = 1.0

PRESSURE_MAX_AGE_MS = 200
MAX_FRAME_STEP_MS = 250
"""A sensor frame more than this after the last one (16 frames; more than the failsafe timeout)
is implausible: the simulator restarted, the link was out, or a spoofer. It is refused until
RESYNC_FRAMES such frames in a row, each in sequence with the one before, establish the new clock,
or one older frame sent RESYNC_FRAMES times with nothing of the old clock between (a lockstep
simulator restarted, waiting at its new clock): a new simulator."""
RESYNC_FRAMES = 32
PRESSURE_LOST = "SCALED_PRESSURE of the frame lost: waiting for its resend"
"""Lockstep: a frame taken only with its own pressure, so the flight does not depend on lost messages."""

# Plausible physical ranges, far wider than the envelope: a value outside is a bad sensor.
FIELD_RANGES = {
    "pitch_rad": (-math.pi / 2, math.pi / 2),
    "pitchspeed_rad_s": (-10.0, 10.0),
    "press_abs_hpa": (50.0, 1200.0),
    "press_diff_hpa": (0.0, 1000.0),
    "temperature_cdegc": (-9000, 6000),
}
_CHECKS = tuple(FIELD_RANGES.items())
"""(name, range) in the order ``SensorFrameDecoder`` checks the fields."""
_NO_HUD = (math.nan, math.nan, math.nan)
"""(airspeed, alt, climb) before a valid VFR_HUD has come."""


class SensorTimeRate:
    """Says yes once per 1/rate_hz of sensor time (time_boot_ms): display-only messages on
    the sim link go at display rates, not with every 64 Hz frame, and the choice depends
    only on the frame's timestamp, so every run of a scenario sends the same messages."""

    def __init__(self, rate_hz: float) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.period_ms = 1000.0 / rate_hz
        self._last: int | None = None

    def due(self, time_boot_ms: int) -> bool:
        slot = int(time_boot_ms // self.period_ms)
        if slot == self._last:
            return False
        self._last = slot
        return True


def run0(x) -> float:
    """Run 0's value as a float: a frame field is a float (one run) or an (n_runs,) array."""
    return x if type(x) is float else float(x[0]) if hasattr(x, "__len__") else float(x)


# --- bridge -> autopilot ------------------------------------------------------------------------
def sensor_frame_messages(frame: SensorFrame, hud: bool = True) -> list:
    """SCALED_PRESSURE, VFR_HUD if ``hud``, then ATTITUDE (which completes the frame), for run 0."""
    ms = int(frame.time_boot_ms)
    msgs = [MAVLINK.MAVLink_scaled_pressure_message(
        ms, run0(frame.press_abs_hpa), run0(frame.press_diff_hpa), int(run0(frame.temperature_cdegc)), 0)]
    if hud:
        msgs.append(MAVLINK.MAVLink_vfr_hud_message(
            run0(frame.airspeed_m_s), run0(frame.airspeed_m_s), 0, 0, run0(frame.alt_m), run0(frame.climb_m_s)))
    msgs.append(MAVLINK.MAVLink_attitude_message(ms, 0.0, run0(frame.pitch_rad), 0.0, 0.0,
                                                 run0(frame.pitchspeed_rad_s), 0.0))
    return msgs


SIM_ENDED_STATE = MAVLINK.MAV_STATE_POWEROFF
"""The simulator HEARTBEAT's system_status after its last frame ("initialized its power-down
sequence, will shut down now"): the end of the flight, not a link failure."""


def sim_heartbeat_message(lockstep: bool, ended: bool = False):
    """The simulator's HEARTBEAT: not a vehicle (MAV_AUTOPILOT_INVALID), custom_mode bit 0 = lockstep,
    which tells the autopilot to time its failsafe on the sensor clock; ``ended``: sent once after
    the last frame, system_status SIM_ENDED_STATE."""
    return MAVLINK.MAVLink_heartbeat_message(
        MAVLINK.MAV_TYPE_GENERIC, MAVLINK.MAV_AUTOPILOT_INVALID, MAVLINK.MAV_MODE_FLAG_HIL_ENABLED,
        FLAG_LOCKSTEP if lockstep else 0, SIM_ENDED_STATE if ended else MAVLINK.MAV_STATE_ACTIVE, 3)


def servo_report_message(applied_time_boot_ms: int, v_rad: float):
    """SERVO_OUTPUT_RAW from the simulator: time_usec = the answered frame of the command the servo is
    applying (its time_boot_ms * 1000; 0 before any), servo2_raw = the servo position v as PWM."""
    return MAVLINK.MAVLink_servo_output_raw_message(
        (applied_time_boot_ms * 1000) & 0xFFFFFFFF, 0, 1500, command_to_pwm_us(v_rad), 1500, 1500, 1500, 1500,
        1500, 1500)


def true_state_messages(time_usec: int, theta_rad: float, q_rad_s: float, v_rad: float, alt_m: float) -> list:
    """The simulator's truth for this frame, in a datagram after its sensor frame's: SIM_STATE (true pitch and
    pitch rate, as ArduPilot's SITL sends it) and ACTUATOR_OUTPUT_STATUS (actuator[0] = servo
    output v [rad]). The autopilot ignores both; they make its tlog a complete record for
    ``pitchloop report``."""
    half = 0.5 * theta_rad
    actuators = [0.0] * 32
    actuators[0] = v_rad
    return [MAVLINK.MAVLink_sim_state_message(
                math.cos(half), 0.0, math.sin(half), 0.0, 0.0, theta_rad, 0.0, 0.0, 0.0, 0.0,
                0.0, q_rad_s, 0.0, 0.0, 0.0, alt_m, 0.0, 0.0, 0.0, 0.0, 0.0),
            MAVLINK.MAVLink_actuator_output_status_message(time_usec, 1, actuators)]


@dataclass(slots=True)
class Duplicate:
    """A sensor frame with the time_boot_ms already answered: a resend, to be answered again."""

    time_boot_ms: int


@dataclass(slots=True, frozen=True)
class SimulationEnded:
    """The simulator said its last frame has gone (HEARTBEAT with SIM_ENDED_STATE)."""


@dataclass(slots=True)
class Rejected:
    """A sensor frame in sequence but with a bad field: answered (held or neutral), not flown."""

    time_boot_ms: int
    reason: str


@dataclass(slots=True)
class ServoReport:
    """What the simulator said its servo applies, and with which frame it said so."""

    frame_time_boot_ms: int
    applied_time_boot_ms: int
    v_rad: float


@dataclass
class Refusals:
    """What one end of the sim link refused, by reason (both decoders count this way)."""

    reasons: Counter[str] = field(default_factory=Counter)

    def refuse(self, reason: str) -> None:
        self.reasons[reason] += 1

    @property
    def refused(self) -> int:
        return self.reasons.total()


@dataclass
class SimLinkStats(Refusals):
    from_sim: int = 0
    """Messages of the kinds read here from the simulator's ids (its liveness: strangers do not count)."""
    frames: int = 0
    rejected: int = 0
    foreign: int = 0
    incomplete: int = 0
    duplicates: int = 0
    out_of_sequence: int = 0
    resyncs: int = 0
    contested: int = 0


class SensorFrameDecoder:
    """The autopilot's side: the sim link's messages -> validated ``SensorFrame`` records.

    ``feed`` returns a ``SensorFrame`` for a new valid frame, ``Duplicate`` for a resend of the
    frame last taken, ``Rejected`` for a frame in sequence with a bad field (it does not move the
    sequence), and None otherwise (a message that does not complete a frame, or one refused:
    foreign ids, out of sequence).
    """

    def __init__(self, sim_system_id: int = SIM_SYSTEM_ID, sim_component_id: int = SIM_COMPONENT_ID,
                 rate_required: bool = True) -> None:
        """``rate_required=False`` (a loop without rate sensors): a bad or missing pitch rate does
        not refuse the frame; the frame carries it as NaN, which that loop never reads."""
        self.sim_system_id = sim_system_id
        self.sim_component_id = sim_component_id
        self.rate_required = rate_required
        self.stats = SimLinkStats()
        self.lockstep: bool | None = None
        """What the simulator's HEARTBEAT last said (None before one came)."""
        self.servo_report: ServoReport | None = None
        self._pressure = None
        self._hud = _NO_HUD
        self._report: tuple[int, float] | None = None
        self._last_ms: int | None = None
        self._prev_ms: int | None = None
        self._seen_ms: int | None = None
        self._contest: int | None = None
        self._resync: list[int] = []
        self._waiting: tuple[int, int] | None = None
        """(t_ms, copies): one frame older than the clock, resent with nothing of the old clock between."""
        self._incomplete_ms: int | None = None
        """A lockstep frame whose own SCALED_PRESSURE did not come: its next copy is judged by age."""
        self._fresh = False
        self.restarted = False
        """The frame just taken came after ``expect_new_peer`` on a clock not in sequence with the
        old one: a new simulator (a new boot). The caller reads it, then clears it."""

    def expect_new_peer(self) -> None:
        """The simulator fell silent (the caller's wall clock says how long): take the next frame
        whatever its time, so that a new simulator, its clock from 0, is flown at once. Safe against
        a spoofer: it needs the genuine simulator silent first, and then the vehicle is failing safe."""
        self._fresh = True
        self.servo_report = None
        self._report = None

    @property
    def reject_reasons(self) -> dict[str, int]:
        return self.stats.reasons

    def feed(self, msg) -> SensorFrame | Duplicate | Rejected | SimulationEnded | None:
        """Consume one message; see the class docstring for what comes back."""
        kind = msg.get_type()
        if kind not in ("ATTITUDE", "SCALED_PRESSURE", "VFR_HUD", "HEARTBEAT", "SERVO_OUTPUT_RAW"):
            return None
        if msg.get_srcSystem() != self.sim_system_id or msg.get_srcComponent() != self.sim_component_id:
            self.stats.foreign += 1
            self.stats.refuse(f"{kind} from {msg.get_srcSystem()}:{msg.get_srcComponent()}, not the simulator")
            return None
        self.stats.from_sim += 1
        if kind == "SCALED_PRESSURE":
            self._pressure = msg
            return None
        if kind == "VFR_HUD":
            hud = (msg.airspeed, msg.alt, msg.climb)
            self._hud = hud if all(math.isfinite(v) for v in hud) else _NO_HUD
            return None
        if kind == "HEARTBEAT":
            self.lockstep = bool(msg.custom_mode & FLAG_LOCKSTEP)
            return SimulationEnded() if msg.system_status == SIM_ENDED_STATE else None
        if kind == "SERVO_OUTPUT_RAW":
            self._report = (msg.time_usec // 1000, SIM_PWM.command_rad(msg.servo2_raw))
            return None
        return self._attitude(msg)

    def _sequence(self, t_ms: int) -> str | None:
        """None if ``t_ms`` is the next frame in sequence; else why not ("duplicate" for a resend)."""
        last = self._last_ms
        # After the last frame taken, and within a plausible step of the last frame seen in
        # sequence (taken or refused for a bad field: a sensor bad for a while is not a jump).
        if last is None or (t_ms > last and t_ms - self._seen_ms <= MAX_FRAME_STEP_MS):
            self._resync.clear()
            self._waiting = None
            return None
        if t_ms == last:
            self._waiting = None  # the old clock's simulator is there, resending
            return "duplicate"
        if self._fresh:
            return self._new_simulator("time_boot_ms of a new simulator, after silence")
        if self._contested(t_ms):
            return None
        if t_ms < last:
            # A lockstep simulator restarted within the silence window waits at its new clock and
            # resends that frame; its own ids keep the link alive, so no silence ever says it is new.
            copies = self._waiting[1] + 1 if self._waiting and self._waiting[0] == t_ms else 1
            self._waiting = (t_ms, copies)
            if copies >= RESYNC_FRAMES:
                return self._new_simulator("time_boot_ms of a new simulator, its frame resent")
        chain = self._resync
        if chain and 0 < t_ms - chain[-1] <= MAX_FRAME_STEP_MS:
            chain.append(t_ms)
        else:
            chain[:] = [t_ms]
        if len(chain) >= RESYNC_FRAMES:
            chain.clear()
            self.stats.resyncs += 1
            self.stats.refuse("time_boot_ms re-established after a jump")
            return None
        return "time_boot_ms went back" if t_ms < last else "time_boot_ms jumped ahead"

    def _new_simulator(self, why: str) -> None:
        """Take the frame as the first of a new simulator (a new boot): the old sequence forgotten."""
        self._resync.clear()
        self._waiting = None
        self._prev_ms = self._last_ms = self._seen_ms = None
        self._contest = None
        self.restarted = True
        self.stats.resyncs += 1
        self.stats.refuse(why)
        return None

    def _contested(self, t_ms: int) -> bool:
        """A frame between the last two accepted ones, sent again: the last one accepted was an
        intruder's (or a stray), and the simulator is resending the frame it is waiting for. Taken
        at its second copy, so one datagram cannot stop a lockstep flight."""
        prev = self._prev_ms
        if not ((prev is None or prev < t_ms) and t_ms < self._last_ms):
            return False
        if self._contest != t_ms:
            self._contest = t_ms
            return False
        self._contest = None
        self.stats.contested += 1
        self.stats.refuse("time_boot_ms contested: a resent frame older than the last taken")
        return True

    def _attitude(self, msg) -> SensorFrame | Duplicate | Rejected | None:
        t_ms = msg.time_boot_ms
        report, self._report = self._report, None
        why = self._sequence(t_ms)
        if why == "duplicate":
            self.stats.duplicates += 1
            return Duplicate(t_ms)
        if why is not None:
            self.stats.out_of_sequence += 1
            self.stats.refuse(why)
            return None
        # A refused frame does not move the sequence: a frame with a bad field (a fault, or an
        # intruder's) cannot push the genuine frames out; its resend is judged, and answered, again.
        self._seen_ms = t_ms if self._seen_ms is None else max(self._seen_ms, t_ms)
        p = self._pressure
        if p is not None and p.time_boot_ms != t_ms and self.lockstep and self._incomplete_ms != t_ms:
            # Its own SCALED_PRESSURE was lost (a serial line loses messages one by one): a lockstep
            # bridge resends the frame whole, so wait for that copy rather than fly this one on an
            # older pressure (the flight would depend on the line's noise). A second copy without
            # it is judged by the age rule below, so a frame is delayed by one resend at most.
            self._incomplete_ms = t_ms
            self.stats.incomplete += 1
            self.stats.refuse(PRESSURE_LOST)
            return None
        if p is None or not 0 <= t_ms - p.time_boot_ms <= PRESSURE_MAX_AGE_MS:
            self.stats.incomplete += 1
            self.stats.refuse("no SCALED_PRESSURE for the frame")
            return Rejected(t_ms, "no SCALED_PRESSURE for the frame")
        pitchspeed = checked = msg.pitchspeed
        if not self.rate_required:
            lo_q, hi_q = FIELD_RANGES["pitchspeed_rad_s"]
            if not lo_q <= pitchspeed <= hi_q:
                pitchspeed, checked = math.nan, 0.0  # a dead gyro, which this loop does not read
        values = (msg.pitch, checked, p.press_abs, p.press_diff, p.temperature)
        for (name, (lo, hi)), value in zip(_CHECKS, values, strict=True):
            if not lo <= value <= hi:  # False for NaN too
                reason = f"{name} {'not finite' if not math.isfinite(value) else 'out of range'}"
                self.stats.rejected += 1
                self.stats.refuse(reason)
                return Rejected(t_ms, reason)
        self._prev_ms, self._last_ms = self._last_ms, t_ms
        self._fresh = False
        if report is not None:
            self.servo_report = ServoReport(t_ms, report[0], report[1])
        airspeed, alt, climb = self._hud
        self.stats.frames += 1
        return SensorFrame(
            time_boot_ms=t_ms,
            pitch_rad=msg.pitch,
            pitchspeed_rad_s=pitchspeed,
            press_abs_hpa=p.press_abs,
            press_diff_hpa=p.press_diff,
            temperature_cdegc=p.temperature,
            airspeed_m_s=airspeed,
            alt_m=alt,
            climb_m_s=climb,
        )


# --- autopilot -> bridge ------------------------------------------------------------------------
@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ActuatorFrame:
    """A decoded HIL_ACTUATOR_CONTROLS: which frame it answers and the command."""

    time_usec: int
    command: ActuatorCommand
    theta_c_rad: float
    dtheta_c_rad_s: float
    mode: int

    @property
    def answered_ms(self) -> int:
        return self.time_usec // 1000


def actuator_frame_messages(time_boot_ms: int, command: ActuatorCommand, mode_flags: int,
                            theta_c_rad: float = 0.0, dtheta_c_rad_s: float = 0.0, servo_raw: bool = True,
                            lockstep: bool = True) -> list:
    """HIL_ACTUATOR_CONTROLS answering the sensor frame at ``time_boot_ms``, then SERVO_OUTPUT_RAW
    if ``servo_raw``."""
    c_u, c_rate = command.to_controls()
    controls = [0.0] * 16
    controls[CONTROL_U], controls[CONTROL_DU] = c_u, c_rate
    controls[CONTROL_THETA_C], controls[CONTROL_DTHETA_C] = float(theta_c_rad), float(dtheta_c_rad_s)
    msgs = [MAVLINK.MAVLink_hil_actuator_controls_message(time_boot_ms * 1000, controls, mode_flags,
                                                          FLAG_LOCKSTEP if lockstep else 0)]
    if servo_raw:
        msgs.append(MAVLINK.MAVLink_servo_output_raw_message(time_boot_ms * 1000 & 0xFFFFFFFF, 0, 1500,
                                                             command_to_pwm_us(command.u_rad),
                                                             1500, 1500, 1500, 1500, 1500, 1500))
    return msgs


def decode_actuator_frame(msg) -> ActuatorFrame | None:
    """The command in a HIL_ACTUATOR_CONTROLS, or None if it is not one or not finite and in range."""
    if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
        return None
    c = msg.controls
    c_u, c_rate, theta_c, dtheta_c = c[CONTROL_U], c[CONTROL_DU], c[CONTROL_THETA_C], c[CONTROL_DTHETA_C]
    if not (-1.0 <= c_u <= 1.0 and math.isfinite(c_rate) and math.isfinite(theta_c) and math.isfinite(dtheta_c)):
        return None
    return ActuatorFrame(msg.time_usec, ActuatorCommand.from_controls(c_u, c_rate), theta_c, dtheta_c, msg.mode)


class ActuatorFrameDecoder:
    """The bridge's side: HIL_ACTUATOR_CONTROLS -> ``ActuatorFrame``, only from the paired
    autopilot, only answering a frame the bridge has sent, never older than the newest taken."""

    def __init__(self, autopilot_system_id: int = AUTOPILOT_SYSTEM_ID,
                 autopilot_component_id: int = AUTOPILOT_COMPONENT_ID) -> None:
        self.ids = (autopilot_system_id, autopilot_component_id)
        self.stats = Refusals()
        self.sent_ms: int | None = None
        """time_boot_ms of the newest sensor frame sent: no answer may be for a later one."""
        self.latest: ActuatorFrame | None = None

    def feed(self, msg) -> ActuatorFrame | None:
        """The frame if it is a new, valid answer from the autopilot (it becomes ``latest``)."""
        if msg.get_type() != "HIL_ACTUATOR_CONTROLS":
            return None
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.ids:
            self.stats.refuse(f"from {msg.get_srcSystem()}:{msg.get_srcComponent()}, not the autopilot")
            return None
        frame = decode_actuator_frame(msg)
        if frame is None:
            self.stats.refuse("not finite or out of range")
            return None
        if self.sent_ms is None or frame.time_usec % 1000 or frame.answered_ms > self.sent_ms:
            self.stats.refuse("answers no frame sent")
            return None
        latest = self.latest
        if latest is not None and frame.time_usec <= latest.time_usec:
            self.stats.refuse("duplicate or older answer")
            return None
        self.latest = frame
        return frame
