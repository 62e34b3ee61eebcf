"""An ArduPilot-style pitch PID baseline (the shape of APM_Control's AP_PitchController).

Angle error / time constant -> desired pitch rate (plus the command's own rate as
feed-forward), then a rate PID with feed-forward. Gains are for the reference
equivalent airspeed PID_REF_EAS and are scaled by (EAS_ref/EAS)^2, clamped to
[PID_SCALE_MIN, PID_SCALE_MAX]. Control effectiveness grows with dynamic pressure p,
and EAS = sqrt(2 p / rho0), so the scaler is p_ref/p at every altitude: this is what
ArduPilot does (speed_scaler = SCALING_SPEED / EAS). A scaler on true airspeed would
follow p only at sea level. The integrator is clamped to +/-PID_IMAX and frozen while
the output saturates (anti-windup). Positive u pitches the nose up (h5 > 0 in every
Delilah model).
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.core import ops
from autopilot.params import ParamTable


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class PidStatus:
    rate_demand: object
    rate_error: object
    p: object
    i: object
    d: object
    ff: object
    scaler: object
    u: object


class PitchPid:
    """Stepped with explicit dt like every controller here; ``reset`` zeroes I and D memory."""

    def __init__(self, params: ParamTable | None = None, u_limit_rad: float = 0.209) -> None:
        self.params = params if params is not None else ParamTable()
        self.u_limit_rad = u_limit_rad
        self.status: PidStatus | None = None
        self.reset()

    def reset(self) -> None:
        self._integrator = 0.0
        self._prev_error = None
        self.status = None

    def step(self, theta_rad, q_rad_s, theta_c_rad, dtheta_c_rad_s, eas_m_s, dt_s: float):
        P = self.params
        scaler = ops.clip((P["PID_REF_EAS"] / eas_m_s) ** 2, P["PID_SCALE_MIN"], P["PID_SCALE_MAX"])
        rate_demand = (theta_c_rad - theta_rad) / P["PID_TCONST"] + dtheta_c_rad_s
        error = rate_demand - q_rad_s
        prev = self._prev_error
        derror = (error - prev) / dt_s if prev is not None else error - error
        self._prev_error = error
        p = P["PID_RATE_P"] * error * scaler
        d = P["PID_RATE_D"] * derror * scaler
        ff = P["PID_RATE_FF"] * rate_demand * scaler
        unsat = ff + p + self._integrator + d
        u = ops.clip(unsat, -self.u_limit_rad, self.u_limit_rad)
        i_new = self._integrator + P["PID_RATE_I"] * error * scaler * dt_s
        saturating = (abs(unsat) >= self.u_limit_rad) & (ops.sign(error) == ops.sign(unsat))
        imax = P["PID_IMAX"]
        self._integrator = ops.where(saturating, self._integrator + 0.0 * error,
                                     ops.clip(i_new, -imax, imax))
        self.status = PidStatus(rate_demand, error, p, self._integrator, d, ff, scaler, u)
        return u
