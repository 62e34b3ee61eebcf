"""The vehicle's sensors at 64 Hz (paper section III and V), vectorised over runs.

Pitch and pitch rate are read from a 512 Hz history of the true state with the
paper's delays (theta 0.016 s, q 0.005 s; linear interpolation between history
samples), then noise is added and the values pass through float32 as on the wire.
Air data (static and impact pressure, static temperature) follow the simulated
altitude and speed through the ISA atmosphere.

Noise profiles:
- ``paper-mc``: the Monte Carlo runs of section V: theta error first-order
  Gauss-Markov, sigma 0.01 deg, correlation time 2 s; q error white, sigma 0.1 deg/s.
- ``bounded``: the design bounds of section III: |theta error| <= 0.1 deg,
  |q error| <= 0.02 rad/s, uniform.
- ``none``.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot import units
from autopilot.air_data import impact_pressure_pa
from autopilot.atmosphere import speed_of_sound_m_s, static_pressure_pa, temperature_k
from autopilot.frames import FRAME_PERIOD_S, SensorFrame, frame_time_ms, to_float32
from autopilot.validation import require_in_range

NOISE_PROFILES = ("paper-mc", "bounded", "none")
THETA_DELAY_S = 0.016
Q_DELAY_S = 0.005
HISTORY_RATE_HZ = 512
GM_SIGMA_RAD = units.deg_to_rad(0.01)
GM_TAU_S = 2.0
Q_WHITE_SIGMA_RAD_S = units.deg_to_rad(0.1)
BOUNDED_THETA_RAD = units.deg_to_rad(0.1)
BOUNDED_Q_RAD_S = 0.02


class Sensors:
    """Delayed, noisy, float32 measurements of the true state, one entry per run."""

    def __init__(self, n_runs: int = 1, noise: str = "paper-mc", seed: int = 0,
                 theta_delay_s: float = THETA_DELAY_S, q_delay_s: float = Q_DELAY_S) -> None:
        if noise not in NOISE_PROFILES:
            raise ValueError(f"noise must be one of {', '.join(NOISE_PROFILES)}, got {noise!r}")
        self.n_runs = n_runs
        self.noise = noise
        self.seed = seed
        delays = (require_in_range("theta_delay_s", theta_delay_s, 0.0, 0.5, "s"),
                  require_in_range("q_delay_s", q_delay_s, 0.0, 0.5, "s"))
        self._delay_samples = [d * HISTORY_RATE_HZ for d in delays]
        self._depth = int(math.ceil(max(self._delay_samples))) + 2
        self.reset()

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._history: list[tuple[np.ndarray, np.ndarray]] = []
        self._gm = None

    def record(self, theta_rad: np.ndarray, q_rad_s: np.ndarray) -> None:
        """Append one 512 Hz sample of the true pitch and pitch rate."""
        self._history.append((theta_rad.copy(), q_rad_s.copy()))
        if len(self._history) > self._depth:
            del self._history[0]

    def _delayed(self, which: int, delay_samples: float) -> np.ndarray:
        newest = len(self._history) - 1
        pos = max(newest - delay_samples, 0.0)
        i0 = int(math.floor(pos))
        frac = pos - i0
        a = self._history[i0][which]
        if frac == 0.0:
            return a
        return a + frac * (self._history[i0 + 1][which] - a)

    def _noise(self) -> tuple[np.ndarray | float, np.ndarray | float]:
        n = self.n_runs
        if self.noise == "paper-mc":
            phi = math.exp(-FRAME_PERIOD_S / GM_TAU_S)
            w_theta = self._rng.standard_normal(n)
            w_q = self._rng.standard_normal(n)
            if self._gm is None:
                self._gm = GM_SIGMA_RAD * w_theta
            else:
                self._gm = phi * self._gm + GM_SIGMA_RAD * math.sqrt(1.0 - phi * phi) * w_theta
            return self._gm, Q_WHITE_SIGMA_RAD_S * w_q
        if self.noise == "bounded":
            return (self._rng.uniform(-BOUNDED_THETA_RAD, BOUNDED_THETA_RAD, n),
                    self._rng.uniform(-BOUNDED_Q_RAD_S, BOUNDED_Q_RAD_S, n))
        return 0.0, 0.0

    def measure(self, frame_index: int, altitude_ft: np.ndarray, airspeed_ft_s: np.ndarray,
                climb_ft_s: np.ndarray) -> SensorFrame:
        """The sensor frame of frame k (time k/64 s), from the history recorded so far."""
        e_theta, e_q = self._noise()
        theta = self._delayed(0, self._delay_samples[0]) + e_theta
        q = self._delayed(1, self._delay_samples[1]) + e_q
        alt_m = units.ft_to_m(altitude_ft)
        t_k = temperature_k(alt_m)
        ps_pa = static_pressure_pa(alt_m)
        v_m_s = units.ft_s_to_m_s(airspeed_ft_s)
        mach = v_m_s / speed_of_sound_m_s(t_k)
        return SensorFrame(
            time_boot_ms=frame_time_ms(frame_index),
            pitch_rad=to_float32(theta),
            pitchspeed_rad_s=to_float32(q),
            press_abs_hpa=to_float32(units.pa_to_hpa(ps_pa)),
            press_diff_hpa=to_float32(units.pa_to_hpa(impact_pressure_pa(ps_pa, mach))),
            temperature_cdegc=np.round(units.k_to_cdegc(t_k)).astype(np.int64),
            airspeed_m_s=to_float32(v_m_s),
            alt_m=to_float32(alt_m),
            climb_m_s=to_float32(units.ft_s_to_m_s(climb_ft_s)),
        )
