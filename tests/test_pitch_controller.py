"""The flown pitch controller, eqs. (12)-(18), by hand examples, and its law variants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.params import PARAM_SPECS, ParamTable, parse_overrides
from autopilot.pitch_controller import LAWS, PitchController

DT = 1.0 / 64.0
K1, K2 = 2.0, 0.5


def _ctrl(law: str = "hybrid", **overrides) -> PitchController:
    return PitchController(ParamTable(overrides), law)


def test_sigma_is_lambda_e_plus_e_dot():
    # eq. (12) with Lambda = 7: e = 0.03 - 0.01 = 0.02, e_dot = 0.05 - 0.02 = 0.03
    # sigma = 7 * 0.02 + 0.03 = 0.17
    c = _ctrl()
    c.step(0.03, 0.05, 0.01, 0.02, K1, K2, DT)
    assert c.status.sigma == pytest.approx(0.17, abs=1e-15)
    c2 = _ctrl(PTCH_LAMBDA=5.0)
    c2.step(0.03, 0.05, 0.01, 0.02, K1, K2, DT)
    assert c2.status.sigma == pytest.approx(5 * 0.02 + 0.03, abs=1e-15)


def test_u_func_hand_example():
    # e = 0.01, e_dot = 0.02 - 0.01 = 0.01 -> sigma = 0.08
    # eq. (14): u_func = -K1 [mu e_dot + min(1, lambda (sqrt|sigma| + |sigma|)) sign(sigma)]
    #   = -2 [0.05*0.01 + 0.02*(0.282843 + 0.08)] = -2 [0.0005 + 0.00725685] = -0.0155137
    c = _ctrl()
    u = c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert c.status.u_func == pytest.approx(-2.0 * (0.05 * 0.01 + 0.02 * (math.sqrt(0.08) + 0.08)), rel=1e-13)
    assert c.status.u_func == pytest.approx(-0.0155137, abs=1e-7)
    assert c.status.u_dyn == 0.0  # bumpless start
    assert u == c.status.u_func  # eq. (13) with u_dyn = 0


def test_u_func_super_twisting_term_saturates_at_one():
    # sigma = 7 * 10 = 70: lambda (sqrt 70 + 70) = 0.02 * 78.37 = 1.567 > 1 -> min gives 1
    c = _ctrl()
    c.step(10.0, 0.0, 0.0, 0.0, K1, K2, DT)
    assert c.status.u_func == pytest.approx(-2.0, rel=1e-15)


def test_u_dyn_inside_u_max_follows_the_twisting_branch():
    # Same inputs as the u_func example: sigma = 0.08 > 0, Dsigma_0 = 0 (sign 0), |u| = 0.0155 < 0.209.
    # r1 = 0.01 + min(0.25, max(0.03, 4*0.08)) = 0.26. eq. (15): du_dyn = K2 (-r1 sign sigma) = -0.13
    c = _ctrl()
    c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert c.status.dsigma == 0.0
    assert c.status.du_dyn == pytest.approx(-0.5 * 0.26, rel=1e-14)
    # Second sample: u_dyn = -0.13/64 = -0.00203125. sigma grows to 7*0.02 + 0.01 = 0.15, so
    # Dsigma > 0: du_dyn = K2 (-r1 - r2) with r1 = 0.01 + 0.25 (cap), r2 = 0.01 + 0.18 (cap).
    u = c.step(0.02, 0.02, 0.0, 0.01, K1, K2, DT)
    st = c.status
    assert st.u_dyn == pytest.approx(-0.13 / 64.0, rel=1e-14)
    assert u == pytest.approx(st.u_func + st.u_dyn, rel=1e-15)  # eq. (13)
    assert st.dsigma == pytest.approx(0.07, abs=1e-15)
    assert st.du_dyn == pytest.approx(0.5 * (-0.26 - 0.19), rel=1e-14)
    # Third sample: sigma falls back (Dsigma < 0): the r2 term flips sign, du_dyn = K2 (-r1 + r2).
    c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert c.status.du_dyn == pytest.approx(0.5 * (-0.26 + 0.19), rel=1e-14)


def test_u_dyn_above_u_max_decays_as_minus_k2_u():
    # sigma = 7: u_func = -2 * 0.02 (sqrt 7 + 7) = -0.385830 -> |u| > U_M = 0.209:
    # eq. (15) first branch du_dyn = -K2 u = +0.192915
    c = _ctrl()
    u = c.step(1.0, 0.0, 0.0, 0.0, K1, K2, DT)
    assert u == pytest.approx(-2.0 * 0.02 * (math.sqrt(7.0) + 7.0), rel=1e-14)
    assert abs(u) > 0.209
    assert c.status.du_dyn == pytest.approx(-K2 * u, rel=1e-15)
    assert c.status.du_dyn == pytest.approx(0.192915, abs=1e-6)


def test_u_max_is_a_parameter():
    # With U_M raised to 0.4 the same |u| = 0.386 is admissible: the twisting branch applies.
    c = _ctrl(PTCH_U_MAX=0.4)
    c.step(1.0, 0.0, 0.0, 0.0, K1, K2, DT)
    assert c.status.du_dyn == pytest.approx(0.5 * -0.26, rel=1e-14)


@pytest.mark.parametrize(("sigma", "r1", "r2"), [
    (0.001, 0.01 + 0.03, 0.01 + 0.01),  # lower bounds: 4|s| = 0.004 < 0.03, 3|s| = 0.003 < 0.01
    (0.02, 0.01 + 0.08, 0.01 + 0.06),  # linear parts: 4|s| = 0.08, 3|s| = 0.06
    (-0.05, 0.01 + 0.20, 0.01 + 0.15),
    (0.1, 0.01 + 0.25, 0.01 + 0.18),  # caps: 0.4 > 0.25, 0.3 > 0.18
    (-3.0, 0.01 + 0.25, 0.01 + 0.18),
])
def test_r1_r2_saturation_eqs_17_18(sigma, r1, r2):
    c = _ctrl()
    c.step(0.0, sigma, 0.0, 0.0, K1, K2, DT)  # theta = theta_c, so sigma = q
    assert c.status.sigma == sigma
    assert c.status.r1 == pytest.approx(r1, abs=1e-15)
    assert c.status.r2 == pytest.approx(r2, abs=1e-15)


def test_k_scales_multiply_the_scheduled_gains():
    base, scaled = _ctrl(), _ctrl(PTCH_K1_SCALE=2.0, PTCH_K2_SCALE=1.25)
    base.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    scaled.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert scaled.status.u_func == pytest.approx(2.0 * base.status.u_func, rel=1e-15)
    assert scaled.status.du_dyn == pytest.approx(1.25 * base.status.du_dyn, rel=1e-15)


@pytest.mark.parametrize("law", LAWS)
def test_float_and_array_paths_are_bit_identical(law):
    rng = np.random.default_rng(11)
    n_runs, n_steps = 6, 150
    inputs = rng.normal(0.0, [0.05, 0.1, 0.05, 0.05], (n_steps, n_runs, 4))
    inputs[40:60] *= 20.0  # excursions beyond U_M exercise the -K2 u branch
    inputs[70, :, 0] = 0.0  # sigma exactly at the sign(0) = 0 branch for some samples
    inputs[70, :, 1] = inputs[70, :, 3]
    inputs[70, :, 2] = 0.0
    k1 = rng.uniform(0.3, 2.0, n_runs)
    k2 = rng.uniform(0.2, 0.6, n_runs)
    vec = PitchController(law=law)
    singles = [PitchController(law=law) for _ in range(n_runs)]
    for k in range(n_steps):
        th, q, thc, dthc = (inputs[k, :, j] for j in range(4))
        u = vec.step(th, q, thc, dthc, k1, k2, DT)
        for r, c in enumerate(singles):
            uf = c.step(float(th[r]), float(q[r]), float(thc[r]), float(dthc[r]), float(k1[r]), float(k2[r]), DT)
            assert np.float64(uf).tobytes() == np.float64(u[r]).tobytes(), (law, k, r)
            assert np.float64(c.status.du_dyn).tobytes() == np.float64(np.broadcast_to(
                vec.status.du_dyn, (n_runs,))[r]).tobytes()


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
    c = PitchController(params)
    c.step(0.01, 0.0, 0.0, 0.0, K1, K2, DT)
    assert c.status.sigma == pytest.approx(0.07, abs=1e-15)  # 7 * 0.01
    v0 = params.version
    params.set("PTCH_LAMBDA", 9.0)
    assert params.version == v0 + 1
    c.step(0.01, 0.0, 0.0, 0.0, K1, K2, DT)
    assert c.status.sigma == pytest.approx(0.09, abs=1e-15)  # 9 * 0.01
    params.set("ptch_lambda", 9.0)  # same value, case-insensitive: no new version
    assert params.version == v0 + 1


def test_relay_outputs_minus_k1_gain_sign_sigma():
    c = _ctrl("relay")
    # eq. (2): u = -K1 * PTCH_RELAY_GAIN * sign(sigma) = -2 * 0.05 = -0.1 for sigma > 0
    assert c.step(0.01, 0.0, 0.0, 0.0, K1, K2, DT) == pytest.approx(-0.1, abs=1e-15)
    assert c.step(-0.01, 0.0, 0.0, 0.0, K1, K2, DT) == pytest.approx(0.1, abs=1e-15)
    assert c.step(0.0, 0.0, 0.0, 0.0, K1, K2, DT) == 0.0  # sign(0) = 0
    assert c.status.u_dyn == 0.0 and c.status.du_dyn == 0.0


def test_twisting_has_no_u_func():
    c = _ctrl("twisting")
    u = c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert c.status.u_func == 0.0
    assert u == 0.0  # u = u_dyn = 0 at engagement
    assert c.status.du_dyn == pytest.approx(0.5 * -0.26, rel=1e-14)  # twisting term still acts
    u2 = c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert u2 == pytest.approx(-0.13 / 64.0, rel=1e-14)


def test_super_twisting_drops_mu_and_the_r2_term():
    c = _ctrl("super-twisting")
    c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    # u_func without the mu rate term: -2 * 0.02 (sqrt 0.08 + 0.08) = -0.0145137
    assert c.status.u_func == pytest.approx(-2.0 * 0.02 * (math.sqrt(0.08) + 0.08), rel=1e-13)
    c.step(0.02, 0.02, 0.0, 0.01, K1, K2, DT)  # Dsigma > 0 would add -r2 in the hybrid law
    assert c.status.r2 == 0.0
    assert c.status.du_dyn == pytest.approx(0.5 * -0.26, rel=1e-14)


def test_reset_restores_the_bumpless_start():
    c = _ctrl()
    for _ in range(10):
        c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    c.reset()
    c.step(0.01, 0.02, 0.0, 0.01, K1, K2, DT)
    assert c.status.u_dyn == 0.0 and c.status.dsigma == 0.0


def test_bad_law_and_dt_are_rejected():
    with pytest.raises(ValueError, match="law must be one of hybrid"):
        PitchController(law="bang-bang")
    with pytest.raises(ValueError, match="dt_s"):
        _ctrl().step(0.0, 0.0, 0.0, 0.0, K1, K2, 0.0)
