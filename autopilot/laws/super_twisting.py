"""Super-twisting 2-sliding controller, eq. (6) of Levant et al. (2000).

    u = u1 + u2
    du1/dt = -u                    if |u| > u_max
             -alpha * sign(sigma)  if |u| <= u_max
    u2 = -lam * min(|sigma|, sigma0)^rho * sign(sigma),   0 < rho <= 1/2

Needs no information about dsigma/dt. With rho = 1/2 and measurement step tau it
keeps sigma = O(tau^2); under measurement noise of magnitude eps, sup|sigma| ~ eps
and sup|dsigma/dt| ~ eps^(1/2). The time convention is the one described in
``autopilot.laws.twisting``: ``dt_s`` is the time since the previous sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, GAIN_RANGE, require_in_range

RHO_RANGE = (1e-9, 0.5)  # 0 < rho <= 1/2 (paper, below eq. 6)


def validate_super_twisting_gains(lam: float, rho: float, sigma0: float) -> tuple[float, ...]:
    """Checked (lam, rho, sigma0); sigma0 = inf (no cap on |sigma|) is allowed."""
    lam = require_in_range("lam", lam, *GAIN_RANGE)
    rho = require_in_range("rho", rho, *RHO_RANGE)
    if sigma0 != math.inf:
        sigma0 = require_in_range("sigma0", sigma0, *GAIN_RANGE)
    return lam, rho, sigma0


def super_twisting_term(sigma: Num, lam: float, rho: float, sigma0: float) -> Num:
    """u2 = -lam * min(|sigma|, sigma0)^rho * sign(sigma), the memoryless part of eq. (6)."""
    s_abs = ops.minimum(abs(sigma), sigma0)  # eq. (6): |sigma0|^rho once |sigma| > sigma0
    # sqrt is correctly rounded, pow(x, 0.5) need not be: rho = 1/2 is the usual case.
    root = ops.sqrt(s_abs) if rho == 0.5 else ops.power(s_abs, rho)
    return -lam * root * ops.sign(sigma)  # eq. (6)


@dataclass(frozen=True, slots=True)
class SuperTwistingComponents:
    """Last internal terms, for telemetry; ``du1_dt`` is the rate held until the next sample."""

    sigma: Num
    u1: Num
    u2: Num
    u: Num
    du1_dt: Num


class SuperTwisting:
    """Super-twisting law, eq. (6).

    Defaults are the paper's simplified form for the worked example
    dsigma/dt = a(t) + 2u: u = -2 |sigma|^(1/2) sign(sigma) + u1, du1/dt = -3 sign(sigma).
    """

    def __init__(self, *, lam: float = 2.0, alpha: float = 3.0, rho: float = 0.5,
                 sigma0: float = math.inf, u_max: float = 1.0) -> None:
        self.lam, self.rho, self.sigma0 = validate_super_twisting_gains(lam, rho, sigma0)
        self.alpha = require_in_range("alpha", alpha, *GAIN_RANGE)
        self.u_max = require_in_range("u_max", u_max, *GAIN_RANGE)
        self.reset()

    def reset(self, u1: Num = 0.0) -> None:
        """Restart the integral part at ``u1`` (bumpless hand-over)."""
        self._u1: Num = u1
        self._du1_dt: Num = 0.0
        self._sigma: Num = 0.0
        self._u2: Num = 0.0
        self._u: Num = u1
        self._primed = False

    def step(self, sigma: Num, dt_s: float) -> Num:
        """u(t_i) from the sample sigma(t_i) and dt_s = t_i - t_{i-1}."""
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        u1 = self._u1 + dt_s * self._du1_dt  # eq. (6), du1/dt held since t_{i-1}
        if not self._primed:
            u1 = u1 + ops.like(0.0, sigma)  # float state -> run array on the first sample
        u2 = super_twisting_term(sigma, self.lam, self.rho, self.sigma0)
        u = u1 + u2  # eq. (6)
        self._du1_dt = ops.where(abs(u) > self.u_max, -u, -self.alpha * ops.sign(sigma))  # eq. (6)
        self._u1, self._u2, self._u, self._sigma, self._primed = u1, u2, u, sigma, True
        return u

    @property
    def components(self) -> SuperTwistingComponents:
        return SuperTwistingComponents(sigma=self._sigma, u1=self._u1, u2=self._u2, u=self._u,
                                       du1_dt=self._du1_dt)
