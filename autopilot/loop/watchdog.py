"""Loss-of-control watchdog: one frame in, one verdict out, no I/O, no clock.

The project's one definition of loss of control: the flight computer trips on it and
``tools/metrics.py`` calls a run on which it trips "diverged".
Details: docs/watchdog.md, section "Module notes: autopilot/loop/watchdog.py".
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
    rms_rad: float = 0.0
    """RMS of the error over the last WD_RMS_TAU_MS (exponentially weighted), counted from the end of
    the convergence allowance (0 before it and while not engaged)."""


class LossOfControlWatchdog:
    """Trips when the pitch error, its windowed RMS or the pitch stays out of bounds for WD_TIME_MS
    of sensor time."""

    def __init__(self, params: ParamTable | None = None) -> None:
        self.params = params if params is not None else ParamTable()
        self._version = -1
        self.status: WatchdogStatus | None = None
        self.reset()

    def reset(self) -> None:
        """Clear a trip and every timer: a ground station re-engages a loop whose loss has cleared."""
        self._tripped = False
        self._reason = ""
        self._held_us = 0
        self._engaged_at_s: float | None = None
        self._allow_engaged_s = 0.0
        self._prev_t_s: float | None = None
        self._prev_violating = False
        self._ms_rad2 = 0.0
        self._clear_us = 0
        self._off_t_s: float | None = None
        self.status = None

    def _refresh(self) -> None:
        p = self.params
        self._version = p.version
        self._enabled = p["WD_ENABLE"] >= 1.0
        self._err_max_rad = p["WD_ERR_MAX"]
        self._pitch_max_rad = p["WD_PITCH_MAX"]
        self._time_us = int(p["WD_TIME_MS"]) * 1000
        self._allow_s = int(p["WD_ALLOW_MS"]) / 1000.0
        self._rms_max_rad = p["WD_RMS_MAX"]
        self._tau_us = int(p["WD_RMS_TAU_MS"]) * 1000
        self._alpha: dict[int, float] = {}

    def _weight(self, dt_us: int) -> float:
        """The new sample's weight in the mean square after ``dt_us`` (exact for a first-order lag)."""
        a = self._alpha.get(dt_us)
        if a is None:
            a = self._alpha[dt_us] = -math.expm1(-dt_us / self._tau_us) if self._tau_us > 0 else 1.0
        return a

    def _violation(self, theta_rad: float, error_rad: float, allowance_over: bool) -> str:
        """What is out of bounds on this frame, "" if nothing."""
        if not (math.isfinite(theta_rad) and math.isfinite(error_rad)):
            return "non-finite pitch or pitch command"
        if allowance_over:
            if abs(error_rad) > self._err_max_rad:
                return (f"pitch error {math.degrees(error_rad):.1f} deg beyond "
                        f"{math.degrees(self._err_max_rad):.1f} deg")
            if self._ms_rad2 > self._rms_max_rad * self._rms_max_rad:
                return (f"pitch error RMS {math.degrees(math.sqrt(self._ms_rad2)):.1f} deg over "
                        f"{self._tau_us / 1e6:g} s beyond {math.degrees(self._rms_max_rad):.1f} deg")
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
            self._disengaged(t_s, theta_rad)
            self.status = WatchdogStatus(t_s, self._tripped, self._reason, error_rad, self._held_us / 1e6,
                                         math.sqrt(self._ms_rad2))
            return self.status
        self._clear_us, self._off_t_s = 0, None
        e2 = error_rad * error_rad
        dt_us = 0
        if self._prev_t_s is not None:
            # Sensor timestamps are whole milliseconds: whole microseconds hold them exactly.
            dt_us = min(max(round((t_s - self._prev_t_s) * 1e6), 0), DT_MAX_US)
            self._held_us = max(self._held_us + (dt_us if self._prev_violating else -dt_us), 0)
        if self._engaged_at_s is None:
            self._engaged_at_s = t_s
            self._allow_engaged_s = self._allow_s  # an engagement's allowance is fixed as it begins
        since_s = t_s - self._engaged_at_s
        # The mean square counts from the allowance's end; a non-finite frame is the timer's, not its.
        if since_s >= self._allow_engaged_s and e2 < math.inf:
            self._ms_rad2 += self._weight(dt_us) * (e2 - self._ms_rad2)
        why = self._violation(theta_rad, error_rad, since_s >= self._allow_engaged_s)
        self._prev_t_s, self._prev_violating = t_s, bool(why)
        if why and not self._tripped and self._held_us >= self._time_us:
            self._tripped = True
            self._reason = f"{why} for {self._held_us / 1e6:.2f} s"
        self.status = WatchdogStatus(t_s, self._tripped, self._reason, error_rad, self._held_us / 1e6,
                                     math.sqrt(self._ms_rad2))
        return self.status

    def _disengaged(self, t_s: float, theta_rad: float) -> None:
        """Not flying the loop: the engagement's timer, mean square and allowance rest, and are
        dropped once the loop has been off for the clearing time (``cleared``), the pitch within
        WD_PITCH_MAX all along. A shorter break (STANDBY then ENGAGED, a failsafe) resumes the
        engagement it interrupted: re-engaging does not buy a lost loop a new allowance. A
        trip's cause is watched the same way until it clears."""
        self._prev_t_s, self._prev_violating = None, False
        prev, self._off_t_s = self._off_t_s, t_s
        if not (math.isfinite(theta_rad) and abs(theta_rad) <= self._pitch_max_rad):
            self._clear_us = 0
        elif prev is not None:
            self._clear_us += min(max(round((t_s - prev) * 1e6), 0), DT_MAX_US)
        if self._clear_us >= max(self._time_us, self._tau_us):
            self._held_us, self._engaged_at_s, self._ms_rad2 = 0, None, 0.0

    @property
    def tripped(self) -> bool:
        return self._tripped

    def cleared(self) -> str:
        """Why re-engaging would be refused now, "" if it may: after a trip, the pitch must have
        stayed finite and within WD_PITCH_MAX, with the loop off (servo neutral), for WD_TIME_MS or
        WD_RMS_TAU_MS of sensor time, whichever is longer: the RMS window has then passed with the
        loop off, and the short-period motion the loop drove is down to a third or less (every
        envelope model is open-loop stable, its short period's time constant at most 1.9 s,
        docs/watchdog.md). It checks the attitude, not that the airframe is at rest."""
        if not self._tripped:
            return ""
        if self._version != self.params.version:
            self._refresh()
        need_us = max(self._time_us, self._tau_us)
        if self._clear_us >= need_us:
            return ""
        return (f"{self._clear_us / 1e6:.2f} of {need_us / 1e6:.2f} s with the loop off and the pitch within "
                f"{math.degrees(self._pitch_max_rad):.1f} deg, since lost control ({self._reason})")
