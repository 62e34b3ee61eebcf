"""Levant's robust exact differentiator: exactness, noise scaling, the arbitrary-order form."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from autopilot.differentiator import (
    STANDARD_LAMBDAS,
    ArbitraryOrderDifferentiator,
    FirstOrderDifferentiator,
)


def run(diff, samples, dt_s):
    """Step ``diff`` through ``samples`` (floats or rows of a run array); stack the outputs."""
    return np.array([diff.step(f, dt_s) for f in samples])


def test_first_order_derivative_of_sine_converges():
    tau = 1e-3  # 1 kHz sampling
    t = np.arange(round(10.0 / tau)) * tau
    out = run(FirstOrderDifferentiator(lipschitz_L=1.0), np.sin(t).tolist(), tau)  # |f''| <= 1
    err = np.abs(out[:, 1] - np.cos(t))
    # starts with z1 = 0 against f'(0) = 1; below 5 % for good after 2.2 s (measured)
    assert err[0] == 1.0
    assert t[np.nonzero(err > 0.05)[0][-1]] < 3.0
    # sampled accuracy is mu1 L tau with mu1 a few units for the standard gains:
    # 10 L tau = 0.01 allowed, 0.0035 measured
    assert err[t >= 3.0].max() < 10 * 1.0 * tau
    # the value estimate belongs to the sample time: z0 - f = O(tau^2), 5.1 tau^2 measured
    assert np.abs(out[t >= 3.0, 0] - np.sin(t[t >= 3.0])).max() < 10 * tau**2


def test_derivative_error_scales_like_square_root_of_noise():
    # Both noise levels run at once as a run array: one element per eps.
    eps = np.array([1e-4, 1e-2])
    tau = 2e-4  # sampling error ~3.5 L tau = 7e-4, a twentieth of the smaller noise error
    t = np.arange(round(8.0 / tau)) * tau
    rng = np.random.default_rng(20000)  # seeded uniform noise of magnitude eps
    f = np.sin(t)[:, None] + eps[None, :] * rng.uniform(-1.0, 1.0, (t.size, 2))
    out = run(FirstOrderDifferentiator(lipschitz_L=1.0), list(f), tau)
    settled = t >= 3.0  # converged by 2.2 s without noise, see above
    err = np.abs(out[settled, 1, :] - np.cos(t[settled])[:, None]).max(axis=0)
    # theory: err ~ mu (eps L)^(1/2), so 100x the noise gives 10x the error;
    # accepted 4 to 25 (exponent 0.3 to 0.7). Measured ratio 9.2 (exponent 0.48).
    assert 4.0 <= err[1] / err[0] <= 25.0
    # and the constant is of order one: err / sqrt(eps L) measured 1.46 and 1.34
    assert np.all(err / np.sqrt(eps) < 5.0)


def test_order_one_arbitrary_form_matches_first_order_class():
    tau = 1e-3
    t = np.arange(5000) * tau
    rng = np.random.default_rng(7)
    f = (np.sin(2.0 * t) + 1e-3 * rng.uniform(-1.0, 1.0, t.size)).tolist()  # noisy, |f''| <= 4
    first = run(FirstOrderDifferentiator(lipschitz_L=4.0), f, tau)
    arbitrary = run(ArbitraryOrderDifferentiator(order=1, lipschitz_L=4.0), f, tau)
    # same equations, same gains 1.5 L^(1/2), 1.1 L, same operation order: same bits
    assert np.array_equal(first, arbitrary)


def test_order_two_estimates_second_derivative_of_sine():
    tau = 1e-3
    t = np.arange(round(12.0 / tau)) * tau
    out = run(ArbitraryOrderDifferentiator(order=2, lipschitz_L=1.0), np.sin(t).tolist(), tau)
    settled = t >= 8.0  # order 2 from z = (f, 0, 0) settles in about 5.3 s (measured)
    # both derivatives to O(tau) (explicit Euler): 5e-4 and 3.5e-3 measured, 0.01 allowed
    assert np.abs(out[settled, 1] - np.cos(t[settled])).max() < 0.01
    assert np.abs(out[settled, 2] + np.sin(t[settled])).max() < 0.01


def test_order_two_is_exact_up_to_sampling_on_a_parabola():
    tau = 1e-3
    t = np.arange(round(8.0 / tau)) * tau
    f = 0.5 * t * t - t  # f'' = 1, f''' = 0 <= L for any L
    out = run(ArbitraryOrderDifferentiator(order=2, lipschitz_L=1.0), f.tolist(), tau)
    settled = t >= 5.0  # settles in 3.6 s (measured)
    # explicit Euler leaves O(tau) in the derivatives: z1 ~ the backward difference, off by
    # tau/2 * f'' = 5e-4 (measured 5e-4); z2 measured 2.3e-3; 5 tau = 5e-3 allowed
    assert np.abs(out[settled, 1] - (t[settled] - 1.0)).max() < 5 * tau
    assert np.abs(out[settled, 2] - 1.0).max() < 5 * tau


@pytest.mark.parametrize("order", [3, 4, 5])
def test_higher_orders_estimate_all_derivatives_of_sine(order):
    tau = 1e-3
    t = np.arange(round(15.0 / tau)) * tau
    out = run(ArbitraryOrderDifferentiator(order=order, lipschitz_L=1.0), np.sin(t).tolist(), tau)
    settled = t >= 8.0
    for j in range(1, order + 1):
        exact = np.sin(t[settled] + j * math.pi / 2)  # d^j sin t
        # O(tau) per derivative; measured 5e-4 (j=1) up to 1.8e-2 (j=5 of order 5)
        assert np.abs(out[settled, j] - exact).max() < 0.05


def test_first_sample_initialises_value_and_zero_derivatives_and_reset_repeats():
    diff = ArbitraryOrderDifferentiator(order=3, lipschitz_L=2.0)
    assert diff.step(0.7, 0.01) == (0.7, 0.0, 0.0, 0.0)
    second = diff.step(0.8, 0.01)
    # e = z0 - f was 0 at the first sample, so every rate was 0: nothing has moved yet
    assert second == (0.7, 0.0, 0.0, 0.0)
    assert diff.components.error == pytest.approx(-0.1)
    diff.reset()
    assert diff.step(0.8, 0.01) == (0.8, 0.0, 0.0, 0.0)


def test_standard_gains_table():
    assert STANDARD_LAMBDAS[1] == (1.5, 1.1)
    assert STANDARD_LAMBDAS[5] == (8.0, 5.0, 3.0, 2.0, 1.5, 1.1)
    first = FirstOrderDifferentiator(lipschitz_L=4.0)
    assert (first.lambda0, first.lambda1) == (1.5 * 2.0, 1.1 * 4.0)  # 1.5 L^(1/2), 1.1 L


@pytest.mark.parametrize("cls", ["first", "arbitrary"])
def test_float_and_array_paths_are_bit_identical(cls):
    def make():
        if cls == "first":
            return FirstOrderDifferentiator(lipschitz_L=1.0)
        return ArbitraryOrderDifferentiator(order=3, lipschitz_L=1.0)

    tau = 1e-3
    t = np.arange(3000) * tau
    rng = np.random.default_rng(3)
    f = np.sin(t) + 1e-3 * rng.uniform(-1.0, 1.0, t.size)
    on_floats = run(make(), f.tolist(), tau)
    on_arrays = run(make(), [np.full(3, x) for x in f.tolist()], tau)
    assert on_arrays.shape == (*on_floats.shape, 3)
    assert np.array_equal(on_arrays, np.repeat(on_floats[..., None], 3, axis=-1))


def _raises_naming(name: str, value: str):
    return pytest.raises(ValueError, match=rf"{re.escape(name)}.*{re.escape(value)}")


@pytest.mark.parametrize(
    ("make", "name", "value"),
    [
        (lambda: FirstOrderDifferentiator(lipschitz_L=0.0), "lipschitz_L", "0.0"),
        (lambda: FirstOrderDifferentiator(lipschitz_L=1.0, lambda0=-1.0), "lambda0", "-1.0"),
        (lambda: FirstOrderDifferentiator(lipschitz_L=1.0, lambda1=math.inf), "lambda1", "inf"),
        (lambda: ArbitraryOrderDifferentiator(order=6, lipschitz_L=1.0), "order", "6"),
        (lambda: ArbitraryOrderDifferentiator(order=2.5, lipschitz_L=1.0), "order", "2.5"),
        (lambda: ArbitraryOrderDifferentiator(order=2, lipschitz_L=-3.0), "lipschitz_L", "-3.0"),
        (lambda: ArbitraryOrderDifferentiator(order=2, lipschitz_L=1.0, lambdas=(2.0, 1.5)),
         "lambdas", "2"),
        (lambda: ArbitraryOrderDifferentiator(order=1, lipschitz_L=1.0, lambdas=(1.5, 0.0)),
         "lambdas[1]", "0.0"),
    ],
)
def test_bad_parameters_are_rejected_naming_parameter_and_value(make, name, value):
    with _raises_naming(name, value):
        make()


def test_non_positive_dt_is_rejected():
    for diff in (FirstOrderDifferentiator(lipschitz_L=1.0),
                 ArbitraryOrderDifferentiator(order=2, lipschitz_L=1.0)):
        with _raises_naming("dt_s", "0.0"):
            diff.step(0.0, 0.0)
