"""Gain scheduling of K1, K2 on dynamic pressure and Mach (paper eqs. 19-20): a ``GainSchedule``
is the fitted basis with its coefficients and design envelope (``PAPER_SCHEDULE`` or one
``pitchloop design`` wrote, ``load_schedule``); (p, M) is clamped to it and the clamping reported.
Details: docs/equations.md, section "Module notes: autopilot/loop/scheduler.py".
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from autopilot.core import ops

SCHEDULE_FORMAT = "pitchloop-gain-schedule"
SCHEDULE_VERSION = 1
SCHEDULES_DIR = Path(__file__).resolve().parent.parent / "schedules"
"""Schedules shipped with pitchloop, loadable by name (``T38`` is ``schedules/T38.json``)."""


GAIN_MAX = 1e4
"""Largest K1 and K2 a schedule may give: 500 x the shipped schedules' largest (18, the T-38's). A
coefficient of 1e41 gave gains no float32 telemetry field holds and crashed the flight computer."""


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


def _finite(v: float) -> bool:
    """math.isfinite for any int or float: an int too large for a float is not finite here."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


BASIS_TERMS = ("1/(p - p_pole)", "p", "1/(M_pole - M)", "M", "1")
"""The basis of (19)-(20): K = c0/(p - p_pole) + c1 p + c2/(M_pole - M) + c3 M + c4."""


def basis_matrix(p_psf, mach, p_pole_psf: float, mach_pole: float) -> np.ndarray:
    """Rows [1/(p - p_pole), p, 1/(M_pole - M), M, 1] for least-squares fits of (19)-(20)."""
    p = np.asarray(p_psf, dtype=np.float64)
    m = np.asarray(mach, dtype=np.float64)
    return np.column_stack([1.0 / (p - p_pole_psf), p, 1.0 / (mach_pole - m), m, np.ones_like(p)])


@dataclass(frozen=True)
class GainSchedule:
    """K1(p, M), K2(p, M) on the basis of (19)-(20), valid on [p_lo, p_hi] x [M_lo, M_hi]."""

    name: str
    k1: tuple[float, float, float, float, float]
    k2: tuple[float, float, float, float, float]
    p_pole_psf: float = 80.0
    mach_pole: float = 1.1
    p_range_psf: tuple[float, float] = (200.0, 900.0)
    mach_range: tuple[float, float] = (0.40, 0.85)
    source: str = ""

    def __post_init__(self) -> None:
        values = (*self.k1, *self.k2, self.p_pole_psf, self.mach_pole, *self.p_range_psf, *self.mach_range)
        if len(self.k1) != 5 or len(self.k2) != 5:
            raise ValueError(f"schedule {self.name!r}: k1 and k2 need 5 coefficients ({', '.join(BASIS_TERMS)})")
        if not all(isinstance(v, (int, float)) and _finite(v) for v in values):
            raise ValueError(f"schedule {self.name!r}: every coefficient and bound must be a finite number")
        (p_lo, p_hi), (m_lo, m_hi) = self.p_range_psf, self.mach_range
        if not (0.0 < p_lo < p_hi and 0.0 < m_lo < m_hi):
            raise ValueError(f"schedule {self.name!r}: empty envelope p {self.p_range_psf}, M {self.mach_range}")
        if not (self.p_pole_psf < p_lo and self.mach_pole > m_hi):
            raise ValueError(f"schedule {self.name!r}: the poles p = {self.p_pole_psf:g} psf, M = {self.mach_pole:g} "
                             "must lie outside the envelope (p_pole < p_lo, M_pole > M_hi)")
        p, m = np.meshgrid(np.linspace(p_lo, p_hi, 41), np.linspace(m_lo, m_hi, 41))
        with np.errstate(over="ignore", invalid="ignore"):
            g = self.gains(p.ravel(), m.ravel())
        if not (np.all(np.isfinite(g.K1) & (g.K1 > 0.0)) and np.all(np.isfinite(g.K2) & (g.K2 > 0.0))):
            raise ValueError(f"schedule {self.name!r}: K1 and K2 must be > 0 over the whole envelope "
                             f"(min K1 {g.K1.min():.4g}, min K2 {g.K2.min():.4g})")
        if not (g.K1.max() <= GAIN_MAX and g.K2.max() <= GAIN_MAX):
            raise ValueError(f"schedule {self.name!r}: K1 and K2 must be at most {GAIN_MAX:g} over the whole "
                             f"envelope (max K1 {g.K1.max():.4g}, max K2 {g.K2.max():.4g})")

    def gains(self, p_psf, mach) -> ScheduledGains:
        """K1, K2 at (p, M) clamped to the envelope (floats or arrays)."""
        p = ops.clip(p_psf, *self.p_range_psf)
        m = ops.clip(mach, *self.mach_range)
        a, b = self.k1, self.k2
        pp, mp = self.p_pole_psf, self.mach_pole
        K1 = a[0] / (p - pp) + a[1] * p + a[2] / (mp - m) + a[3] * m + a[4]  # (19)
        K2 = b[0] / (p - pp) + b[1] * p + b[2] / (mp - m) + b[3] * m + b[4]  # (20)
        return ScheduledGains(K1, K2, p, m, p != p_psf, m != mach, p_psf, mach)

    def to_json(self) -> dict:
        return {"format": SCHEDULE_FORMAT, "version": SCHEDULE_VERSION, "name": self.name,
                "basis": list(BASIS_TERMS), "k1": list(self.k1), "k2": list(self.k2),
                "p_pole_psf": self.p_pole_psf, "mach_pole": self.mach_pole,
                "p_range_psf": list(self.p_range_psf), "mach_range": list(self.mach_range), "source": self.source}

    @classmethod
    def from_json(cls, data: dict, where: str = "schedule") -> GainSchedule:
        if not isinstance(data, dict) or data.get("format") != SCHEDULE_FORMAT:
            raise ValueError(f"{where}: not a pitchloop gain schedule (no \"format\": \"{SCHEDULE_FORMAT}\")")
        if data.get("version") != SCHEDULE_VERSION:
            raise ValueError(f"{where}: schedule version {data.get('version')!r}, this pitchloop reads "
                             f"{SCHEDULE_VERSION}")
        missing = [k for k in ("name", "k1", "k2", "p_pole_psf", "mach_pole", "p_range_psf", "mach_range")
                   if k not in data]
        if missing:
            raise ValueError(f"{where}: malformed schedule (no {', '.join(missing)})")
        fields = {}
        for key, size in (("k1", 5), ("k2", 5), ("p_range_psf", 2), ("mach_range", 2), ("p_pole_psf", 0),
                          ("mach_pole", 0)):
            value = data[key]
            items = value if size else [value]
            if (size and (not isinstance(value, list) or len(value) != size)) or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in items):
                what = f"a list of {size} numbers" if size else "a number"
                raise ValueError(f"{where}: malformed schedule ({key} must be {what}, got {value!r:.60})")
            try:
                numbers = tuple(float(v) for v in items)
            except OverflowError:
                raise ValueError(f"{where}: {key} holds a number too large to be finite as a float") from None
            fields[key] = numbers if size else numbers[0]
        return cls(name=str(data["name"]), source=str(data.get("source", "")), **fields)


