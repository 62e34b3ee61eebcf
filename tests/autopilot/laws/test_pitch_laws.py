"""The flown pitch laws, eqs. (12)-(18), by hand examples, and their variants (autopilot/laws/pitch.py).

Also the paper's section-II example, now on the flown laws: the sampled closed loop
dsigma/dt = a(t) + b u settles in finite time with sup|sigma| = O(tau^2) for the u_dyn laws
and O(tau) for the relay."""

from __future__ import annotations

import math

import numpy as np
import pytest
from law_inputs import K1, K2, law_inputs

from autopilot.laws import LAWS, make_law
from autopilot.laws.pitch import SlidingLaw
from autopilot.params import PARAM_SPECS, ParamTable, parse_overrides

DT = 1.0 / 64.0
SLIDING = [name for name, law in LAWS.items() if issubclass(law, SlidingLaw)]


def _ctrl(law: str = "hybrid", **overrides) -> SlidingLaw:
    return make_law(law, ParamTable(overrides))


def _step(c: SlidingLaw, theta, q, theta_c, dtheta_c, k1=K1, k2=K2, dt=DT):
    return c.step(law_inputs(theta, q, theta_c, dtheta_c, k1, k2), dt)


def test_sigma_is_lambda_e_plus_e_dot():
    # eq. (12) with Lambda = 7: e = 0.03 - 0.01 = 0.02, e_dot = 0.05 - 0.02 = 0.03
    # sigma = 7 * 0.02 + 0.03 = 0.17
    c = _ctrl()
    _step(c, 0.03, 0.05, 0.01, 0.02)
    assert c.status.sigma == pytest.approx(0.17, abs=1e-15)
    c2 = _ctrl(PTCH_LAMBDA=5.0)
    _step(c2, 0.03, 0.05, 0.01, 0.02)
    assert c2.status.sigma == pytest.approx(5 * 0.02 + 0.03, abs=1e-15)


def test_u_func_hand_example():
    # e = 0.01, e_dot = 0.02 - 0.01 = 0.01 -> sigma = 0.08
    # eq. (14): u_func = -K1 [mu e_dot + min(1, lambda (sqrt|sigma| + |sigma|)) sign(sigma)]
    #   = -2 [0.05*0.01 + 0.02*(0.282843 + 0.08)] = -2 [0.0005 + 0.00725685] = -0.0155137
    c = _ctrl()
    u = _step(c, 0.01, 0.02, 0.0, 0.01)
    assert c.status.terms["u_func"] == pytest.approx(-2.0 * (0.05 * 0.01 + 0.02 * (math.sqrt(0.08) + 0.08)), rel=1e-13)
    assert c.status.terms["u_func"] == pytest.approx(-0.0155137, abs=1e-7)
    assert c.status.terms["u_dyn"] == 0.0  # bumpless start
    assert u == c.status.terms["u_func"]  # eq. (13) with u_dyn = 0


def test_u_func_super_twisting_term_saturates_at_one():
    # sigma = 7 * 10 = 70: lambda (sqrt 70 + 70) = 0.02 * 78.37 = 1.567 > 1 -> min gives 1
    c = _ctrl()
    _step(c, 10.0, 0.0, 0.0, 0.0)
    assert c.status.terms["u_func"] == pytest.approx(-2.0, rel=1e-15)


def test_u_dyn_inside_u_max_follows_the_twisting_branch():
    # Same inputs as the u_func example: sigma = 0.08 > 0, Dsigma_0 = 0 (sign 0), |u| = 0.0155 < 0.209.
    # r1 = 0.01 + min(0.25, max(0.03, 4*0.08)) = 0.26. eq. (15): du_dyn = K2 (-r1 sign sigma) = -0.13
    c = _ctrl()
    _step(c, 0.01, 0.02, 0.0, 0.01)
    assert c.status.dsigma == 0.0
    assert c.status.du_dt_rad_s == pytest.approx(-0.5 * 0.26, rel=1e-14)
    # Second sample: u_dyn = -0.13/64 = -0.00203125. sigma grows to 7*0.02 + 0.01 = 0.15, so
    # Dsigma > 0: du_dyn = K2 (-r1 - r2) with r1 = 0.01 + 0.25 (cap), r2 = 0.01 + 0.18 (cap).
    u = _step(c, 0.02, 0.02, 0.0, 0.01)
    st = c.status
    assert st.terms["u_dyn"] == pytest.approx(-0.13 / 64.0, rel=1e-14)
    assert u == pytest.approx(st.terms["u_func"] + st.terms["u_dyn"], rel=1e-15)  # eq. (13)
    assert st.dsigma == pytest.approx(0.07, abs=1e-15)
    assert st.du_dt_rad_s == pytest.approx(0.5 * (-0.26 - 0.19), rel=1e-14)
    # Third sample: sigma falls back (Dsigma < 0): the r2 term flips sign, du_dyn = K2 (-r1 + r2).
    _step(c, 0.01, 0.02, 0.0, 0.01)
    assert c.status.du_dt_rad_s == pytest.approx(0.5 * (-0.26 + 0.19), rel=1e-14)


