"""Twisting 2-sliding controllers, eqs. (5) and (7) of Levant et al. (2000).

Both laws drive u through its derivative. Inside the admissible range |u| <= u_max

    du/dt = -alpha_m * sign(sigma)   if sigma * dsigma/dt <= 0
            -alpha_M * sign(sigma)   if sigma * dsigma/dt >  0,     alpha_M > alpha_m > 0,

and outside it du/dt = -u pulls u back. ``Twisting`` (eq. 5) is given dsigma/dt;
``DiscreteTwisting`` (eq. 7) sees only sigma samples and uses the sign of the first
difference instead, with du/dt held constant between samples.

Time convention (shared by every law in this package): ``step`` is called at sample
t_i with that sample and ``dt_s = t_i - t_{i-1}``. It first integrates the rate chosen
at t_{i-1} over dt_s (forward Euler, exact for the piecewise-constant rate of eq. 7),
then returns u(t_i) and chooses the rate for the next interval
(``components.du_dt``; a caller that can ramp applies u(t_i) + du_dt * (t - t_i)).
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, GAIN_RANGE, require_in_range


def twisting_rate(sigma: Num, dsigma: Num, u: Num, alpha_m: float, alpha_M: float,
                  u_max: float) -> Num:
    """du/dt of the twisting law; ``dsigma`` may be dsigma/dt (eq. 5) or Delta sigma_i (eq. 7)."""
    s = ops.sign(sigma)
    # sign(sigma)*sign(dsigma) instead of sigma*dsigma: a product of two tiny numbers
    # underflows to 0 and would pick the wrong branch.
    alpha = ops.where(s * ops.sign(dsigma) > 0.0, alpha_M, alpha_m)  # eqs. (5), (7)
    return ops.where(abs(u) > u_max, -u, -alpha * s)  # eqs. (5), (7)


def validate_twisting_gains(alpha_m: float, alpha_M: float, u_max: float) -> tuple[float, ...]:
    """Checked (alpha_m, alpha_M, u_max); alpha_M must exceed alpha_m (design principle 4)."""
    alpha_m = require_in_range("alpha_m", alpha_m, *GAIN_RANGE)
    alpha_M = require_in_range("alpha_M", alpha_M, *GAIN_RANGE)
    if not alpha_M > alpha_m:
        raise ValueError(f"alpha_M must be > alpha_m = {alpha_m:g}, got {alpha_M!r}")
    return alpha_m, alpha_M, require_in_range("u_max", u_max, *GAIN_RANGE)


@dataclass(frozen=True, slots=True)
class VariableStep:
    """Measurement-step feedback of section II: tau = min(max(kappa |sigma|^(1/2), tau_m), tau_M).

    With measurement noise of magnitude eps, a fixed small step makes sign(Delta sigma)
    pure noise; tying the step to |sigma|^(1/2) keeps Delta sigma large compared with
    the noise while sigma is large, and tau_m = O(eps^(1/2)) gives sigma = O(eps),
    dsigma/dt = O(eps^(1/2)). Without noise the accuracy is sigma = O(tau_m^2).
    """

    kappa: float  # [s per sqrt(unit of sigma)]
    tau_m_s: float
    tau_M_s: float

    def __post_init__(self) -> None:
        checked = {
            "kappa": require_in_range("kappa", self.kappa, *GAIN_RANGE, "s/sqrt(sigma unit)"),
            "tau_m_s": require_in_range("tau_m_s", self.tau_m_s, *DT_RANGE_S, "s"),
        }
        checked["tau_M_s"] = require_in_range("tau_M_s", self.tau_M_s, checked["tau_m_s"],
                                              DT_RANGE_S[1], "s")
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    def next_step_s(self, sigma: Num) -> Num:
        """The measurement step to wait after the sample ``sigma`` (elementwise on arrays)."""
        return ops.minimum(ops.maximum(self.kappa * ops.sqrt(abs(sigma)), self.tau_m_s),
                           self.tau_M_s)


def make_variable_step(kappa: float | None, tau_m_s: float | None,
                       tau_M_s: float | None) -> VariableStep | None:
    """A VariableStep if all three are given, None if none is; anything else is an error."""
    given = [v is not None for v in (kappa, tau_m_s, tau_M_s)]
    if not any(given):
        return None
    if not all(given):
        raise ValueError("kappa, tau_m_s and tau_M_s must be given together, got "
                         f"kappa={kappa!r}, tau_m_s={tau_m_s!r}, tau_M_s={tau_M_s!r}")
    return VariableStep(kappa, tau_m_s, tau_M_s)


@dataclass(frozen=True, slots=True)
class TwistingComponents:
    """Last internal terms, for telemetry.

    ``dsigma`` is dsigma/dt (eq. 5) or Delta sigma_i (eq. 7); ``du_dt`` is the rate
    held until the next sample.
    """

    sigma: Num
    dsigma: Num
    u: Num
    du_dt: Num


class _TwistingBase:
    def __init__(self, alpha_m: float, alpha_M: float, u_max: float) -> None:
        self.alpha_m, self.alpha_M, self.u_max = validate_twisting_gains(alpha_m, alpha_M, u_max)
        self.reset()

    def reset(self, u: Num = 0.0) -> None:
        """Restart from control ``u`` (bumpless hand-over: pass the control currently applied)."""
        self._u: Num = u
        self._du_dt: Num = 0.0
        self._sigma: Num = 0.0
        self._dsigma: Num = 0.0
        self._primed = False

    def _advance(self, sigma: Num, dt_s: float) -> Num:
        """u(t_i): the previous rate integrated over dt_s, shaped like ``sigma``."""
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        u = self._u + dt_s * self._du_dt
        if not self._primed:
            u = u + ops.like(0.0, sigma)  # float state -> run array on the first sample
        return u

    def _decide(self, sigma: Num, dsigma: Num, u: Num) -> Num:
        self._du_dt = twisting_rate(sigma, dsigma, u, self.alpha_m, self.alpha_M, self.u_max)
        self._u, self._sigma, self._dsigma, self._primed = u, sigma, dsigma, True
        return u

    @property
    def components(self) -> TwistingComponents:
        return TwistingComponents(sigma=self._sigma, dsigma=self._dsigma, u=self._u,
                                  du_dt=self._du_dt)


class Twisting(_TwistingBase):
    """Continuous twisting law, eq. (5): needs sigma and dsigma/dt at each step.

    Defaults are the paper's worked example (dsigma/dt = a(t) + 2u, |a|, |da/dt| <= 1).
    """

    def __init__(self, *, alpha_m: float = 2.0, alpha_M: float = 6.0, u_max: float = 1.0) -> None:
        super().__init__(alpha_m, alpha_M, u_max)

    def step(self, sigma: Num, dsigma: Num, dt_s: float) -> Num:
        """u(t_i) from sigma(t_i), dsigma/dt(t_i) and dt_s = t_i - t_{i-1}."""
        u = self._advance(sigma, dt_s)
        return self._decide(sigma, dsigma, u)


class DiscreteTwisting(_TwistingBase):
    """Twisting on sigma samples only, eq. (7): dsigma/dt -> sigma_i - sigma_{i-1}.

    On the first sample after ``reset`` there is no difference yet; Delta sigma = 0
    selects alpha_m. Accuracy with fixed step tau: sigma = O(tau^2), dsigma/dt = O(tau).

    Optional variable measurement step (give ``kappa``, ``tau_m_s``, ``tau_M_s``
    together): after each ``step`` call ``next_step_s(sigma)`` and take the next
    sample that much later (see ``VariableStep``).
    """

    def __init__(self, *, alpha_m: float = 2.0, alpha_M: float = 6.0, u_max: float = 1.0,
                 kappa: float | None = None, tau_m_s: float | None = None,
                 tau_M_s: float | None = None) -> None:
        self.variable_step = make_variable_step(kappa, tau_m_s, tau_M_s)
        super().__init__(alpha_m, alpha_M, u_max)

    def step(self, sigma: Num, dt_s: float) -> Num:
        """u(t_i) from the sample sigma(t_i) and dt_s = t_i - t_{i-1}."""
        u = self._advance(sigma, dt_s)
        dsigma = sigma - self._sigma if self._primed else ops.like(0.0, sigma)
        return self._decide(sigma, dsigma, u)  # eq. (7)

    def next_step_s(self, sigma: Num) -> Num:
        """tau = min(max(kappa |sigma|^(1/2), tau_m), tau_M): when to take the next sample."""
        if self.variable_step is None:
            raise RuntimeError("variable measurement step not configured: "
                               "pass kappa, tau_m_s and tau_M_s to DiscreteTwisting")
        return self.variable_step.next_step_s(sigma)

