"""Pitch command profiles theta_c(t), dtheta_c/dt(t).

Each profile starts from the measured pitch at engagement (``start``) and is then
evaluated at explicit times (``at``). Time is a float; the start pitch may be a
run array. The paper's ramp is the scenario flown in section V; step, doublet and
sine sweep stay inside the paper's rate and acceleration bounds on the command
(section III): |dtheta_c/dt| <= 0.175 rad/s, |d2theta_c/dt2| <= 0.35 rad/s^2. Step and doublet
are bang-bang in acceleration, so their jerk is not bounded (the paper's 12 rad/s^3).
"""

from __future__ import annotations

import math

from autopilot.core import ops, units
from autopilot.core.validation import require_in_range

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


def _move_duration_s(amplitude_rad: float) -> float:
    """How long ``_move`` takes for ``amplitude_rad``."""
    a, v = ACCEL_MAX_RAD_S2, RATE_MAX_RAD_S
    dist = abs(amplitude_rad)
    t_acc = min(v / a, math.sqrt(dist / a))
    return 2.0 * t_acc + ((dist - a * t_acc * t_acc) / (a * t_acc) if t_acc > 0 else 0.0)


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
        longest = _move_duration_s(2.0 * self.amplitude_rad)
        if self.hold_s < longest:
            raise ValueError(f"doublet hold_s must be >= {longest:.3f} s (the bound-limited move of "
                             f"{2.0 * abs(self.amplitude_rad):g} rad), got {hold_s!r}")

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
    """theta0 + A w(tau) sin(phi(tau)): frequency linear from f0 to f1 over ``duration_s``,
    amplitude faded in and out over ``fade_s`` by a raised cosine w, so theta_c and its rate
    start and end on theta0 and 0 and no bound is broken at either end; then it holds."""

    def __init__(self, amplitude_rad: float = 0.006, f0_hz: float = 0.1, f1_hz: float = 1.0,
                 duration_s: float = 7.0, fade_s: float = 1.0) -> None:
        self.amplitude_rad = require_in_range("amplitude_rad", amplitude_rad, 0.0, 0.1, "rad")
        self.f0_hz = require_in_range("f0_hz", f0_hz, 0.0, 5.0, "Hz")
        self.f1_hz = require_in_range("f1_hz", f1_hz, 0.0, 5.0, "Hz")
        self.duration_s = require_in_range("duration_s", duration_s, 0.1, 3600.0, "s")
        self.fade_s = require_in_range("fade_s", fade_s, 0.0, self.duration_s / 2.0, "s")
        self._check_bounds()

    def _shape(self, tau: float) -> tuple[float, float]:
        """Offset from theta0 and its rate at tau seconds into the sweep."""
        if tau <= 0.0 or tau >= self.duration_s:
            return 0.0, 0.0
        k = (self.f1_hz - self.f0_hz) / self.duration_s
        phase = 2.0 * math.pi * (self.f0_hz * tau + 0.5 * k * tau * tau)
        dphase = 2.0 * math.pi * (self.f0_hz + k * tau)
        w, dw = 1.0, 0.0
        edge = min(tau, self.duration_s - tau)
        if self.fade_s > 0.0 and edge < self.fade_s:
            c = math.pi / self.fade_s
            w = 0.5 * (1.0 - math.cos(c * edge))
            dw = 0.5 * c * math.sin(c * edge) * (1.0 if tau < self.duration_s / 2 else -1.0)
        a = self.amplitude_rad
        return a * w * math.sin(phase), a * (dw * math.sin(phase) + w * math.cos(phase) * dphase)

    def _check_bounds(self) -> None:
        """Rate and acceleration bounds, checked on the whole sweep at 1/512 s."""
        dt = 1.0 / 512.0
        n = int(self.duration_s / dt) + 2
        rates = [self._shape(i * dt)[1] for i in range(n)]
        peak_rate = max(abs(r) for r in rates)
        peak_accel = max(abs(rates[i + 1] - rates[i]) / dt for i in range(n - 1))
        for what, value, bound in (("rate", peak_rate, RATE_MAX_RAD_S), ("acceleration", peak_accel, ACCEL_MAX_RAD_S2)):
            if value > bound:
                raise ValueError(f"sine sweep amplitude_rad={self.amplitude_rad:g} up to "
                                 f"{max(self.f0_hz, self.f1_hz):g} Hz exceeds the command {what} bound "
                                 f"{bound:g} (peak {value:.3g})")

    def at(self, t_s: float):
        offset, rate = self._shape(t_s - self.t0_s)
        return self.theta0_rad + offset, rate + 0.0 * self.theta0_rad


def make_profile(name: str) -> CommandProfile:
    """A profile by its CLI name, with defaults."""
    factories = {"paper": PaperRamp, "step": Step, "doublet": Doublet, "sine-sweep": SineSweep}
    if name not in factories:
        raise ValueError(f"profile must be one of {', '.join(PROFILES)}, got {name!r}")
    return factories[name]()