def test_u_dyn_above_u_max_decays_as_minus_k2_u():
    # sigma = 7: u_func = -2 * 0.02 (sqrt 7 + 7) = -0.385830 -> |u| > U_M = 0.209:
    # eq. (15) first branch du_dyn = -K2 u = +0.192915
    c = _ctrl()
    u = _step(c, 1.0, 0.0, 0.0, 0.0)
    assert u == pytest.approx(-2.0 * 0.02 * (math.sqrt(7.0) + 7.0), rel=1e-14)
    assert abs(u) > 0.209
    assert c.status.du_dt_rad_s == pytest.approx(-K2 * u, rel=1e-15)
    assert c.status.du_dt_rad_s == pytest.approx(0.192915, abs=1e-6)


def test_u_max_is_a_parameter():
    # With U_M raised to 0.4 the same |u| = 0.386 is admissible: the twisting branch applies.
    c = _ctrl(PTCH_U_MAX=0.4)
    _step(c, 1.0, 0.0, 0.0, 0.0)
    assert c.status.du_dt_rad_s == pytest.approx(0.5 * -0.26, rel=1e-14)


@pytest.mark.parametrize(("sigma", "r1", "r2"), [
    (0.001, 0.01 + 0.03, 0.01 + 0.01),  # lower bounds: 4|s| = 0.004 < 0.03, 3|s| = 0.003 < 0.01
    (0.02, 0.01 + 0.08, 0.01 + 0.06),  # linear parts: 4|s| = 0.08, 3|s| = 0.06
    (-0.05, 0.01 + 0.20, 0.01 + 0.15),
    (0.1, 0.01 + 0.25, 0.01 + 0.18),  # caps: 0.4 > 0.25, 0.3 > 0.18
    (-3.0, 0.01 + 0.25, 0.01 + 0.18),
])
@pytest.mark.parametrize("law", ["hybrid", "twisting"])
def test_r1_r2_saturation_eqs_17_18(law, sigma, r1, r2):
    # Seen through eq. (15) inside |u| <= U_M (K1 = 0.01 keeps u_func small):
    # du_dyn/dt = -K2 (r1 sign(sigma) + r2 sign(Dsigma)).
    k1, s = 0.01, math.copysign(1.0, sigma)
    c = _ctrl(law)
    _step(c, 0.0, sigma, 0.0, 0.0, k1=k1)  # theta = theta_c, so sigma = q; Dsigma_0 = 0: r1 alone
    assert c.status.sigma == sigma and c.status.dsigma == 0.0
    assert c.status.du_dt_rad_s == pytest.approx(-K2 * r1 * s, abs=1e-15)
    c.reset()
    _step(c, 0.0, 0.0, 0.0, 0.0, k1=k1)  # sigma = 0: nothing acts, u_dyn stays 0
    _step(c, 0.0, sigma, 0.0, 0.0, k1=k1)  # Dsigma = sigma: r1 and r2 with the same sign
    assert c.status.dsigma == sigma
    assert c.status.du_dt_rad_s == pytest.approx(-K2 * (r1 + r2) * s, abs=1e-15)


def test_k_scales_multiply_the_scheduled_gains():
    base, scaled = _ctrl(), _ctrl(PTCH_K1_SCALE=2.0, PTCH_K2_SCALE=1.25)
    _step(base, 0.01, 0.02, 0.0, 0.01)
    _step(scaled, 0.01, 0.02, 0.0, 0.01)
    assert scaled.status.terms["u_func"] == pytest.approx(2.0 * base.status.terms["u_func"], rel=1e-15)
    assert scaled.status.du_dt_rad_s == pytest.approx(1.25 * base.status.du_dt_rad_s, rel=1e-15)


def test_parameter_validation_message_names_parameter_range_and_value():
    with pytest.raises(ValueError) as exc:
        ParamTable({"PTCH_LAMBDA": 100.0})
    msg = str(exc.value)
    assert "PTCH_LAMBDA" in msg and "[4.1, 10]" in msg and "1/s" in msg and "100" in msg
    with pytest.raises(ValueError, match=r"PTCH_U_MAX must be in \[0.046, 0.446\] rad, got nan"):
        ParamTable().set("PTCH_U_MAX", math.nan)
    with pytest.raises(ValueError, match=r"PTCH_MU must be a number in \[0.01, 0.23\] s, got 'abc'"):
        parse_overrides(["PTCH_MU=abc"])
    with pytest.raises(KeyError, match="NOPE"):
        ParamTable().set("NOPE", 1.0)


