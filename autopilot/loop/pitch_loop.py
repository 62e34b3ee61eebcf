"""One frame of the flight computer's pitch loop, with no I/O.

sensor frame -> air data -> gain schedule -> pitch command -> controller -> servo command.
The MAVLink process, the in-process runner and tlog replay all step this object,
so they compute the same numbers. Works on a float frame (one vehicle) or on a
frame of run arrays (Monte Carlo); engagement is shared by all runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from autopilot.core import ops
from autopilot.core.air_data import AirData, compute_air_data
from autopilot.core.timing import FRAME_PERIOD_S
from autopilot.laws import LAWS, make_law
from autopilot.laws.base import ControlInputs, ControlStatus
from autopilot.loop.command_profiles import CommandProfile, PaperRamp
from autopilot.loop.differentiator import RobustDifferentiator
from autopilot.loop.rate_estimate import DifferentiatorRate, PitchRateEstimator
from autopilot.loop.scheduler import PAPER_SCHEDULE, GainSchedule, ScheduledGains
from autopilot.params import ParamTable
from autopilot.wire.frames import SERVO_LIMIT_RAD, ActuatorCommand, SensorFrame

CONTROLLERS = tuple(LAWS)
DT_MIN_S = 0.001
DT_MAX_S = 0.1


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class LoopStatus:
    """Everything one frame decided, the record telemetry, the monitor and replay share."""

    time_s: float
    dt_s: float
    engaged: bool
    theta_rad: object
    q_rad_s: object
    """The pitch rate the law was given: measured, or estimated without rate sensors."""
    theta_c_rad: object
    dtheta_c_rad_s: object
    """The command's own rate (the profile's or the ground station's): the truth for metrics."""
    dtheta_c_used_rad_s: object
    """The command rate the law was given: dtheta_c_rad_s, or its estimate without rate sensors."""
    air: AirData
    gains: ScheduledGains
    controller: ControlStatus | None
    """What the law reported; None in standby."""
    command: ActuatorCommand


