"""Levant's robust exact differentiator (Levant 1998, 2003), used for q and dtheta_c/dt.

First order (Levant 1998), for an input f with |f''| <= L:

    dz0/dt = v0 = -lambda0 |z0 - f|^(1/2) sign(z0 - f) + z1
    dz1/dt = -lambda1 sign(z0 - f),          lambda0 = 1.5 L^(1/2), lambda1 = 1.1 L

z1 -> f' in finite time. Under input noise of magnitude eps the derivative error is
proportional to (eps L)^(1/2); with sampling step tau and no noise it is O(L tau).

Arbitrary order n (Levant 2003, recursive form), for |f^(n+1)| <= L:

    dz_j/dt = v_j = -lambda_j L^(1/(n+1-j)) |e_j|^((n-j)/(n+1-j)) sign(e_j) + z_{j+1}
    dz_n/dt = -lambda_n L sign(e_n),         e_j = z_j - v_{j-1},  v_{-1} = f,

with z_j -> f^(j). Both are discretised by explicit Euler at the sample rate, with
the time convention of the control laws: ``step(f(t_i), dt_s = t_i - t_{i-1})`` first
moves z from t_{i-1} to t_i with the rates evaluated at t_{i-1} (state and sample
f(t_{i-1})), then returns z(t_i) and evaluates the rates for the next interval against
f(t_i). So the returned estimate belongs to t_i (z0 - f = O(tau^2) on smooth inputs)
rather than being a one-step-ahead prediction. Explicit Euler limits every derivative
estimate to O(tau) accuracy whatever the order (a Taylor-corrected discretisation
would do better). The first sample after ``reset`` initialises z0 = f and the
derivatives to 0. Floats and run arrays alike.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, require_in_range

GAIN_RANGE = (1e-9, 1e12)  # strictly positive, finite; L of a fast signal can be large

# Levant's standard gains lambda_0..lambda_n for order n (Levant 2003, 2005): 1.1, 1.5, 2,
# 3, 5, 8 read from the last equation up. lambda_0 belongs to the z0 equation.
STANDARD_LAMBDAS: dict[int, tuple[float, ...]] = {
    1: (1.5, 1.1),
    2: (2.0, 1.5, 1.1),
    3: (3.0, 2.0, 1.5, 1.1),
    4: (5.0, 3.0, 2.0, 1.5, 1.1),
    5: (8.0, 5.0, 3.0, 2.0, 1.5, 1.1),
}


def _root(x: Num, k: int, m: int) -> Num:
    """x^(k/m) for x >= 0; sqrt when k/m = 1/2 (correctly rounded, unlike pow)."""
    if 2 * k == m:
        return ops.sqrt(x)
    if k == m:
        return x
    return ops.power(x, k / m)


@dataclass(frozen=True, slots=True)
class DifferentiatorComponents:
    """Last estimates, for telemetry: z = (f_hat, df_hat, ...) and the error z0 - f."""

    f: Num
    error: Num
    z: tuple[Num, ...]


class FirstOrderDifferentiator:
    """Levant's robust exact first-order differentiator (Levant 1998, super-twisting based)."""

    def __init__(self, *, lipschitz_L: float, lambda0: float | None = None,
                 lambda1: float | None = None) -> None:
        """``lipschitz_L`` bounds |f''| (the Lipschitz constant of f'), in f units / s^2."""
        self.lipschitz_L = require_in_range("lipschitz_L", lipschitz_L, *GAIN_RANGE)
        if lambda0 is None:
            lambda0 = 1.5 * math.sqrt(self.lipschitz_L)
        if lambda1 is None:
            lambda1 = 1.1 * self.lipschitz_L
        self.lambda0 = require_in_range("lambda0", lambda0, *GAIN_RANGE)
        self.lambda1 = require_in_range("lambda1", lambda1, *GAIN_RANGE)
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample initialises z0 = f, z1 = 0."""
        self._z0: Num = 0.0
        self._z1: Num = 0.0
        self._dz0: Num = 0.0
        self._dz1: Num = 0.0
        self._f: Num = 0.0
        self._e: Num = 0.0
        self._primed = False

    def step(self, f: Num, dt_s: float) -> tuple[Num, Num]:
        """(f_hat, df_hat) at the sample ``f``; ``dt_s`` is the time since the previous one."""
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        if self._primed:
            self._z0 = self._z0 + dt_s * self._dz0
            self._z1 = self._z1 + dt_s * self._dz1
        else:
            self._z0, self._z1, self._primed = f + ops.like(0.0, f), ops.like(0.0, f), True
        e = self._z0 - f
        s = ops.sign(e)
        self._dz0 = -self.lambda0 * ops.sqrt(abs(e)) * s + self._z1  # dz0/dt (Levant 1998)
        self._dz1 = -self.lambda1 * s  # dz1/dt (Levant 1998)
        self._f, self._e = f, e
        return self._z0, self._z1

    @property
    def components(self) -> DifferentiatorComponents:
        return DifferentiatorComponents(f=self._f, error=self._e, z=(self._z0, self._z1))


class ArbitraryOrderDifferentiator:
    """Levant's arbitrary-order robust exact differentiator (Levant 2003, recursive form).

    ``order`` n in 1..5 estimates f', ..., f^(n) for |f^(n+1)| <= ``lipschitz_L``.
    ``lambdas`` (lambda_0..lambda_n, unscaled) default to ``STANDARD_LAMBDAS[order]``;
    lambda_j is scaled by L^(1/(n+1-j)).

    In floating point z_j - v_{j-1} is evaluated as the negated correction term of
    equation j-1 (v_{j-1} minus z_j), which it equals in real arithmetic; this avoids
    cancellation and makes order 1 reproduce ``FirstOrderDifferentiator`` bit for bit.
    """

    def __init__(self, *, order: int, lipschitz_L: float,
                 lambdas: Sequence[float] | None = None) -> None:
        self.order = int(require_in_range("order", order, 1, 5))
        if self.order != order:
            raise ValueError(f"order must be an integer in [1, 5], got {order!r}")
        self.lipschitz_L = require_in_range("lipschitz_L", lipschitz_L, *GAIN_RANGE)
        n = self.order
        if lambdas is None:
            lambdas = STANDARD_LAMBDAS[n]
        if len(lambdas) != n + 1:
            raise ValueError(f"lambdas must have order + 1 = {n + 1} entries, got {len(lambdas)}")
        self.lambdas = tuple(require_in_range(f"lambdas[{j}]", lam, *GAIN_RANGE)
                             for j, lam in enumerate(lambdas))
        # k_j = lambda_j L^(1/(n+1-j)); exponent of |e_j| is (n-j)/(n+1-j)
        self._gains = tuple(lam * _root(self.lipschitz_L, 1, n + 1 - j)
                            for j, lam in enumerate(self.lambdas))
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample initialises z0 = f and the derivatives to 0."""
        self._z: list[Num] = [0.0] * (self.order + 1)
        self._dz: list[Num] = [0.0] * (self.order + 1)
        self._f: Num = 0.0
        self._e: Num = 0.0
        self._primed = False

    def step(self, f: Num, dt_s: float) -> tuple[Num, ...]:
        """(f_hat, df_hat, ..., d^n f_hat) at the sample ``f``; ``dt_s`` since the previous one."""
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        n = self.order
        if self._primed:
            z = [zj + dt_s * dzj for zj, dzj in zip(self._z, self._dz, strict=True)]
        else:
            z = [f + ops.like(0.0, f)] + [ops.like(0.0, f) for _ in range(n)]
            self._primed = True
        e = z[0] - f  # e_0 = z_0 - v_{-1}
        self._f, self._e = f, e
        dz = []
        for j in range(n):
            c = -self._gains[j] * _root(abs(e), n - j, n + 1 - j) * ops.sign(e)  # Levant (2003)
            dz.append(c + z[j + 1])  # dz_j/dt = v_j (Levant 2003)
            e = -c  # e_{j+1} = z_{j+1} - v_j
        dz.append(-self._gains[n] * ops.sign(e))  # dz_n/dt (Levant 2003)
        self._z, self._dz = z, dz
        return tuple(z)

    @property
    def components(self) -> DifferentiatorComponents:
        return DifferentiatorComponents(f=self._f, error=self._e, z=tuple(self._z))