def test_parameter_defaults_are_the_paper_values_and_inside_their_ranges():
    p = ParamTable()
    assert (p["PTCH_LAMBDA"], p["PTCH_ST_LAMBDA"], p["PTCH_MU"]) == (7.0, 0.02, 0.05)  # eq. (16)
    assert (p["PTCH_R1_B0"], p["PTCH_R1_B1"], p["PTCH_R1_B2"], p["PTCH_R1_GAMMA"]) == (0.01, 0.25, 0.03, 4.0)
    assert (p["PTCH_R2_B0"], p["PTCH_R2_B1"], p["PTCH_R2_B2"], p["PTCH_R2_GAMMA"]) == (0.01, 0.18, 0.01, 3.0)
    assert p["PTCH_U_MAX"] == 0.209
    for spec in PARAM_SPECS:
        assert spec.lo <= spec.default <= spec.hi, spec.name
        assert len(spec.name) <= 16


def test_param_change_takes_effect_on_the_next_step():
    params = ParamTable()
    c = make_law("hybrid", params)
    _step(c, 0.01, 0.0, 0.0, 0.0)
    assert c.status.sigma == pytest.approx(0.07, abs=1e-15)  # 7 * 0.01
    v0 = params.version
    params.set("PTCH_LAMBDA", 9.0)
    assert params.version == v0 + 1
    _step(c, 0.01, 0.0, 0.0, 0.0)
    assert c.status.sigma == pytest.approx(0.09, abs=1e-15)  # 9 * 0.01
    params.set("ptch_lambda", 9.0)  # same value, case-insensitive: no new version
    assert params.version == v0 + 1


def test_relay_outputs_minus_k1_gain_sign_sigma():
    c = _ctrl("relay")
    # eq. (2): u = -K1 * PTCH_RELAY_GAIN * sign(sigma) = -2 * 0.05 = -0.1 for sigma > 0
    assert _step(c, 0.01, 0.0, 0.0, 0.0) == pytest.approx(-0.1, abs=1e-15)
    assert _step(c, -0.01, 0.0, 0.0, 0.0) == pytest.approx(0.1, abs=1e-15)
    assert _step(c, 0.0, 0.0, 0.0, 0.0) == 0.0  # sign(0) = 0
    assert c.status.terms["u_dyn"] == 0.0 and c.status.du_dt_rad_s == 0.0


def test_twisting_has_no_u_func():
    c = _ctrl("twisting")
    u = _step(c, 0.01, 0.02, 0.0, 0.01)
    assert c.status.terms["u_func"] == 0.0
    assert u == 0.0  # u = u_dyn = 0 at engagement
    assert c.status.du_dt_rad_s == pytest.approx(0.5 * -0.26, rel=1e-14)  # twisting term still acts
    u2 = _step(c, 0.01, 0.02, 0.0, 0.01)
    assert u2 == pytest.approx(-0.13 / 64.0, rel=1e-14)


def test_super_twisting_drops_mu_and_the_r2_term():
    c = _ctrl("super-twisting")
    _step(c, 0.01, 0.02, 0.0, 0.01)
    # u_func without the mu rate term: -2 * 0.02 (sqrt 0.08 + 0.08) = -0.0145137
    assert c.status.terms["u_func"] == pytest.approx(-2.0 * 0.02 * (math.sqrt(0.08) + 0.08), rel=1e-13)
    _step(c, 0.02, 0.02, 0.0, 0.01)  # Dsigma > 0 would add -r2 = -0.19 in the hybrid law
    assert c.status.du_dt_rad_s == pytest.approx(0.5 * -0.26, rel=1e-14)


def test_reset_restores_the_bumpless_start():
    c = _ctrl()
    for _ in range(10):
        _step(c, 0.01, 0.02, 0.0, 0.01)
    c.reset()
    _step(c, 0.01, 0.02, 0.0, 0.01)
    assert c.status.terms["u_dyn"] == 0.0 and c.status.dsigma == 0.0


def test_bad_law_is_rejected():
    with pytest.raises(ValueError, match="controller must be one of hybrid, super-twisting, twisting, relay, pid"):
        make_law("bang-bang")


# ---------------------------------------------------------------- the section-II example, flown laws
# dsigma/dt = a(t) + b u with a(t) = 0.5 sin t + 0.3 cos 0.7t (|a| <= 0.8, |da/dt| <= 0.71), the
# paper's example with the control gain b = 8 instead of 2, so that u_eq = -a/b (|u_eq| <= 0.1)
# lies inside U_M = 0.209 and the laws keep their flown parameters. theta = theta_c and
# dtheta_c = 0 make the law's sigma (12) the rate input q, so the law sees the example's sigma.
# The plant is integrated exactly between samples (a through its antiderivative, u ramped at the
# du/dt the law reports, as the servo does), and sigma is also evaluated on a 20-point grid inside
# every interval, so the maxima are over continuous time.

