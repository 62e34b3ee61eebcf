"""Delilah linear pitch-plane models: the paper's points a and b, and a 42-point envelope grid.

Points a and b are the paper's matrices; the other 40 are a reconstruction (similarity scaling
of a and b over a Mach x altitude grid), not paper data.
Details: docs/envelope.md, section "Module notes: sim_bridge/envelope.py".
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from autopilot.core import units
from autopilot.core.air_data import dynamic_pressure_pa
from autopilot.core.atmosphere import isa
from autopilot.core.validation import require_in_range

N_STATES = 5
STATE_NAMES = ("x1_ft_s", "x2_ft_s", "x3_ft", "theta_rad", "q_rad_s")

ENVELOPE_P_PSF = (200.0, 900.0)
"""Dynamic-pressure envelope of the 42 models (paper section III) [psf]."""
ENVELOPE_MACH = (0.40, 0.85)
"""Mach envelope of the 42 models (paper section III)."""

GRID_ALTITUDES_FT = (0, 6000, 12000, 18000, 24000, 30000)
GRID_MACHS = (0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70, 0.75, 0.80, 0.85)

SYNTH_ALTITUDE_FT = (0.0, 30000.0)
"""Altitudes ``synthesise`` accepts: sea level to the Delilah ceiling (digest section 2)."""
SYNTH_MACH = (0.30, 0.95)
"""Machs ``synthesise`` accepts: subsonic, and not so slow that theta0 ~ 1/p leaves small angles."""


@dataclass(frozen=True, eq=False)
class FlightPoint:
    """One linearisation: flight condition plus G (5x5) and H (5,) in the paper's units.

    ``eq=False``: points compare and hash by identity (numpy arrays have no truth value).
    The arrays are copied and made read-only so a shared point cannot be altered.
    """

    id: str
    altitude_ft: float
    mach: float
    p_psf: float
    G: np.ndarray
    H: np.ndarray
    reconstructed: bool

    def __post_init__(self) -> None:
        G = np.array(self.G, dtype=np.float64, copy=True)
        H = np.array(self.H, dtype=np.float64, copy=True)
        if G.shape != (N_STATES, N_STATES) or H.shape != (N_STATES,):
            raise ValueError(f"G must be 5x5 and H of shape (5,), got {G.shape} and {H.shape}")
        if not (np.isfinite(G).all() and np.isfinite(H).all()):
            raise ValueError(f"point {self.id!r}: G and H must be finite")
        G.setflags(write=False)
        H.setflags(write=False)
        object.__setattr__(self, "G", G)
        object.__setattr__(self, "H", H)

    @property
    def theta_trim_rad(self) -> float:
        """Trim pitch theta0 = asin(g31) [rad]; the h-dot row is [sin th0, -cos th0, 0, V, 0]."""
        return math.asin(float(self.G[2, 0]))

    @property
    def airspeed_ft_s(self) -> float:
        """True airspeed from the ISA speed of sound at this altitude and Mach [ft/s].

        Note the printed g34 of points a and b is 0.55 % below this value.
        """
        a_m_s = isa(units.ft_to_m(self.altitude_ft)).speed_of_sound_m_s
        return units.m_s_to_ft_s(self.mach * a_m_s)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Open-loop eigenvalues of G [1/s], by decreasing modulus (short period first)."""
        ev = np.linalg.eigvals(self.G)
        return ev[np.argsort(-np.abs(ev), kind="stable")]


