"""Attitude geometry: pitch and the (w, x, y, z) attitude quaternion MAVLink carries
(ATTITUDE_TARGET, SET_ATTITUDE_TARGET), with ZYX (yaw-pitch-roll) Euler angles."""

from __future__ import annotations

import math
from collections.abc import Sequence


def pitch_from_quaternion(q: Sequence[float]) -> float | None:
    """Pitch of a (w, x, y, z) attitude quaternion, ZYX (yaw-pitch-roll) Euler; None if it is not
    four finite numbers of a non-zero norm (a ground station or log may send anything)."""
    try:
        w, x, y, z = (float(c) for c in q)
    except (TypeError, ValueError):
        return None
    n2 = w * w + x * x + y * y + z * z
    if not math.isfinite(n2) or n2 < 1e-12:
        return None
    return math.asin(max(-1.0, min(1.0, 2.0 * (w * y - x * z) / n2)))


def quaternion_from_pitch(theta_rad: float) -> list[float]:
    """The unit quaternion of a pure pitch ``theta_rad`` (no roll, no yaw)."""
    return [math.cos(theta_rad / 2.0), 0.0, math.sin(theta_rad / 2.0), 0.0]
