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
    counted_from_s = engage_s + PARAM_BY_NAME["WD_ALLOW_MS"].default / 1000.0 - 1e-9
    n = np.atleast_2d(theta_rad).shape[0]
    lost, peak_rad = np.zeros(n, dtype=bool), np.zeros(n)
    for r, (theta, theta_c) in enumerate(zip(np.atleast_2d(theta_rad).tolist(),
                                             np.atleast_2d(theta_c_rad).tolist(), strict=True)):
        watchdog = LossOfControlWatchdog()
        peak = 0.0
        for t, th, thc, on in zip(times, theta, theta_c, engaged, strict=True):
            if not on:
                continue
            status = watchdog.step(t, th, thc, True)
            if t >= counted_from_s and status.rms_rad > peak:
                peak = status.rms_rad
            if status.tripped:
                lost[r] = True
                break
        peak_rad[r] = peak
    return lost, np.degrees(peak_rad)


def estimate_rms_error(time_s: np.ndarray, estimate: np.ndarray, truth: np.ndarray,
                       window_s: tuple[float, float] = WINDOW_S) -> np.ndarray:
    """Per-run RMS of ``estimate - truth`` (runs, frames) over the metric window, in their units."""
    t = np.asarray(time_s)
    win = (t >= window_s[0] - 1e-9) & (t <= window_s[1] + 1e-9)
    err = np.atleast_2d(estimate)[:, win] - np.atleast_2d(truth)[:, win]
    return _rms_rows(err)
