"""A model-based pitch-rate observer: a steady-state Kalman filter on one linear model.

The engineering alternative to Levant's differentiator, with the same ``PitchRateEstimator``
interface; in ``tools`` because it needs the plant model. A comparison, not flown.
Details: docs/primary_problem.md, section "Module notes: tools/rate_observer.py".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.timing import FRAME_PERIOD_S
from autopilot.core.validation import require_in_range
from autopilot.loop.scheduler import ScheduledGains
from autopilot.wire.frames import SERVO_LIMIT_RAD, command_to_control, control_to_command
from sim_bridge.envelope import FlightPoint
from sim_bridge.plant import zoh
from sim_bridge.sensors import GM_SIGMA_RAD, GM_TAU_S, THETA_DELAY_S
from sim_bridge.servo import SERVO_RATE_HZ, STEP_RAD, StepperServo

_THETA, _Q, _D, _B = 3, 4, 5, 6
N_PLANT = 5
MAX_DELAY_FRAMES = 4
MAX_GAP_FRAMES = 8
"""A dt of more than this many frames (a link gap) is predicted over this many only."""
THETA_LIMIT_RAD = math.pi


@dataclass(frozen=True)
class ObserverNoise:
    """The filter's noise model: standard deviations, in the units their names say."""

    servo_sigma_rad: float = STEP_RAD
    """v - u, the servo's unknown error against the command, as white input noise per frame."""
    disturbance_rw_rad_s2: float = 0.2
    """Random-walk intensity of the pitching-moment disturbance d: std of d's change over 1 s [rad/s^2]."""
    theta_gm_sigma_rad: float = GM_SIGMA_RAD
    """Stationary std of the pitch sensor's Gauss-Markov error (0.01 deg)."""
    theta_gm_tau_s: float = GM_TAU_S
    """Its correlation time; 0 folds the GM error into the white measurement noise (no b state)."""
    theta_white_rad: float = 1e-6
    """White pitch measurement noise: the sensor's interpolation and the float32 wire."""

    def __post_init__(self) -> None:
        require_in_range("servo_sigma_rad", self.servo_sigma_rad, 0.0, 0.5, "rad")
        require_in_range("disturbance_rw_rad_s2", self.disturbance_rw_rad_s2, 0.0, 1e3, "rad/s^2")
        require_in_range("theta_gm_sigma_rad", self.theta_gm_sigma_rad, 0.0, 0.1, "rad")
        require_in_range("theta_gm_tau_s", self.theta_gm_tau_s, 0.0, 1e4, "s")
        require_in_range("theta_white_rad", self.theta_white_rad, 1e-12, 0.1, "rad")


@dataclass(frozen=True, eq=False)
class ObserverDesign:
    """The filter's matrices at one frame period; s[k|k] = s' + K (y - theta0 - C s'), s' = F s + B u."""

    model: FlightPoint
    noise: ObserverNoise
    frame_period_s: float
    delay_s: float
    delay_frames: int
    state_names: tuple[str, ...]
    F: np.ndarray
    B: np.ndarray
    C: np.ndarray
    K: np.ndarray
    Q: np.ndarray
    R: float
    P_prior: np.ndarray
    theta0_rad: float
    W_substeps: np.ndarray = field(repr=False)
    """(n_states, substeps): column j is the frame's response to a unit input held over servo sample j."""
    closed_loop_poles: np.ndarray = field(repr=False)

    @property
    def P_post(self) -> np.ndarray:
        """Steady-state covariance after the update, (I - K C) P_prior."""
        n = self.F.shape[0]
        return (np.eye(n) - np.outer(self.K, self.C)) @ self.P_prior

    @property
    def q_sigma_rad_s(self) -> float:
        """The filter's own steady-state std of its q error, under its noise model."""
        return float(math.sqrt(self.P_post[_Q, _Q]))


def _discretised_plant(model: FlightPoint, T: float, residual_s: float):
    """[x; d] over one frame: (Ad, Bd, W, c_theta).

    Exact ZOH of dx/dt = G x + H u + e5 d, dd/dt = 0 over T (Bd as a vector); W its response to
    a unit input held over each servo sample (columns sum to Bd); c_theta the row that gives
    theta residual_s before the frame instant, expm(-A r)[theta] (the input over r ignored).
    """
    Ac = np.zeros((N_PLANT + 1, N_PLANT + 1))
    Ac[:N_PLANT, :N_PLANT] = model.G
    Ac[_Q, _D] = 1.0
    Bc = np.zeros((N_PLANT + 1, 1))
    Bc[:N_PLANT, 0] = model.H
    Ad, Bd = zoh(Ac, Bc, T)
    substeps = max(int(round(SERVO_RATE_HZ * T)), 1)
    Ad_sub, Bd_sub = zoh(Ac, Bc, T / substeps)
    W = np.zeros((N_PLANT + 1, substeps))
    column = Bd_sub[:, 0]
    for j in range(substeps - 1, -1, -1):  # sample j acts through the substeps after it
        W[:, j] = column
        column = Ad_sub @ column
    return Ad, Bd[:, 0], W, scipy.linalg.expm(-Ac * residual_s)[_THETA]


