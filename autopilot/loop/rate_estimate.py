"""Pitch-rate estimation without a rate sensor (the paper's primary problem).

A ``PitchRateEstimator`` is stepped once per sensor frame with the measured pitch, the
servo command of the previous frame, the frame's scheduled gains and dt, and returns q
[rad/s] for the control law. ``DifferentiatorRate`` is the model-free estimator the
flight computer flies (Levant's differentiator, ``autopilot/loop/differentiator.py``); a
model-based observer can stand in its place behind the same interface.
"""

from __future__ import annotations

from typing import Protocol

from autopilot.core.ops import Num
from autopilot.loop.differentiator import RobustDifferentiator
from autopilot.loop.scheduler import ScheduledGains
from autopilot.params import ParamTable

THETA_DIFF_ORDER = 2
"""Order of the pitch differentiator. Its L bounds |d3theta/dt3|, which the schedule's control
power and the servo's rate give; order 3 would need a bound on d2u/dt2, which a stepper servo
does not have (docs/primary_problem.md measures orders 1 to 3)."""
K1_TIMES_H5 = 44.0
"""K1 = 44/h5 for every model (section IV): the schedule's K1 gives the control power h5 [1/s^2]."""


class PitchRateEstimator(Protocol):
    def reset(self) -> None:
        """Forget the state; the next frame starts the estimate afresh."""

    def step(self, theta_rad: Num, u_prev_rad: Num, gains: ScheduledGains, dt_s: float) -> Num:
        """q [rad/s] now, from the pitch sample of this frame and the last servo command."""


class DifferentiatorRate:
    """q from a second-order implicit differentiator of theta, L scheduled, delay compensated.

    L bounds |d3theta/dt3|, which the elevator drives: d3theta/dt3 ~ h5 du/dt, with the
    control power h5 = 44/K1 from the schedule (eq. 19), so L = DIFF_U_RATE * 44/K1
    follows the flight condition. The estimate belongs to the sample's instant, DIFF_DELAY_S
    (the pitch sensor's delay) ago, and is carried to now by its Taylor step
    q = z1 + delay * z2.
    """

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.differentiator = RobustDifferentiator(order=THETA_DIFF_ORDER)

    def reset(self) -> None:
        self.differentiator.reset()

    def step(self, theta_rad: Num, u_prev_rad: Num, gains: ScheduledGains, dt_s: float) -> Num:
        P = self.params
        z = self.differentiator.step(theta_rad, dt_s, P["DIFF_U_RATE"] * K1_TIMES_H5 / gains.K1)
        return z[1] + P["DIFF_DELAY_S"] * z[2]
