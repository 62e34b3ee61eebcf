"""The Delilah linear pitch plant, exactly discretised and vectorised over Monte Carlo runs:
dx/dt = G x + H v + e5 * bias + g_w * w_gust, updated by an exact zero-order hold at the
servo's 512 Hz.
Details: docs/design_notes.md, section "Module notes: sim_bridge/plant.py".
"""

from __future__ import annotations

import math

import numpy as np

from autopilot.core.validation import require_in_range
from sim_bridge.envelope import N_STATES, FlightPoint

N_INPUTS = 3
INPUT_NAMES = ("v_rad", "bias_rad_s2", "gust_ft_s")
_X2 = 1  # index of x2 (body "w" velocity)
_H_DOT_ROW = 2  # row of G that is d(x3)/dt
_Q = 4  # index of q


def gust_column(G: np.ndarray) -> np.ndarray:
    """Input column of a gust velocity w_gust along body x2 [ft/s].

    Aerodynamic forces and moments depend on the velocity relative to the air,
    x2 - w_gust, so a gust enters every aerodynamic row as -G[:, x2]. The h-dot row is
    kinematic: height changes with the velocity relative to the ground (x2 itself), not
    relative to the air, so that row's entry is zeroed. (Row 4, theta-dot = q, has no
    x2 entry anyway.)
    """
    col = -np.asarray(G, dtype=np.float64)[:, _X2].copy()
    col[_H_DOT_ROW] = 0.0
    return col


