"""The simulated world, one 1/64 s frame at a time: servo -> plant -> sensors.

``sensor_frame()`` gives frame k's measurements; ``advance(command)`` ramps the command
over the frame (u + du/dt * tau) while the servo samples it at 512 Hz and the plant advances by exact
zero-order hold over each servo sample. The bridge process and the in-process
runner both step this object, so they share every number. The true state is
logged at each frame instant for analysis.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot.frames import FRAME_RATE_HZ, ActuatorCommand, SensorFrame, frame_time_ms, frame_time_us
from sim_bridge.disturbances import no_gust
from sim_bridge.envelope import FlightPoint
from sim_bridge.plant import Plant
from sim_bridge.sensors import Sensors
from sim_bridge.servo import SERVO_RATE_HZ, StepperServo

SUBSTEPS = SERVO_RATE_HZ // FRAME_RATE_HZ


@dataclass
class TrueLog:
    """True state at each frame instant, arrays grown frame by frame ((frames, runs))."""

    time_s: list[float] = field(default_factory=list)
    theta_rad: list[np.ndarray] = field(default_factory=list)
    q_rad_s: list[np.ndarray] = field(default_factory=list)
    x: list[np.ndarray] = field(default_factory=list)
    v_rad: list[np.ndarray] = field(default_factory=list)
    u_rad: list[np.ndarray] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        """Stacked as (runs, frames) arrays (x as (runs, frames, 5)); u has one fewer frame at most."""
        out = {"time_s": np.asarray(self.time_s)}
        for name in ("theta_rad", "q_rad_s", "v_rad", "u_rad"):
            values = getattr(self, name)
            out[name] = np.stack(values, axis=1) if values else np.zeros((0, 0))
        out["x"] = np.stack(self.x, axis=1) if self.x else np.zeros((0, 0, 5))
        return out


class SimWorld:
    """Plant, stepper servo, sensors and disturbances for ``n_runs`` parallel runs."""

    def __init__(self, point: FlightPoint, n_runs: int = 1, noise: str = "paper-mc", seed: int = 0,
                 bias_rad_s2: float = 0.0, gust: Callable[[float], float] = no_gust,
                 x0: np.ndarray | None = None) -> None:
        self.point = point
        self.n_runs = n_runs
        self.bias_rad_s2 = bias_rad_s2
        self.gust = gust
        self.plant = Plant(point, 1.0 / SERVO_RATE_HZ, n_runs)
        self.servo = StepperServo(n_runs)
        self.sensors = Sensors(n_runs, noise, seed)
        self.frame_index = 0
        self.log = TrueLog()
        if x0 is not None:
            self.plant.reset(x0)
        self._prev_x3 = self.plant.x[:, 2].copy()
        self._climb_ft_s = np.zeros(n_runs)
        self.sensors.record(self.plant.theta_rad, self.plant.q_rad_s)
        self._log_frame()

    @property
    def time_s(self) -> float:
        return frame_time_us(self.frame_index) / 1e6

    def _log_frame(self) -> None:
        self.log.time_s.append(self.time_s)
        self.log.theta_rad.append(self.plant.theta_rad.copy())
        self.log.q_rad_s.append(self.plant.q_rad_s.copy())
        self.log.x.append(self.plant.x.copy())
        self.log.v_rad.append(self.servo.v_rad)

    def sensor_frame_time_ms(self) -> int:
        """time_boot_ms of the current frame, as its sensor frame carries it."""
        return frame_time_ms(self.frame_index)

    def sensor_frame(self) -> SensorFrame:
        """Measurements of the current frame."""
        x = self.plant.x
        return self.sensors.measure(
            self.frame_index,
            altitude_ft=self.point.altitude_ft + x[:, 2],
            airspeed_ft_s=self.point.airspeed_ft_s + x[:, 0],
            climb_ft_s=self._climb_ft_s,
        )

    def advance(self, command: ActuatorCommand) -> None:
        """Apply the frame's command (floats or per-run arrays) for 1/64 s and step to the next frame."""
        u0 = np.broadcast_to(np.asarray(command.u_rad, dtype=float), (self.n_runs,))
        du = np.broadcast_to(np.asarray(command.du_rad_s, dtype=float), (self.n_runs,))
        cmd = ActuatorCommand(u0, du)
        self.log.u_rad.append(u0.copy())
        t0 = self.time_s
        for j in range(SUBSTEPS):
            v = self.servo.sample(cmd.at(j / SERVO_RATE_HZ))
            self.plant.step(v, self.bias_rad_s2, self.gust(t0 + j / SERVO_RATE_HZ))
            self.sensors.record(self.plant.theta_rad, self.plant.q_rad_s)
        x3 = self.plant.x[:, 2]
        self._climb_ft_s = (x3 - self._prev_x3) * FRAME_RATE_HZ
        self._prev_x3 = x3.copy()
        self.frame_index += 1
        self._log_frame()