POINT_A = FlightPoint(
    id="a",
    altitude_ft=4376.0,
    mach=0.40,
    p_psf=200.0,
    G=np.array(
        [
            [-0.01213, 0.05233, -0.00007, -31.91731, -54.2126],
            [-0.07226, -0.70408, 0.001, -4.02416, 433.03],
            [0.12422, -0.99225, 0.0, 437.387, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [0.00615, -0.03901, 0.0, 0.00001, -0.596],
        ]
    ),
    H=np.array([2.062, 46.2402, 0.0, 0.0, 23.275]),
    reconstructed=False,
)
"""Paper point a: 1334 m (4376 ft), p = 200 psf, M = 0.4 (digest section 2)."""

POINT_B = FlightPoint(
    id="b",
    altitude_ft=4464.0,
    mach=0.85,
    p_psf=900.0,
    G=np.array(
        [
            [-0.21389, 0.0076, 0.00024, -32.17644, -9.83138],
            [-0.45528, -1.80203, 0.00273, -0.41842, 903.7794],
            [0.01088, -1.0, 0.0, 929.14, 0.0],
            [0.0, 0.0, 0.0, 0.0, 1.0],
            [0.03835, -0.1119, 0.0001, 0.58069, -1.818247],
        ]
    ),
    H=np.array([25.97, 230.3706, 0.0, 0.0, 136.15]),
    reconstructed=False,
)
"""Paper point b: 1361 m (4464 ft), p = 900 psf, M = 0.85 (digest section 2)."""


@dataclass(frozen=True)
class _Condition:
    """ISA flight condition in the quantities the similarity scales need."""

    p_psf: float
    v_ft_s: float
    rho_v: float  # density x true airspeed (kg/m^3 x ft/s; only ratios are used)
    inv_scale_height_1_ft: float  # -(1/rho) d(rho)/dh


def _condition(altitude_ft: float, mach: float) -> _Condition:
    h_m = units.ft_to_m(altitude_ft)
    s = isa(h_m)
    v_ft_s = units.m_s_to_ft_s(mach * s.speed_of_sound_m_s)
    # Central difference of ln(rho) over +/- 1 m: the ISA is smooth there, and the
    # truncation error (~1e-8 relative) is irrelevant to a scale factor.
    dh_m = 1.0
    dlnrho_dh_1_m = (
        math.log(isa(h_m + dh_m).density_kg_m3) - math.log(isa(h_m - dh_m).density_kg_m3)
    ) / (2.0 * dh_m)
    return _Condition(
        p_psf=units.pa_to_psf(dynamic_pressure_pa(s.pressure_pa, mach)),
        v_ft_s=v_ft_s,
        rho_v=s.density_kg_m3 * v_ft_s,
        inv_scale_height_1_ft=-dlnrho_dh_1_m * units.FT_M,
    )


# Entries (0-based) scaled by rho*V, by the inverse density scale height, and by p.
_RHO_V = ((0, 0), (0, 1), (1, 0), (1, 1), (4, 0), (4, 1), (4, 4))
_HEIGHT = ((0, 2), (1, 2), (4, 2))
_P = ((4, 3),)


def _scales(c: _Condition, theta0_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-entry flight-condition scales for G and H (1 where an entry is a pure constant)."""
    g = units.G0_FT_S2
    v = c.v_ft_s
    sg = np.ones((N_STATES, N_STATES))
    for ij in _RHO_V:
        sg[ij] = c.rho_v
    for ij in _HEIGHT:
        sg[ij] = c.inv_scale_height_1_ft
    for ij in _P:
        sg[ij] = c.p_psf
    sg[0, 3] = g * math.cos(theta0_rad)  # -g cos(theta0)
    sg[1, 3] = g * math.sin(theta0_rad)  # -g sin(theta0)
    sg[0, 4] = v * math.sin(theta0_rad)  # -W0
    sg[1, 4] = v * math.cos(theta0_rad)  # +U0
    sg[2, 0] = math.sin(theta0_rad)  # h-dot row: sin(theta0)
    sg[2, 1] = math.cos(theta0_rad)  # -cos(theta0)
    sg[2, 3] = v  # V (level trim: flight-path angle 0)
    sh = np.full(N_STATES, c.p_psf)
    return sg, sh


@dataclass(frozen=True)
class _Anchor:
    """A published point prepared for synthesis: its condition, theta0 and scales."""

    point: FlightPoint
    cond: _Condition
    theta0_rad: float
    sg: np.ndarray
    sh: np.ndarray


@functools.cache
def _anchors() -> tuple[_Anchor, _Anchor]:
    out = []
    for pt in (POINT_A, POINT_B):
        cond = _condition(pt.altitude_ft, pt.mach)
        th = pt.theta_trim_rad
        sg, sh = _scales(cond, th)
        out.append(_Anchor(pt, cond, th, sg, sh))
    return out[0], out[1]


def _mach_weight(mach: float) -> float:
    """Weight of point b's coefficients: 0 at M <= 0.40, 1 at M >= 0.85, linear between."""
    lo, hi = POINT_A.mach, POINT_B.mach
    t = (mach - lo) / (hi - lo)
    return min(max(t, 0.0), 1.0)


def synthesise(altitude_ft: float, mach: float, id: str | None = None) -> FlightPoint:
    """Reconstructed linear model at (altitude_ft, mach) by similarity scaling of a and b.

    See the module docstring for the method. At point a's or b's condition it returns that
    point's G and H exactly. The result is marked ``reconstructed=True``; its ``p_psf`` is
    the ISA value at the condition (about 201.9 psf at a's condition, where the paper
    rounds to 200).
    """
    h = require_in_range("altitude_ft", altitude_ft, *SYNTH_ALTITUDE_FT, unit="ft")
    m = require_in_range("mach", mach, *SYNTH_MACH)
    a, b = _anchors()
    cond = _condition(h, m)
    t = _mach_weight(m)
    # theta0 = c_theta(M) / p, c_theta interpolated; written as ratios so a and b are exact.
    theta0 = (1.0 - t) * a.theta0_rad * (a.cond.p_psf / cond.p_psf) + t * b.theta0_rad * (
        b.cond.p_psf / cond.p_psf
    )
    sg, sh = _scales(cond, theta0)
    G = (1.0 - t) * a.point.G * (sg / a.sg) + t * b.point.G * (sg / b.sg)
    H = (1.0 - t) * a.point.H * (sh / a.sh) + t * b.point.H * (sh / b.sh)
    return FlightPoint(
        id=id if id is not None else f"synth-{h:g}ft-m{m:g}",
        altitude_ft=h,
        mach=m,
        p_psf=cond.p_psf,
        G=G,
        H=H,
        reconstructed=True,
    )


def grid_id(altitude_ft: float, mach: float) -> str:
    """Grid point id, e.g. ``h06-m45`` for 6000 ft, M 0.45."""
    return f"h{int(round(altitude_ft / 1000.0)):02d}-m{mach * 100:02.0f}"


@functools.cache
def grid_points() -> tuple[FlightPoint, ...]:
    """The 42 reconstructed envelope models: grid points with 200 <= p <= 900 psf (ISA).

    Ordered by altitude, then Mach. A reconstruction, not the paper's unpublished data.
    """
    p_lo, p_hi = ENVELOPE_P_PSF
    points = []
    for h in GRID_ALTITUDES_FT:
        static_pa = isa(units.ft_to_m(h)).pressure_pa
        for m in GRID_MACHS:
            p_psf = units.pa_to_psf(dynamic_pressure_pa(static_pa, m))
            if p_lo <= p_psf <= p_hi:
                points.append(synthesise(float(h), m, id=grid_id(h, m)))
    return tuple(points)


@functools.cache
def _points_by_id() -> dict[str, FlightPoint]:
    return {p.id: p for p in (POINT_A, POINT_B, *grid_points())}


def point_ids() -> tuple[str, ...]:
    """All valid ids for ``get_point``: "a", "b", then the grid ids."""
    return tuple(_points_by_id())


def get_point(point_id: str) -> FlightPoint:
    """Point "a", "b" or a grid id such as "h06-m45" (case-insensitive)."""
    key = str(point_id).strip().lower()
    try:
        return _points_by_id()[key]
    except KeyError:
        raise ValueError(
            f"unknown flight point {point_id!r}; valid ids: {', '.join(point_ids())}"
        ) from None
