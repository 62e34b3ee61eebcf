"""Flight-computer modes, reported as HEARTBEAT custom_mode.

| custom_mode | mode     | servo                 | system_status |
|-------------|----------|-----------------------|---------------|
| 0           | STANDBY  | neutral (0 rad)       | STANDBY       |
| 1           | ENGAGED  | pitch loop            | ACTIVE        |
| 2           | FAILSAFE | neutral (0 rad)       | CRITICAL      |
"""

from __future__ import annotations

from enum import IntEnum


class Mode(IntEnum):
    STANDBY = 0
    ENGAGED = 1
    FAILSAFE = 2


MODE_BY_NAME = {m.name.lower(): m for m in Mode}
