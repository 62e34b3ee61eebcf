"""What a flight is: start condition, engagement, pitch command profile, duration.

The ``paper`` scenario is section V's: start at trim with theta deviation
+0.02 rad and q = -0.05 rad/s, open loop (servo at neutral) for 2 s while the
short-period modes damp, then engage; theta_c starts at the measured theta and
ramps at 3.52 deg/s toward 2 deg absolute pitch, then holds; 10 s in all.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot.core.timing import FRAME_RATE_HZ
from autopilot.core.validation import require_in_range


@dataclass(frozen=True)
class Scenario:
    profile: str = "paper"
    duration_s: float = 10.0
    engage_s: float = 2.0
    theta_dev_rad: float = 0.02
    q_dev_rad_s: float = -0.05

    def __post_init__(self) -> None:
        require_in_range("duration_s", self.duration_s, 0.1, 24 * 3600.0, "s")
        require_in_range("engage_s", self.engage_s, 0.0, self.duration_s, "s")
        require_in_range("theta_dev_rad", self.theta_dev_rad, -0.2, 0.2, "rad")
        require_in_range("q_dev_rad_s", self.q_dev_rad_s, -1.0, 1.0, "rad/s")

    @property
    def n_frames(self) -> int:
        """Frames 0..n_frames-1 are advanced; frame n_frames (t = duration) is measured only."""
        return round(self.duration_s * FRAME_RATE_HZ)

    def initial_state(self) -> np.ndarray:
        """Plant deviation from trim at t = 0: [x1, x2, x3, theta, q]."""
        return np.array([0.0, 0.0, 0.0, self.theta_dev_rad, self.q_dev_rad_s])

    def engaged(self, t_s: float) -> bool:
        return t_s >= self.engage_s


PAPER = Scenario()