class PitchLoop:
    """The pitch loop of the flight computer: ``step(frame, engaged)`` -> the frame's ActuatorCommand."""

    def __init__(self, params: ParamTable | None = None, controller: str = "hybrid",
                 profile: CommandProfile | None = None, rate_sensors: bool = True,
                 rate_estimator: PitchRateEstimator | None = None,
                 command_differentiator: RobustDifferentiator | None = None,
                 schedule: GainSchedule | None = None) -> None:
        """``rate_sensors=False``: q from ``rate_estimator`` (default ``DifferentiatorRate``) and
        dtheta_c/dt from ``command_differentiator`` (default: Levant's, first order, implicit)
        applied to theta_c, neither measured (the primary problem). ``schedule``: K1(p, M),
        K2(p, M) (default: the paper's fits (19)-(20))."""
        self.schedule = schedule if schedule is not None else PAPER_SCHEDULE
        self.params = params if params is not None else ParamTable()
        self.controller_name = controller
        self.law = make_law(controller, self.params)
        self.profile = profile if profile is not None else PaperRamp()
        if rate_sensors and (rate_estimator is not None or command_differentiator is not None):
            raise ValueError("rate_estimator and command_differentiator replace the rate sensors: "
                             "give them with rate_sensors=False")
        self.rate_sensors = rate_sensors
        self.rate_estimator = (None if rate_sensors else
                               rate_estimator if rate_estimator is not None else DifferentiatorRate(self.params))
        self._cmd_diff = command_differentiator if command_differentiator is not None else RobustDifferentiator(order=1)
        self.status: LoopStatus | None = None
        self._version = -1
        """The parameter table's version the command limits were read at (read again when it changes)."""
        self.reset()

    def reset(self) -> None:
        self._prev_ms: int | None = None
        self._engaged = False
        self._u_safe = 0.0
        self._last_good = None
        self._cmd_bound = None
        """The opened command bound (float or run array) while closing on PTCH_CMD_MAX; None at it."""
        self.law.reset()
        if self.rate_estimator is not None:
            self.rate_estimator.reset()
        self._cmd_diff.reset()

    @staticmethod
    def _opened(bound, cmax: float):
        """The bound, or None once it is PTCH_CMD_MAX for every run (the plain clip then applies)."""
        return None if bool(np.all(bound <= cmax)) else bound

    def frame_dt_s(self, time_boot_ms: int) -> float:
        """dt from consecutive sample timestamps, bounded to [DT_MIN_S, DT_MAX_S]."""
        prev, self._prev_ms = self._prev_ms, time_boot_ms
        if prev is None:
            return FRAME_PERIOD_S
        return min(max((time_boot_ms - prev) / 1000.0, DT_MIN_S), DT_MAX_S)

    def step(self, frame: SensorFrame, engaged: bool,
             command: tuple[float, float] | None = None) -> ActuatorCommand:
        """The servo command for this frame; ``command`` = (theta_c, dtheta_c) [rad, rad/s], finite,
        overrides the profile."""
        if command is not None and not all(ops.is_array(c) or math.isfinite(c) for c in command):
            raise ValueError(f"command (theta_c, dtheta_c) must be finite, got {command!r}")
        prev_ms = self._prev_ms
        dt = self.frame_dt_s(frame.time_boot_ms)
        t = frame.time_s
        # A non-finite sample is replaced by the last good one for the laws' state (so one bad
        # sample cannot poison u_dyn or a differentiator), and the output holds the last safe command.
        # Without rate sensors the rate field is not read, so a dead gyro does not stop the loop.
        q_field = frame.pitchspeed_rad_s if self.rate_estimator is None else ops.shaped_like(0.0, frame.pitch_rad)
        raw = (frame.pitch_rad, q_field, frame.press_abs_hpa, frame.press_diff_hpa, frame.temperature_k)
        isfinite = ops.isfinite
        ok = isfinite(raw[0]) & isfinite(raw[1]) & isfinite(raw[2]) & isfinite(raw[3]) & isfinite(raw[4])
        if ok is False:
            # One vehicle, one bad sample: nothing is stepped; the servo holds its last safe command,
            # and the next good sample's dt runs from the last good one (the estimators see it so).
            self._prev_ms = prev_ms
            hold = ActuatorCommand(self._u_safe, ops.shaped_like(0.0, self._u_safe))
            if self.status is not None:
                self.status = dataclasses.replace(self.status, time_s=t, dt_s=dt, command=hold)
            return hold
        if self._last_good is None:
            self._last_good = raw
        good = raw if ok is True else tuple(ops.where(ok, r, g)
                                            for r, g in zip(raw, self._last_good, strict=True))
        self._last_good = good
        theta, q_meas, p_abs, p_diff, temp_k = good
        air = compute_air_data(p_abs, p_diff, temp_k)
        gains = self.schedule.gains(air.p_psf, air.mach)
        q = q_meas if self.rate_estimator is None else self.rate_estimator.step(theta, self._u_safe, gains, dt)

        if self._version != self.params.version:
            self._version = self.params.version
            self._cmd_limits = (self.params["PTCH_CMD_MAX"], self.params["PTCH_CMD_RATE"])
        cmax, rmax = self._cmd_limits
        if engaged and not self._engaged:
            self.law.reset()
            self.profile.start(theta, t)
            self._cmd_diff.reset()
            # Engaged beyond |theta_c| <= PTCH_CMD_MAX (a large bias, an upset): the bound opens
            # to the measured pitch and closes at PTCH_CMD_RATE, so the command comes back inside
            # as a ramp, never a step.
            self._cmd_bound = self._opened(ops.maximum(cmax, abs(theta)), cmax)
        elif engaged and self._cmd_bound is not None:
            self._cmd_bound = self._opened(ops.maximum(cmax, self._cmd_bound - rmax * dt), cmax)
        self._engaged = engaged
        if not engaged:
            self._u_safe = ops.shaped_like(0.0, theta)
            out = ActuatorCommand(self._u_safe, self._u_safe)
            self.status = LoopStatus(t, dt, False, theta, q, theta, 0.0 * theta, 0.0 * theta, air, gains,
                                     None, out)
            return out

        theta_c, dtheta_c = command if command is not None else self.profile.at(t)
        bound = self._cmd_bound
        if bound is None:
            theta_c = ops.clip(theta_c, -cmax, cmax)
        else:
            outside = abs(theta_c) > bound
            theta_c = ops.clip(theta_c, -bound, bound)
            # held at a closing bound, the command moves with it
            dtheta_c = ops.where(outside & (bound > cmax), -ops.sign(theta_c) * rmax, dtheta_c)
        dtheta_c = ops.clip(dtheta_c, -rmax, rmax)
        used = dtheta_c
        if not self.rate_sensors:  # the estimate within the same bound as a given rate
            used = ops.clip(self._cmd_diff.step(theta_c, dt, self.params["DIFF_CMD_L"])[1], -rmax, rmax)
        u = self.law.step(ControlInputs(theta, q, theta_c, used, air, gains), dt)
        ctrl = self.law.status
        rate = ctrl.du_dt_rad_s
        # Non-finite output holds the last safe command; the servo only ever sees its range.
        ok = ok & ops.isfinite(u) & ops.isfinite(rate)
        u = ops.clip(ops.where(ok, u, self._u_safe), -SERVO_LIMIT_RAD, SERVO_LIMIT_RAD)
        self._u_safe = u
        out = ActuatorCommand(u, ops.where(ok, rate, 0.0 * u))
        self.status = LoopStatus(t, dt, True, theta, q, theta_c, dtheta_c, used, air, gains, ctrl, out)
        return out
