"""International Standard Atmosphere (ICAO Doc 7488), troposphere and lower stratosphere."""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.core import ops, units

GAMMA_AIR = 1.4
R_AIR_J_KG_K = 287.05287
T0_K = 288.15
P0_PA = 101325.0
LAPSE_K_M = 0.0065
TROPOPAUSE_M = 11000.0
T_TROPOPAUSE_K = T0_K - LAPSE_K_M * TROPOPAUSE_M
_EXPONENT = units.G0_M_S2 / (R_AIR_J_KG_K * LAPSE_K_M)
P_TROPOPAUSE_PA = P0_PA * (T_TROPOPAUSE_K / T0_K) ** _EXPONENT
ISA_CEILING_M = 20000.0


@dataclass(frozen=True)
class IsaState:
    """Static conditions at one geometric-pressure altitude."""

    altitude_m: float
    temperature_k: float
    pressure_pa: float
    density_kg_m3: float
    speed_of_sound_m_s: float


def isa(altitude_m: float) -> IsaState:
    """ISA static temperature, pressure, density and speed of sound at ``altitude_m``."""
    if not math.isfinite(altitude_m) or not -1000.0 <= altitude_m <= ISA_CEILING_M:
        raise ValueError(f"altitude_m must be in [-1000, {ISA_CEILING_M:g}], got {altitude_m!r}")
    t = temperature_k(altitude_m)
    p = static_pressure_pa(altitude_m)
    return IsaState(
        altitude_m=altitude_m,
        temperature_k=t,
        pressure_pa=p,
        density_kg_m3=p / (R_AIR_J_KG_K * t),
        speed_of_sound_m_s=speed_of_sound_m_s(t),
    )


def temperature_k(altitude_m):
    """ISA static temperature; floats or run arrays."""
    return ops.maximum(T0_K - LAPSE_K_M * altitude_m, T_TROPOPAUSE_K)


def static_pressure_pa(altitude_m):
    """ISA static pressure; floats or run arrays (pow/exp through ``ops`` for exact agreement).
    A float takes only its own layer's branch: the value ``where`` would pick, not computed twice."""
    if type(altitude_m) is float:
        if altitude_m <= TROPOPAUSE_M:
            return P0_PA * math.pow(ops.maximum(T0_K - LAPSE_K_M * altitude_m, T_TROPOPAUSE_K) / T0_K, _EXPONENT)
        return P_TROPOPAUSE_PA * math.exp(
            -units.G0_M_S2 * ops.maximum(altitude_m - TROPOPAUSE_M, 0.0) / (R_AIR_J_KG_K * T_TROPOPAUSE_K))
    tropo = P0_PA * ops.power(ops.maximum(T0_K - LAPSE_K_M * altitude_m, T_TROPOPAUSE_K) / T0_K,
                              _EXPONENT)
    strato = P_TROPOPAUSE_PA * ops.exp(
        -units.G0_M_S2 * ops.maximum(altitude_m - TROPOPAUSE_M, 0.0) / (R_AIR_J_KG_K * T_TROPOPAUSE_K)
    )
    return ops.where(altitude_m <= TROPOPAUSE_M, tropo, strato)


def speed_of_sound_m_s(temperature_k):
    """a = sqrt(gamma R T)."""
    return ops.sqrt(GAMMA_AIR * R_AIR_J_KG_K * temperature_k)


def pressure_altitude_m(static_pa: float) -> float:
    """ISA pressure altitude (troposphere and lower stratosphere) of a static pressure; NaN if not
    a positive finite pressure. The ground station's VFR_HUD alt and HOME_POSITION altitude."""
    if not math.isfinite(static_pa) or static_pa <= 0.0:
        return float("nan")
    if static_pa >= P_TROPOPAUSE_PA:
        exponent = R_AIR_J_KG_K * LAPSE_K_M / units.G0_M_S2
        return T0_K / LAPSE_K_M * (1.0 - (static_pa / P0_PA) ** exponent)
    return TROPOPAUSE_M + R_AIR_J_KG_K * T_TROPOPAUSE_K / units.G0_M_S2 * math.log(P_TROPOPAUSE_PA / static_pa)
