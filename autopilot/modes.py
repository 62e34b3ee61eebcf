"""Flight-computer modes, reported as HEARTBEAT custom_mode.

| custom_mode | mode         | servo                 | system_status |
|-------------|--------------|-----------------------|---------------|
| 0           | STANDBY      | neutral (0 rad)       | STANDBY       |
| 1           | ENGAGED      | pitch loop            | ACTIVE        |
| 2           | FAILSAFE     | neutral (0 rad)       | CRITICAL      |
| 3           | LOST_CONTROL | neutral (0 rad)       | CRITICAL      |

LOST_CONTROL is entered when the loss-of-control watchdog (``autopilot.watchdog``) trips
while ENGAGED, and is left only by a ground-station mode command (re-engaging resets the
watchdog); unlike FAILSAFE it never recovers by itself. Neutral stabiliser is the safe
output because every open-loop linear model of the envelope (points a, b and the 42 grid
points of ``sim_bridge.envelope``) has all its eigenvalues in the left half-plane: with the
servo at 0 rad the airframe returns to trim, whereas the loop that lost control is the
thing driving it away (docs/watchdog.md).
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    STANDBY = 0
    ENGAGED = 1
    FAILSAFE = 2
    LOST_CONTROL = 3


MODE_BY_NAME = {m.name.lower(): m for m in Mode}
