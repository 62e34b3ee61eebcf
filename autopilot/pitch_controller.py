"""The flown pitch controller of Levant et al. (2000), eqs. (12)-(18), and its relatives.

One class, one law per instance, all sharing the sliding variable (12) and the
scheduled gains K1, K2 passed in from outside (the scheduler decides them, as in
ArduPilot's APM_Control the caller passes the airspeed scaler):

- ``hybrid``         eqs. (13)-(15): u = u_func + u_dyn, the controller that flew.
- ``super-twisting`` eq. (6) on the pitch problem: the same without the mu rate term
                     and without the r2 sign(Dsigma) twisting term.
- ``twisting``       eq. (7) on the pitch problem: only u_dyn, no continuous term.
- ``relay``          eq. (2): u = -K1 * PTCH_RELAY_GAIN * sign(sigma).

State is floats (a flight computer) or arrays with a run axis (Monte Carlo); the
arithmetic goes through ``autopilot.core.ops`` so both give identical bits.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.validation import require_in_range
from autopilot.params import ParamTable

LAWS = ("hybrid", "super-twisting", "twisting", "relay")


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class PitchStatus:
    """Internals of the last step, for telemetry, the monitor and replay."""

    sigma: object
    dsigma: object
    u_func: object
    u_dyn: object
    u: object
    r1: object
    r2: object
    du_dyn: object
    """du_dyn/dt over [t_i, t_{i+1}) [rad/s]: u ramps at this rate until the next sample."""


class PitchController:
    """Sliding pitch controller stepped at the measurement instants t_i."""

    def __init__(self, params: ParamTable | None = None, law: str = "hybrid") -> None:
        if law not in LAWS:
            raise ValueError(f"law must be one of {', '.join(LAWS)}, got {law!r}")
        self.law = law
        self.params = params if params is not None else ParamTable()
        self._version = -1
        self.status: PitchStatus | None = None
        self.reset()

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
        self._mu = p["PTCH_MU"] if self.law == "hybrid" else 0.0
        self._r1 = (p["PTCH_R1_B0"], p["PTCH_R1_B1"], p["PTCH_R1_B2"], p["PTCH_R1_GAMMA"])
        self._r2 = (p["PTCH_R2_B0"], p["PTCH_R2_B1"], p["PTCH_R2_B2"], p["PTCH_R2_GAMMA"])
        self._U_M = p["PTCH_U_MAX"]
        self._relay = p["PTCH_RELAY_GAIN"]
        self._k1_scale = p["PTCH_K1_SCALE"]
        self._k2_scale = p["PTCH_K2_SCALE"]

    def step(self, theta_rad, q_rad_s, theta_c_rad, dtheta_c_rad_s, K1, K2, dt_s: float):
        """Command u(t_i) [rad] for the sample at t_i; advances u_dyn to t_{i+1} = t_i + dt_s."""
        if self._version != self.params.version:
            self._refresh()
        require_in_range("dt_s", dt_s, 1e-6, 1.0, "s")
        K1 = K1 * self._k1_scale
        K2 = K2 * self._k2_scale
        rate_error = q_rad_s - dtheta_c_rad_s
        sigma = self._Lam * (theta_rad - theta_c_rad) + rate_error  # (12)
        prev = self._sigma_prev
        dsigma = sigma - prev if prev is not None else sigma - sigma  # Dsigma_i
        self._sigma_prev = sigma
        s_abs = abs(sigma)
        s_sign = ops.sign(sigma)

        if self.law == "relay":
            u = -K1 * self._relay * s_sign  # (2)
            self.status = PitchStatus(sigma, dsigma, u, 0.0 * u, u, 0.0, 0.0, 0.0 * u)
            return u

        if self.law == "twisting":
            u_func = 0.0 * sigma
        else:
            continuous = ops.minimum(1.0, self._lam * (ops.sqrt(s_abs) + s_abs)) * s_sign
            u_func = -K1 * (self._mu * rate_error + continuous)  # (14)
        u_dyn = self._u_dyn
        u = u_func + u_dyn  # (13)

        b0, b1, b2, g = self._r1
        r1 = b0 + ops.minimum(b1, ops.maximum(b2, g * s_abs))  # (15), (17)
        if self.law == "super-twisting":
            twist = -r1 * s_sign
            r2 = 0.0
        else:
            b0, b1, b2, g = self._r2
            r2 = b0 + ops.minimum(b1, ops.maximum(b2, g * s_abs))  # (15), (18)
            twist = -r1 * s_sign - r2 * ops.sign(dsigma)
        du_dyn = K2 * ops.where(abs(u) > self._U_M, -u, twist)  # (15)
        self._u_dyn = u_dyn + dt_s * du_dyn
        self.status = PitchStatus(sigma, dsigma, u_func, u_dyn, u, r1, r2, du_dyn)
        return u
