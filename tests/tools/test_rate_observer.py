"""The model-based pitch-rate observer (tools/rate_observer.py) against what its model says it must do.

Open loop: the plant at 512 Hz driven by a known command held over each frame (the observer's
own input model, no servo) and measured by the real sensor model (delay, 512 Hz interpolation,
Gauss-Markov noise, float32). Without noise the q error after the start transient is bounded by
the filter's l1 gain from the pitch sample to q times the sample's modelling error; with the
paper's noise its RMS is the one the filter's error covariance predicts (a Lyapunov equation
driven by the true noise alone). Then the closed loop, and the interface's promises.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core.scenario import PAPER, Scenario
from autopilot.core.timing import FRAME_PERIOD_S, FRAME_RATE_HZ
from autopilot.loop.rate_estimate import DifferentiatorRate
from autopilot.loop.scheduler import fitted_gains
from autopilot.params import ParamTable
from sim_bridge.envelope import POINT_A, POINT_B, grid_points
from sim_bridge.plant import Plant
from sim_bridge.sensors import HISTORY_RATE_HZ, Sensors
from sim_bridge.servo import SERVO_RATE_HZ
from tools.closed_loop import run_closed_loop
from tools.rate_observer import (
    AERO_ENTRIES,
    KalmanRate,
    ObserverNoise,
    design_observer,
    perturbed_point,
)

SUBSTEPS = SERVO_RATE_HZ // FRAME_RATE_HZ
SETTLED_S = 2.0
"""The start transient (q unknown at the first sample, 0.05 rad/s off) is gone by then."""


def _command_rad(t_s: float) -> float:
    """A known input: a 0.7 Hz sine of 0.01 rad plus 0.005 rad pulses 1 s long every 4 s."""
    return 0.01 * math.sin(2.0 * math.pi * 0.7 * t_s) + (0.005 if 1.0 <= t_s % 4.0 < 2.0 else 0.0)


def _open_loop(point, estimator, *, noise="none", runs=1, seed=0, seconds=8.0, bias_rad_s2=0.0):
    """(t, q_true, q_hat, d_hat, theta_true) as (frames,) / (runs, frames) arrays."""
    plant = Plant(point, 1.0 / SERVO_RATE_HZ, runs)
    plant.reset(PAPER.initial_state())
    sensors = Sensors(runs, noise, seed)
    sensors.record(plant.theta_rad, plant.q_rad_s)
    gains = fitted_gains(point.p_psf, point.mach)
    u_prev = 0.0
    q_true, q_hat, d_hat, theta = [], [], [], []
    for k in range(round(seconds * FRAME_RATE_HZ) + 1):
        frame = sensors.measure(k, point.altitude_ft, point.airspeed_ft_s, 0.0)
        q_hat.append(np.array(estimator.step(frame.pitch_rad, u_prev, gains, FRAME_PERIOD_S), ndmin=1))
        d_hat.append(np.array(estimator.disturbance_rad_s2, ndmin=1))
        q_true.append(plant.q_rad_s.copy())
        theta.append(plant.theta_rad.copy())
        u_prev = _command_rad(k * FRAME_PERIOD_S)
        sensors.record_many(plant.run([u_prev] * SUBSTEPS, bias_rad_s2, [0.0] * SUBSTEPS))
    t = np.arange(len(q_true)) * FRAME_PERIOD_S
    return t, *(np.stack(a, axis=1) for a in (q_true, q_hat, d_hat, theta))


def _error_dynamics(design):
    """(A, I - K C) of the estimation error e = s - s_hat: e[k] = A e[k-1] + (I - K C) w[k] - K v[k]."""
    n = len(design.K)
    IKC = np.eye(n) - np.outer(design.K, design.C)
    return IKC @ design.F, IKC


def _l1_gain_y_to_q(design, frames=30 * FRAME_RATE_HZ) -> float:
    """sum_j |(A^j K)_q|: the largest q error a pitch-sample error of 1 rad can cause, held forever."""
    A, _ = _error_dynamics(design)
    col, total = design.K.copy(), 0.0
    for _ in range(frames):
        total += abs(col[4])
        col = A @ col
    return total


def _q_sigma_from_gauss_markov(design) -> float:
    """Steady-state std of the q error when the only noise is the sensor's GM drive (Smith doubling)."""
    A, IKC = _error_dynamics(design)
    ib = design.state_names.index("b_rad")
    W = np.zeros_like(design.Q)
    W[ib, ib] = design.Q[ib, ib]
    S = IKC @ W @ IKC.T
    for _ in range(40):  # sum over 2^40 frames
        S = S + A @ S @ A.T
        A = A @ A
    return math.sqrt(S[4, 4])


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_noise_free_q_error_is_within_the_bound_from_the_sample_model(point):
    est = KalmanRate(point)
    t, q, q_hat, _, theta = _open_loop(point, est)
    late = t >= SETTLED_S
    # What the filter's measurement model leaves out of a noise-free sample: the sensor's linear
    # interpolation of its 512 Hz history (h^2/8 |d2theta/dt2|), the float32 wire (half an ulp,
    # 2^-24 relative) and the input over the delay's 0.375 ms residual (r^2/2 h5 |u|).
    dq = np.abs(np.diff(q, axis=1)).max() * FRAME_RATE_HZ  # |d2theta/dt2| over a frame, at most
    h = 1.0 / HISTORY_RATE_HZ
    residual_s = est.design.delay_s - est.design.delay_frames * FRAME_PERIOD_S
    sample_error = (h * h / 8.0 * 1.5 * dq + 2.0**-24 * np.abs(theta).max()
                    + residual_s**2 / 2.0 * abs(point.H[4]) * 0.015)
    bound = _l1_gain_y_to_q(est.design) * sample_error
    err = np.abs(q_hat - q)[:, late].max()
    assert err <= bound
    assert bound < 5e-4  # rad/s: the bound is itself small, 0.03 deg/s
    assert np.abs(q_hat - q)[:, 0].max() > 0.04  # and the start was not: the test sees convergence


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_q_error_under_the_sensor_noise_is_what_the_error_covariance_predicts(point):
    est = KalmanRate(point)
    sigma = _q_sigma_from_gauss_markov(est.design)
    t, q, q_hat, _, _ = _open_loop(point, est, noise="paper-mc", runs=20, seed=3)
    rms = float(np.sqrt(np.mean((q_hat - q)[:, t >= SETTLED_S] ** 2)))
    assert 0.75 * sigma <= rms <= 1.25 * sigma + 2e-4
    assert sigma < 0.005  # rad/s (0.3 deg/s): small, against 0.1 deg/s of a rate gyro
    # the filter's own covariance, which also counts servo error it does not meet here, is larger
    assert est.design.q_sigma_rad_s >= sigma


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_a_pitching_moment_bias_goes_into_the_disturbance_state_not_into_q(point):
    t, q, q_hat, d_hat, _ = _open_loop(point, KalmanRate(point), bias_rad_s2=0.5)
    late = t >= 3.0
    assert np.abs(d_hat[:, late] - 0.5).max() < 0.01
    assert abs(float(np.mean((q_hat - q)[:, late]))) < 1e-5
    assert np.abs(q_hat - q)[:, late].max() < 1e-4


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_closed_loop_without_rate_sensors_tracks_with_the_exact_model(point):
    r = run_closed_loop(point, runs=2, seed=0, rate_sensors=False, rate_estimator=lambda: KalmanRate(point))
    s = r.metrics.summary()
    assert s["diverged_runs"] == 0
    assert s["rms_error_deg"]["worst"] < 0.1
    assert np.isfinite(r.q_used_rad_s).all()