B = 8.0
SIGMA_0 = 0.2
T_END_S, T_SETTLED_S = 8.0, 3.0


def _a(t):
    return 0.5 * np.sin(t) + 0.3 * np.cos(0.7 * t)


def _a_integral(t):
    return -0.5 * np.cos(t) + (0.3 / 0.7) * np.sin(0.7 * t)


def _fly_example(law: str, tau_s: float, k1: float, k2: float):
    """Sample times, u samples, fine times and fine sigma of the sampled closed loop."""
    c = make_law(law)
    n = round(T_END_S / tau_s)
    big_a = _a_integral(np.arange(n + 1) * tau_s).tolist()
    sigma, sig, us, rates = SIGMA_0, [], [], []
    for i in range(n):
        u = _step(c, 0.0, sigma, 0.0, 0.0, k1, k2, tau_s)
        r = c.status.du_dt_rad_s
        sig.append(sigma)
        us.append(u)
        rates.append(r)
        sigma = sigma + (big_a[i + 1] - big_a[i]) + B * (u * tau_s + 0.5 * r * tau_s * tau_s)
    t, sig, us, rates = np.arange(n) * tau_s, np.array(sig), np.array(us), np.array(rates)
    k = np.arange(20) / 20 * tau_s
    t_fine = t[:, None] + k[None, :]
    sig_fine = sig[:, None] + _a_integral(t_fine) - _a_integral(t)[:, None] + B * (
        us[:, None] * k + 0.5 * rates[:, None] * k * k)
    return t, us, t_fine.ravel(), sig_fine.ravel()


def _settled(t, us, t_fine, sig_fine):
    """Last time |sigma| > 1 % of sigma(0); sup|sigma| and sup|u - u_eq| after T_SETTLED_S."""
    above = np.nonzero(np.abs(sig_fine) > 0.01 * SIGMA_0)[0]
    settle = float(t_fine[above[-1]]) if above.size else 0.0
    late = t >= T_SETTLED_S
    return (settle, float(np.abs(sig_fine[t_fine >= T_SETTLED_S]).max()),
            float(np.abs(us[late] + _a(t[late]) / B).max()))


@pytest.mark.parametrize("law", ["hybrid", "twisting"])
def test_u_dyn_laws_converge_in_finite_time_with_sigma_of_order_tau_squared(law):
    # K2 = 10: B K2 (r1 - r2) >= 8 * 10 * 0.02 = 1.6 > |da/dt| near sigma = 0, the twisting condition
    (settle, sig_max, u_err), (_, sig_half, u_err_half) = (
        _settled(*_fly_example(law, tau, 1.0, 10.0)) for tau in (0.005, 0.0025))
    assert settle < T_SETTLED_S  # measured 0.73 s (hybrid) and 0.84 s (twisting)
    # sigma = O(tau^2): halving tau divides sup|sigma| by 2^p, p in [1.5, 2.5] (measured 4.1, 3.0)
    assert 2.0**1.5 <= sig_max / sig_half <= 2.0**2.5
    # u -> u_eq = -a/B with error O(tau): halving tau halves it (measured ratios 2.0, 1.7), and it
    # is small against sup|u_eq| = 0.1 (measured 6e-3)
    assert 2.0**0.5 <= u_err / u_err_half <= 2.0**1.5
    assert u_err < 0.02


def test_relay_chatters_and_keeps_sigma_of_order_tau():
    k1 = 4.0  # amplitude K1 PTCH_RELAY_GAIN = 0.2 rad: B * 0.2 = 1.6 > |a| = 0.8
    sig_max = {}
    for tau in (0.005, 0.0025):
        t, us, t_fine, sig_fine = _fly_example("relay", tau, k1, 0.0)
        late = t >= T_SETTLED_S
        sig_max[tau] = np.abs(sig_fine[t_fine >= T_SETTLED_S]).max()
        # once sigma has crossed 0 it grows for at most one sample, at |dsigma/dt| <= 0.8 + 1.6
        assert sig_max[tau] <= tau * (0.8 + B * 0.2)
        # chattering: u is always +-0.2 and flips sign on a large share of the samples
        assert np.all(np.abs(us[late]) == pytest.approx(0.2, rel=1e-15))
        assert np.count_nonzero(np.diff(np.sign(us[late])) != 0) > late.sum() / 5
    # first-order accuracy only: halving tau halves sup|sigma| (p = 1, not 2)
    assert 2.0**0.5 <= sig_max[0.005] / sig_max[0.0025] <= 2.0**1.5
