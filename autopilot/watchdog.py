"""Loss-of-control watchdog: one frame in, one verdict out, no I/O, no clock.

This is the project's one definition of loss of control. The flight computer trips on it;
``tools/metrics.py`` steps the same watchdog, at its default parameters, over a run's true
state and calls a run on which it trips "diverged", and the campaign counts those.

While the loop is engaged the watchdog watches two conditions on each sensor frame:
- |theta - theta_c| > WD_ERR_MAX (10 deg), once WD_ALLOW_MS (2 s, the convergence
  allowance) has passed since engagement: the error a law has not brought down by then;
- |theta| > WD_PITCH_MAX (30 deg), from engagement: the state has left the small-perturbation
  models the law is designed on (sin 30 deg is 4.5 % from 30 deg in radians and cos 30 deg
  13 % from 1).
A non-finite theta or theta_c counts as a violation (the flight computer rejects non-finite
frames before this stage, so one here means something upstream is broken: fail safe).

The time the condition has held is a leaky timer in sensor time: the interval from one
frame to the next counts up if the condition held at the earlier frame and down (not
below zero) if it did not. A violation sustained from frame t0 therefore trips at the
first violating frame with t - t0 >= WD_TIME_MS, exactly as a reset-on-clear timer would;
the difference is that a divergent oscillation also trips. The loss of control the issue
reports (PTCH_K1_SCALE=10 at point a) is a limit cycle of +/-42 deg at the servo stops whose
error crosses zero twice a cycle: this timer trips on it at 5.3 s, a timer reset whenever the
condition clears only at 12.8 s, once the cycle has grown a stretch beyond 10 deg of 0.5 s
(docs/watchdog.md, bench/watchdog_margins.py). A pattern violating less than half the time
never trips.

Once tripped the watchdog stays tripped until ``reset()`` (a ground station re-engaging).
Not engaged, or WD_ENABLE = 0, the timer is held at zero and nothing new trips.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.params import ParamTable

DT_MAX_US = 100_000
"""Longest interval between frames the timer counts (as PitchLoop's DT_MAX_S): a gap in the
frames is the sensor failsafe's business, and must not age a violation by itself."""


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class WatchdogStatus:
    """The watchdog's verdict on one frame."""

    time_s: float
    tripped: bool
    reason: str
    """Why it tripped ("" until it does), kept until reset()."""
    error_rad: float
    """theta - theta_c on this frame."""
    held_s: float
    """Leaky-timer value: violation time not yet cancelled by time in bounds."""


class LossOfControlWatchdog:
    """Trips when the pitch error or the pitch stays out of bounds for WD_TIME_MS of sensor time."""

    def __init__(self, params: ParamTable | None = None) -> None:
        self.params = params if params is not None else ParamTable()
        self._version = -1
        self.status: WatchdogStatus | None = None
        self.reset()

    def reset(self) -> None:
        """Clear a trip and the timer (a ground station re-engages)."""
        self._tripped = False
        self._reason = ""
        self._held_us = 0
        self._engaged_at_s: float | None = None
        self._prev_t_s: float | None = None
        self._prev_violating = False
        self.status = None

    def _refresh(self) -> None:
        p = self.params
        self._version = p.version
        self._enabled = p["WD_ENABLE"] >= 1.0
        self._err_max_rad = p["WD_ERR_MAX"]
        self._pitch_max_rad = p["WD_PITCH_MAX"]
        self._time_us = int(p["WD_TIME_MS"]) * 1000
        self._allow_s = int(p["WD_ALLOW_MS"]) / 1000.0

    def _violation(self, theta_rad: float, error_rad: float, since_engaged_s: float) -> str:
        """What is out of bounds on this frame, "" if nothing."""
        if not (math.isfinite(theta_rad) and math.isfinite(error_rad)):
            return "non-finite pitch or pitch command"
        if abs(error_rad) > self._err_max_rad and since_engaged_s >= self._allow_s:
            return (f"pitch error {math.degrees(error_rad):.1f} deg beyond "
                    f"{math.degrees(self._err_max_rad):.1f} deg")
        if abs(theta_rad) > self._pitch_max_rad:
            return f"pitch {math.degrees(theta_rad):.1f} deg beyond {math.degrees(self._pitch_max_rad):.1f} deg"
        return ""

    def step(self, t_s: float, theta_rad: float, theta_c_rad: float, engaged: bool) -> WatchdogStatus:
        """The verdict at sensor time ``t_s`` [s] on measured pitch and its command [rad]."""
        if self._version != self.params.version:
            self._refresh()
        theta_rad, theta_c_rad = float(theta_rad), float(theta_c_rad)
        error_rad = theta_rad - theta_c_rad
        if not (engaged and self._enabled):
            self._held_us, self._prev_t_s, self._prev_violating = 0, None, False
            self._engaged_at_s = None
            self.status = WatchdogStatus(t_s, self._tripped, self._reason, error_rad, 0.0)
            return self.status
        if self._prev_t_s is not None:
            # Sensor timestamps are whole milliseconds: whole microseconds hold them exactly.
            dt_us = min(max(round((t_s - self._prev_t_s) * 1e6), 0), DT_MAX_US)
            self._held_us = max(self._held_us + (dt_us if self._prev_violating else -dt_us), 0)
        if self._engaged_at_s is None:
            self._engaged_at_s = t_s
        why = self._violation(theta_rad, error_rad, t_s - self._engaged_at_s)
        self._prev_t_s, self._prev_violating = t_s, bool(why)
        if why and not self._tripped and self._held_us >= self._time_us:
            self._tripped = True
            self._reason = f"{why} for {self._held_us / 1e6:.2f} s"
        self.status = WatchdogStatus(t_s, self._tripped, self._reason, error_rad, self._held_us / 1e6)
        return self.status
