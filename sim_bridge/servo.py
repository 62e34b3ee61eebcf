"""The Delilah stepper servo (paper section III), vectorised over runs: 0.2 deg steps at
512 Hz, a 1/32 s stop on each reversal, saturation at 0.446 rad, kept as an integer
step count.
Details: docs/design_notes.md, section "Module notes: sim_bridge/servo.py".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from autopilot.core.validation import require_in_range
from autopilot.wire.frames import SERVO_LIMIT_RAD

SERVO_RATE_HZ = 512
STEP_RAD = 0.0035
STOP_S = 1.0 / 32.0
STOP_SAMPLES = round(STOP_S * SERVO_RATE_HZ)
MAX_STEPS = int(SERVO_LIMIT_RAD / STEP_RAD)
_INF = float("inf")


class StepperServo:
    """Output v [rad] after each 512 Hz sample of the command u [rad]; one entry per run."""

    def __init__(self, n_runs: int = 1, step_rad: float = STEP_RAD,
                 stop_samples: int = STOP_SAMPLES, limit_rad: float = SERVO_LIMIT_RAD,
                 move_interval: int = 1) -> None:
        self.n_runs = int(require_in_range("n_runs", n_runs, 1, 1e7))
        self.step_rad = require_in_range("step_rad", step_rad, 1e-6, 0.1, "rad")
        self.stop_samples = int(require_in_range("stop_samples", stop_samples, 0, 10_000))
        self.limit_rad = require_in_range("limit_rad", limit_rad, self.step_rad, 1.0, "rad")
        self.max_steps = int(self.limit_rad / self.step_rad + 1e-9)
        interval = require_in_range("move_interval", move_interval, 1, 10_000)
        if interval != int(interval):
            raise ValueError(f"move_interval must be a whole number of samples, got {move_interval!r}")
        self.move_interval = int(interval)
        self.reset()

    def reset(self) -> None:
        n = self.n_runs
        self.steps = np.zeros(n, dtype=np.int64)
        self.last_direction = np.zeros(n, dtype=np.int64)
        self.stop_left = np.zeros(n, dtype=np.int64)
        self.reversals = np.zeros(n, dtype=np.int64)
        self.since_move = np.full(n, self.move_interval, dtype=np.int64)
        """Samples since the last step (rate-limited servo only)."""

    @property
    def v_rad(self) -> np.ndarray:
        return self.steps * self.step_rad

    def sample(self, u_rad) -> np.ndarray:
        """Apply one 512 Hz command sample; return the new output v [rad]."""
        gap = np.asarray(u_rad, dtype=float) - self.steps * self.step_rad
        # A non-finite command has no direction: the servo holds (it never reaches v).
        hold = ~np.isfinite(gap) | (np.abs(gap) < 0.5 * self.step_rad)
        d = np.where(hold, 0.0, np.sign(np.where(hold, 0.0, gap))).astype(np.int64)  # 1
        reversal = (d != 0) & (d == -self.last_direction)  # 2
        self.stop_left = np.where(reversal, self.stop_samples, self.stop_left)
        self.reversals += reversal
        self.last_direction = np.where(d != 0, d, self.last_direction)
        free = self.stop_left == 0
        self.stop_left = np.where(free, 0, self.stop_left - 1)
        moving = free
        if self.move_interval > 1:
            moving = free & (self.since_move >= self.move_interval)
            self.since_move = np.where(moving & (d != 0), 1, self.since_move + 1)
        self.steps = np.minimum(np.maximum(self.steps + np.where(moving, d, 0), -self.max_steps),  # 3, 4 (clip)
                                self.max_steps)
        return self.v_rad

    def run(self, u_rad: Sequence[float] | np.ndarray) -> list[float] | np.ndarray:
        """Apply successive 512 Hz samples and return v [rad] after each.

        ``u_rad`` is a list of floats for a single run (returns a list of floats) or an
        array of shape (samples, n_runs) (returns an array of that shape).
        """
        if isinstance(u_rad, np.ndarray) or self.n_runs != 1:
            return np.stack([self.sample(u) for u in u_rad])
        v = self._run_one(u_rad)
        if v is None:  # a non-float command, or a state _run_one does not model: the numpy path
            v = [float(self.sample(u)[0]) for u in u_rad]
        return v

    def _run_one(self, u_rad: Sequence[float]) -> list[float] | None:
        """``sample`` for one run on Python numbers, effect by effect in the same order (1-4)."""
        if self.move_interval > 1:
            return None
        top, step, stop_samples = self.max_steps, self.step_rad, self.stop_samples
        steps, last, stop_left = self.steps.item(), self.last_direction.item(), self.stop_left.item()
        if not (-top <= steps <= top and -1 <= last <= 1 and stop_left >= 0):
            return None
        half, reversals, v = 0.5 * step, 0, []
        for u in u_rad:
            if type(u) is not float:
                return None  # nothing has been changed yet
            gap = u - steps * step
            # 1; a non-finite command has no direction, as in ``sample``
            d = 0 if not abs(gap) < _INF or abs(gap) < half else (1 if gap > 0.0 else -1)
            if d != 0:
                if d == -last:  # 2
                    stop_left = stop_samples
                    reversals += 1
                last = d
            if stop_left != 0:
                stop_left -= 1
            elif -top <= steps + d <= top:  # 3, 4 (steps is within the travel: clip = do not move)
                steps += d
            v.append(steps * step)
        self.steps[0], self.last_direction[0], self.stop_left[0] = steps, last, stop_left
        self.reversals[0] += reversals
        return v