def test_closed_loop_bias_leaves_the_q_estimate_unbiased():
    est = KalmanRate(POINT_A)
    r = run_closed_loop(POINT_A, runs=2, seed=0, rate_sensors=False, bias_rad_s2=0.5, rate_estimator=est)
    assert r.metrics.summary()["diverged_runs"] == 0
    w = r.time_s >= 5.0
    e = (r.q_used_rad_s - r.q_rad_s)[:, w]
    rms = float(np.sqrt(np.mean(e**2)))
    assert abs(float(e.mean())) < 0.2 * rms
    # d holds the bias, less what the servo's error against its command adds on average
    assert np.abs(est.disturbance_rad_s2 - 0.5).max() < 0.15


def test_the_loop_is_handed_the_estimator_run_closed_loop_is_given():
    short = Scenario(duration_s=5.25)
    default = run_closed_loop(POINT_A, runs=2, seed=4, rate_sensors=False, scenario=short)
    given = run_closed_loop(POINT_A, runs=2, seed=4, rate_sensors=False, scenario=short,
                            rate_estimator=lambda: DifferentiatorRate(ParamTable()))
    for name in ("theta_rad", "u_rad", "q_used_rad_s"):
        np.testing.assert_array_equal(getattr(default, name), getattr(given, name), err_msg=name)
    with pytest.raises(ValueError, match="rate_sensors=False"):
        run_closed_loop(POINT_A, scenario=short, rate_estimator=lambda: KalmanRate(POINT_A))


def _feed(est, thetas, us, dts=None):
    gains = fitted_gains(POINT_A.p_psf, POINT_A.mach)
    dts = dts if dts is not None else [FRAME_PERIOD_S] * len(thetas)
    return [est.step(th, u, gains, dt) for th, u, dt in zip(thetas, us, dts, strict=True)]


