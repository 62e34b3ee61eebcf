"""The simulated world, one 1/64 s frame at a time: servo -> plant -> sensors.

``sensor_frame()`` gives frame k's measurements; ``advance(command)`` ramps the command
over the frame (u + du/dt * tau) while the servo samples it at 512 Hz and the plant advances by exact
zero-order hold over each servo sample. The bridge process and the in-process
runner both step this object, so they share every number. The true state is
logged at each frame instant for analysis.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot.core.timing import FRAME_RATE_HZ, frame_time_ms, frame_time_us
from autopilot.wire.frames import SERVO_LIMIT_RAD, ActuatorCommand, SensorFrame
from autopilot.wire.sim_link import run0
from sim_bridge.disturbances import no_gust
from sim_bridge.envelope import FlightPoint
from sim_bridge.faults import NOMINAL, FaultBlocks, WorldFaults
from sim_bridge.jsbsim_plant import JsbsimPlant, JsbsimPoint
from sim_bridge.plant import Plant
from sim_bridge.servo import SERVO_RATE_HZ

SUBSTEPS = SERVO_RATE_HZ // FRAME_RATE_HZ


@dataclass
class TrueLog:
    """True state at each frame instant, one entry per frame.

    An entry is an (n_runs,) array ((n_runs, 5) for x), or for a single run on the float
    path a float (a 5-tuple for x); ``arrays`` stacks either kind the same way.
    """

    time_s: list[float] = field(default_factory=list)
    theta_rad: list = field(default_factory=list)
    q_rad_s: list = field(default_factory=list)
    x: list = field(default_factory=list)
    v_rad: list = field(default_factory=list)
    u_rad: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked as (runs, frames) arrays (x as (runs, frames, 5)); u has one fewer frame at most."""
        out = {"time_s": np.asarray(self.time_s)}
        for name in ("theta_rad", "q_rad_s", "v_rad", "u_rad"):
            values = getattr(self, name)
            out[name] = (np.stack([np.array(v, dtype=np.float64, ndmin=1) for v in values], axis=1) if values
                         else np.zeros((0, 0)))
        out["x"] = (np.stack([np.array(v, dtype=np.float64, ndmin=2) for v in self.x], axis=1) if self.x
                    else np.zeros((0, 0, 5)))
        return out


PlantPoint = FlightPoint | JsbsimPoint
"""What a world can fly: a linear Delilah model or a JSBSim aircraft's trim condition."""


def make_plant(point: PlantPoint, dt_s: float, n_runs: int,
               model: tuple[np.ndarray, np.ndarray] | None = None) -> Plant | JsbsimPlant:
    """The plant a point describes: the exact-ZOH linear model (``model``: per-run G, H of its
    own), or a JSBSim airframe."""
    if isinstance(point, JsbsimPoint):
        return JsbsimPlant(point, dt_s, n_runs)
    return Plant(point, dt_s, n_runs, model)