def design_observer(model: FlightPoint, noise: ObserverNoise | None = None, delay_s: float = THETA_DELAY_S,
                    frame_period_s: float = FRAME_PERIOD_S) -> ObserverDesign:
    """Discretise ``model`` with its disturbance, sensor-error and delay states, and solve for K."""
    noise = noise if noise is not None else ObserverNoise()
    T = require_in_range("frame_period_s", frame_period_s, 1e-4, 1.0, "s")
    delay = require_in_range("delay_s", delay_s, 0.0, MAX_DELAY_FRAMES * T, "s")
    n_delay = int(round(delay / T))
    residual_s = delay - n_delay * T
    gm = noise.theta_gm_tau_s > 0.0
    names = [*("x1_ft_s", "x2_ft_s", "x3_ft", "theta_rad", "q_rad_s", "d_rad_s2"),
             *(("b_rad",) if gm else ()), *(f"theta_lag{j + 1}_rad" for j in range(n_delay))]
    n = len(names)
    Ad, Bd, W6, c_theta = _discretised_plant(model, T, residual_s)
    F = np.zeros((n, n))
    F[:6, :6] = Ad
    B = np.zeros(n)
    B[:6] = Bd
    W = np.zeros((n, W6.shape[1]))
    W[:6] = W6
    C = np.zeros(n)
    lag0 = 6 + int(gm)
    if gm:
        phi = math.exp(-T / noise.theta_gm_tau_s)
        F[_B, _B] = phi
        C[_B] = 1.0
    if n_delay:
        F[lag0, :6] = c_theta
        for j in range(1, n_delay):
            F[lag0 + j, lag0 + j - 1] = 1.0
        C[lag0 + n_delay - 1] = 1.0
    else:
        C[:6] += c_theta
    # process noise: v - u through the input column; d's random walk; the GM drive
    Q = noise.servo_sigma_rad ** 2 * np.outer(B, B)
    Q[_D, _D] += noise.disturbance_rw_rad_s2 ** 2 * T
    R = noise.theta_white_rad ** 2
    if gm:
        Q[_B, _B] += noise.theta_gm_sigma_rad ** 2 * (1.0 - phi * phi)
    else:
        R += noise.theta_gm_sigma_rad ** 2
    P = scipy.linalg.solve_discrete_are(F.T, C[:, None], Q, np.array([[R]]))
    P = 0.5 * (P + P.T)
    K = P @ C / (C @ P @ C + R)
    poles = np.linalg.eigvals((np.eye(n) - np.outer(K, C)) @ F)
    if not np.all(np.abs(poles) < 1.0):
        raise ValueError(f"observer for point {model.id!r} is not stable: max |pole| {np.abs(poles).max():.6f}")
    for arr in (F, B, C, K, Q, P, W, poles):
        arr.setflags(write=False)
    return ObserverDesign(model, noise, T, delay, n_delay, tuple(names), F, B, C, K, Q, R, P,
                          model.theta_trim_rad, W, poles)