_RNG = np.random.default_rng(7)
_THETAS = (POINT_A.theta_trim_rad + 0.02 * np.sin(np.arange(200) / 10.0) + 1e-4 * _RNG.standard_normal(200))
_US = 0.01 * np.cos(np.arange(200) / 7.0)


@pytest.mark.parametrize("replica", [False, True], ids=["held", "replica"])
def test_floats_and_run_arrays_agree_and_reset_starts_afresh(replica):
    est = KalmanRate(POINT_A, servo_replica=replica)
    one = _feed(est, _THETAS.tolist(), _US.tolist())
    assert all(type(q) is float for q in one)
    est.reset()
    assert _feed(est, _THETAS.tolist(), _US.tolist()) == one  # deterministic, and reset forgets
    runs = KalmanRate(POINT_A, servo_replica=replica)
    many = np.array(_feed(runs, [np.full(3, th) for th in _THETAS], [np.full(3, u) for u in _US]))
    assert many.shape == (200, 3)
    np.testing.assert_allclose(many, np.array(one)[:, None] * np.ones(3), rtol=0, atol=1e-12)


def test_a_bad_sample_is_a_prediction_and_extreme_finite_input_stays_finite():
    thetas = _THETAS.tolist()
    clean = _feed(KalmanRate(POINT_A), thetas, _US.tolist())
    thetas[50] = math.nan
    us = _US.tolist()
    us[80] = math.inf
    held = _feed(KalmanRate(POINT_A), thetas, us)
    assert all(math.isfinite(q) for q in held)
    assert held[:50] == clean[:50]
    assert abs(held[120] - clean[120]) < 0.05 * max(abs(q) for q in clean)  # it recovers
    # per run: a NaN in one run leaves the others alone
    runs = KalmanRate(POINT_A)
    out = _feed(runs, [np.array([th, th if k != 50 else math.nan]) for k, th in enumerate(_THETAS)],
                [np.full(2, u) for u in _US])
    assert [float(q[0]) for q in out] == pytest.approx(clean, abs=1e-12)
    assert np.isfinite(np.array(out)).all()
    wild = _feed(KalmanRate(POINT_A), [1e300, -1e300, 0.0] * 30, [1e300, -1e300, 0.1] * 30)
    assert all(math.isfinite(q) for q in wild)


def test_a_long_dt_predicts_over_the_lost_frames():
    # every other sample lost: dt of two frames; the estimate still follows (a sine, q known)
    est = KalmanRate(POINT_A)
    thetas, us = _THETAS[::2].tolist(), _US[::2].tolist()
    out = _feed(est, thetas, us, [2 * FRAME_PERIOD_S] * len(thetas))
    assert all(math.isfinite(q) for q in out)
    assert est._frames(2 * FRAME_PERIOD_S) == 2
    assert est._frames(0.015) == est._frames(0.016) == 1  # whole-ms timestamps
    assert est._frames(math.nan) == 1
    assert est._frames(10.0) == 8


def test_design_is_stable_at_every_envelope_point_and_has_the_delay_register():
    for point in (POINT_A, POINT_B, *grid_points()):
        d = design_observer(point)
        assert np.abs(d.closed_loop_poles).max() < 1.0
        assert d.delay_frames == 1 and d.state_names[-1] == "theta_lag1_rad"
    d0 = design_observer(POINT_A, delay_s=0.0)
    assert d0.delay_frames == 0 and len(d0.K) == 7
    white = design_observer(POINT_A, ObserverNoise(theta_gm_tau_s=0.0))
    assert "b_rad" not in white.state_names
    np.testing.assert_allclose(d.W_substeps.sum(axis=1), d.B, rtol=0, atol=1e-12)


def test_perturbed_point_moves_only_aerodynamic_derivatives_within_the_fraction():
    p1, p2 = perturbed_point(POINT_B, 3), perturbed_point(POINT_B, 3)
    np.testing.assert_array_equal(p1.G, p2.G)
    ratio = np.divide(p1.G, POINT_B.G, out=np.ones((5, 5)), where=POINT_B.G != 0)
    moved = np.zeros((5, 5), dtype=bool)
    for ij in AERO_ENTRIES:
        moved[ij] = True
    assert np.all(np.abs(ratio[moved] - 1.0) <= 0.3)
    assert np.any(np.abs(ratio[moved] - 1.0) > 0.05)
    np.testing.assert_array_equal(p1.G[~moved], POINT_B.G[~moved])  # gravity, kinematics
    np.testing.assert_array_equal(p1.H, POINT_B.H)
    assert not np.array_equal(perturbed_point(POINT_B, 3, control=True).H, POINT_B.H)
    assert p1.theta_trim_rad == POINT_B.theta_trim_rad
