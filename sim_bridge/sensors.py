"""The vehicle's sensors at 64 Hz (paper section III and V), vectorised over runs: delayed,
noisy pitch and pitch rate (``paper-mc``, ``bounded`` or no noise) and air data through the ISA,
rounded through float32 as on the wire.
Details: docs/design_notes.md, section "Module notes: sim_bridge/sensors.py".
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from autopilot.core import units
from autopilot.core.air_data import impact_pressure_pa
from autopilot.core.atmosphere import speed_of_sound_m_s, static_pressure_pa, temperature_k
from autopilot.core.timing import FRAME_PERIOD_S, frame_time_ms
from autopilot.core.validation import require_in_range
from autopilot.wire.frames import SensorFrame, floats_to_float32, to_float32

NOISE_PROFILES = ("paper-mc", "bounded", "none")
THETA_DELAY_S = 0.016
Q_DELAY_S = 0.005
HISTORY_RATE_HZ = 512
GM_SIGMA_RAD = units.deg_to_rad(0.01)
GM_TAU_S = 2.0
Q_WHITE_SIGMA_RAD_S = units.deg_to_rad(0.1)
BOUNDED_THETA_RAD = units.deg_to_rad(0.1)
BOUNDED_Q_RAD_S = 0.02
_GM_PHI = math.exp(-FRAME_PERIOD_S / GM_TAU_S)  # Gauss-Markov decay over one frame
_GM_DRIVE = GM_SIGMA_RAD * math.sqrt(1.0 - _GM_PHI * _GM_PHI)  # its white-noise gain (stationary sigma)


class Sensors:
    """Delayed, noisy, float32 measurements of the true state, one entry per run."""

    def __init__(self, n_runs: int = 1, noise: str = "paper-mc", seed: int = 0,
                 theta_delay_s: float = THETA_DELAY_S, q_delay_s: float = Q_DELAY_S,
                 noise_scale=1.0, static_bias_pa=0.0, pitot_bias_pa=0.0, noise_blocks: int = 1) -> None:
        """``noise_scale`` multiplies the profile's pitch and rate errors. ``static_bias_pa`` is an
        error of the static port (it reads in both press_abs and the pitot-static difference
        press_diff = total - static), ``pitot_bias_pa`` one of the total-pressure port (press_diff only):
        the air data the schedule reads p and Mach from. Each is a float or one value per run.

        ``noise_blocks``: the runs are that many blocks of n_runs / noise_blocks runs meeting the same
        noise records, each block's the records of a world of that many runs with the same seed (the
        campaign flies several cells in one world, ``tools/campaign_grid.py``)."""
        if noise not in NOISE_PROFILES:
            raise ValueError(f"noise must be one of {', '.join(NOISE_PROFILES)}, got {noise!r}")
        if noise_blocks < 1 or n_runs % noise_blocks:
            raise ValueError(f"noise_blocks must divide n_runs = {n_runs}, got {noise_blocks!r}")
        self.n_runs = n_runs
        self.noise = noise
        self.seed = seed
        self.noise_blocks = int(noise_blocks)
        self.noise_scale = _per_run("noise_scale", noise_scale, 0.0, 1000.0, "", n_runs)
        self.static_bias_pa = _per_run("static_bias_pa", static_bias_pa, -50_000.0, 50_000.0, "Pa", n_runs)
        self.pitot_bias_pa = _per_run("pitot_bias_pa", pitot_bias_pa, -50_000.0, 50_000.0, "Pa", n_runs)
        self._scaled = bool(np.any(self.noise_scale != 1.0))
        self._port_errors = bool(np.any(self.static_bias_pa != 0.0) or np.any(self.pitot_bias_pa != 0.0))
        delays = (require_in_range("theta_delay_s", theta_delay_s, 0.0, 0.5, "s"),
                  require_in_range("q_delay_s", q_delay_s, 0.0, 0.5, "s"))
        self._delay_samples = [d * HISTORY_RATE_HZ for d in delays]
        self._depth = int(math.ceil(max(self._delay_samples))) + 2
        # interpolation taps (i0, frac) of theta and q, by history length
        self._taps = [((0, 0.0), (0, 0.0))] + [tuple(self._tap(length, d) for d in self._delay_samples)
                               for length in range(1, self._depth + 1)]
        self.reset()

    @staticmethod
    def _tap(length: int, delay_samples: float) -> tuple[int, float]:
        """Where the sample ``delay_samples`` before the newest of ``length`` lies: (index, fraction)."""
        pos = max(length - 1 - delay_samples, 0.0)
        i0 = int(math.floor(pos))
        return i0, pos - i0

    def reset(self) -> None:
        self._rng = np.random.default_rng(self.seed)
        self._history: deque[tuple] = deque(maxlen=self._depth)
        self._gm = None

    def record(self, theta_rad, q_rad_s) -> None:
        """Append one 512 Hz sample of the true pitch and pitch rate (arrays, or floats for one run)."""
        self._history.append((self._stored(theta_rad), self._stored(q_rad_s)))

    def record_many(self, samples: list[tuple]) -> None:
        """``record`` each (theta, q) pair of ``samples`` in turn."""
        if self.n_runs == 1:
            for th, q in samples:
                if type(th) is not float or type(q) is not float:
                    break
            else:  # all floats: nothing to copy
                self._history.extend(samples)
                return
        for th, q in samples:
            self.record(th, q)

    def _stored(self, value):
        """A history entry: a copy of an array; a float for one run (from a float64 array of one)."""
        if not isinstance(value, np.ndarray):
            return value
        if self.n_runs == 1 and value.shape == (1,) and value.dtype == np.float64:
            return float(value[0])
        return value.copy()

    def _delayed(self):
        """(theta, q) delayed by their delays, interpolated linearly in the history."""
        h = self._history
        out = []
        for which, (i0, frac) in enumerate(self._taps[len(h)]):
            a = h[i0][which]
            out.append(a if frac == 0.0 else a + frac * (h[i0 + 1][which] - a))
        return out

    def _noise(self, n: int | None) -> tuple[np.ndarray | float, np.ndarray | float]:
        """This frame's (theta, q) errors: (n,) arrays, or floats for n None (the same draws)."""
        if self.noise_blocks > 1 and n is not None:
            e_theta, e_q = self._block_noise(n // self.noise_blocks)
            if np.ndim(e_theta) == 0:  # noise "none": the same 0.0 for every run
                return e_theta, e_q
            return np.tile(e_theta, self.noise_blocks), np.tile(e_q, self.noise_blocks)
        return self._block_noise(n)

    def _block_noise(self, n: int | None) -> tuple[np.ndarray | float, np.ndarray | float]:
        if self.noise == "paper-mc":
            w_theta = self._rng.standard_normal(n)
            w_q = self._rng.standard_normal(n)
            if self._gm is None:
                self._gm = GM_SIGMA_RAD * w_theta
            else:
                self._gm = _GM_PHI * self._gm + _GM_DRIVE * w_theta
            return self._gm, Q_WHITE_SIGMA_RAD_S * w_q
        if self.noise == "bounded":
            return (self._rng.uniform(-BOUNDED_THETA_RAD, BOUNDED_THETA_RAD, n),
                    self._rng.uniform(-BOUNDED_Q_RAD_S, BOUNDED_Q_RAD_S, n))
        return 0.0, 0.0

    @staticmethod
    def _float_path(*values) -> tuple[float, ...] | None:
        """(theta, q, altitude, airspeed, climb) as floats if one run's frame can take the float path.

        Not for a NaN altitude: the atmosphere's ops.maximum/where differ from numpy's on NaN.
        """
        if not type(values[0]) is type(values[1]) is type(values[2]) is type(values[3]) is type(values[4]) is float:
            values = _floats(values)
        return values if values is not None and math.isfinite(values[2]) else None

    def measure(self, frame_index: int, altitude_ft, airspeed_ft_s, climb_ft_s) -> SensorFrame:
        """The sensor frame of frame k (time k/64 s), from the history recorded so far.

        Inputs are (n_runs,) arrays (or floats for one run). Every field but time_boot_ms is an
        (n_runs,) array, or for one run on the float path a Python float (temperature an int),
        as a decoded MAVLink frame has them.
        """
        theta, q = self._delayed()
        scalar = False
        if self.n_runs == 1:
            values = self._float_path(theta, q, altitude_ft, airspeed_ft_s, climb_ft_s)
            scalar = values is not None
            if scalar:
                theta, q, altitude_ft, airspeed_ft_s, climb_ft_s = values
            else:  # the array path, on (1,) arrays
                theta, q, altitude_ft, airspeed_ft_s, climb_ft_s = (
                    v if isinstance(v, np.ndarray) else np.full(1, v)
                    for v in (theta, q, altitude_ft, airspeed_ft_s, climb_ft_s))
        e_theta, e_q = self._noise(None if scalar else self.n_runs)
        if self._scaled:
            e_theta, e_q = self.noise_scale * e_theta, self.noise_scale * e_q
        theta = theta + e_theta
        q = q + e_q
        alt_m = units.ft_to_m(altitude_ft)
        t_k = temperature_k(alt_m)
        ps_pa = static_pressure_pa(alt_m)
        v_m_s = units.ft_s_to_m_s(airspeed_ft_s)
        mach = v_m_s / speed_of_sound_m_s(t_k)
        qc_pa = impact_pressure_pa(ps_pa, mach)
        if self._port_errors:
            ps_pa, qc_pa = ps_pa + self.static_bias_pa, qc_pa + self.pitot_bias_pa - self.static_bias_pa
        wire = (theta, q, units.pa_to_hpa(ps_pa), units.pa_to_hpa(qc_pa), v_m_s, alt_m,
                units.ft_s_to_m_s(climb_ft_s))
        t_cdegc = units.k_to_cdegc(t_k)
        if scalar:
            wire = floats_to_float32(wire)
            temperature = (round(t_cdegc) if abs(t_cdegc) < 2.0**62
                           else int(np.round(np.full(1, t_cdegc)).astype(np.int64)[0]))
        else:
            wire = [to_float32(v) for v in wire]
            temperature = np.round(t_cdegc).astype(np.int64)
        pitch, pitchspeed, press_abs, press_diff, airspeed, alt, climb = wire
        return SensorFrame(
            time_boot_ms=frame_time_ms(frame_index),
            pitch_rad=pitch,
            pitchspeed_rad_s=pitchspeed,
            press_abs_hpa=press_abs,
            press_diff_hpa=press_diff,
            temperature_cdegc=temperature,
            airspeed_m_s=airspeed,
            alt_m=alt,
            climb_m_s=climb,
        )


def _per_run(name: str, value, lo: float, hi: float, unit: str, n_runs: int):
    """``value`` as a float, or as an (n_runs,) float array, every entry finite and in [lo, hi]."""
    if np.ndim(value) == 0:
        return require_in_range(name, value, lo, hi, unit)
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (n_runs,):
        raise ValueError(f"{name}: one value per run ({n_runs}), got shape {arr.shape}")
    for v in (arr.min(), arr.max()):
        require_in_range(name, v, lo, hi, unit)
    return arr


def _floats(values) -> tuple[float, ...] | None:
    """``values`` as Python floats if each is a number or a float64 array of one element, else None."""
    out = []
    for v in values:
        if isinstance(v, np.ndarray):
            if v.shape != (1,) or v.dtype != np.float64:
                return None
            v = float(v[0])
        elif isinstance(v, (float, int)):
            v = float(v)
        else:
            return None
        out.append(v)
    return tuple(out)
