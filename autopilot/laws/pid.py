"""An ArduPilot-style pitch PID baseline (the shape of APM_Control's AP_PitchController).

Angle loop to a rate PID with feed-forward, gains scaled by (EAS_ref/EAS)^2 as ArduPilot
scales them, integrator clamped and frozen while the output saturates.
Details: docs/pid_baseline.md, section "Module notes: autopilot/laws/pid.py".
"""

from __future__ import annotations

from autopilot.core import ops
from autopilot.core.validation import require_in_range
from autopilot.laws.base import ControlInputs, ControlStatus, PitchLaw
from autopilot.params import ParamTable

TERMS = ("rate_dem", "rate_err", "pid_p", "pid_i", "pid_d", "pid_ff", "scaler")
"""What the PID reports by name (``ControlStatus.terms``), as ArduPilot's PID_TUNING: desired
rate, its error, the P, I, D and FF contributions [rad] and the airspeed scaler."""


class Pid(PitchLaw):
    """Stepped with explicit dt like every law here; ``reset`` zeroes I and D memory."""

    name = "pid"
    region_group = "pid"

    def __init__(self, params: ParamTable | None = None, u_limit_rad: float = 0.209) -> None:
        self.u_limit_rad = u_limit_rad
        super().__init__(params)

    def reset(self) -> None:
        self._integrator = 0.0
        self._prev_error = None
        self.status = None

    def step(self, inputs: ControlInputs, dt_s: float):
        require_in_range("dt_s", dt_s, 1e-6, 1.0, "s")
        P = self.params
        scaler = ops.clip((P["PID_REF_EAS"] / inputs.air.equivalent_airspeed_m_s) ** 2,
                          P["PID_SCALE_MIN"], P["PID_SCALE_MAX"])
        rate_demand = (inputs.theta_c_rad - inputs.theta_rad) / P["PID_TCONST"] + inputs.dtheta_c_rad_s
        error = rate_demand - inputs.q_rad_s
        prev = self._prev_error
        de = error - prev if prev is not None else error - error
        self._prev_error = error
        p = P["PID_RATE_P"] * error * scaler
        d = P["PID_RATE_D"] * (de / dt_s) * scaler
        ff = P["PID_RATE_FF"] * rate_demand * scaler
        unsat = ff + p + self._integrator + d
        u = ops.clip(unsat, -self.u_limit_rad, self.u_limit_rad)
        i_new = self._integrator + P["PID_RATE_I"] * error * scaler * dt_s
        saturating = (abs(unsat) >= self.u_limit_rad) & (ops.sign(error) == ops.sign(unsat))
        imax = P["PID_IMAX"]
        self._integrator = ops.where(saturating, self._integrator + 0.0 * error,
                                     ops.clip(i_new, -imax, imax))
        self.status = ControlStatus(u, 0.0 * u, -error, -de, TERMS,
                                    (rate_demand, error, p, self._integrator, d, ff, scaler))
        return u
