"""Levant's robust exact differentiator of arbitrary order, discretised without lag.

``RobustDifferentiator`` estimates f and its first n derivatives from samples of f, implicit (the
default, no numerical chattering) or explicit; floats and run arrays give identical bits.
Details: docs/primary_problem.md, section "Module notes: autopilot/loop/differentiator.py".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, GAIN_RANGE, require_in_range

L_RANGE = (1e-9, 1e12)
"""Any strictly positive, finite L [f units / s^(n+1)]; L of a fast signal can be large."""
MAX_ORDER = 4
METHODS = ("implicit", "explicit")
NEWTON_MAX = 40
"""Newton iterations at most for the implicit step's root; it stops when r stops decreasing."""

# kappa_0..kappa_n of the non-recursive form for order n (Levant 2003, 2018): the recursive
# form's 1.5, 2, 3, 5 with 1.1 on the last equation, multiplied out.
STANDARD_KAPPAS: dict[int, tuple[float, ...]] = {
    1: (1.5, 1.1),
    2: (2.0, 2.12, 1.1),
    3: (3.0, 4.16, 3.06, 1.1),
    4: (5.0, 10.03, 9.30, 4.57, 1.1),
}


def _root(x: Num, m: int) -> Num:
    """x^(1/m) for x >= 0: x itself, a correctly rounded sqrt, or libm's pow (the same bits on
    floats and run arrays)."""
    if m == 1:
        return x
    if m == 2:
        return ops.sqrt(x)
    return ops.power(x, 1.0 / m)


def _gain_powers(L: Num, kappas: tuple[float, ...]) -> tuple[Num, ...]:
    """k_j = kappa_j L^((j+1)/(n+1)) as kappa_j s^(j+1), s = L^(1/(n+1)): one root per L."""
    s = _root(L, len(kappas))
    out, sp = [], 1.0
    for kj in kappas:
        sp = sp * s
        out.append(kj * sp)
    return tuple(out)


def _backward_difference_map(n: int) -> tuple[tuple[float, ...], ...]:
    """Rows j of the map from backward differences to derivatives, for polynomials of degree n.

    In its sliding regime (e = 0 at every sample) the implicit scheme's z_m is the m-th
    backward difference of f over tau^m, which lags: (f_i - f_{i-1})/tau = f'(t_i) - tau/2 f''.
    From tau D = -ln(1 - nabla) = nabla + nabla^2/2 + nabla^3/3 + ...,
    tau^j f^(j)(t_i) = sum_m C[j][m] nabla^m f_i with C[j] the series of (-ln(1 - x))^j; the
    estimate of f^(j) is then sum_{m >= j} C[j][m] tau^(m-j) z_m, exact for degree n.
    """
    log_series = [0.0] + [1.0 / m for m in range(1, n + 1)]
    rows, power = [], [1.0] + [0.0] * n  # (-ln(1 - x))^0
    for _ in range(n + 1):
        rows.append(tuple(power))
        power = [sum(power[i] * log_series[m - i] for i in range(m + 1)) for m in range(n + 1)]
    return tuple(rows)


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class DifferentiatorState:
    """The last step, for telemetry: the sample f, the error e = z_0 - f and z = (f_hat, df_hat, ...)."""

    f: Num
    e: Num
    z: tuple[Num, ...]


