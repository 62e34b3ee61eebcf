"""Pitch command profiles theta_c(t), dtheta_c/dt(t).

Each profile starts from the measured pitch at engagement (``start``) and is then
evaluated at explicit times (``at``). Time is a float; the start pitch may be a
run array. The paper's ramp is the scenario flown in section V; step, doublet and
sine sweep stay inside the paper's command bounds (section III):
|dtheta_c/dt| <= 0.175 rad/s, |d2theta_c/dt2| <= 0.35 rad/s^2, |d3theta_c/dt3| <= 12 rad/s^3.
"""

from __future__ import annotations

import math

from autopilot import ops, units
from autopilot.validation import require_in_range

RATE_MAX_RAD_S = 0.175
ACCEL_MAX_RAD_S2 = 0.35
JERK_MAX_RAD_S3 = 12.0
THETA_C_MAX_RAD = 0.21

PROFILES = ("paper", "step", "doublet", "sine-sweep")


class CommandProfile:
    """Base: remembers the start pitch and time; subclasses give the shape."""

    def start(self, theta0_rad, t0_s: float) -> None:
        self.theta0_rad = theta0_rad
        self.t0_s = t0_s

    def at(self, t_s: float):
        """(theta_c [rad], dtheta_c/dt [rad/s]) at time t_s >= t0_s."""
        raise NotImplementedError


class PaperRamp(CommandProfile):
    """theta_c = theta(t0), then ramps at q_c toward an absolute target and holds (section V)."""

    def __init__(self, target_rad: float = units.deg_to_rad(2.0),
                 rate_rad_s: float = units.deg_to_rad(3.52)) -> None:
        self.target_rad = require_in_range("target_rad", target_rad, -THETA_C_MAX_RAD, THETA_C_MAX_RAD, "rad")
        self.rate_rad_s = require_in_range("rate_rad_s", rate_rad_s, 0.0, RATE_MAX_RAD_S, "rad/s")

    def at(self, t_s: float):
        gap = self.target_rad - self.theta0_rad
        direction = ops.sign(gap)
        travelled = self.rate_rad_s * (t_s - self.t0_s)
        done = abs(gap) <= travelled
        theta_c = ops.where(done, self.target_rad + 0.0 * gap, self.theta0_rad + direction * travelled)
        dtheta_c = ops.where(done, 0.0 * gap, direction * self.rate_rad_s)
        return theta_c, dtheta_c


def _move(t_s: float, amplitude_rad: float) -> tuple[float, float]:
    """Position and rate of a rate- and acceleration-limited move of ``amplitude_rad`` begun at t = 0."""
    if t_s <= 0.0:
        return 0.0, 0.0
    a, v = ACCEL_MAX_RAD_S2, RATE_MAX_RAD_S
    dist = abs(amplitude_rad)
    s = math.copysign(1.0, amplitude_rad)
    t_acc = min(v / a, math.sqrt(dist / a))
    v_peak = a * t_acc
    t_cruise = (dist - a * t_acc * t_acc) / v_peak if v_peak > 0 else 0.0
    t_end = 2.0 * t_acc + t_cruise
    if t_s >= t_end:
        return s * dist, 0.0
    if t_s < t_acc:
        return s * 0.5 * a * t_s * t_s, s * a * t_s
    if t_s < t_acc + t_cruise:
        return s * (0.5 * a * t_acc * t_acc + v_peak * (t_s - t_acc)), s * v_peak
    r = t_end - t_s
    return s * (dist - 0.5 * a * r * r), s * a * r


class Step(CommandProfile):
    """A step of ``amplitude_rad`` at ``delay_s`` after engagement, shaped to the rate/accel bounds."""

    def __init__(self, amplitude_rad: float = units.deg_to_rad(2.0), delay_s: float = 1.0) -> None:
        self.amplitude_rad = require_in_range("amplitude_rad", amplitude_rad, -0.2, 0.2, "rad")
        self.delay_s = require_in_range("delay_s", delay_s, 0.0, 60.0, "s")

    def at(self, t_s: float):
        pos, vel = _move(t_s - self.t0_s - self.delay_s, self.amplitude_rad)
        return self.theta0_rad + pos, vel + 0.0 * self.theta0_rad


class Doublet(CommandProfile):
    """+A, then -A about the start pitch, then back, each leg ``hold_s`` long, bound-shaped moves."""

    def __init__(self, amplitude_rad: float = units.deg_to_rad(1.5), hold_s: float = 2.0,
                 delay_s: float = 0.5) -> None:
        self.amplitude_rad = require_in_range("amplitude_rad", amplitude_rad, -0.1, 0.1, "rad")
        self.hold_s = require_in_range("hold_s", hold_s, 0.5, 60.0, "s")
        self.delay_s = require_in_range("delay_s", delay_s, 0.0, 60.0, "s")

    def at(self, t_s: float):
        t = t_s - self.t0_s - self.delay_s
        a, h = self.amplitude_rad, self.hold_s
        legs = ((0.0, a), (h, -2.0 * a), (2.0 * h, a))
        pos = vel = 0.0
        for t_leg, amp in legs:
            p, v = _move(t - t_leg, amp)
            pos, vel = pos + p, vel + v
        return self.theta0_rad + pos, vel + 0.0 * self.theta0_rad


class SineSweep(CommandProfile):
    """theta0 + A sin(phi(t)), frequency linear from f0 to f1 over ``duration_s``, then hold."""

    def __init__(self, amplitude_rad: float = 0.008, f0_hz: float = 0.1, f1_hz: float = 1.0,
                 duration_s: float = 7.0) -> None:
        self.amplitude_rad = require_in_range("amplitude_rad", amplitude_rad, 0.0, 0.1, "rad")
        self.f0_hz = require_in_range("f0_hz", f0_hz, 0.0, 5.0, "Hz")
        self.f1_hz = require_in_range("f1_hz", f1_hz, 0.0, 5.0, "Hz")
        self.duration_s = require_in_range("duration_s", duration_s, 0.1, 3600.0, "s")
        w = 2.0 * math.pi * max(f0_hz, f1_hz)
        a = self.amplitude_rad
        for what, value, bound in (("rate", a * w, RATE_MAX_RAD_S),
                                   ("acceleration", a * w * w, ACCEL_MAX_RAD_S2),
                                   ("jerk", a * w**3, JERK_MAX_RAD_S3)):
            if value > bound:
                raise ValueError(f"sine sweep amplitude_rad={a:g} at {max(f0_hz, f1_hz):g} Hz "
                                 f"exceeds the command {what} bound {bound:g}")

    def at(self, t_s: float):
        tau = min(max(t_s - self.t0_s, 0.0), self.duration_s)
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        phase = 2.0 * math.pi * (self.f0_hz * tau + 0.5 * k * tau * tau)
        freq = self.f0_hz + k * tau
        rate = self.amplitude_rad * math.cos(phase) * 2.0 * math.pi * freq
        if t_s - self.t0_s >= self.duration_s:
            rate = 0.0
        return self.theta0_rad + self.amplitude_rad * math.sin(phase), rate + 0.0 * self.theta0_rad


def make_profile(name: str) -> CommandProfile:
    """A profile by its CLI name, with defaults."""
    factories = {"paper": PaperRamp, "step": Step, "doublet": Doublet, "sine-sweep": SineSweep}
    if name not in factories:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {name!r}")
    return factories[name]()