class KalmanRate:
    """q from a steady-state Kalman filter on ``model_point``'s linear model (a ``PitchRateEstimator``).

    ``model_point`` is the model the filter believes; fly it at another point (or give it
    ``perturbed_point(...)``) to measure what model error costs. ``dt_s`` is rounded to whole
    frame periods (the timestamps' whole milliseconds give 15 or 16 ms for 15.625): more than
    one means frames were lost, and the filter predicts over the missing ones.

    ``servo_replica=True`` feeds the model, instead of the held command, the output of a
    replica of the stepper servo (``sim_bridge/servo.py``) driven by the command as the wire
    delivers it, held over the frame, integrated exactly over the servo's 512 Hz samples. It
    knows the steps, the travel and the stops at reversals; it cannot know the in-frame ramp
    du_dyn * tau of the hybrid law (the interface passes u only) nor where the real servo
    stood when the filter was reset.
    """

    def __init__(self, model_point: FlightPoint, noise: ObserverNoise | None = None,
                 delay_s: float = THETA_DELAY_S, frame_period_s: float = FRAME_PERIOD_S,
                 servo_replica: bool = False) -> None:
        self.design = d = design_observer(model_point, noise, delay_s, frame_period_s)
        self.servo_replica = servo_replica
        self._theta0 = d.theta0_rad
        self._rate_hz = 1.0 / d.frame_period_s
        n = len(d.K)
        # One buffer z = [s; drive; y], drive the held command (1) or the replica's samples (8),
        # and one product a frame: s <- M z, with the update folded into the prediction,
        # M = [(I - K C) F, (I - K C) B, K]; without a sample, M0 = [F, B, 0].
        B = d.W_substeps if servo_replica else d.B[:, None]
        IKC = np.eye(n) - np.outer(d.K, d.C)
        self._n = n
        self._m = B.shape[1]
        self._M = np.hstack([IKC @ d.F, IKC @ B, d.K[:, None]])
        self._M0 = np.hstack([d.F, B, np.zeros((n, 1))])
        # states the first sample initialises: theta and the delay register
        self._init_mask = np.array([name.startswith("theta") for name in d.state_names], dtype=float)
        self.reset()

    def reset(self) -> None:
        self._z: np.ndarray | None = None
        self._servo: StepperServo | None = None

    @property
    def state(self) -> np.ndarray | None:
        """A copy of the state, (n_states,) or (n_states, runs), in ``design.state_names`` order."""
        return None if self._z is None else self._z[: self._n].copy()

    @property
    def disturbance_rad_s2(self) -> Num | None:
        """The estimated pitching-moment disturbance d [rad/s^2]."""
        return None if self._z is None else _out(self._z[_D])

    def step(self, theta_rad: Num, u_prev_rad: Num, gains: ScheduledGains, dt_s: float) -> Num:
        """q [rad/s] at this frame from its pitch sample and the command held over the last frame."""
        ok = ops.isfinite(theta_rad)
        y = ops.clip(ops.where(ok, theta_rad, 0.0), -THETA_LIMIT_RAD, THETA_LIMIT_RAD) - self._theta0
        u = ops.clip(ops.where(ops.isfinite(u_prev_rad), u_prev_rad, 0.0), -SERVO_LIMIT_RAD, SERVO_LIMIT_RAD)
        z = self._z
        if z is None:
            return self._start(y, ok)
        n = self._n
        frames = self._frames(dt_s)
        while frames > 1:  # frames were lost: predict over them
            self._drive(z, u)
            z[:n] = self._M0 @ z
            frames -= 1
        self._drive(z, u)
        z[n + self._m] = y
        if ok is True:
            z[:n] = self._M @ z
            return z.item(_Q)
        if ok is False:
            z[:n] = self._M0 @ z
            return z.item(_Q)
        z[:n] = np.where(ok, self._M @ z, self._M0 @ z)
        return z[_Q].copy()

    def _start(self, y: Num, ok) -> Num:
        """The first sample: theta and the delay register at the measured pitch, the rest 0."""
        shape = np.shape(y)
        self._z = np.zeros((self._n + self._m + 1, *shape))
        self._z[: self._n] = self._init_mask.reshape((-1,) + (1,) * len(shape)) * np.where(ok, y, 0.0)
        if self.servo_replica:
            self._servo = StepperServo(int(np.size(y)))
        return _out(self._z[_Q])

    def _drive(self, z: np.ndarray, u: Num) -> None:
        """Put what drives the model over this frame in z: the held command, or the replica's samples."""
        n = self._n
        if self._servo is None:
            z[n] = u
            return
        u_wire = control_to_command(command_to_control(u))
        if z.ndim == 1:
            z[n : n + self._m] = self._servo.run([float(u_wire)] * self._m)
        else:
            z[n : n + self._m] = self._servo.run(np.broadcast_to(u_wire, (self._m, z.shape[1])))

    def _frames(self, dt_s: float) -> int:
        """dt in whole frame periods, 1 to MAX_GAP_FRAMES (1 for a dt that is not a finite number)."""
        frames = dt_s * self._rate_hz + 0.5
        if not 1.0 <= frames < MAX_GAP_FRAMES:  # NaN too
            return MAX_GAP_FRAMES if frames >= MAX_GAP_FRAMES else 1
        return int(frames)


def _out(value) -> Num:
    """A state entry as the interface returns it: a float for one vehicle, else a (runs,) copy."""
    return float(value) if np.ndim(value) == 0 else np.array(value, dtype=np.float64)


# Aerodynamic derivatives of G (0-based): the entries ``sim_bridge/envelope.py`` scales with
# rho*V, the density scale height or p. Gravity (g14, g24), kinematics (-W0, U0, the h-dot row,
# theta-dot = q) and structural zeros are physics the model gets right, and are left alone.
AERO_ENTRIES = ((0, 0), (0, 1), (1, 0), (1, 1), (4, 0), (4, 1), (4, 4), (0, 2), (1, 2), (4, 2), (4, 3))


def perturbed_point(point: FlightPoint, seed: int, fraction: float = 0.3, control: bool = False) -> FlightPoint:
    """``point`` with each aerodynamic derivative of G scaled by a seeded uniform 1 +/- ``fraction``.

    ``control=True`` scales H (the control derivatives) the same way. Deterministic in ``seed``.
    """
    frac = require_in_range("fraction", fraction, 0.0, 0.99)
    rng = np.random.default_rng(seed)
    G = np.array(point.G)
    for ij in AERO_ENTRIES:
        G[ij] *= 1.0 + frac * rng.uniform(-1.0, 1.0)
    H = np.array(point.H)
    if control:
        H *= 1.0 + frac * rng.uniform(-1.0, 1.0, H.shape)
    return FlightPoint(f"{point.id}~{seed}", point.altitude_ft, point.mach, point.p_psf, G, H, True)
