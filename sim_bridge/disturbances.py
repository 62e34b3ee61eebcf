"""External disturbances on the plant: pitching-moment bias and vertical gusts.

The paper names both: a structural pitch asymmetry from manufacturing tolerances
("may be large", an unknown constant moment) and gusts as future work.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass

from autopilot.core import cli_args
from autopilot.core.validation import require_in_range


@dataclass(frozen=True)
class OneMinusCosineGust:
    """Discrete vertical gust w(t) = A/2 (1 - cos(2 pi (t - t0)/L)) for t in [t0, t0 + L], in ft/s."""

    amplitude_ft_s: float = 10.0
    start_s: float = 6.0
    length_s: float = 1.0

    def __post_init__(self) -> None:
        require_in_range("amplitude_ft_s", self.amplitude_ft_s, -100.0, 100.0, "ft/s")
        require_in_range("start_s", self.start_s, 0.0, 1e6, "s")
        require_in_range("length_s", self.length_s, 1e-3, 1e3, "s")

    def __call__(self, t_s: float) -> float:
        tau = t_s - self.start_s
        if tau < 0.0 or tau > self.length_s:
            return 0.0
        return 0.5 * self.amplitude_ft_s * (1.0 - math.cos(2.0 * math.pi * tau / self.length_s))


def no_gust(t_s: float) -> float:
    return 0.0


def add_gust_arguments(parser: argparse.ArgumentParser) -> None:
    """``--gust FT_S [--gust-start S] [--gust-length S]``: the 1-cosine gust, declared once."""
    parser.add_argument("--gust", type=cli_args.finite_float, default=0.0, metavar="FT_S",
                        help="1-cosine vertical gust amplitude (on the JSBSim plant: a downward wind)")
    parser.add_argument("--gust-start", type=cli_args.non_negative_float, default=6.0, metavar="S")
    parser.add_argument("--gust-length", type=cli_args.positive_float, default=1.0, metavar="S")


def gust_from_args(args: argparse.Namespace) -> Callable[[float], float]:
    return OneMinusCosineGust(args.gust, args.gust_start, args.gust_length) if args.gust else no_gust