def _input_matrix(G: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Columns v, bias (on dq/dt), gust of the continuous model with state matrix G and control column H."""
    e5 = np.zeros(N_STATES)
    e5[_Q] = 1.0
    return np.column_stack([H, e5, gust_column(G)]).astype(np.float64)


def zoh(A: np.ndarray, B: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation: expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]."""
    import scipy.linalg  # here, not at the top: the commands that read logs never load scipy (docs/benchmarks.md)

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = scipy.linalg.expm(M * dt_s)
    return E[:n, :n].copy(), E[:n, n:].copy()


class Plant:
    """Linear plant at one flight point, stepped with a fixed dt for ``n_runs`` runs at once.

    ``x`` has shape (n_runs, 5). Inputs to ``step`` are floats or arrays of shape (n_runs,).

    Two spellings of one update, row i of x <- Ad x + Bd u summed left to right
    (x1..x5, then v, bias, gust): ``step`` on arrays, ``_run_one`` on Python floats
    for a single run with float inputs. IEEE multiplies and adds in the same order give
    the same bits (tests/sim_bridge/test_world_fast_path.py checks it). On that path the state is
    kept as five floats and ``x`` is built from them when it is read.
    """

    def __init__(self, point: FlightPoint, dt_s: float, n_runs: int = 1,
                 model: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """``model``: the plant's own (G, H) in place of the point's, as (n_runs, 5, 5) and
        (n_runs, 5) arrays, one model per run (a model error the flight computer's schedule, which
        knows only the point's air data, does not see; ``sim_bridge/faults.py``)."""
        dt = require_in_range("dt_s", dt_s, 0.0, math.inf, unit="s")
        if dt == 0.0:
            raise ValueError(f"dt_s must be > 0 s, got {dt_s!r}")
        n = require_in_range("n_runs", n_runs, 1, math.inf)
        if n != int(n):
            raise ValueError(f"n_runs must be a whole number >= 1, got {n_runs!r}")
        self._point = point
        self._dt_s = dt
        self._n_runs = int(n)
        if model is None:
            self.Ac = np.array(point.G, dtype=np.float64)
            self.Bc = _input_matrix(point.G, point.H)
            self.Ad, self.Bd = zoh(self.Ac, self.Bc, dt)
            # row i: Ad[i, 0..4], Bd[i, 0..2] as Python floats, for _run_one
            self._rows = tuple(tuple(self.Ad[i].tolist()) + tuple(self.Bd[i].tolist()) for i in range(N_STATES))
            self._ad_columns = [self.Ad[:, j].copy() for j in range(N_STATES)]
            self._bd_columns = [self.Bd[:, k].copy() for k in range(N_INPUTS)]
        else:
            G, H = (np.asarray(m, dtype=np.float64) for m in model)
            if G.shape != (self._n_runs, N_STATES, N_STATES) or H.shape != (self._n_runs, N_STATES):
                raise ValueError(f"model: G must be ({self._n_runs}, 5, 5) and H ({self._n_runs}, 5), "
                                 f"got {G.shape} and {H.shape}")
            if not (np.isfinite(G).all() and np.isfinite(H).all()):
                raise ValueError("model: G and H must be finite")
            self.Ac = G.copy()
            self.Bc = np.stack([_input_matrix(g, h) for g, h in zip(G, H, strict=True)])
            pairs = [zoh(a, b, dt) for a, b in zip(self.Ac, self.Bc, strict=True)]
            self.Ad, self.Bd = np.stack([a for a, _ in pairs]), np.stack([b for _, b in pairs])
            self._rows = None  # one model per run: the array path only
            # column j of every run's Ad, shape (n_runs, 5): x[:, j:j+1] * it is run r's Ad[:, j] * x_j
            self._ad_columns = [self.Ad[:, :, j].copy() for j in range(N_STATES)]
            self._bd_columns = [self.Bd[:, :, k].copy() for k in range(N_INPUTS)]
        for arr in (self.Ac, self.Bc, self.Ad, self.Bd):
            arr.setflags(write=False)
        self._theta_trim_rad = point.theta_trim_rad
        self._altitude_ft, self._airspeed_ft_s = point.altitude_ft, point.airspeed_ft_s
        self.x = np.zeros((self._n_runs, N_STATES))

    @property
    def x(self) -> np.ndarray:
        """Deviation state, shape (n_runs, 5)."""
        if self._x is None:
            # Built from the floats of the single-run path. Whoever holds it may change it in
            # place, so from now on it, not the floats, is the state.
            self._x = np.array([self._x_one])
            self._x_one = None
        return self._x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._x = value
        self._x_one = None

    def columns(self) -> tuple:
        """The state as five values x1..x5: floats for a single run, else (n_runs,) column views."""
        if self._n_runs == 1:
            return self._x_one if self._x_one is not None else tuple(self._x[0].tolist())
        return tuple(self.x.T)

    @property
    def point(self) -> FlightPoint:
        return self._point

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def n_runs(self) -> int:
        return self._n_runs

    @property
    def theta_rad(self) -> np.ndarray:
        """Absolute pitch attitude, trim plus deviation [rad], shape (n_runs,)."""
        return self._theta_trim_rad + self.x[:, 3]

    @property
    def q_rad_s(self) -> np.ndarray:
        """Pitch rate [rad/s], shape (n_runs,)."""
        return self.x[:, _Q]

    def air_state(self) -> tuple:
        """(altitude [ft], airspeed [ft/s]): the trim's plus x3 and x1 (floats for one run, else arrays)."""
        x = self.columns()
        return self._altitude_ft + x[2], self._airspeed_ft_s + x[0]

    def reset(self, x0: float | np.ndarray = 0.0) -> None:
        """Set the deviation state; ``x0`` must broadcast to (n_runs, 5)."""
        x = np.broadcast_to(np.asarray(x0, dtype=np.float64), (self._n_runs, N_STATES))
        self.x = np.array(x, dtype=np.float64, copy=True)

    def step(
        self,
        v_rad: float | np.ndarray,
        bias_rad_s2: float | np.ndarray = 0.0,
        gust_ft_s: float | np.ndarray = 0.0,
    ) -> np.ndarray:
        """Advance one dt with the inputs held constant; returns the new state (n_runs, 5).

        Computes x <- x @ Ad.T + u @ Bd.T, spelled out as elementwise multiply-adds in a
        fixed order. BLAS may pick different kernels (gemv vs gemm, FMA or not) for
        different n_runs; this form gives each run the same bits whatever n_runs is.
        """
        if (self._n_runs == 1 and self._rows is not None and _is_number(v_rad) and _is_number(bias_rad_s2)
                and _is_number(gust_ft_s)):
            self._run_one((float(v_rad),), bias_rad_s2, (float(gust_ft_s),))
            return self.x
        shape = (self._n_runs,)
        x = self.x
        acc = x[:, 0:1] * self._ad_columns[0]
        for j in range(1, N_STATES):
            acc = acc + x[:, j : j + 1] * self._ad_columns[j]
        for u, column in zip((v_rad, bias_rad_s2, gust_ft_s), self._bd_columns, strict=True):
            if _is_number(u):  # the same product u * Bd[i, k] for every run
                acc = acc + float(u) * column
            else:
                if not (isinstance(u, np.ndarray) and u.shape == shape and u.dtype == np.float64):
                    u = np.broadcast_to(np.asarray(u, dtype=np.float64), shape)
                acc = acc + u[:, None] * column
        self.x = acc
        return acc

    def run(self, v_rad, bias_rad_s2, gust_ft_s) -> list[tuple]:
        """``step`` for each entry of ``v_rad`` and ``gust_ft_s`` in turn, the bias held.

        Returns (theta [rad], q [rad/s]) after each step: floats for a single run whose
        inputs are Python floats (``_run_one``), else (n_runs,) arrays.
        """
        if self._n_runs == 1 and self._rows is not None and _is_number(bias_rad_s2):
            out = self._run_one(v_rad, bias_rad_s2, gust_ft_s)
            if out is not None:
                return out
        out = []
        for v, g in zip(v_rad, gust_ft_s, strict=True):
            x = self.step(v, bias_rad_s2, g)
            out.append((self._theta_trim_rad + x[:, 3], x[:, _Q]))
        return out

    def _run_one(self, v_rad, bias_rad_s2: float, gust_ft_s) -> list[tuple[float, float]] | None:
        """``step`` for one run on Python floats, each sum in the order ``step`` uses.

        Returns None, the state untouched, if a v or gust is not a Python float.
        """
        (a00, a01, a02, a03, a04, b00, b01, b02), (a10, a11, a12, a13, a14, b10, b11, b12), \
            (a20, a21, a22, a23, a24, b20, b21, b22), (a30, a31, a32, a33, a34, b30, b31, b32), \
            (a40, a41, a42, a43, a44, b40, b41, b42) = self._rows
        x0, x1, x2, x3, x4 = self.columns()
        bias = float(bias_rad_s2)
        # the bias terms bias * Bd[i, 1], the same products each step
        c0, c1, c2, c3, c4 = bias * b01, bias * b11, bias * b21, bias * b31, bias * b41
        trim = self._theta_trim_rad
        out = []
        append = out.append
        for v, g in zip(v_rad, gust_ft_s, strict=True):
            if type(v) is not float or type(g) is not float:
                return None
            y0 = x0 * a00 + x1 * a01 + x2 * a02 + x3 * a03 + x4 * a04 + v * b00 + c0 + g * b02
            y1 = x0 * a10 + x1 * a11 + x2 * a12 + x3 * a13 + x4 * a14 + v * b10 + c1 + g * b12
            y2 = x0 * a20 + x1 * a21 + x2 * a22 + x3 * a23 + x4 * a24 + v * b20 + c2 + g * b22
            y3 = x0 * a30 + x1 * a31 + x2 * a32 + x3 * a33 + x4 * a34 + v * b30 + c3 + g * b32
            x4 = x0 * a40 + x1 * a41 + x2 * a42 + x3 * a43 + x4 * a44 + v * b40 + c4 + g * b42
            x0, x1, x2, x3 = y0, y1, y2, y3
            append((trim + x3, x4))
        self._x = None
        self._x_one = (x0, x1, x2, x3, x4)
        return out


def _is_number(value) -> bool:
    """A Python int or float (numpy float64 included), which ``_run_one`` takes as a float."""
    return isinstance(value, (float, int))
