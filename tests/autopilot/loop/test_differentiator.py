"""Levant's robust exact differentiator: no lag, exactness, the error scalings the theory gives.

Facts worked out by hand from the scheme in ``autopilot/loop/differentiator.py``:
- lag: the estimate returned for f(t_i) must change when f(t_i) does;
- exactness: after convergence the implicit scheme follows a polynomial of degree n exactly
  (its prediction error is 0, so no correction acts), to rounding;
- without noise the error of z_j is O(L tau^(n+1-j)): halving tau divides it by 2^(n+1-j);
- with bounded noise eps (and tau small) it is O(L^(j/(n+1)) eps^((n+1-j)/(n+1))): ten times
  the noise multiplies it by 10^((n+1-j)/(n+1)).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from autopilot.loop.differentiator import (
    METHODS,
    STANDARD_KAPPAS,
    RobustDifferentiator,
    _backward_difference_map,
)


def sine_errors(order: int, tau: float, *, method: str = "implicit", L: float = 1.0,
                eps: float = 0.0, duration_s: float = 30.0) -> np.ndarray:
    """max |z_j - f^(j)| over the second half of a run on f = sin t (|f^(n+1)| <= 1 = L)."""
    rng = np.random.default_rng(0)
    diff = RobustDifferentiator(order=order, method=method)
    t = np.arange(round(duration_s / tau)) * tau
    noise = eps * rng.uniform(-1.0, 1.0, t.size)
    truth = np.array([np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)])[: order + 1].T
    est = np.array([diff.step(float(f), tau, L) for f in np.sin(t) + noise])
    return np.abs(est - truth)[t >= duration_s / 2].max(axis=0)


@pytest.mark.parametrize("method", METHODS)
def test_the_estimate_at_a_sample_uses_that_sample(method):
    a, b = RobustDifferentiator(order=2, method=method), RobustDifferentiator(order=2, method=method)
    tau = 1 / 64
    for i in range(200):
        f = math.sin(i * tau)
        assert a.step(f, tau, 5.0) == b.step(f, tau, 5.0)
    ours, moved = a.step(math.sin(200 * tau), tau, 5.0), b.step(math.sin(200 * tau) + 1e-3, tau, 5.0)
    # f(t_i) reaches the value and rate estimates at t_i (the explicit top term sees only its sign)
    assert ours[0] != moved[0] and ours[1] != moved[1]
    if method == "implicit":
        assert ours[2] != moved[2]


@pytest.mark.parametrize("order", [1, 2, 3])
def test_implicit_scheme_follows_a_polynomial_of_its_order_exactly_after_convergence(order):
    coeffs = [0.3, -0.5, 0.2, 0.01][: order + 1]  # f = sum c_k t^k, degree = order
    poly = np.polynomial.Polynomial(coeffs)
    tau = 1 / 64
    diff = RobustDifferentiator(order=order)
    for i in range(64 * 20):
        t = i * tau
        z = diff.step(float(poly(t)), tau, 1.0)
    for j in range(order + 1):
        truth = float(poly.deriv(j)(t)) if j else float(poly(t))
        # exact up to rounding: an ulp of f (|f| <= 100) over tau^j, times the 2^j of a j-th difference
        rounding = 10 * np.finfo(float).eps * 100.0 * 2**j / tau**j
        assert z[j] == pytest.approx(truth, rel=1e-12, abs=rounding), j


@pytest.mark.parametrize("order", [1, 2])
def test_after_a_step_a_constant_gives_derivatives_at_the_rounding_floor_where_explicit_chatters(order):
    tau, L, level = 1 / 64, 0.35, 1.0
    explicit, implicit = (RobustDifferentiator(order=order, method=m) for m in ("explicit", "implicit"))
    for d in (explicit, implicit):
        d.step(0.0, tau, L)  # then a step to `level`, held for 60 s
    tail = [(explicit.step(level, tau, L), implicit.step(level, tau, L)) for _ in range(64 * 60)][-64:]
    k_top = STANDARD_KAPPAS[order][-1] * L
    # explicit: the top estimate switches by about k_n tau every step
    assert max(abs(e[order]) for e, _ in tail) > 0.1 * k_top * tau
    # implicit: the correction takes its set value; what is left is below an ulp of f per tau^j
    for _, z in tail:
        for j in range(order + 1):
            assert abs(z[j] - (level if j == 0 else 0.0)) <= 2 * np.spacing(level) / tau**j, (j, z)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("order", [1, 2, 3])
def test_error_without_noise_scales_as_tau_to_the_homogeneous_order(method, order):
    coarse, fine = sine_errors(order, 1 / 64, method=method), sine_errors(order, 1 / 128, method=method)
    for j in range(1, order + 1):  # the implicit z0 equals f at every sample: no ratio there
        theory = 2.0 ** (order + 1 - j)
        assert coarse[j] / fine[j] == pytest.approx(theory, rel=0.15), (j, coarse, fine)
    if method == "implicit":
        assert coarse[1] < 1.1 * 0.5 * (1 / 64) ** (order)  # order 1: the tau/2 lag of a backward difference


@pytest.mark.parametrize("order", [1, 2])
def test_error_under_noise_scales_as_noise_to_the_homogeneous_power(order):
    tau = 1 / 1024  # small enough that the noise term dominates the sampling term
    low, high = (sine_errors(order, tau, eps=e, duration_s=20.0) for e in (1e-4, 1e-3))
    for j in range(1, order + 1):
        theory = 10.0 ** ((order + 1 - j) / (order + 1))
        # one noise realisation: the sup of the error is a random variable, within 15 % measured
        assert high[j] / low[j] == pytest.approx(theory, rel=0.2), (j, low, high)


def test_backward_difference_map_makes_derivatives_of_a_cubic_exact():
    # tau D = -ln(1 - nabla): f'(t) = (nabla + nabla^2/2 + nabla^3/3) f / tau for a cubic
    assert _backward_difference_map(3) == ((1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.5, 1 / 3),
                                           (0.0, 0.0, 1.0, 1.0), (0.0, 0.0, 0.0, 1.0))


def test_first_sample_initialises_value_and_zero_derivatives_and_reset_repeats():
    diff = RobustDifferentiator(order=3)
    assert diff.step(0.7, 0.01, 2.0) == (0.7, 0.0, 0.0, 0.0)
    assert diff.step(0.8, 0.01, 2.0) != (0.7, 0.0, 0.0, 0.0)
    diff.reset()
    assert diff.step(0.8, 0.01, 2.0) == (0.8, 0.0, 0.0, 0.0)
    assert diff.state.z == (0.8, 0.0, 0.0, 0.0)


def test_standard_gains_are_the_recursive_ones_multiplied_out():
    # kappa_1 of order 2: lambda_1 (lambda_0)^(1/2) = 1.5 * 2^(1/2) = 2.12 (Levant 2003)
    assert STANDARD_KAPPAS[2] == (2.0, 2.12, 1.1)
    assert STANDARD_KAPPAS[2][1] == pytest.approx(1.5 * math.sqrt(2.0), abs=0.005)
    assert STANDARD_KAPPAS[1] == (1.5, 1.1)


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("order", [1, 2, 3, 4])
def test_float_and_array_paths_are_bit_identical_with_a_scheduled_L_and_uneven_steps(order, method):
    rng = np.random.default_rng(3 + order)
    taus = rng.choice([0.015, 0.016, 0.001, 0.1], size=640, p=[0.48, 0.48, 0.02, 0.02]).tolist()
    t = np.cumsum(taus)
    f = np.sin(3 * t) + 1e-4 * rng.uniform(-1.0, 1.0, t.size)
    f[300] += 0.5  # a jump: runs leave the implicit band and come back
    L = 20.0 + 10.0 * np.sin(t)  # L changes every step, as the schedule makes it
    on_floats = np.array(list(_steps(RobustDifferentiator(order=order, method=method), f.tolist(), L.tolist(),
                                     taus)))
    on_arrays = np.array(list(_steps(RobustDifferentiator(order=order, method=method),
                                     [np.full(3, x) for x in f.tolist()], [np.full(3, x) for x in L], taus)))
    assert on_arrays.shape == (*on_floats.shape, 3)
    assert np.array_equal(on_arrays, np.repeat(on_floats[..., None], 3, axis=-1))


def test_an_integer_L_or_step_is_taken_as_a_float():
    a, b = RobustDifferentiator(order=2), RobustDifferentiator(order=2)
    for k in range(100):
        assert a.step(math.sin(k / 64), 1 / 64, 20) == b.step(math.sin(k / 64), 1 / 64, 20.0)
    assert a.step(0.5, 1, 20) == b.step(0.5, 1.0, 20.0)


def _steps(diff, samples, Ls, taus):
    for f, L, tau in zip(samples, Ls, taus, strict=True):
        yield diff.step(f, tau, L)


def _raises_naming(name: str, value: str):
    return pytest.raises(ValueError, match=rf"{re.escape(name)}.*{re.escape(value)}")


@pytest.mark.parametrize(
    ("make", "name", "value"),
    [
        (lambda: RobustDifferentiator(order=0), "order", "0"),
        (lambda: RobustDifferentiator(order=5), "order", "5"),
        (lambda: RobustDifferentiator(order=2.5), "order", "2.5"),
        (lambda: RobustDifferentiator(order=2, method="euler"), "method", "euler"),
        (lambda: RobustDifferentiator(order=2, kappas=(2.0, 1.5)), "kappas", "2"),
        (lambda: RobustDifferentiator(order=1, kappas=(1.5, 0.0)), "kappas[1]", "0.0"),
    ],
)
def test_bad_parameters_are_rejected_naming_parameter_and_value(make, name, value):
    with _raises_naming(name, value):
        make()


@pytest.mark.parametrize(("dt", "L", "name", "value"), [
    (0.0, 1.0, "dt_s", "0.0"), (math.nan, 1.0, "dt_s", "nan"),
    (0.01, 0.0, "lipschitz_L", "0.0"), (0.01, -3.0, "lipschitz_L", "-3.0"),
    (0.01, math.nan, "lipschitz_L", "nan"), (0.01, math.inf, "lipschitz_L", "inf"),
])
def test_bad_step_arguments_are_rejected_and_leave_the_state_alone(dt, L, name, value):
    diff = RobustDifferentiator(order=2)
    diff.step(0.1, 0.01, 1.0)
    before = diff.step(0.1, 0.01, 1.0)
    with _raises_naming(name, value):
        diff.step(0.2, dt, L)
    assert diff.state.z == before
    with _raises_naming("lipschitz_L", "nan"):
        diff.step(np.array([0.1, 0.2]), 0.01, np.array([1.0, math.nan]))
