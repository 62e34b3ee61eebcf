"""Every unit conversion in pitchloop, in one place.

MAVLink speaks SI (m, m/s, hPa, cdegC, rad); the paper's plant data and gain fits
are in ft, ft/s and lb/ft^2 (psf). Conversions happen at those boundaries only.
All functions work on floats and numpy arrays alike.
"""

from __future__ import annotations

import math

FT_M = 0.3048
"""Metres in one foot (exact)."""
LBF_N = 4.4482216152605
"""Newtons in one pound-force (exact)."""
PSF_PA = LBF_N / FT_M**2
"""Pascals in one lb/ft^2 (about 47.880)."""
HPA_PA = 100.0
KELVIN_OFFSET = 273.15
G0_M_S2 = 9.80665
G0_FT_S2 = G0_M_S2 / FT_M


def ft_to_m(x):
    return x * FT_M


def m_to_ft(x):
    return x / FT_M


def ft_s_to_m_s(x):
    return x * FT_M


def m_s_to_ft_s(x):
    return x / FT_M


def psf_to_pa(x):
    return x * PSF_PA


def pa_to_psf(x):
    return x / PSF_PA


def hpa_to_pa(x):
    return x * HPA_PA


def pa_to_hpa(x):
    return x / HPA_PA


def psf_to_hpa(x):
    return pa_to_hpa(psf_to_pa(x))


def hpa_to_psf(x):
    return pa_to_psf(hpa_to_pa(x))


def k_to_cdegc(x):
    return (x - KELVIN_OFFSET) * 100.0


def cdegc_to_k(x):
    return x / 100.0 + KELVIN_OFFSET


def deg_to_rad(x):
    return x * (math.pi / 180.0)


def rad_to_deg(x):
    return x * (180.0 / math.pi)