class RobustDifferentiator:
    """Levant's arbitrary-order robust exact differentiator, implicit or explicit, lag-free."""

    def __init__(self, *, order: int, method: str = "implicit",
                 kappas: Sequence[float] | None = None) -> None:
        """``order`` n in 1..4: estimates f', ..., f^(n) for |f^(n+1)| <= L."""
        if order != int(require_in_range("order", order, 1, MAX_ORDER)):
            raise ValueError(f"order must be an integer in [1, {MAX_ORDER}], got {order!r}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
        n = self.order = int(order)
        self.method = method
        kappas = STANDARD_KAPPAS[n] if kappas is None else tuple(kappas)
        if len(kappas) != n + 1:
            raise ValueError(f"kappas must have order + 1 = {n + 1} entries, got {len(kappas)}")
        self.kappas = tuple(require_in_range(f"kappas[{j}]", k, *GAIN_RANGE)
                            for j, k in enumerate(kappas))
        # transition coefficients c_m of the chain, z_j <- sum_m c_m tau^m z_{j+m}: Taylor 1/m!
        # (explicit), backward Euler's (I - tau A)^-1 = sum_m tau^m A^m (implicit)
        self._coef = tuple(1.0 / math.factorial(m) if method == "explicit" else 1.0
                           for m in range(n + 1))
        self._out = _backward_difference_map(n) if method == "implicit" else None
        self._tau_tables: dict[float, tuple] = {}
        # the flown cases, written out: the pitch (order 2) and command (order 1) differentiators
        self._unrolled = {1: self._step_float_implicit1, 2: self._step_float_implicit2}.get(n) \
            if method == "implicit" else None
        self._gain_cache: tuple | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the state; the next sample sets z_0 = f and the derivatives to 0."""
        self._z: tuple[Num, ...] = ()
        self._last: tuple | None = None

    @property
    def state(self) -> DifferentiatorState | None:
        """The last step (None before the first sample)."""
        return None if self._last is None else DifferentiatorState(*self._last)

    def _tables(self, tau: float) -> tuple:
        """Per step tau: the transition rows, the output rows and tau^(j+1) c_j (cached; frames from
        millisecond stamps alternate between a few steps, 15 and 16 ms at 64 Hz)."""
        cached = self._tau_tables.get(tau)
        if cached is not None:
            return cached
        if len(self._tau_tables) >= 16:
            self._tau_tables.clear()
        n = self.order
        powers = [math.pow(tau, m) for m in range(n + 2)]
        pred = tuple(tuple((m, powers[m - j] * self._coef[m - j]) for m in range(j + 1, n + 1))
                     for j in range(n + 1))
        out = None if self._out is None else tuple(  # only the non-zero terms of the map
            tuple((m, self._out[j][m] * powers[m - j]) for m in range(j + 1, n + 1) if self._out[j][m] != 0.0)
            for j in range(n + 1))
        alpha_tau = tuple(powers[j + 1] * self._coef[j] for j in range(n + 1))
        cached = self._tau_tables[tau] = (pred, out, alpha_tau)
        return cached

    def _gains(self, L: Num) -> tuple[Num, ...]:
        """k_j = kappa_j L^((j+1)/(n+1)), checked, and cached for one float L."""
        if not ops.is_array(L):
            cache = self._gain_cache
            if type(L) is float and cache is not None and cache[0] == L:
                return cache[1]
            if type(L) is not float or not L_RANGE[0] <= L <= L_RANGE[1]:
                L = require_in_range("lipschitz_L", L, *L_RANGE)
            k = _gain_powers(L, self.kappas)
            self._gain_cache = (L, k)
            return k
        for bound in (float(L.min()), float(L.max())):
            require_in_range("lipschitz_L", bound, *L_RANGE)
        return _gain_powers(L, self.kappas)

    @staticmethod
    def _apply(rows: tuple, z: Sequence[Num]) -> tuple[Num, ...]:
        """z_j + sum over the row's (m, coefficient) of coefficient * z_m, for every j."""
        out = []
        for j, row in enumerate(rows):
            v = z[j]
            for m, c in row:
                v = v + c * z[m]
            out.append(v)
        return tuple(out)

    def step(self, f: Num, dt_s: float, lipschitz_L: Num) -> tuple[Num, ...]:
        """(f_hat, df_hat, ..., d^n f_hat) at the instant of the sample ``f``.

        ``dt_s`` is the time since the previous sample, ``lipschitz_L`` bounds |f^(n+1)| in
        f units / s^(n+1).
        """
        if type(f) is float and type(lipschitz_L) is float and type(dt_s) is float and self._z \
                and type(self._z[0]) is float:
            if self._unrolled is not None:
                return self._unrolled(f, dt_s, lipschitz_L)
            return self._step_float(f, dt_s, lipschitz_L)
        tau = require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        n = self.order
        if not self._z:
            zero = ops.shaped_like(0.0, f)
            self._z = (f + zero,) + (zero,) * n
            self._last = (f, zero, self._z)
            return self._z
        pred_rows, out_rows, alpha_tau = self._tables(tau)
        k = self._gains(lipschitz_L)
        alpha = tuple([at * kj for at, kj in zip(alpha_tau, k, strict=True)])
        c, e = self._corrections(f, pred_rows[0], k, alpha)
        z = self._apply(pred_rows, [zj + tau * cj for zj, cj in zip(self._z, c, strict=True)])
        self._z = z
        if out_rows is not None:
            z = self._apply(out_rows, z)
        self._last = (f, e, z)
        return z

    def _corrections(self, f: Num, row0: tuple, k: tuple, alpha: tuple) -> tuple[list, Num]:
        """c_j = -k_j psi_j(e) and e, for floats or run arrays (through ``ops``)."""
        n, z = self.order, self._z
        a = z[0]
        for m, cm in row0:
            a = a + cm * z[m]
        a = a - f  # prediction error
        sg = ops.sign(a)
        if self.method == "explicit":
            mag = abs(a)
            return [-k[j] * ops.power(mag, (n - j) / (n + 1)) * sg for j in range(n)] + [-k[n] * sg], a
        b = ops.maximum(abs(a) - alpha[n], 0.0)
        r = _root(b, n + 1)  # each term alone bounds the root from above
        for j in range(n):
            r = ops.minimum(r, _root(b / alpha[j], n - j))
        for _ in range(NEWTON_MAX):  # Horner on r^(n+1) + sum_{j<n} alpha_j r^(n-j) - b
            p, dp = r - r, r - r
            for cj in (1.0, *alpha[:n]):
                dp = dp * r + p
                p = p * r + cj
            p, dp = p * r - b, dp * r + p
            nxt = r - ops.where(dp > 0.0, p / ops.where(dp > 0.0, dp, 1.0), 0.0 * r)
            better = nxt < r
            if not np.any(better):  # no element moves any more: further steps would not move it either
                break
            r = ops.where(better, nxt, r)
        top = ops.where(b > 0.0, sg, a / alpha[n])  # Sign(e): its set value inside the band
        c, rp = [], 1.0
        for j in range(n - 1, -1, -1):  # psi_j(e) = sign(e) r^(n-j)
            rp = rp * r
            c.append(-k[j] * rp * sg)
        return c[::-1] + [-k[n] * top], sg * rp * r

    def _step_float_implicit1(self, f: float, tau: float, L: float) -> tuple[float, float]:
        """``_step_float`` written out for order 1, implicit (see ``_step_float_implicit2``)."""
        if not DT_RANGE_S[0] <= tau <= DT_RANGE_S[1]:
            require_in_range("dt_s", tau, *DT_RANGE_S, "s")
        tables = self._tau_tables.get(tau) or self._tables(tau)
        (((_, c01),), _), _, (at0, at1) = tables
        cache = self._gain_cache
        k0, k1 = cache[1] if cache is not None and cache[0] == L else self._gains(L)
        z0, z1 = self._z
        a = (z0 + c01 * z1) - f
        sg = float(a > 0.0) - float(a < 0.0)
        al0, al1 = at0 * k0, at1 * k1
        b = abs(a) - al1
        if b > 0.0:
            r = math.sqrt(b)
            x = b / al0
            r = r if r <= x else x
            for _ in range(NEWTON_MAX):
                q1 = r + al0
                p = q1 * r - b
                dp = r + q1
                nxt = r - (p / dp if dp > 0.0 else 0.0)
                if not nxt < r:
                    break
                r = nxt
            top = sg
        else:
            r, top = 0.0, a / al1
        c0 = -k0 * r * sg
        e = sg * r * r
        y0, y1 = z0 + tau * c0, z1 + tau * (-k1 * top)
        out = self._z = ((y0 + c01 * y1), y1)
        self._last = (f, e, out)
        return out

    def _step_float_implicit2(self, f: float, tau: float, L: float) -> tuple[float, float, float]:
        """``_step_float`` unrolled for the flown case, order 2 and implicit: every operation as the
        general paths do it, in the same order (the same bits, tested), without their loops.
        The flight computer steps it every frame (docs/benchmarks.md)."""
        if not DT_RANGE_S[0] <= tau <= DT_RANGE_S[1]:
            require_in_range("dt_s", tau, *DT_RANGE_S, "s")
        tables = self._tau_tables.get(tau) or self._tables(tau)
        (((_, c01), (_, c02)), ((_, c12),), _), (_, ((_, o12),), _), (at0, at1, at2) = tables
        cache = self._gain_cache
        k0, k1, k2 = cache[1] if cache is not None and cache[0] == L else self._gains(L)
        z0, z1, z2 = self._z
        a = ((z0 + c01 * z1) + c02 * z2) - f
        sg = float(a > 0.0) - float(a < 0.0)
        al0, al1, al2 = at0 * k0, at1 * k1, at2 * k2
        b = abs(a) - al2
        if b > 0.0:
            r = math.pow(b, 1.0 / 3)
            x = math.sqrt(b / al0)
            r = r if r <= x else x
            x = b / al1
            r = r if r <= x else x
            for _ in range(NEWTON_MAX):  # the Horner evaluation of the general path, written out
                q1 = r + al0
                p = (q1 * r + al1) * r - b
                dp = (r + q1) * r + (q1 * r + al1)
                nxt = r - (p / dp if dp > 0.0 else 0.0)
                if not nxt < r:
                    break
                r = nxt
            top = sg
        else:
            r, top = 0.0, a / al2
        rr = r * r
        c1, c0 = -k1 * r * sg, -k0 * rr * sg
        e = sg * rr * r
        y0, y1, y2 = z0 + tau * c0, z1 + tau * c1, z2 + tau * (-k2 * top)
        n0, n1 = (y0 + c01 * y1) + c02 * y2, y1 + c12 * y2
        self._z = (n0, n1, y2)
        out = (n0, n1 + o12 * y2, y2)
        self._last = (f, e, out)
        return out

    def _step_float(self, f: float, tau: float, L: float) -> tuple[float, ...]:
        """``step`` for one vehicle: the same IEEE operations in the same order as the run-array
        path (so the same bits, tested) without the ops dispatch; Newton stops once r stops
        decreasing. The flight computer's path (docs/benchmarks.md has its cost)."""
        if not DT_RANGE_S[0] <= tau <= DT_RANGE_S[1]:
            require_in_range("dt_s", tau, *DT_RANGE_S, "s")
        tables = self._tau_tables.get(tau)
        pred_rows, out_rows, alpha_tau = tables if tables is not None else self._tables(tau)
        cache = self._gain_cache
        k = cache[1] if cache is not None and cache[0] == L else self._gains(L)
        n, z = self.order, self._z
        a = z[0]
        for m, cm in pred_rows[0]:
            a = a + cm * z[m]
        a = a - f  # prediction error
        sg = float(a > 0.0) - float(a < 0.0)
        if self.method == "explicit":
            mag = abs(a)
            c = [-k[j] * math.pow(mag, (n - j) / (n + 1)) * sg for j in range(n)] + [-k[n] * sg]
            e = a
        else:
            alpha = [at * kj for at, kj in zip(alpha_tau, k, strict=True)]
            b = abs(a) - alpha[n]
            if b > 0.0:
                r = _root(b, n + 1)
                for j in range(n):
                    x = _root(b / alpha[j], n - j)
                    r = r if r <= x else x
                for _ in range(NEWTON_MAX):
                    p, dp = 0.0, 0.0
                    for cj in (1.0, *alpha[:n]):
                        dp = dp * r + p
                        p = p * r + cj
                    p, dp = p * r - b, dp * r + p
                    nxt = r - (p / dp if dp > 0.0 else 0.0)
                    if not nxt < r:
                        break
                    r = nxt
                top = sg
            else:
                r, top = 0.0, a / alpha[n]
            c, rp = [0.0] * (n + 1), 1.0
            for j in range(n - 1, -1, -1):
                rp = rp * r
                c[j] = -k[j] * rp * sg
            c[n] = -k[n] * top
            e = sg * rp * r
        corrected = [zj + tau * cj for zj, cj in zip(z, c, strict=True)]
        new = []
        for j, row in enumerate(pred_rows):
            v = corrected[j]
            for m, cm in row:
                v = v + cm * corrected[m]
            new.append(v)
        self._z = out = tuple(new)
        if out_rows is not None:
            est = []
            for j, row in enumerate(out_rows):
                v = out[j]
                for m, cm in row:
                    v = v + cm * out[m]
                est.append(v)
            out = tuple(est)
        self._last = (f, e, out)
        return out
