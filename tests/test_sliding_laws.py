"""Sliding-mode laws of section II on the paper's worked example.

Plant (paper, "Example"): dsigma/dt = a(t) + 2u with the unknown disturbance
a(t) = 0.5 sin t + 0.3 cos 0.7t, so |a| <= 0.8 <= 1 and |da/dt| <= 0.5 + 0.21 <= 1 as
the example requires, and the equivalent control is u_eq = -a(t)/2.

The plant is integrated exactly between controller samples: a(t) through its
antiderivative, u as held (zero-order hold) or ramped with the law's du/dt (eq. 7
holds du/dt constant between samples). Exact integration replaces the 1e-4 s Euler
plant: same plant, no integration error mixed into the tau^2 scaling. sigma is then
also evaluated on a 20-point grid inside every interval, so the maxima below are
maxima over continuous time, not only over the samples.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from autopilot.laws.hybrid import Hybrid2Sliding
from autopilot.laws.relay import Relay
from autopilot.laws.super_twisting import SuperTwisting, super_twisting_term
from autopilot.laws.twisting import DiscreteTwisting, Twisting, twisting_rate

T_END_S = 8.0  # long enough for a full settle plus > 1 period of the 1 rad/s disturbance
T_SETTLED_S = 3.0  # "a few seconds": measured settle times are 0.5 s to 1.7 s
SIGMA_0 = 1.0  # sigma(0) = 1, u(0) = 0 as in the brief


def a_of_t(t):
    return 0.5 * np.sin(t) + 0.3 * np.cos(0.7 * t)


def a_integral(t):
    """Antiderivative of a(t)."""
    return -0.5 * np.cos(t) + (0.3 / 0.7) * np.sin(0.7 * t)


def _rate(law) -> float:
    c = law.components
    return getattr(c, "du_dt", getattr(c, "du1_dt", 0.0))


def simulate_sampled(law, tau_s: float, *, ramp: bool, sigma_init=SIGMA_0, t_end_s=T_END_S):
    """Close the loop with a sampled law; returns sample times, u samples, fine times, fine sigma.

    ``sigma_init`` may be a float or a run array; the loop arithmetic is the same for both.
    """
    n = round(t_end_s / tau_s)
    big_a = a_integral(np.arange(n + 1) * tau_s).tolist()  # Python floats: same maths both paths
    sigma = sigma_init
    sig, us, rates = [], [], []
    for i in range(n):
        u = law.step(sigma, tau_s)
        r = _rate(law) if ramp else 0.0
        sig.append(sigma)
        us.append(u)
        rates.append(r)
        sigma = sigma + (big_a[i + 1] - big_a[i]) + 2.0 * (u * tau_s + 0.5 * r * tau_s * tau_s)
    t = np.arange(n) * tau_s
    sig, us, rates = np.array(sig), np.array(us), np.array(rates)
    if sig.ndim > 1:  # run arrays: only the samples are compared
        return t, us, None, None, sig
    k = np.arange(20) / 20 * tau_s  # 20 points per interval
    t_fine = t[:, None] + k[None, :]
    sig_fine = (sig[:, None] + a_integral(t_fine) - a_integral(t)[:, None]
                + 2.0 * (us[:, None] * k + 0.5 * rates[:, None] * k * k))
    return t, us, t_fine.ravel(), sig_fine.ravel(), sig


def settle_time(t, sigma, level):
    """Last time |sigma| exceeds ``level`` (0 if never)."""
    above = np.nonzero(np.abs(sigma) > level)[0]
    return float(t[above[-1]]) if above.size else 0.0


def tracking(t, us, t_fine, sig_fine):
    """max |sigma| (continuous time) and max |u - u_eq| (samples) after T_SETTLED_S."""
    fine, coarse = t_fine >= T_SETTLED_S, t >= T_SETTLED_S
    return (float(np.abs(sig_fine[fine]).max()),
            float(np.abs(us[coarse] + a_of_t(t[coarse]) / 2.0).max()))


DISCRETE_LAWS = {
    "discrete_twisting": lambda: DiscreteTwisting(alpha_m=2.0, alpha_M=6.0),
    "super_twisting": lambda: SuperTwisting(lam=2.0, alpha=3.0, rho=0.5),
    "hybrid": lambda: Hybrid2Sliding(),
}


# ---------------------------------------------------------------- closed loop, sampled laws


@pytest.mark.parametrize("ramp", [False, True], ids=["held_u", "ramped_u"])
@pytest.mark.parametrize("name", list(DISCRETE_LAWS))
def test_discrete_laws_converge_in_finite_time_with_sigma_of_order_tau_squared(name, ramp):
    results = {}
    for tau in (0.005, 0.0025):  # 200 Hz and 400 Hz: well inside the 2-sliding regime
        t, us, t_fine, sig_fine, _ = simulate_sampled(DISCRETE_LAWS[name](), tau, ramp=ramp)
        results[tau] = (settle_time(t_fine, sig_fine, 0.01 * SIGMA_0), *tracking(t, us, t_fine,
                                                                                 sig_fine))
    (t_settle, sig_max, u_err), (_, sig_max_half, u_err_half) = results[0.005], results[0.0025]
    # finite-time convergence: |sigma| below 1 % of sigma(0) for good within T_SETTLED_S
    # (measured 1.5 s for discrete twisting, 0.5-0.6 s for super-twisting and hybrid)
    assert t_settle < T_SETTLED_S
    # sigma = O(tau^2): halving tau divides sup|sigma| by 2^p, p in [1.5, 2.5] accepted
    # (p = 2 expected; the relay gives p = 1). Measured ratios 3.6 to 4.0.
    assert 2.0**1.5 <= sig_max / sig_max_half <= 2.0**2.5
    # u -> u_eq = -a/2 with error O(tau): halving tau halves it, p in [0.5, 1.5] accepted
    # (measured ratios 1.8 to 2.0) ...
    assert 2.0**0.5 <= u_err / u_err_half <= 2.0**1.5
    # ... and in absolute terms it is far from a relay's |+-1 - u_eq| >= 0.6: below 0.15,
    # under half of sup|u_eq| = 0.4 (measured 0.013 to 0.10 at tau = 5 ms, the largest
    # for discrete twisting with held u)
    assert u_err < 0.15


def test_continuous_twisting_converges_and_control_tracks_equivalent_control():
    h = 1e-4  # the continuous law (5) stepped finely with the exact dsigma/dt
    law = Twisting(alpha_m=2.0, alpha_M=6.0)
    n = round(5.0 / h)
    t = np.arange(n) * h
    a = a_of_t(t).tolist()
    big_a = a_integral(np.arange(n + 1) * h).tolist()
    sigma, u_applied = SIGMA_0, 0.0
    sig, us = np.empty(n), np.empty(n)
    for i in range(n):
        u = law.step(sigma, a[i] + 2.0 * u_applied, h)  # dsigma/dt with the u held so far
        r = law.components.du_dt
        sig[i], us[i] = sigma, u
        sigma = sigma + (big_a[i + 1] - big_a[i]) + 2.0 * (u * h + 0.5 * r * h * h)
        u_applied = u
    # settles below 1e-3 in 1.6 s (measured); 3 s leaves margin
    assert settle_time(t, sig, 1e-3) < T_SETTLED_S
    settled = t >= T_SETTLED_S
    # the only error left is the 1e-4 s Euler step of u: 8e-7 measured, 1e-5 allowed
    assert np.abs(sig[settled]).max() < 1e-5
    # u = u_eq up to O(alpha_M h) = 6e-4 per step; 1.7e-3 measured, 5e-3 allowed
    assert np.abs(us[settled] + a_of_t(t[settled]) / 2.0).max() < 5e-3


def test_relay_chatters_and_keeps_sigma_of_order_tau():
    sig_max = {}
    for tau in (0.005, 0.0025):
        t, us, t_fine, sig_fine, _ = simulate_sampled(Relay(gain=1.0), tau, ramp=False)
        settled = t >= T_SETTLED_S
        sig_max[tau] = np.abs(sig_fine[t_fine >= T_SETTLED_S]).max()
        # once sigma has crossed 0 it grows for at most one sample, at |dsigma/dt| <= 0.8 + 2
        # (measured 2.77 tau and 2.79 tau)
        assert sig_max[tau] <= tau * (0.8 + 2.0 * 1.0)
        # chattering: u is always +-1 and flips sign on most samples (measured 0.75 flips
        # per sample; a smooth 2-sliding control flips only as u_eq does); 1/5 accepted
        switches = np.count_nonzero(np.diff(np.sign(us[settled])) != 0)
        assert switches > settled.sum() / 5
        assert np.all(np.abs(us[settled]) == 1.0)
    # first-order accuracy only: halving tau halves sup|sigma| (p = 1, not 2; measured 2.0)
    assert 2.0**0.5 <= sig_max[0.005] / sig_max[0.0025] <= 2.0**1.5


def test_discrete_twisting_with_variable_step_converges_to_tau_m_accuracy():
    tau_m, tau_M = 0.0025, 0.02
    law = DiscreteTwisting(kappa=0.05, tau_m_s=tau_m, tau_M_s=tau_M)
    sigma, t, dt = SIGMA_0, 0.0, tau_m
    ts, sig, steps = [], [], []
    while t < T_END_S:
        u = law.step(sigma, dt)
        r = law.components.du_dt
        dt = float(law.next_step_s(sigma))
        ts.append(t)
        sig.append(sigma)
        steps.append(dt)
        sigma += float(a_integral(t + dt) - a_integral(t)) + 2.0 * (u * dt + 0.5 * r * dt * dt)
        t += dt
    ts, sig, steps = np.array(ts), np.array(sig), np.array(steps)
    assert steps[0] == tau_M  # kappa * 1^(1/2) = 0.05 s is clipped to tau_M
    assert settle_time(ts, sig, 0.01) < T_SETTLED_S
    settled = ts >= T_SETTLED_S
    # near sigma = 0 the step sits at tau_m: kappa |sigma|^(1/2) <= 0.05 * 0.01 << tau_m
    assert np.all(steps[settled] == tau_m)
    # accuracy of the fixed-step law at tau_m: sup|sigma| of the ramped 400 Hz run, x 1.5 slack
    # (measured 3.3e-4 with the variable step, 3.5e-4 with the fixed one)
    t2, us2, tf2, sf2, _ = simulate_sampled(DiscreteTwisting(), tau_m, ramp=True)
    fixed = np.abs(sf2[tf2 >= T_SETTLED_S]).max()
    assert np.abs(sig[settled]).max() <= 1.5 * fixed


# ---------------------------------------------------------------- single-step facts


def test_twisting_rate_picks_alpha_by_sign_of_sigma_times_dsigma():
    # moving away from sigma = 0 (sigma * dsigma > 0): the large gain alpha_M = 6
    assert twisting_rate(1.0, 0.5, 0.0, 2.0, 6.0, 1.0) == -6.0
    # moving towards it (sigma * dsigma < 0) or not moving: the small gain alpha_m = 2
    assert twisting_rate(1.0, -0.5, 0.0, 2.0, 6.0, 1.0) == -2.0
    assert twisting_rate(-1.0, 0.0, 0.0, 2.0, 6.0, 1.0) == 2.0
    # outside |u| <= u_max: du/dt = -u whatever sigma does
    assert twisting_rate(1.0, 0.5, 1.25, 2.0, 6.0, 1.0) == -1.25
    # product of two tiny numbers underflows to 0; the branch must still be alpha_M
    assert twisting_rate(1e-200, 1e-200, 0.0, 2.0, 6.0, 1.0) == -6.0


def test_super_twisting_term_is_capped_at_sigma0_and_uses_exact_sqrt():
    # |sigma| = 1 > sigma0 = 0.25: u2 = -2 * 0.25^(1/2) = -1 exactly
    assert super_twisting_term(1.0, 2.0, 0.5, 0.25) == -1.0
    # below the cap: -lam |sigma|^(1/2) sign(sigma) with a correctly rounded sqrt
    assert super_twisting_term(-0.3, 2.0, 0.5, math.inf) == 2.0 * math.sqrt(0.3)
    # rho = 0.3 goes through pow: -1.5 * 0.04^0.3
    assert super_twisting_term(0.04, 1.5, 0.3, math.inf) == -1.5 * math.pow(0.04, 0.3)
    assert super_twisting_term(0.0, 2.0, 0.5, math.inf) == 0.0


def test_first_sample_returns_initial_control_and_time_advances_it():
    law = DiscreteTwisting()
    law.reset(u=0.25)  # bumpless hand-over from a control of 0.25
    assert law.step(1.0, 0.01) == 0.25  # nothing integrated before the first sample
    assert law.components.du_dt == -2.0  # no Delta sigma yet -> alpha_m branch
    assert law.step(1.5, 0.01) == 0.25 - 0.02  # -2 held for 10 ms
    assert law.components.du_dt == -6.0  # sigma grew -> alpha_M branch


def test_reset_restores_identical_behaviour():
    for make in (*DISCRETE_LAWS.values(), Relay):
        law = make()
        first = simulate_sampled(law, 0.01, ramp=True, t_end_s=1.0)[4]
        law.reset()
        again = simulate_sampled(law, 0.01, ramp=True, t_end_s=1.0)[4]
        assert np.array_equal(first, again)


def test_variable_step_is_clipped_kappa_sqrt_sigma():
    law = Hybrid2Sliding(kappa=0.1, tau_m_s=0.002, tau_M_s=0.02)
    assert law.next_step_s(1.0) == 0.02  # 0.1 * 1 clipped to tau_M
    assert law.next_step_s(1e-8) == 0.002  # 0.1 * 1e-4 clipped to tau_m
    assert law.next_step_s(-0.01) == pytest.approx(0.01)  # 0.1 * 0.1 inside the band
    steps = law.next_step_s(np.array([1.0, 1e-8, -0.01]))
    assert np.allclose(steps, [0.02, 0.002, 0.01])


def test_next_step_without_variable_step_configured_raises():
    with pytest.raises(RuntimeError, match="kappa"):
        DiscreteTwisting().next_step_s(0.1)
    with pytest.raises(RuntimeError, match="kappa"):
        Hybrid2Sliding().next_step_s(0.1)


# ---------------------------------------------------------------- float and array paths


@pytest.mark.parametrize("name", [*DISCRETE_LAWS, "relay"])
def test_float_and_array_runs_are_bit_identical(name):
    make = DISCRETE_LAWS.get(name, Relay)
    _, us_f, _, _, sig_f = simulate_sampled(make(), 0.01, ramp=True, t_end_s=3.0)
    _, us_a, _, _, sig_a = simulate_sampled(make(), 0.01, ramp=True, t_end_s=3.0,
                                            sigma_init=np.full(3, SIGMA_0))
    assert sig_a.shape == (300, 3)
    assert np.array_equal(sig_a, np.repeat(sig_f[:, None], 3, axis=1))
    assert np.array_equal(us_a, np.repeat(us_f[:, None], 3, axis=1))


def test_continuous_twisting_float_and_array_bit_identical():
    h = 1e-3
    runs = []
    for sigma in (SIGMA_0, np.full(3, SIGMA_0)):
        law, u_applied, out = Twisting(), 0.0 * sigma, []
        for i in range(2000):
            t = i * h
            u = law.step(sigma, 0.5 * math.sin(t) + 2.0 * u_applied, h)
            out.append(u)
            sigma = sigma + h * (0.5 * math.sin(t) + 2.0 * u)
            u_applied = u
        runs.append(np.array(out))
    assert np.array_equal(runs[1], np.repeat(runs[0][:, None], 3, axis=1))


# ---------------------------------------------------------------- parameter validation


def _raises_naming(name: str, value: str):
    return pytest.raises(ValueError, match=rf"{re.escape(name)}.*{re.escape(value)}")


@pytest.mark.parametrize(
    ("make", "name", "value"),
    [
        (lambda: Relay(gain=-1.0), "gain", "-1.0"),
        (lambda: Twisting(alpha_m=0.0), "alpha_m", "0.0"),
        (lambda: Twisting(alpha_M=float("nan")), "alpha_M", "nan"),
        (lambda: Twisting(alpha_m=6.0, alpha_M=2.0), "alpha_M", "2.0"),  # alpha_M > alpha_m
        (lambda: DiscreteTwisting(u_max=-0.2), "u_max", "-0.2"),
        (lambda: DiscreteTwisting(kappa=0.1), "tau_m_s", "None"),  # incomplete variable step
        (lambda: DiscreteTwisting(kappa=0.1, tau_m_s=0.02, tau_M_s=0.01), "tau_M_s", "0.01"),
        (lambda: DiscreteTwisting(kappa=-1.0, tau_m_s=0.01, tau_M_s=0.02), "kappa", "-1.0"),
        (lambda: SuperTwisting(rho=0.7), "rho", "0.7"),  # 0 < rho <= 1/2
        (lambda: SuperTwisting(rho=0.0), "rho", "0.0"),
        (lambda: SuperTwisting(sigma0=0.0), "sigma0", "0.0"),
        (lambda: SuperTwisting(alpha="three"), "alpha", "'three'"),
        (lambda: Hybrid2Sliding(lam=-2.0), "lam", "-2.0"),
        (lambda: Hybrid2Sliding(alpha_m=3.0, alpha_M=3.0), "alpha_M", "3.0"),
    ],
)
def test_bad_parameters_are_rejected_naming_parameter_and_value(make, name, value):
    with _raises_naming(name, value):
        make()


@pytest.mark.parametrize("dt_s", [0.0, -0.01, float("inf")])
def test_non_positive_or_non_finite_dt_is_rejected(dt_s):
    for law in (Relay(), DiscreteTwisting(), SuperTwisting(), Hybrid2Sliding()):
        with _raises_naming("dt_s", repr(dt_s)):
            law.step(0.1, dt_s)
    with _raises_naming("dt_s", repr(dt_s)):
        Twisting().step(0.1, 0.0, dt_s)


def test_infinite_sigma0_means_no_cap():
    law = SuperTwisting(sigma0=math.inf)
    assert law.sigma0 == math.inf
    assert law.step(4.0, 0.01) == -2.0 * 2.0  # -lam |4|^(1/2), u1 = 0 on the first sample
