"""Air-data computer: Mach, dynamic pressure, true and equivalent airspeed from pressures,
by the subsonic isentropic (Saint-Venant) pitot-static relations, on floats or run arrays
through ``autopilot.core.ops`` so in-process and over-the-wire runs compute identical bits.
Details: docs/equations.md, section "Module notes: autopilot/core/air_data.py".
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.core import ops, units
from autopilot.core.atmosphere import GAMMA_AIR, isa, speed_of_sound_m_s

RHO0_KG_M3 = isa(0.0).density_kg_m3  # ISA sea-level density, p0 / (R T0) = 1.2250 kg/m3
_K = (GAMMA_AIR - 1.0) / 2.0  # 0.2
_E = GAMMA_AIR / (GAMMA_AIR - 1.0)  # 3.5


def impact_pressure_pa(static_pa, mach):
    """q_c, the pitot minus static pressure, at subsonic Mach ``mach``."""
    return static_pa * (ops.power(1.0 + _K * mach * mach, _E) - 1.0)


def mach_from_pressures(static_pa, impact_pa):
    """Subsonic Mach from static pressure P_s and impact (differential) pressure q_c."""
    return ops.sqrt((ops.power(impact_pa / static_pa + 1.0, 1.0 / _E) - 1.0) / _K)


def dynamic_pressure_pa(static_pa, mach):
    """p = gamma/2 P_s M^2."""
    return (GAMMA_AIR / 2.0) * static_pa * mach * mach


def true_airspeed_m_s(mach, temperature_k):
    return mach * speed_of_sound_m_s(temperature_k)


def equivalent_airspeed_m_s(p_pa):
    """EAS = sqrt(2 p / rho0): the sea-level airspeed with the same dynamic pressure p [Pa].

    Aerodynamic forces and control power go with p, so a gain scaled by EAS tracks them at
    every altitude; one scaled by TAS does so only at sea level, where EAS = TAS.
    """
    return ops.sqrt(2.0 * p_pa / RHO0_KG_M3)


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class AirData:
    """What the air-data computer delivers to the gain scheduler (paper units for p)."""

    p_psf: float
    mach: float
    true_airspeed_m_s: float
    static_pa: float
    equivalent_airspeed_m_s: float


def compute_air_data(press_abs_hpa, press_diff_hpa, temperature_k) -> AirData:
    """Air data from SCALED_PRESSURE-style inputs (hPa, hPa, K). Inputs must be valid."""
    static_pa = units.hpa_to_pa(press_abs_hpa)
    mach = mach_from_pressures(static_pa, units.hpa_to_pa(press_diff_hpa))
    p_pa = dynamic_pressure_pa(static_pa, mach)
    return AirData(
        p_psf=units.pa_to_psf(p_pa),
        mach=mach,
        true_airspeed_m_s=true_airspeed_m_s(mach, temperature_k),
        static_pa=static_pa,
        equivalent_airspeed_m_s=equivalent_airspeed_m_s(p_pa),
    )
