"""Hybrid 2-sliding controller, eq. (11) of Levant et al. (2000).

Already a discrete-measurement law. At each sample t_i, for t in [t_i, t_{i+1}):

    u = u1 + u2
    u2 = -lam * min(|sigma_i|, sigma0)^rho * sign(sigma_i)          (super-twisting term, eq. 6)
    du1/dt = -u(t_i)                  if |u(t_i)| > u_max
             -alpha_m sign(sigma_i)   if sigma_i * Delta sigma_i <= 0, |u(t_i)| <= u_max
             -alpha_M sign(sigma_i)   if sigma_i * Delta sigma_i >  0, |u(t_i)| <= u_max

with Delta sigma_i = sigma_i - sigma_{i-1} (the discrete twisting law, eq. 7). The
sign of Delta sigma adds the twisting convergence mechanism to super-twisting; when
noise makes that sign useless, the super-twisting mechanism still works if lam is
large enough. Time convention as in ``autopilot.laws.twisting``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, require_in_range
from autopilot.laws.super_twisting import super_twisting_term, validate_super_twisting_gains
from autopilot.laws.twisting import make_variable_step, twisting_rate, validate_twisting_gains


@dataclass(frozen=True, slots=True)
class HybridComponents:
    """Last internal terms, for telemetry; ``du1_dt`` is the rate held until the next sample."""

    sigma: Num
    dsigma: Num  # Delta sigma_i
    u1: Num
    u2: Num
    u: Num
    du1_dt: Num


class Hybrid2Sliding:
    """Hybrid 2-sliding law, eq. (11): super-twisting term u2 plus a twisting-driven u1.

    Defaults: the twisting gains of the paper's worked example (alpha_m = 2,
    alpha_M = 6) and its super-twisting term (lam = 2, rho = 1/2, sigma0 = inf).
    Optional variable measurement step as in ``DiscreteTwisting`` (eq. 7).
    """

    def __init__(self, *, alpha_m: float = 2.0, alpha_M: float = 6.0, lam: float = 2.0,
                 rho: float = 0.5, sigma0: float = math.inf, u_max: float = 1.0,
                 kappa: float | None = None, tau_m_s: float | None = None,
                 tau_M_s: float | None = None) -> None:
        self.alpha_m, self.alpha_M, self.u_max = validate_twisting_gains(alpha_m, alpha_M, u_max)
        self.lam, self.rho, self.sigma0 = validate_super_twisting_gains(lam, rho, sigma0)
        self.variable_step = make_variable_step(kappa, tau_m_s, tau_M_s)
        self.reset()

    def reset(self, u1: Num = 0.0) -> None:
        """Restart the twisting part at ``u1`` (bumpless hand-over) and forget sigma_{i-1}."""
        self._u1: Num = u1
        self._du1_dt: Num = 0.0
        self._sigma: Num = 0.0
        self._dsigma: Num = 0.0
        self._u2: Num = 0.0
        self._u: Num = u1
        self._primed = False

    def step(self, sigma: Num, dt_s: float) -> Num:
        """u(t_i) from the sample sigma(t_i) and dt_s = t_i - t_{i-1}.

        On the first sample after ``reset`` Delta sigma = 0 (selects alpha_m).
        """
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        u1 = self._u1 + dt_s * self._du1_dt  # eq. (11), du1/dt held on [t_{i-1}, t_i)
        if self._primed:
            dsigma = sigma - self._sigma
        else:
            u1 = u1 + ops.like(0.0, sigma)  # float state -> run array on the first sample
            dsigma = ops.like(0.0, sigma)
        u2 = super_twisting_term(sigma, self.lam, self.rho, self.sigma0)  # eq. (11), at sigma(t_i)
        u = u1 + u2  # eq. (11)
        self._du1_dt = twisting_rate(sigma, dsigma, u, self.alpha_m, self.alpha_M,
                                     self.u_max)  # eq. (11), twisting law (7) on u(t_i)
        self._u1, self._u2, self._u = u1, u2, u
        self._sigma, self._dsigma, self._primed = sigma, dsigma, True
        return u

    def next_step_s(self, sigma: Num) -> Num:
        """tau = min(max(kappa |sigma|^(1/2), tau_m), tau_M): when to take the next sample."""
        if self.variable_step is None:
            raise RuntimeError("variable measurement step not configured: "
                               "pass kappa, tau_m_s and tau_M_s to Hybrid2Sliding")
        return self.variable_step.next_step_s(sigma)

    @property
    def components(self) -> HybridComponents:
        return HybridComponents(sigma=self._sigma, dsigma=self._dsigma, u1=self._u1, u2=self._u2,
                                u=self._u, du1_dt=self._du1_dt)
