"""The Delilah stepper servo (paper section III), vectorised over runs.

A chain of effects applied at every 512 Hz input sample, in this order:
1. required direction d = sign(u - v); inside half a step of u it is 0 (no move
   brings v closer to u by more than it overshoots);
2. reversal: if d is non-zero and opposite to the last non-zero direction, a stop
   of 1/32 s (16 samples, this sample counted) starts, or restarts if one is running;
3. move: unless stopped, v moves one step of 0.2 deg (0.0035 rad) in direction d;
4. saturation: |v| stays within the travel of 0.446 rad (whole steps: 127 steps, 0.4445 rad).
v is kept as an integer step count so it never drifts off the step grid.
"""

from __future__ import annotations

import numpy as np

from autopilot.frames import SERVO_LIMIT_RAD
from autopilot.validation import require_in_range

SERVO_RATE_HZ = 512
STEP_RAD = 0.0035
STOP_S = 1.0 / 32.0
STOP_SAMPLES = round(STOP_S * SERVO_RATE_HZ)
MAX_STEPS = int(SERVO_LIMIT_RAD / STEP_RAD)


class StepperServo:
    """Output v [rad] after each 512 Hz sample of the command u [rad]; one entry per run."""

    def __init__(self, n_runs: int = 1, step_rad: float = STEP_RAD,
                 stop_samples: int = STOP_SAMPLES, limit_rad: float = SERVO_LIMIT_RAD) -> None:
        self.n_runs = int(require_in_range("n_runs", n_runs, 1, 1e7))
        self.step_rad = require_in_range("step_rad", step_rad, 1e-6, 0.1, "rad")
        self.stop_samples = int(require_in_range("stop_samples", stop_samples, 0, 10_000))
        self.limit_rad = require_in_range("limit_rad", limit_rad, self.step_rad, 1.0, "rad")
        self.max_steps = int(self.limit_rad / self.step_rad + 1e-9)
        self.reset()

    def reset(self) -> None:
        n = self.n_runs
        self.steps = np.zeros(n, dtype=np.int64)
        self.last_direction = np.zeros(n, dtype=np.int64)
        self.stop_left = np.zeros(n, dtype=np.int64)
        self.reversals = np.zeros(n, dtype=np.int64)

    @property
    def v_rad(self) -> np.ndarray:
        return self.steps * self.step_rad

    def sample(self, u_rad) -> np.ndarray:
        """Apply one 512 Hz command sample; return the new output v [rad]."""
        gap = np.asarray(u_rad, dtype=float) - self.steps * self.step_rad
        d = np.where(np.abs(gap) < 0.5 * self.step_rad, 0, np.sign(gap)).astype(np.int64)  # 1
        reversal = (d != 0) & (d == -self.last_direction)  # 2
        self.stop_left = np.where(reversal, self.stop_samples, self.stop_left)
        self.reversals += reversal
        self.last_direction = np.where(d != 0, d, self.last_direction)
        moving = self.stop_left == 0
        self.stop_left = np.where(moving, 0, self.stop_left - 1)
        self.steps = np.clip(self.steps + np.where(moving, d, 0), -self.max_steps, self.max_steps)  # 3, 4
        return self.v_rad
