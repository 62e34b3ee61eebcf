"""Tracking metrics, defined once and used by simulate, envelope, demo, report and the tests:
RMS and largest error over the hold, servo reversals, convergence time, estimate errors, and
``diverged`` (the loss-of-control watchdog stepped over a run's true trace).
Details: docs/design_notes.md, section "Module notes: tools/metrics.py".
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.loop.watchdog import LossOfControlWatchdog
from autopilot.params import PARAM_BY_NAME

WINDOW_S = (5.0, 10.0)
SEGMENT_WINDOW_S = (WINDOW_S[0] - Scenario.engage_s, WINDOW_S[1] - Scenario.engage_s)
"""The same hold measured from the paper scenario's engagement (2 s): the window of a recorded
flight's engaged segments."""
CONVERGED_DEG = 0.1
METRIC_NAMES = ("rms_error_deg", "max_error_deg", "q_rms_error_deg_s", "servo_reversals_per_s",
                "convergence_time_s")


@dataclass(frozen=True)
class Metrics:
    """Per-run metric arrays, shape (runs,)."""

    rms_error_deg: np.ndarray
    max_error_deg: np.ndarray
    q_rms_error_deg_s: np.ndarray
    servo_reversals_per_s: np.ndarray
    convergence_time_s: np.ndarray  # NaN where never converged
    diverged: np.ndarray
    error_rms_peak_deg: np.ndarray
    """The largest windowed RMS of e the default watchdog measured once its allowance had passed
    (WD_RMS_MAX bounds it; up to the trip in a run that lost control): the oscillation margin."""

    def select(self, runs: slice) -> Metrics:
        """The metrics of some of the runs."""
        return Metrics(**{name: getattr(self, name)[runs] for name in self.__dataclass_fields__})

    def summary(self) -> dict:
        """``{"metric": {"mean": x, "worst": y}, ..., "diverged_runs": n}`` over runs (JSON-ready)."""
        out: dict = {}
        for name in METRIC_NAMES:
            values = np.asarray(getattr(self, name), dtype=float)
            if np.isnan(values).any():
                out[name] = {"mean": None, "worst": None}
            else:
                out[name] = {"mean": _exact_mean(values.tolist()), "worst": float(values.max())}
        out["diverged_runs"] = int(np.count_nonzero(self.diverged))
        return out


def servo_reversals(v_rad: np.ndarray) -> np.ndarray:
    """Direction reversals of a servo output sampled along the last axis."""
    dv = np.sign(np.diff(v_rad, axis=-1))
    count = np.zeros(v_rad.shape[:-1], dtype=np.int64)
    last = np.zeros(v_rad.shape[:-1])
    for k in range(dv.shape[-1]):
        d = dv[..., k]
        count += (d != 0) & (d == -last)
        last = np.where(d != 0, d, last)
    return count


def compute_metrics(time_s: np.ndarray, theta_rad: np.ndarray, theta_c_rad: np.ndarray,
                    q_rad_s: np.ndarray, dtheta_c_rad_s: np.ndarray, v_rad: np.ndarray,
                    engage_s: float, window_s: tuple[float, float] = WINDOW_S) -> Metrics:
    """Metrics from true-state traces, arrays (runs, frames) sampled at ``time_s`` (frames,)."""
    theta_rad, theta_c_rad, q_rad_s, dtheta_c_rad_s, v_rad = (
        np.atleast_2d(a) for a in (theta_rad, theta_c_rad, q_rad_s, dtheta_c_rad_s, v_rad))
    t = np.asarray(time_s)
    e_deg = np.degrees(theta_rad - theta_c_rad)
    eq_deg = np.degrees(q_rad_s - dtheta_c_rad_s)
    win = (t >= window_s[0] - 1e-9) & (t <= window_s[1] + 1e-9)
    engaged = t >= engage_s - 1e-9
    if not win.any():
        raise ValueError(f"no samples in the metric window {window_s} s")
    span = t[win][-1] - t[win][0]
    lost, rms_peak_deg = watch_runs(t, theta_rad, theta_c_rad, engage_s)
    abs_e = np.abs(e_deg)
    bad = engaged & (abs_e >= CONVERGED_DEG)
    conv = np.full(abs_e.shape[0], np.nan)
    t_eng = t[engaged]
    for r in range(abs_e.shape[0]):
        idx = np.flatnonzero(bad[r])
        if idx.size == 0:
            conv[r] = 0.0
        elif idx[-1] + 1 < t.size:
            conv[r] = t[idx[-1] + 1] - t_eng[0]
    return Metrics(
        rms_error_deg=_rms_rows(e_deg[:, win]),
        max_error_deg=abs_e[:, win].max(axis=1),
        q_rms_error_deg_s=_rms_rows(eq_deg[:, win]),
        servo_reversals_per_s=servo_reversals(v_rad[:, win]) / span if span > 0 else np.zeros(len(conv)),
        convergence_time_s=conv,
        diverged=lost | ~np.isfinite(e_deg).all(axis=1),
        error_rms_peak_deg=rms_peak_deg,
    )


