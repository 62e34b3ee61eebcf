"""Pitch command profiles: the paper's ramp, and shaped profiles inside the command bounds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.loop.command_profiles import (
    ACCEL_MAX_RAD_S2,
    RATE_MAX_RAD_S,
    Doublet,
    PaperRamp,
    SineSweep,
    Step,
    make_profile,
)

H = 1.0 / 512.0  # finite-difference step, finer than the 64 Hz frames
EPS = 1e-9


def _trace(profile, t0: float, t_end: float, theta0: float = 0.0):
    profile.start(theta0, t0)
    t = np.arange(t0, t_end, H)
    pos = np.array([profile.at(float(x))[0] for x in t])
    rate = np.array([profile.at(float(x))[1] for x in t])
    return t, pos, rate


def _assert_within_bounds(pos, rate):
    fd_rate = np.diff(pos) / H
    fd_accel = np.diff(pos, 2) / H**2
    assert np.abs(fd_rate).max() <= RATE_MAX_RAD_S + EPS
    assert np.abs(rate).max() <= RATE_MAX_RAD_S + EPS
    # a second difference straddling a switch of a bang-bang acceleration averages the two
    # sides, so it never exceeds the bound either; a tiny allowance covers round-off in pos.
    assert np.abs(fd_accel).max() <= ACCEL_MAX_RAD_S2 * (1 + 1e-6)


def test_paper_ramp_reaches_2_deg_at_the_right_time_and_holds():
    # Point a: trim 7.14 deg + 0.02 rad deviation = 8.3 deg at engagement (t = 2 s).
    # Gap 6.3 deg at 3.52 deg/s -> reached after 6.3/3.52 = 1.7898 s, at t = 3.7898 s.
    ramp = PaperRamp()
    ramp.start(math.radians(8.3), 2.0)
    t_reach = 2.0 + 6.3 / 3.52
    th, dth = ramp.at(2.0)
    assert th == pytest.approx(math.radians(8.3), abs=1e-15) and dth == pytest.approx(math.radians(-3.52))
    th, dth = ramp.at(3.0)
    assert math.degrees(th) == pytest.approx(8.3 - 3.52, abs=1e-12)
    assert math.degrees(dth) == pytest.approx(-3.52, abs=1e-12)
    th, _ = ramp.at(t_reach - 0.01)
    assert math.degrees(th) == pytest.approx(2.0 + 0.0352, abs=1e-9)
    for t in (t_reach + 1e-9, 4.0, 10.0, 100.0):
        th, dth = ramp.at(t)
        assert th == math.radians(2.0) and dth == 0.0


def test_paper_ramp_goes_up_toward_a_higher_target_and_works_on_run_arrays():
    ramp = PaperRamp()
    ramp.start(np.array([math.radians(-1.0), math.radians(8.3), math.radians(2.0)]), 0.0)
    th, dth = ramp.at(0.5)
    np.testing.assert_allclose(np.degrees(th), [-1.0 + 1.76, 8.3 - 1.76, 2.0], atol=1e-12)
    np.testing.assert_allclose(np.degrees(dth), [3.52, -3.52, 0.0], atol=1e-12)
    th, dth = ramp.at(10.0)
    np.testing.assert_array_equal(th, np.full(3, math.radians(2.0)))
    np.testing.assert_array_equal(dth, np.zeros(3))


def test_paper_ramp_rejects_rates_above_the_command_rate_bound():
    with pytest.raises(ValueError, match="rate_rad_s"):
        PaperRamp(rate_rad_s=0.2)
    with pytest.raises(ValueError, match="target_rad"):
        PaperRamp(target_rad=0.3)


@pytest.mark.parametrize("amplitude", [math.radians(2.0), 0.2, -0.2, -0.01])
def test_step_respects_rate_and_acceleration_bounds_and_arrives(amplitude):
    # 0.2 rad needs a cruise at 0.175 rad/s: t_acc = 0.5 s, cruise (0.2 - 0.0875)/0.175 = 0.643 s,
    # so it ends 1.643 s after its delay.
    t, pos, rate = _trace(Step(amplitude, delay_s=1.0), 2.0, 8.0, theta0=0.05)
    _assert_within_bounds(pos, rate)
    assert pos[0] == 0.05
    assert pos[-1] == pytest.approx(0.05 + amplitude, abs=1e-15)
    if abs(amplitude) == 0.2:
        assert np.abs(rate).max() == pytest.approx(RATE_MAX_RAD_S, abs=1e-12)
        i_end = np.searchsorted(t, 2.0 + 1.0 + 0.5 + 0.5 + 0.1125 / 0.175)
        assert pos[i_end + 1] == pytest.approx(0.05 + amplitude, abs=1e-15)
        assert abs(pos[i_end - 20] - (0.05 + amplitude)) > 1e-6


def test_step_reported_rate_matches_the_position_derivative():
    _, pos, rate = _trace(Step(0.2, delay_s=0.0), 0.0, 3.0)
    # Trapezoid rule: exact where the rate is linear, off by < a*H on the intervals holding a kink.
    err = np.abs(np.diff(pos) / H - 0.5 * (rate[1:] + rate[:-1]))
    assert err.max() <= ACCEL_MAX_RAD_S2 * H
    assert np.count_nonzero(err > 1e-9) <= 4  # the kinks of the trapezoidal rate profile


@pytest.mark.parametrize(("amplitude", "hold"), [(math.radians(1.5), 2.0), (0.05, 1.5), (-0.08, 3.0)])
def test_doublet_respects_rate_and_acceleration_bounds(amplitude, hold):
    t, pos, rate = _trace(Doublet(amplitude, hold, delay_s=0.5), 0.0, 0.5 + 3 * hold + 2.0, theta0=-0.02)
    _assert_within_bounds(pos, rate)
    assert pos.max() == pytest.approx(-0.02 + abs(amplitude), abs=1e-12)
    assert pos.min() == pytest.approx(-0.02 - abs(amplitude), abs=1e-12)
    assert pos[-1] == pytest.approx(-0.02, abs=1e-15)


def test_doublet_constructor_never_allows_overlapping_legs_that_break_the_bounds():
    try:
        profile = Doublet(0.1, 0.5, delay_s=0.0)
    except ValueError:
        return
    _, pos, rate = _trace(profile, 0.0, 4.0)
    _assert_within_bounds(pos, rate)


def test_sine_sweep_respects_bounds_during_the_sweep():
    sweep = SineSweep()  # A = 0.006 rad, 0.1 -> 1 Hz over 7 s, 1 s fades at both ends
    t, pos, rate = _trace(sweep, 1.0, 1.0 + 7.0)
    _assert_within_bounds(pos, rate)
    # Full amplitude lasts until tau = 6 s, where f = 0.1 + 0.9 * 6/7 = 0.871 Hz: A w = 0.0329 rad/s;
    # the fade can add at most A w / 2 + A pi/2 on top, never reaching A w at 1 Hz plus that.
    assert 0.0329 * 0.9 <= np.abs(rate).max() <= 0.006 * 2 * math.pi + 0.006 * math.pi / 2


def test_sine_sweep_respects_the_acceleration_bound_when_it_ends():
    _, pos, rate = _trace(SineSweep(), 0.0, 9.0)
    fd_accel_64hz = np.diff(pos[::8], 2) * 64.0**2
    assert np.abs(fd_accel_64hz).max() <= ACCEL_MAX_RAD_S2


@pytest.mark.parametrize(("amplitude", "f1", "what"), [
    (0.05, 1.0, "rate"),  # A w = 0.05 * 6.28 = 0.314 > 0.175
    # full amplitude up to tau = 6 s, f = 0.871 Hz: A w = 0.082 ok, A w^2 = 0.015 * 29.9 = 0.45 > 0.35
    (0.015, 1.0, "acceleration"),
    # f1 = 2 Hz: at tau = 6 s f = 1.73 Hz, w^2 = 118: A w = 0.044 ok, A w^2 = 0.47 > 0.35
    (0.004, 2.0, "acceleration"),
])
def test_sine_sweep_rejects_amplitudes_that_break_the_bounds(amplitude, f1, what):
    with pytest.raises(ValueError, match=f"exceeds the command {what} bound"):
        SineSweep(amplitude_rad=amplitude, f0_hz=0.1, f1_hz=f1)


def test_sine_sweep_accepts_amplitudes_just_inside_the_bounds():
    # A w^2 = 0.35 at 1 Hz: A = 0.35 / (2 pi)^2 = 0.008866 rad; the fade keeps the real peak below it
    SineSweep(amplitude_rad=0.35 / (2 * math.pi) ** 2 * (1 - 1e-12), f0_hz=0.1, f1_hz=1.0)


def test_make_profile_by_name():
    assert isinstance(make_profile("paper"), PaperRamp)
    assert isinstance(make_profile("sine-sweep"), SineSweep)
    with pytest.raises(ValueError, match="profile must be one of paper, step, doublet, sine-sweep"):
        make_profile("zigzag")