class SimWorld:
    """Plant, stepper servo, sensors and disturbances for ``n_runs`` parallel runs.

    A single run with finite commands runs on Python floats: ``StepperServo.run``,
    ``Plant.run`` and ``Sensors.measure`` each take their float path, which does the
    same IEEE operations in the same order as the array path and so gives the same bits,
    without numpy's per-call overhead (tens of microseconds per frame, not a millisecond).
    Within a frame the gust is evaluated at the substep times before the servo and the
    plant are stepped (the servo does not depend on the plant).
    """

    def __init__(self, point: PlantPoint, n_runs: int = 1, noise: str = "paper-mc", seed: int = 0,
                 bias_rad_s2: float = 0.0, gust: Callable[[float], float] = no_gust,
                 x0: np.ndarray | None = None, keep_log: bool = True,
                 faults: WorldFaults | tuple[WorldFaults, ...] = NOMINAL) -> None:
        """``keep_log=False`` keeps no ``TrueLog`` (``log`` is None): a bridge that may fly for
        hours writes its true state to its own file instead of holding every frame in memory.
        ``faults``: model error and sensor and servo faults (``sim_bridge/faults.py``), or a tuple
        of them, one per equal block of runs (``FaultBlocks``)."""
        self.point = point
        self.n_runs = n_runs
        self.bias_rad_s2 = bias_rad_s2
        self.gust = gust
        blocks = FaultBlocks(faults, n_runs)
        self.plant = make_plant(point, 1.0 / SERVO_RATE_HZ, n_runs, blocks.plant_model(point, seed))
        self.servo = blocks.servo()
        self.sensors = blocks.sensors(noise, seed)
        self.frame_index = 0
        self.log: TrueLog | None = TrueLog() if keep_log else None
        if x0 is not None:
            self.plant.reset(x0)
        self._prev_height_deviation_ft = self._height_deviation_ft()
        self._climb_ft_s = np.zeros(n_runs)
        theta, q = self.plant.theta_rad, self.plant.q_rad_s
        self.sensors.record(theta, q)
        self._pitch = (theta.copy(), q.copy())
        self._log_frame(theta.copy(), q.copy(), self.servo.v_rad)

    @property
    def time_s(self) -> float:
        return frame_time_us(self.frame_index) / 1e6

    def _height_deviation_ft(self):
        """Height deviation x3 [ft]: a float for one run, else a copy of the (n_runs,) column."""
        x3 = self.plant.columns()[2]
        return x3 if self.n_runs == 1 else x3.copy()

    def _log_frame(self, theta, q, v) -> None:
        """Log the frame instant; ``theta``, ``q``, ``v`` are floats or arrays the log may keep."""
        log = self.log
        if log is None:
            return
        log.time_s.append(self.time_s)
        log.theta_rad.append(theta)
        log.q_rad_s.append(q)
        log.x.append(self.plant.columns() if self.n_runs == 1 else self.plant.x.copy())
        log.v_rad.append(v)

    def sensor_frame_time_ms(self) -> int:
        """time_boot_ms of the current frame, as its sensor frame carries it."""
        return frame_time_ms(self.frame_index)

    def sensor_frame(self) -> SensorFrame:
        """Measurements of the current frame."""
        altitude_ft, airspeed_ft_s = self.plant.air_state()
        return self.sensors.measure(self.frame_index, altitude_ft=altitude_ft, airspeed_ft_s=airspeed_ft_s,
                                    climb_ft_s=self._climb_ft_s)

    def _command(self, command: ActuatorCommand) -> tuple:
        """(u, du/dt): two floats (one run, finite values) or two (n_runs,) float64 arrays."""
        if self.n_runs == 1:
            u0, du = _finite_float(command.u_rad), _finite_float(command.du_rad_s)
            if u0 is not None and du is not None:
                return u0, du
        shape = (self.n_runs,)
        return (np.broadcast_to(np.asarray(command.u_rad, dtype=float), shape),
                np.broadcast_to(np.asarray(command.du_rad_s, dtype=float), shape))

    def advance(self, command: ActuatorCommand) -> None:
        """Apply the frame's command (floats or per-run arrays) for 1/64 s and step to the next frame."""
        u0, du = self._command(command)
        t0 = self.time_s
        log = self.log
        if type(u0) is float:
            if log is not None:
                log.u_rad.append(u0)
            u = _servo_inputs(u0, du)
        else:
            if log is not None:
                log.u_rad.append(u0.copy())
            u = ActuatorCommand(u0, du).at(_TAUS[:, None])  # (substeps, n_runs)
        v = self.servo.run(u)
        gust = _NO_GUST if self.gust is no_gust else [self.gust(t0 + tau) for tau in _TAU_LIST]
        pitch = self.plant.run(v, self.bias_rad_s2, gust)
        self.sensors.record_many(pitch)
        x3 = self._height_deviation_ft()
        self._climb_ft_s = (x3 - self._prev_height_deviation_ft) * FRAME_RATE_HZ
        self._prev_height_deviation_ft = x3
        self.frame_index += 1
        theta, q = pitch[-1]
        self._pitch = (theta, q)
        self._log_frame(theta, q if type(q) is float else q.copy(), v[-1])

    def true_state(self) -> tuple[float, float, tuple[float, ...], float]:
        """Run 0's true theta [rad], q [rad/s], deviation state x (5 values) and servo output v
        [rad] at the current frame, as floats: what the bridge logs and sends as truth.

        theta and q are those the plant gave after the frame's last servo sample (the values
        its ``theta_rad`` and ``q_rad_s`` hold), without building arrays.
        """
        theta, q = self._pitch
        return run0(theta), run0(q), tuple(run0(v) for v in self.plant.columns()), run0(self.servo.v_rad)


_TAUS = np.arange(SUBSTEPS) / SERVO_RATE_HZ
"""Substep times within a frame, j / 512 s."""
_TAU_LIST = _TAUS.tolist()
_NO_GUST = [no_gust(0.0)] * SUBSTEPS


def _servo_inputs(u_rad: float, du_rad_s: float) -> list[float]:
    """``ActuatorCommand(u_rad, du_rad_s).at(tau)`` at the substep times, for finite floats.

    The same ramp and clip on Python floats (for non-NaN x, ops.clip(x, -L, L) is x inside
    (-L, L), else the bound) at a fraction of numpy's cost; tests/sim_bridge/test_world_fast_path.py
    checks it against ``at``.
    """
    hi = SERVO_LIMIT_RAD
    lo = -hi
    out = []
    for tau in _TAU_LIST:
        x = u_rad + du_rad_s * tau
        out.append(x if lo < x < hi else (hi if x > 0.0 else lo))
    return out


def _finite_float(value) -> float | None:
    """``value`` as a float if it is a finite number or a numeric array of one element, else None."""
    if type(value) is float:
        return value if math.isfinite(value) else None
    if isinstance(value, np.ndarray):
        if value.shape not in ((), (1,)) or value.dtype.kind not in "fiu":
            return None
        value = value.reshape(())[()]
    elif not isinstance(value, (float, int)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None
