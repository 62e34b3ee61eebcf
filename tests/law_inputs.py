"""ControlInputs for stepping a law by hand: pitch, rate, command, and the gains or airspeed it reads."""

from __future__ import annotations

from autopilot.core.air_data import AirData
from autopilot.laws.base import ControlInputs
from autopilot.loop.scheduler import ScheduledGains

K1, K2 = 2.0, 0.5
EAS_M_S = 150.0


def law_inputs(theta, q, theta_c, dtheta_c, k1=K1, k2=K2, eas_m_s=EAS_M_S) -> ControlInputs:
    """One sample's inputs with the gain schedule at (K1, K2) and the equivalent airspeed ``eas_m_s``
    (the other air data and schedule fields are placeholders no law reads)."""
    air = AirData(p_psf=500.0, mach=0.6, true_airspeed_m_s=eas_m_s, static_pa=50_000.0,
                  equivalent_airspeed_m_s=eas_m_s)
    gains = ScheduledGains(K1=k1, K2=k2, p_psf=500.0, mach=0.6, p_clamped=False, mach_clamped=False,
                           p_in_psf=500.0, mach_in=0.6)
    return ControlInputs(theta, q, theta_c, dtheta_c, air, gains)