def _rms_rows(x: np.ndarray) -> np.ndarray:
    """RMS of each row, summed exactly (``math.fsum``): numpy's reduction order, hence the last bit,
    depends on the array's shape, and a run's metrics must not depend on how many runs share its world."""
    return np.array([math.sqrt(_exact_mean(row)) for row in (x**2).tolist()])


def _exact_mean(values: list[float]) -> float:
    """The mean of ``values`` from their exact sum (NaN if empty, inf if the sum overflows)."""
    if not values:
        return math.nan
    try:
        return math.fsum(values) / len(values)
    except OverflowError:  # finite values whose sum is beyond float64
        return math.inf


def lost_control(time_s: np.ndarray, theta_rad: np.ndarray, theta_c_rad: np.ndarray,
                 engage_s: float) -> np.ndarray:
    """Per run (rows of (runs, frames) arrays): does the default watchdog trip on this trace?"""
    return watch_runs(time_s, theta_rad, theta_c_rad, engage_s)[0]


def watch_runs(time_s: np.ndarray, theta_rad: np.ndarray, theta_c_rad: np.ndarray,
               engage_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The default watchdog stepped over each run's trace: (tripped, largest windowed RMS of e [deg]
    once the convergence allowance has passed, up to the trip)."""
    times = np.asarray(time_s, dtype=float).tolist()
    engaged = [t >= engage_s - 1e-9 for t in times]
    n = np.atleast_2d(theta_rad).shape[0]
    lost, peak_rad = np.zeros(n, dtype=bool), np.zeros(n)
    for r, (theta, theta_c) in enumerate(zip(np.atleast_2d(theta_rad).tolist(),
                                             np.atleast_2d(theta_c_rad).tolist(), strict=True)):
        watch = _Watch(engage_s)
        watch.step(times, theta, theta_c, engaged)
        lost[r], peak_rad[r] = watch.lost, watch.peak_rad
    return lost, np.degrees(peak_rad)


class _Watch:
    """One run's default watchdog over its engaged samples, fed in one go or block by block, up to a
    trip: whether it tripped, and the largest windowed RMS of e [rad] once the allowance has passed."""

    def __init__(self, engage_s: float) -> None:
        self.watchdog = LossOfControlWatchdog()
        self.counted_from_s = engage_s + PARAM_BY_NAME["WD_ALLOW_MS"].default / 1000.0 - 1e-9
        self.lost, self.peak_rad = False, 0.0

    def step(self, times: list[float], theta: list[float], theta_c: list[float], engaged: list[bool]) -> None:
        if self.lost:
            return
        watchdog, peak, counted_from_s = self.watchdog, self.peak_rad, self.counted_from_s
        for t, th, thc, on in zip(times, theta, theta_c, engaged, strict=True):
            if not on:
                continue
            status = watchdog.step(t, th, thc, True)
            if t >= counted_from_s and status.rms_rad > peak:
                peak = status.rms_rad
            if status.tripped:
                self.lost = True
                break
        self.peak_rad = peak


def estimate_rms_error(time_s: np.ndarray, estimate: np.ndarray, truth: np.ndarray,
                       window_s: tuple[float, float] = WINDOW_S) -> np.ndarray:
    """Per-run RMS of ``estimate - truth`` (runs, frames) over the metric window, in their units."""
    t = np.asarray(time_s)
    win = (t >= window_s[0] - 1e-9) & (t <= window_s[1] + 1e-9)
    err = np.atleast_2d(estimate)[:, win] - np.atleast_2d(truth)[:, win]
    return _rms_rows(err)


# --- the same metrics, streamed ------------------------------------------------------------------
class ExactSum:
    """A running sum of floats that ends as ``math.fsum`` of all of them would (the same exact
    partials, Shewchuk's algorithm, kept as the values come): a streamed mean square is then the
    array one to the last bit. ``value()`` raises OverflowError where fsum would (the exact sum of
    finite values beyond float64); a NaN or inf gives NaN or inf, as in fsum."""

    __slots__ = ("_partials", "_special", "_overflow")

    def __init__(self) -> None:
        self._partials: list[float] = []
        self._special = 0.0
        self._overflow = False

    def add(self, values: list[float]) -> None:
        partials = self._partials
        for x in values:
            given = x
            i = 0
            for y in partials:
                if abs(x) < abs(y):
                    x, y = y, x
                hi = x + y
                lo = y - (hi - x)
                if lo:
                    partials[i] = lo
                    i += 1
                x = hi
            del partials[i:]
            if x:
                if math.isfinite(x):
                    partials.append(x)
                elif math.isfinite(given):
                    self._overflow = True
                else:  # fsum keeps NaN and inf apart and starts its partials again
                    self._special += given
                    partials.clear()

    def value(self) -> float:
        if self._overflow:
            raise OverflowError("intermediate overflow in the exact sum")
        if self._special:
            return self._special
        return math.fsum(self._partials)


class RunningMetrics:
    """``compute_metrics`` of one run, its samples fed in blocks as they come: the same definitions
    kept as exact running sums (``ExactSum``), the window's extremes and the last sample's state
    (servo direction, convergence, the watchdog), so a trace of any length takes constant memory.
    Every step is the array computation's, element by element, so the metrics equal
    ``compute_metrics`` of the whole arrays exactly."""

    def __init__(self, engage_s: float, window_s: tuple[float, float] = WINDOW_S) -> None:
        self.engage_s, self.window_s = engage_s, window_s
        self._e2, self._eq2 = ExactSum(), ExactSum()
        self.window_samples = 0
        self._win_t = (math.nan, math.nan)
        self._max_abs_e = -math.inf
        self._v_prev: float | None = None
        self._sign = 0.0
        self._reversals = 0
        self._finite = True
        self._watch = _Watch(engage_s)
        self._t_engaged: float | None = None
        self._any_bad = self._bad_last = False
        self._after_bad_s = math.nan
        self.last_t_s = math.nan

    def add(self, time_s: np.ndarray, theta_rad: np.ndarray, theta_c_rad: np.ndarray, q_rad_s: np.ndarray,
            dtheta_c_rad_s: np.ndarray, v_rad: np.ndarray) -> None:
        """The next samples, 1-D arrays in time order."""
        t = np.asarray(time_s, dtype=float)
        if not t.size:
            return
        e_deg = np.degrees(theta_rad - theta_c_rad)
        abs_e = np.abs(e_deg)
        win = (t >= self.window_s[0] - 1e-9) & (t <= self.window_s[1] + 1e-9)
        engaged = t >= self.engage_s - 1e-9
        if win.any():
            self._window(t[win], e_deg[win], np.degrees(q_rad_s - dtheta_c_rad_s)[win], abs_e[win], v_rad[win])
        self._finite = self._finite and bool(np.isfinite(e_deg).all())
        if not self._watch.lost:
            self._watch.step(t.tolist(), theta_rad.tolist(), theta_c_rad.tolist(), engaged.tolist())
        self._converge(t, engaged & (abs_e >= CONVERGED_DEG), engaged)
        self.last_t_s = float(t[-1])

    def _window(self, t: np.ndarray, e_deg: np.ndarray, eq_deg: np.ndarray, abs_e: np.ndarray,
                v: np.ndarray) -> None:
        self._win_t = (t[0] if not self.window_samples else self._win_t[0], t[-1])
        self.window_samples += t.size
        self._e2.add((e_deg**2).tolist())
        self._eq2.add((eq_deg**2).tolist())
        m = float(abs_e.max())
        self._max_abs_e = m if math.isnan(m) or m > self._max_abs_e else self._max_abs_e  # NaN stays
        seq = v if self._v_prev is None else np.concatenate(([self._v_prev], v))
        d = np.sign(np.diff(seq))
        turns = d[d != 0]
        if self._sign != 0:
            turns = np.concatenate(([self._sign], turns))
        self._reversals += int(np.count_nonzero(turns[1:] == -turns[:-1]))
        if turns.size:
            self._sign = float(turns[-1])
        self._v_prev = float(v[-1])

    def _converge(self, t: np.ndarray, bad: np.ndarray, engaged: np.ndarray) -> None:
        """The time after the last engaged sample with |e| >= CONVERGED_DEG (none yet if it is the last)."""
        if self._t_engaged is None and engaged.any():
            self._t_engaged = float(t[engaged][0])
        if self._bad_last:
            self._after_bad_s, self._bad_last = float(t[0]), False
        idx = np.flatnonzero(bad)
        if idx.size:
            self._any_bad = True
            last = int(idx[-1])
            self._bad_last = last + 1 == t.size
            if not self._bad_last:
                self._after_bad_s = float(t[last + 1])

    def result(self) -> Metrics:
        """The metrics of the samples so far (ValueError if none lies in the window)."""
        if not self.window_samples:
            raise ValueError(f"no samples in the metric window {self.window_s} s")
        span = self._win_t[1] - self._win_t[0]
        if not self._any_bad:
            conv = 0.0
        elif self._bad_last:
            conv = math.nan
        else:
            conv = self._after_bad_s - self._t_engaged
        return Metrics(
            rms_error_deg=np.array([math.sqrt(_mean_of(self._e2, self.window_samples))]),
            max_error_deg=np.array([self._max_abs_e]),
            q_rms_error_deg_s=np.array([math.sqrt(_mean_of(self._eq2, self.window_samples))]),
            servo_reversals_per_s=np.array([self._reversals / span if span > 0 else 0.0]),
            convergence_time_s=np.array([conv]),
            diverged=np.array([self._watch.lost or not self._finite]),
            error_rms_peak_deg=np.degrees(np.array([self._watch.peak_rad])),
        )


def _mean_of(total: ExactSum, n: int) -> float:
    """``_exact_mean`` of streamed values: inf if their sum overflows."""
    try:
        return total.value() / n
    except OverflowError:
        return math.inf
