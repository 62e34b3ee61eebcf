"""Linear plant: exact ZOH discretisation, steady states, disturbances and run vectorisation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from sim_bridge.envelope import POINT_A, POINT_B, get_point
from sim_bridge.plant import Plant, gust_column

# Ad and Bd come from scipy.linalg.expm, and the steady states from np.linalg.solve: their last
# bits depend on the BLAS kernel, so CI runs this module again under a second kernel (.ci/run).
pytestmark = pytest.mark.float_sensitive

DT_S = 1.0 / 512.0  # the servo's sample rate: the plant's natural step


def _continuous_response(point, u, t_end_s):
    """x(t_end) from rest for constant inputs u = (v, bias, gust), integrated independently."""
    G, H = point.G, point.H
    b = H * u[0]
    b[4] += u[1]  # bias on dq/dt
    g = -G[:, 1].copy()  # gust: aerodynamic rows see x2 - w_gust; h-dot row is kinematic
    g[2] = 0.0
    b += g * u[2]
    sol = solve_ivp(
        lambda _t, x: G @ x + b,
        (0.0, t_end_s),
        np.zeros(5),
        method="DOP853",
        rtol=1e-13,
        atol=1e-13,
    )
    return sol.y[:, -1]


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
@pytest.mark.parametrize(
    "u",
    [(0.01, 0.0, 0.0), (0.0, 0.05, 0.0), (0.0, 0.0, 5.0)],
    ids=["stabiliser", "bias", "gust"],
)
def test_one_second_step_response_matches_the_continuous_solution(point, u):
    # 0.01 rad ~ 0.6 deg stabiliser, 0.05 rad/s^2 bias, 5 ft/s gust: small, typical inputs.
    # 512 steps of 1/512 s = 1 s. ZOH is exact, so only float rounding separates the two;
    # 1e-7 of the largest state is far above that and far below any discretisation error
    # (Euler at this dt is off by 2e-3 to 1e-2 relative; the ZOH error measured is ~1e-13).
    plant = Plant(point, DT_S)
    for _ in range(512):
        plant.step(*u)
    expected = _continuous_response(point, u, 1.0)
    err = np.max(np.abs(plant.x[0] - expected))
    assert err <= 1e-7 * np.max(np.abs(expected))


def test_zoh_matrices_match_independent_series_formulas():
    plant = Plant(POINT_A, DT_S)
    np.testing.assert_allclose(
        plant.Ad, scipy.linalg.expm(POINT_A.G * DT_S), rtol=1e-13, atol=1e-15
    )
    # Bd = integral_0^dt expm(G s) ds Bc = dt sum_k (G dt)^k / (k+1)! Bc. ||G dt|| ~ 0.85,
    # so 30 terms leave a remainder ~ 0.85^30 / 31! ~ 1e-36: the series is exact in float64.
    term = np.eye(5) * DT_S
    integral = term.copy()
    for k in range(1, 30):
        term = term @ (POINT_A.G * DT_S) / (k + 1)
        integral += term
    np.testing.assert_allclose(plant.Bd, integral @ plant.Bc, rtol=1e-12, atol=1e-18)
    assert plant.Ad.shape == (5, 5) and plant.Bd.shape == (5, 3)


def _settle(point, v=0.0, bias=0.0):
    # ZOH is exact for any dt, so 10 s steps are as valid as 1/512 s ones. 10^4 steps = 1e5 s,
    # about 42 time constants of the slowest mode (point b's height mode, -4.2e-4 1/s).
    plant = Plant(point, dt_s=10.0)
    for _ in range(10_000):
        plant.step(v, bias)
    return plant.x[0]


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_steady_state_under_constant_stabiliser_is_minus_g_inverse_h_v(point):
    v = 0.01
    expected = -np.linalg.solve(point.G, point.H) * v
    # G is poorly conditioned (cond ~ 1e10 at b, via the tiny height derivatives); the two
    # routes agree to ~1e-12 relative in practice, so 1e-9 leaves a wide margin. q settles
    # at 0 (measured ~3e-15 rad/s), hence the small atol.
    np.testing.assert_allclose(_settle(point, v=v), expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_steady_state_under_moment_bias_is_minus_g_inverse_e5_b(point):
    bias = 0.05
    e5 = np.array([0.0, 0.0, 0.0, 0.0, 1.0])
    expected = -np.linalg.solve(point.G, e5) * bias
    np.testing.assert_allclose(_settle(point, bias=bias), expected, rtol=1e-9, atol=1e-12)


def test_gust_column_is_minus_the_x2_column_without_the_height_row():
    col = gust_column(POINT_A.G)
    assert col.tolist() == [-0.05233, 0.70408, 0.0, -0.0, 0.03901]
    assert np.array_equal(Plant(POINT_A, DT_S).Bc[:, 2], col)


def test_gust_equals_an_opposite_x2_perturbation_except_in_height():
    # A gust w on a vehicle at rest changes every aerodynamic derivative like x2 = -w would;
    # only h-dot (kinematic) differs. Checked on the continuous model.
    w = 3.0
    plant = Plant(POINT_B, DT_S)
    from_gust = plant.Bc[:, 2] * w
    from_x2 = POINT_B.G @ np.array([0.0, -w, 0.0, 0.0, 0.0])
    from_x2[2] = 0.0
    np.testing.assert_array_equal(from_gust, from_x2)


def test_vectorised_runs_equal_separate_single_runs_bit_for_bit():
    rng = np.random.default_rng(1)
    n, steps = 7, 300
    v = rng.normal(0.0, 0.05, (steps, n))
    bias = rng.normal(0.0, 0.02, (steps, n))
    gust = rng.normal(0.0, 3.0, (steps, n))
    x0 = rng.normal(0.0, 1.0, (n, 5))
    point = get_point("h12-m60")
    many = Plant(point, DT_S, n_runs=n)
    many.reset(x0)
    singles = [Plant(point, DT_S) for _ in range(n)]
    for i, p in enumerate(singles):
        p.reset(x0[i])
    for k in range(steps):
        many.step(v[k], bias[k], gust[k])
        for i, p in enumerate(singles):
            p.step(float(v[k, i]), float(bias[k, i]), float(gust[k, i]))
    assert np.array_equal(many.x, np.vstack([p.x for p in singles]))


def test_scalar_inputs_broadcast_to_all_runs():
    plant = Plant(POINT_A, DT_S, n_runs=3)
    plant.step(0.01)
    assert plant.x.shape == (3, 5)
    assert np.array_equal(plant.x[0], plant.x[2])


def test_input_of_wrong_length_is_rejected():
    plant = Plant(POINT_A, DT_S, n_runs=3)
    with pytest.raises(ValueError):
        plant.step(np.zeros(2))


def test_reset_broadcasts_and_copies_the_initial_state():
    plant = Plant(POINT_A, DT_S, n_runs=2)
    x0 = np.array([1.0, 2.0, 3.0, 0.1, 0.2])
    plant.reset(x0)
    x0[0] = 99.0
    assert plant.x.tolist() == [[1.0, 2.0, 3.0, 0.1, 0.2]] * 2
    plant.reset()
    assert not plant.x.any()


def test_theta_is_trim_plus_deviation_and_q_is_the_fifth_state():
    plant = Plant(POINT_A, DT_S, n_runs=2)
    plant.reset([[0.0, 0.0, 0.0, 0.02, 0.3], [0.0, 0.0, 0.0, -0.01, -0.1]])
    np.testing.assert_array_equal(plant.theta_rad, POINT_A.theta_trim_rad + np.array([0.02, -0.01]))
    np.testing.assert_array_equal(plant.q_rad_s, [0.3, -0.1])


def test_properties_report_construction_arguments():
    plant = Plant(POINT_B, 0.01, n_runs=4)
    assert (plant.point, plant.dt_s, plant.n_runs) == (POINT_B, 0.01, 4)


@pytest.mark.parametrize("dt", [0.0, -0.01, float("nan"), float("inf")])
def test_bad_dt_is_rejected(dt):
    with pytest.raises(ValueError, match="dt_s"):
        Plant(POINT_A, dt)


@pytest.mark.parametrize("n", [0, -1, 2.5])
def test_bad_run_count_is_rejected(n):
    with pytest.raises(ValueError, match="n_runs"):
        Plant(POINT_A, DT_S, n_runs=n)