PAPER_SCHEDULE = GainSchedule(
    "levant2000",
    (221.0, 1.821e-4, 0.1394, -0.9151, 0.1763),
    (57.05, 2.4181e-4, 0.2333, -1.114, 0.1695),
    source="Levant et al. (2000), eqs. (19)-(20): the fit over Delilah's 42 models",
)
ENVELOPE_P_PSF = PAPER_SCHEDULE.p_range_psf
ENVELOPE_MACH = PAPER_SCHEDULE.mach_range


def read_schedule_file(name_or_path: str | Path) -> dict | None:
    """The JSON of a schedule file, by path or by the name of a shipped one (``T38``);
    None for the paper's (``levant2000``), which is built in."""
    text = str(name_or_path)
    if text.lower() == PAPER_SCHEDULE.name:
        return None
    path = Path(text)
    if not path.exists() and path.suffix == "":
        shipped = {name.lower(): name for name in shipped_schedule_names()}
        if text.lower() in shipped:
            path = SCHEDULES_DIR / f"{shipped[text.lower()]}.json"
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        shipped = ", ".join([PAPER_SCHEDULE.name, *shipped_schedule_names()])
        raise ValueError(f"no schedule file {text!r} (shipped schedules: {shipped})") from None
    except IsADirectoryError:
        raise ValueError(f"{path}: a directory, not a schedule file") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict):
        raise ValueError(f"{path}: not a pitchloop gain schedule (a JSON object is needed)")
    data.setdefault("_path", str(path))
    return data


def load_schedule(name_or_path: str | Path) -> GainSchedule:
    """A schedule by file path, or by the name of a shipped one (``levant2000``, ``T38``).

    A ``pitchloop design`` output holds the schedule under its ``"schedule"`` key; that
    file is read too.
    """
    data = read_schedule_file(name_or_path)
    if data is None:
        return PAPER_SCHEDULE
    return GainSchedule.from_json(data.get("schedule", data), data["_path"])


def shipped_schedule_names() -> tuple[str, ...]:
    return tuple(sorted(p.stem for p in SCHEDULES_DIR.glob("*.json")))


def fitted_gains(p_psf, mach) -> ScheduledGains:
    """K1, K2 by the paper's fits (19)-(20) at (p, M) clamped to the design envelope."""
    return PAPER_SCHEDULE.gains(p_psf, mach)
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
