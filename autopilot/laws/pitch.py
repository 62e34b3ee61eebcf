"""The flown pitch laws of Levant et al. (2000), eqs. (12)-(18), and their relatives:
``Hybrid`` (the controller that flew), ``SuperTwisting``, ``Twisting`` and ``Relay``, one
``step`` sharing the sliding variable (12) and the scheduled gains K1, K2.
Details: docs/equations.md, section "Module notes: autopilot/laws/pitch.py".
"""

from __future__ import annotations

from typing import ClassVar

from autopilot.core import ops
from autopilot.core.validation import require_in_range
from autopilot.laws.base import ControlInputs, ControlStatus, PitchLaw
from autopilot.params import ParamTable

TERMS = ("sigma", "u_func", "u_dyn")
"""What every sliding law reports by name (``ControlStatus.terms``): eq. (13) is u = u_func + u_dyn."""


class SlidingLaw(PitchLaw):
    """One ``step`` for the four sliding laws: the sliding variable (12), then the terms of
    (2), (13)-(15) the subclass keeps, named by its class constants (a law is its data)."""

    region_group = "hybrid"

    RELAY: ClassVar[bool] = False
    """Eq. (2) instead of (13)-(15): u = -K1 PTCH_RELAY_GAIN sign(sigma), no u_dyn."""
    U_FUNC: ClassVar[bool] = True
    """u_func (14) at all; without it u = u_dyn alone."""
    MU: ClassVar[bool] = True
    """The rate-error term mu (q - dtheta_c) of (14)."""
    R2: ClassVar[bool] = True
    """The twisting term -r2 sign(Dsigma) of (15), (18)."""

    def __init__(self, params: ParamTable | None = None) -> None:
        self._version = -1
        # Read every step: Python 3.11 reads an instance attribute faster than a class one.
        self._relay_law, self._u_func_on, self._r2_on = self.RELAY, self.U_FUNC, self.R2
        super().__init__(params)

    def reset(self) -> None:
        """Forget u_dyn and sigma_{i-1} (bumpless start: u_dyn = 0 at engagement)."""
        self._u_dyn = 0.0
        self._sigma_prev = None
        self.status = None

    def _refresh(self) -> None:
        p = self.params
        self._version = p.version
        self._Lam = p["PTCH_LAMBDA"]
        self._lam = p["PTCH_ST_LAMBDA"]
        self._mu = p["PTCH_MU"] if self.MU else 0.0
        self._r1 = (p["PTCH_R1_B0"], p["PTCH_R1_B1"], p["PTCH_R1_B2"], p["PTCH_R1_GAMMA"])
        self._r2 = (p["PTCH_R2_B0"], p["PTCH_R2_B1"], p["PTCH_R2_B2"], p["PTCH_R2_GAMMA"])
        self._U_M = p["PTCH_U_MAX"]
        self._relay = p["PTCH_RELAY_GAIN"]
        self._k1_scale = p["PTCH_K1_SCALE"]
        self._k2_scale = p["PTCH_K2_SCALE"]

    def step(self, inputs: ControlInputs, dt_s: float):
        """Command u(t_i) [rad] for the sample at t_i; advances u_dyn to t_{i+1} = t_i + dt_s."""
        if self._version != self.params.version:
            self._refresh()
        if not (type(dt_s) is float and 1e-6 <= dt_s <= 1.0):  # the full check only when this fails
            require_in_range("dt_s", dt_s, 1e-6, 1.0, "s")
        gains = inputs.gains
        K1 = gains.K1 * self._k1_scale
        K2 = gains.K2 * self._k2_scale
        rate_error = inputs.q_rad_s - inputs.dtheta_c_rad_s
        sigma = self._Lam * (inputs.theta_rad - inputs.theta_c_rad) + rate_error  # (12)
        prev = self._sigma_prev
        dsigma = sigma - prev if prev is not None else sigma - sigma  # Dsigma_i
        self._sigma_prev = sigma
        s_abs = abs(sigma)
        s_sign = ops.sign(sigma)

        if self._relay_law:
            u = -K1 * self._relay * s_sign  # (2)
            zero = 0.0 * u
            self.status = ControlStatus(u, zero, sigma, dsigma, TERMS, (sigma, u, zero))
            return u

        if self._u_func_on:
            continuous = ops.minimum(1.0, self._lam * (ops.sqrt(s_abs) + s_abs)) * s_sign
            u_func = -K1 * (self._mu * rate_error + continuous)  # (14)
        else:
            u_func = 0.0 * sigma
        u_dyn = self._u_dyn
        u = u_func + u_dyn  # (13)

        b0, b1, b2, g = self._r1
        r1 = b0 + ops.minimum(b1, ops.maximum(b2, g * s_abs))  # (15), (17)
        if self._r2_on:
            b0, b1, b2, g = self._r2
            r2 = b0 + ops.minimum(b1, ops.maximum(b2, g * s_abs))  # (15), (18)
            twist = -r1 * s_sign - r2 * ops.sign(dsigma)
        else:
            twist = -r1 * s_sign
        du_dyn = K2 * ops.where(abs(u) > self._U_M, -u, twist)  # (15)
        self._u_dyn = u_dyn + dt_s * du_dyn
        self.status = ControlStatus(u, du_dyn, sigma, dsigma, TERMS, (sigma, u_func, u_dyn))
        return u


class Hybrid(SlidingLaw):
    """The flown controller, eqs. (13)-(15) with (16)-(18): u_func (14) plus the twisting u_dyn (15)."""

    name = "hybrid"


class SuperTwisting(SlidingLaw):
    """Eq. (6) on the pitch problem: (14)-(15) without the mu term and without r2 sign(Dsigma)."""

    name = "super-twisting"
    MU = R2 = False


class Twisting(SlidingLaw):
    """Eq. (7) on the pitch problem: (15) alone, u = u_dyn, no u_func."""

    name = "twisting"
    U_FUNC = MU = False


class Relay(SlidingLaw):
    """Eq. (2) on the pitch problem: u = -K1 * PTCH_RELAY_GAIN * sign(sigma), held over the frame."""

    name = "relay"
    RELAY = True
