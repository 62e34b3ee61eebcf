"""Sensors: delays, float32 wire rounding, seeded noise and its statistics (paper sections III, V)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.wire.frames import floats_to_float32, to_float32
from sim_bridge.sensors import (
    BOUNDED_Q_RAD_S,
    BOUNDED_THETA_RAD,
    GM_SIGMA_RAD,
    HISTORY_RATE_HZ,
    Q_WHITE_SIGMA_RAD_S,
    Sensors,
)

ALT_FT = 4376.0  # point a
TAS_FT_S = 439.8


def _measure(s: Sensors, k: int = 0):
    n = s.n_runs
    return s.measure(k, np.full(n, ALT_FT), np.full(n, TAS_FT_S), np.zeros(n))


def _noise_frames(noise: str, n_runs: int, n_frames: int, seed: int = 0):
    """(theta, q) measurements, shape (frames, runs), with the true state held at 0."""
    s = Sensors(n_runs, noise, seed)
    s.record(np.zeros(n_runs), np.zeros(n_runs))
    th, q = [], []
    for k in range(n_frames):
        f = _measure(s, k)
        th.append(f.pitch_rad)
        q.append(f.pitchspeed_rad_s)
    return np.array(th), np.array(q)


def test_measurements_lag_a_ramp_by_the_paper_delays():
    # theta ramps at 0.1 rad/s, q at 0.2 rad/s in the 512 Hz history. Linear interpolation is
    # exact on a ramp, so the measured value is the ramp 0.016 s (theta) / 0.005 s (q) ago.
    s = Sensors(1, "none")
    n = 300
    for j in range(n + 1):
        t = j / HISTORY_RATE_HZ
        s.record(np.array([0.1 * t]), np.array([0.2 * t]))
    f = _measure(s)
    t_now = n / HISTORY_RATE_HZ
    lag_theta = t_now - f.pitch_rad / 0.1
    lag_q = t_now - f.pitchspeed_rad_s / 0.2
    # float32 rounding of ~0.06 rad is ~4e-9 rad, i.e. 4e-8 s of lag at 0.1 rad/s.
    assert lag_theta == pytest.approx(0.016, abs=1e-6)
    assert lag_q == pytest.approx(0.005, abs=1e-6)


def test_delay_is_not_rounded_to_whole_history_samples():
    # 0.016 s = 8.192 samples at 512 Hz; whole-sample rounding would give 8/512 = 0.015625 s.
    s = Sensors(1, "none", theta_delay_s=0.016, q_delay_s=0.0)
    for j in range(20):
        s.record(np.array([float(j)]), np.array([float(j)]))  # value = sample index
    f = _measure(s)
    assert f.pitch_rad == pytest.approx(19 - 8.192, abs=1e-5)
    assert f.pitchspeed_rad_s == 19.0  # zero delay: the newest sample


def test_short_history_returns_the_oldest_sample():
    s = Sensors(1, "none")
    s.record(np.array([0.25]), np.array([-0.5]))
    f = _measure(s)
    assert f.pitch_rad == 0.25 and f.pitchspeed_rad_s == -0.5


def test_values_are_rounded_to_float32_like_the_wire():
    s = Sensors(1, "none")
    s.record(np.array([0.1]), np.array([0.3]))
    f = _measure(s)
    assert f.pitch_rad == float(np.float32(0.1)) != 0.1
    assert f.pitchspeed_rad_s == float(np.float32(0.3))
    for name in ("press_abs_hpa", "press_diff_hpa", "airspeed_m_s", "alt_m", "climb_m_s"):
        value = getattr(f, name)
        np.testing.assert_array_equal(value, to_float32(value))
    assert type(f.temperature_cdegc) is int  # SCALED_PRESSURE carries whole cdegC
    many = Sensors(3, "none")
    many.record(np.full(3, 0.1), np.full(3, 0.3))
    assert many.measure(0, np.zeros(3), np.zeros(3), np.zeros(3)).temperature_cdegc.dtype == np.int64


def test_air_data_follows_isa_at_the_altitude():
    s = Sensors(1, "none")
    s.record(np.zeros(1), np.zeros(1))
    f = s.measure(0, np.zeros(1), np.zeros(1), np.zeros(1))
    assert f.press_abs_hpa == pytest.approx(1013.25, abs=1e-4)  # ISA sea level
    assert f.temperature_cdegc == 1500  # 288.15 K
    assert f.press_diff_hpa == 0.0  # at rest there is no impact pressure
    assert f.time_boot_ms == 0
    assert s.measure(64, np.zeros(1), np.zeros(1), np.zeros(1)).time_boot_ms == 1000


@pytest.mark.parametrize("noise", ["paper-mc", "bounded"])
def test_same_seed_gives_the_same_noise_and_reset_replays_it(noise):
    a = _noise_frames(noise, 5, 30, seed=3)
    b = _noise_frames(noise, 5, 30, seed=3)
    c = _noise_frames(noise, 5, 30, seed=4)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])
    s = Sensors(5, noise, seed=3)
    s.record(np.zeros(5), np.zeros(5))
    first = _measure(s).pitch_rad
    s.reset()
    s.record(np.zeros(5), np.zeros(5))
    np.testing.assert_array_equal(_measure(s).pitch_rad, first)


def test_no_noise_profile_is_exact():
    th, q = _noise_frames("none", 3, 10)
    assert (th == 0.0).all() and (q == 0.0).all()


def test_paper_mc_noise_statistics():
    th, q = _noise_frames("paper-mc", 4000, 100)  # 400,000 samples per channel
    # q: white, sigma 0.1 deg/s = 1.745e-3 rad/s (section V). Standard error of the sample
    # sigma is sigma/sqrt(2N) = 0.11 %, so 3 % is a loose bound (the brief's 10 % is looser).
    assert math.radians(0.1) == pytest.approx(Q_WHITE_SIGMA_RAD_S, rel=1e-15)
    assert q.std() == pytest.approx(Q_WHITE_SIGMA_RAD_S, rel=0.03)
    assert abs(q.mean()) < 5 * Q_WHITE_SIGMA_RAD_S / math.sqrt(q.size)
    q_lag1 = np.sum(q[1:] * q[:-1]) / np.sum(q[:-1] ** 2)
    assert abs(q_lag1) < 0.01  # white: uncorrelated frame to frame
    # theta: Gauss-Markov, sigma 0.01 deg = 1.745e-4 rad, stationary from the first frame.
    assert math.radians(0.01) == pytest.approx(GM_SIGMA_RAD, rel=1e-15)
    assert th[0].std() == pytest.approx(GM_SIGMA_RAD, rel=0.05)
    assert th[-1].std() == pytest.approx(GM_SIGMA_RAD, rel=0.05)
    assert th.std() == pytest.approx(GM_SIGMA_RAD, rel=0.03)
    # Lag-1 correlation at the 64 Hz frame period with a 2 s correlation time:
    # phi = exp(-(1/64)/2) = exp(-1/128) = 0.992218. Standard error sqrt((1-phi^2)/N) = 2e-4.
    phi = np.sum(th[1:] * th[:-1]) / np.sum(th[:-1] ** 2)
    assert phi == pytest.approx(math.exp(-1.0 / 128.0), abs=1e-3)


def test_bounded_noise_stays_within_its_bounds_and_fills_them():
    th, q = _noise_frames("bounded", 2000, 50)
    # Bounds of section III: |theta error| <= 0.1 deg, |q error| <= 0.02 rad/s (float32 may
    # round to the nearest float32 of the bound, at most 1e-7 relative above it).
    assert math.radians(0.1) == pytest.approx(BOUNDED_THETA_RAD, rel=1e-15)
    assert np.abs(th).max() <= BOUNDED_THETA_RAD * (1 + 1e-7)
    assert np.abs(q).max() <= BOUNDED_Q_RAD_S * (1 + 1e-7)
    assert np.abs(th).max() > 0.99 * BOUNDED_THETA_RAD
    assert np.abs(q).max() > 0.99 * BOUNDED_Q_RAD_S
    # Uniform on [-b, b]: sigma = b / sqrt(3)
    assert th.std() == pytest.approx(BOUNDED_THETA_RAD / math.sqrt(3.0), rel=0.02)
    assert q.std() == pytest.approx(BOUNDED_Q_RAD_S / math.sqrt(3.0), rel=0.02)


def test_bad_configuration_is_rejected():
    with pytest.raises(ValueError, match="noise must be one of"):
        Sensors(1, "loud")
    with pytest.raises(ValueError, match="theta_delay_s"):
        Sensors(1, "none", theta_delay_s=-0.1)


def test_float32_rounding_of_floats_is_numpys_cast_bit_for_bit():
    rng = np.random.default_rng(5)
    values = [float(v) for v in rng.standard_normal(2000) * 10.0 ** rng.integers(-46, 40, 2000)]
    values += [math.nan, math.inf, -math.inf, 0.0, -0.0, 3.4028235e38, 3.5e38, -3.5e38, 1e-46, -1e-46]
    with np.errstate(over="ignore"):
        want = np.array(values).astype(np.float32).astype(np.float64)
    got = [to_float32(v) for v in values]
    assert all(type(g) is float for g in got)
    assert np.array(got).tobytes() == want.tobytes()
    assert np.array(floats_to_float32(tuple(values))).tobytes() == want.tobytes()
