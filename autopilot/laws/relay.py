"""Standard 1-sliding (relay) control, eq. (2) of Levant et al. (2000).

``u = -gain * sign(sigma)``. It keeps |sigma| = O(tau) with measurement step tau,
at the price of chattering: u switches between +gain and -gain every few samples.
Kept as the baseline the 2-sliding laws are compared against.
"""

from __future__ import annotations

from dataclasses import dataclass

from autopilot.core import ops
from autopilot.core.ops import Num
from autopilot.core.validation import DT_RANGE_S, GAIN_RANGE, require_in_range


@dataclass(frozen=True, slots=True)
class RelayComponents:
    """Last internal terms, for telemetry."""

    sigma: Num
    u: Num


class Relay:
    """Relay law, eq. (2). Memoryless: ``dt_s`` is accepted (and checked) so laws swap freely."""

    def __init__(self, *, gain: float = 1.0) -> None:
        self.gain = require_in_range("gain", gain, *GAIN_RANGE)
        self.reset()

    def reset(self) -> None:
        """Forget the last sample (only telemetry is held)."""
        self._sigma: Num = 0.0
        self._u: Num = 0.0

    def step(self, sigma: Num, dt_s: float) -> Num:
        """Control for the sample ``sigma``; ``dt_s`` is the time since the previous sample."""
        require_in_range("dt_s", dt_s, *DT_RANGE_S, "s")
        u = -self.gain * ops.sign(sigma)  # eq. (2)
        self._sigma, self._u = sigma, u
        return u

    @property
    def components(self) -> RelayComponents:
        return RelayComponents(sigma=self._sigma, u=self._u)
