"""The typed records that cross the sim link, in wire units and wire precision (float32), so the
in-process runner and the MAVLink link hand the controller the very same numbers; per-frame
records are slotted, not frozen, dataclasses, treated as values.
Details: docs/sim_link.md, section "Module notes: autopilot/wire/frames.py".
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from autopilot.core import ops, units

SERVO_LIMIT_RAD = 0.446
"""Stepper-servo travel (25 deg); the normalised control +/-1 maps to +/-SERVO_LIMIT_RAD."""


_F32_STRUCTS: dict[int, struct.Struct] = {}
"""struct formats for n float32 values, made on first use."""


def to_float32(x):
    """Round to the nearest float32 and return it as float64 (a float stays a float)."""
    if ops.is_array(x):
        return np.asarray(x, dtype=np.float32).astype(np.float64)
    return floats_to_float32((x,))[0]


def floats_to_float32(values: tuple) -> tuple[float, ...]:
    """Python floats rounded to float32, in one struct call: IEEE single conversion (round to
    nearest even, as numpy's cast); one beyond the float32 range becomes +/-inf, as numpy makes it."""
    fmt = _F32_STRUCTS.get(len(values))
    if fmt is None:
        fmt = _F32_STRUCTS[len(values)] = struct.Struct(f"<{len(values)}f")
    try:
        return fmt.unpack(fmt.pack(*values))
    except OverflowError:
        with np.errstate(over="ignore"):  # inf is the intended result, as on the wire
            return tuple(np.array(values, dtype=np.float32).astype(np.float64).tolist())



@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class SensorFrame:
    """One 64 Hz sensor frame as received: measured, delayed, noisy, float32-rounded."""

    time_boot_ms: int
    pitch_rad: object
    pitchspeed_rad_s: object
    press_abs_hpa: object
    press_diff_hpa: object
    temperature_cdegc: object
    airspeed_m_s: object
    alt_m: object
    climb_m_s: object

    @property
    def time_s(self) -> float:
        return self.time_boot_ms / 1000.0

    @property
    def temperature_k(self):
        return units.cdegc_to_k(self.temperature_cdegc)


COMMAND_RATE_MAX_RAD_S = 50.0
"""Bound on the commanded ramp rate within a frame (far above anything the laws produce)."""
_RATE_MAX = COMMAND_RATE_MAX_RAD_S / SERVO_LIMIT_RAD


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ActuatorCommand:
    """The command for one frame: u(t_i) [rad] and its ramp rate du/dt [rad/s] over the frame.

    The hybrid law's u_dyn integrates at a constant rate between samples (eq. 15),
    so u ramps while the servo samples it at 512 Hz; the rate travels with the
    command as HIL_ACTUATOR_CONTROLS controls[2]. Laws with a held output send rate 0.
    """

    u_rad: object
    du_rad_s: object

    def to_controls(self):
        """(controls[1], controls[2]): both normalised by SERVO_LIMIT_RAD and float32-rounded."""
        u, rate = self.u_rad, self.du_rad_s
        if type(u) is float and type(rate) is float:  # one struct call for both, as command_to_control rounds
            return floats_to_float32((ops.clip(u / SERVO_LIMIT_RAD, -1.0, 1.0),
                                      ops.clip(rate / SERVO_LIMIT_RAD, -_RATE_MAX, _RATE_MAX)))
        return command_to_control(u), to_float32(ops.clip(rate / SERVO_LIMIT_RAD, -_RATE_MAX, _RATE_MAX))

    @classmethod
    def from_controls(cls, control_u, control_rate) -> ActuatorCommand:
        return cls(control_to_command(control_u), control_to_command(control_rate))

    def at(self, tau_s: float):
        """Servo input tau_s after the frame instant, within the servo's travel."""
        return ops.clip(self.u_rad + self.du_rad_s * tau_s, -SERVO_LIMIT_RAD, SERVO_LIMIT_RAD)


def command_to_control(u_rad):
    """Stabiliser command [rad] -> normalised HIL_ACTUATOR_CONTROLS value, float32, in [-1, 1]."""
    return to_float32(ops.clip(u_rad / SERVO_LIMIT_RAD, -1.0, 1.0))


def control_to_command(control):
    """Normalised control -> stabiliser command [rad], what the servo receives."""
    return control * SERVO_LIMIT_RAD


@dataclass(frozen=True)
class PwmMap:
    """One servo channel's PWM (us) at -SERVO_LIMIT_RAD, 0 and +SERVO_LIMIT_RAD, with
    ``min_us < trim_us < max_us``; ``reversed`` swaps the ends, as ArduPilot's SERVOn_MIN,
    SERVOn_TRIM, SERVOn_MAX and SERVOn_REVERSED describe an output. Each side of the trim
    scales on its own, so an off-centre trim still maps the ends to the travel's ends."""

    min_us: float = 1000.0
    trim_us: float = 1500.0
    max_us: float = 2000.0
    reversed: bool = False

    def __post_init__(self) -> None:
        values = (self.min_us, self.trim_us, self.max_us)
        if not all(np.isfinite(values)) or not self.min_us < self.trim_us < self.max_us:
            raise ValueError(f"PWM range must satisfy min < trim < max, got {self.min_us:g} / {self.trim_us:g} / "
                             f"{self.max_us:g} us")

    @classmethod
    def from_range(cls, at_minus_us: float, at_plus_us: float, trim_us: float | None = None,
                   reversed: bool = False) -> PwmMap:
        """The channel whose PWM is ``at_minus_us`` at -SERVO_LIMIT_RAD and ``at_plus_us`` at +: a
        range given high to low (``--pwm-min 2000 --pwm-max 1000``) is a reversed channel."""
        if at_minus_us > at_plus_us:
            at_minus_us, at_plus_us, reversed = at_plus_us, at_minus_us, not reversed
        trim = 0.5 * (at_minus_us + at_plus_us) if trim_us is None else trim_us
        return cls(at_minus_us, trim, at_plus_us, reversed)

    def pwm_us(self, u_rad) -> int:
        """The PWM of a stabiliser command, clipped to the travel; a non-finite command is the trim
        (neutral), never a full deflection (``min``/``max`` would pass NaN on as the upper bound)."""
        u = float(u_rad)
        if not np.isfinite(u):
            return int(round(self.trim_us))
        x = max(-1.0, min(1.0, u / SERVO_LIMIT_RAD))
        if self.reversed:
            x = -x
        half_us = self.max_us - self.trim_us if x >= 0.0 else self.trim_us - self.min_us
        return int(round(self.trim_us + half_us * x))

    def command_rad(self, pwm_us: float) -> float:
        """The stabiliser command a PWM stands for (beyond the range, proportionally beyond the travel)."""
        half_us = self.max_us - self.trim_us if pwm_us >= self.trim_us else self.trim_us - self.min_us
        x = (pwm_us - self.trim_us) / half_us
        return (-x if self.reversed else x) * SERVO_LIMIT_RAD

    def describe(self) -> str:
        signs = "+/0/-" if self.reversed else "-/0/+"
        return (f"PWM {self.min_us:g} / {self.trim_us:g} / {self.max_us:g} us = {signs}{SERVO_LIMIT_RAD} rad"
                + (" (reversed)" if self.reversed else ""))


SIM_PWM = PwmMap()
"""The channel of the sim link and of the autopilot's SERVO_OUTPUT_RAW: 1500 +/- 500 us."""


def command_to_pwm_us(u_rad) -> int:
    """SERVO_OUTPUT_RAW value of the sim link and the autopilot (``SIM_PWM``)."""
    return SIM_PWM.pwm_us(u_rad)
