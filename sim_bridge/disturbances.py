"""External disturbances on the plant: pitching-moment bias, vertical gusts and turbulence.

The paper names the first two: a structural pitch asymmetry from manufacturing tolerances
("may be large", an unknown constant moment) and gusts as future work. A gust is a function
of time returning the vertical gust velocity [ft/s]: a float for every run (the 1-cosine
gust, ``gust_argv`` its ``pitchloop sim`` options) or an (n_runs,) array (Dryden turbulence).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot.core.validation import require_in_range


@dataclass(frozen=True)
class OneMinusCosineGust:
    """Discrete vertical gust w(t) = A/2 (1 - cos(2 pi (t - t0)/L)) for t in [t0, t0 + L], in ft/s."""

    amplitude_ft_s: float = 10.0
    start_s: float = 6.0
    length_s: float = 1.0

    def __post_init__(self) -> None:
        require_in_range("amplitude_ft_s", self.amplitude_ft_s, -100.0, 100.0, "ft/s")
        require_in_range("start_s", self.start_s, 0.0, 1e6, "s")
        require_in_range("length_s", self.length_s, 1e-3, 1e3, "s")

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0 or tau > self.length_s:
            return 0.0
        return 0.5 * self.amplitude_ft_s * (1.0 - math.cos(2.0 * math.pi * tau / self.length_s))


def no_gust(t_s: float) -> float:
    return 0.0


def gust_argv(gust: OneMinusCosineGust | None) -> list[str]:
    """The ``--gust`` options that fly ``gust`` (none for no gust; ``repr`` keeps every float's bits)."""
    if gust is None:
        return []
    return ["--gust", repr(gust.amplitude_ft_s), "--gust-start", repr(gust.start_s),
            "--gust-length", repr(gust.length_s)]


TURBULENCE_LEVELS = ("light", "moderate", "severe")
_POE_ROW = {"light": 0, "moderate": 1, "severe": 2}
_POE_ALTITUDES_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0)
_POE_SIGMA_FT_S = (
    (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0),  # light: probability of exceedance 1e-2
    (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2),  # moderate: 1e-3
    (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1),  # severe: 1e-5
)
"""MIL-F-8785C figure 7 (MIL-HDBK-1797 figure 266): medium/high-altitude turbulence intensity
against altitude, for the three probabilities of exceedance the specifications name light,
moderate and severe (the table JSBSim's FGWinds flies)."""
_W20_KT = {"light": 15.0, "moderate": 30.0, "severe": 45.0}
"""Low-altitude model: wind speed at 20 ft per level; sigma_w = 0.1 W20."""
_LOW_TOP_FT, _MEDIUM_BOTTOM_FT, _MEDIUM_SCALE_FT = 1000.0, 2000.0, 1750.0
_KT_TO_FT_S = 1.6878099


def dryden_intensity(level: str, altitude_ft: float) -> tuple[float, float]:
    """(sigma_w [ft/s], L_w [ft]) of MIL-F-8785C's vertical Dryden turbulence at ``altitude_ft``.

    Below 1000 ft the low-altitude model (sigma_w = 0.1 W20, L_w = h), taken at 1000 ft for
    lower points: the envelope's sea-level models fly in free air, where a scale length of the
    height above ground would mean nothing. Above 2000 ft the medium/high-altitude table with
    L_w = 1750 ft; in between both are interpolated linearly in altitude, as the specification says.
    """
    if level not in _POE_ROW:
        raise ValueError(f"turbulence must be one of {', '.join(TURBULENCE_LEVELS)}, got {level!r}")
    h = max(require_in_range("altitude_ft", altitude_ft, -2000.0, 45000.0, "ft"), _LOW_TOP_FT)
    low = (0.1 * _W20_KT[level] * _KT_TO_FT_S, _LOW_TOP_FT)
    medium = (float(np.interp(max(h, _MEDIUM_BOTTOM_FT), _POE_ALTITUDES_FT, _POE_SIGMA_FT_S[_POE_ROW[level]])),
              _MEDIUM_SCALE_FT)
    if h >= _MEDIUM_BOTTOM_FT:
        return medium
    w = (h - _LOW_TOP_FT) / (_MEDIUM_BOTTOM_FT - _LOW_TOP_FT)
    return (low[0] + w * (medium[0] - low[0]), low[1] + w * (medium[1] - low[1]))


class DrydenGust:
    """Vertical Dryden turbulence w_g(t) [ft/s], one independent record per run, at 512 Hz.

    The filter H(s) = sigma_w sqrt(L/(pi V)) (1 + sqrt(3) (L/V) s) / (1 + (L/V) s)^2 (MIL-F-8785C)
    is discretised by the bilinear transform at 512 Hz and driven by seeded white noise; its gain is
    set so the stationary standard deviation is sigma_w exactly (the filter's discrete impulse-response
    energy), and a burn-in of 10 L/V is filtered and dropped, so the record is stationary from t = 0.
    Called at the world's substep times (multiples of 1/512 s); returns an (n_runs,) array.
    """

    RATE_HZ = 512

    def __init__(self, level: str, altitude_ft: float, airspeed_ft_s: float, duration_s: float,
                 n_runs: int = 1, seed: int = 0) -> None:
        from scipy import signal

        self.sigma_ft_s, self.scale_ft = dryden_intensity(level, altitude_ft)
        v = require_in_range("airspeed_ft_s", airspeed_ft_s, 50.0, 5000.0, "ft/s")
        tau_s = self.scale_ft / v
        dt = 1.0 / self.RATE_HZ
        b, a = signal.bilinear([math.sqrt(3.0) * tau_s, 1.0], [tau_s * tau_s, 2.0 * tau_s, 1.0], fs=self.RATE_HZ)
        impulse = signal.lfilter(b, a, np.r_[1.0, np.zeros(int(40 * tau_s / dt) + 1024)])
        gain = self.sigma_ft_s / math.sqrt(float(np.sum(impulse**2)))
        burn = int(10 * tau_s / dt) + 1
        n = int(math.ceil(require_in_range("duration_s", duration_s, 0.0, 24 * 3600.0, "s") / dt)) + 2
        white = np.random.default_rng(seed).standard_normal((n_runs, burn + n))
        self._series = gain * signal.lfilter(b, a, white, axis=1)[:, burn:]

    def __call__(self, t_s: float) -> np.ndarray:
        k = min(max(round(t_s * self.RATE_HZ), 0), self._series.shape[1] - 1)
        return self._series[:, k]


class BlockGust:
    """Gusts of equal blocks of runs side by side: block i's gust acts on runs [i m, (i + 1) m)."""

    def __init__(self, gusts: list[Callable[[float], float | np.ndarray]], block_runs: int) -> None:
        self.gusts = list(gusts)
        self.block_runs = int(block_runs)

    def __call__(self, t_s: float) -> np.ndarray:
        m = self.block_runs
        return np.concatenate([np.broadcast_to(np.asarray(g(t_s), dtype=np.float64), (m,)) for g in self.gusts])
