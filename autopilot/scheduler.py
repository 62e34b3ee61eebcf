"""Gain scheduling of K1, K2 on dynamic pressure and Mach (paper eqs. 19-20).

Proportionality principle (section IV): K1 scales with sup|u_eq|, K2 with
sup|du_eq/dt|. Per model this gives K1 = 44/h5 and the K2 formula below; the
flight computer uses the least-squares fits (19)-(20) from measured (p, M).
The fits are singular at p = 80 psf and M = 1.1, so (p, M) is clamped to the
envelope of the 42 design models and the clamping is reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.core import ops

ENVELOPE_P_PSF = (200.0, 900.0)
ENVELOPE_MACH = (0.40, 0.85)


@dataclass(slots=True)  # per-frame record, not frozen: see autopilot/wire/frames.py
class ScheduledGains:
    """K1, K2 and whether the inputs had to be clamped to the envelope."""

    K1: object
    K2: object
    p_psf: object
    mach: object
    p_clamped: object
    mach_clamped: object
    p_in_psf: object
    mach_in: object


def fitted_gains(p_psf, mach) -> ScheduledGains:
    """K1, K2 by the fits (19)-(20) at (p, M) clamped to the design envelope."""
    p = ops.clip(p_psf, *ENVELOPE_P_PSF)
    m = ops.clip(mach, *ENVELOPE_MACH)
    K1 = 221.0 / (p - 80.0) + 1.821e-4 * p + 0.1394 / (1.1 - m) - 0.9151 * m + 0.1763  # (19)
    K2 = 57.05 / (p - 80.0) + 2.4181e-4 * p + 0.2333 / (1.1 - m) - 1.114 * m + 0.1695  # (20)
    return ScheduledGains(K1, K2, p, m, p != p_psf, m != mach, p_psf, mach)


REPORT_MARGIN_P_PSF = 2.0
REPORT_MARGIN_MACH = 0.005
"""Clamping smaller than this is float32 rounding at an envelope edge (points a and b sit on
it), not worth a ground-station warning."""


def clamped_notably(gains: ScheduledGains) -> bool:
    """True when (p, M) had to move to the envelope by more than the report margins."""
    return bool(abs(gains.p_psf - gains.p_in_psf) > REPORT_MARGIN_P_PSF
                or abs(gains.mach - gains.mach_in) > REPORT_MARGIN_MACH)


def model_gains(G: np.ndarray, H: np.ndarray) -> tuple[float, float]:
    """K1 = 44/h5 and K2 = (0.613/h5)[0.2|g25 g52| + 30|g55 g52 + g22 g52| + 15] for one model."""
    h5 = H[4]
    g22, g25, g52, g55 = G[1, 1], G[1, 4], G[4, 1], G[4, 4]
    K1 = 44.0 / h5
    K2 = (0.613 / h5) * (0.2 * abs(g25 * g52) + 30.0 * abs(g55 * g52 + g22 * g52) + 15.0)
    return float(K1), float(K2)
