"""The one check every configurable value goes through."""

from __future__ import annotations

import math

DT_RANGE_S = (1e-9, 10.0)
"""Any sane sample step for a control law; the flight computer clamps dt before this."""
GAIN_RANGE = (1e-9, 1e9)
"""A strictly positive, finite gain."""


def require_in_range(name: str, value: float, lo: float, hi: float, unit: str = "") -> float:
    """Return ``value`` as a float if it is finite and in [lo, hi]; else raise ValueError.

    The message names the parameter, its range (with unit) and the offending value,
    so a ground-station user or a config file author sees at once what to fix.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number in [{lo:g}, {hi:g}]{_u(unit)}, got {value!r}") from None
    if not math.isfinite(v) or not lo <= v <= hi:
        raise ValueError(f"{name} must be in [{lo:g}, {hi:g}]{_u(unit)}, got {value!r}")
    return v


def _u(unit: str) -> str:
    return f" {unit}" if unit else ""
