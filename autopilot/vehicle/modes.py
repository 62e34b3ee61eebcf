"""Flight-computer modes, reported as HEARTBEAT custom_mode.

| custom_mode | mode         | servo                 | system_status | armed |
|-------------|--------------|-----------------------|---------------|-------|
| 100         | STANDBY      | neutral (0 rad)       | STANDBY       | no    |
| 101         | ENGAGED      | pitch loop            | ACTIVE        | yes   |
| 102         | FAILSAFE     | neutral (0 rad)       | CRITICAL      | no    |
| 103         | LOST_CONTROL | neutral (0 rad)       | CRITICAL      | no    |

Why 100 and up: pymavlink (so MAVProxy, mavlogdump) names a fixed wing's custom modes from
ArduPlane's table whatever its autopilot, where 0-3 are MANUAL, CIRCLE, STABILIZE, TRAINING:
pitchloop's ENGAGED showed as CIRCLE. Numbers no ArduPlane mode uses show as "Mode(101)"
without configuration, and by pitchloop's names once pymavlink's custom mode map holds them
(``pitchloop modes --pymavlink-map``, docs/gcs.md); ArduPlane's own names stay as they are
beside them. The numbers of before (0-3) are not modes any more: a request with them (ArduPlane's
MANUAL, CIRCLE, STABILIZE, TRAINING, which MAVProxy sends by those names) is refused.

Clients that read the standard modes protocol (AVAILABLE_MODES, CURRENT_MODE) get the names and
which modes may be requested from the vehicle itself (``autopilot.gcs.modes_protocol``):
STANDBY and ENGAGED may; FAILSAFE and LOST_CONTROL are the vehicle's own verdicts, never a
ground station's request.

LOST_CONTROL is entered when the loss-of-control watchdog (``autopilot.loop.watchdog``) trips
while ENGAGED, and is left only by a ground-station mode command; unlike FAILSAFE it never
recovers by itself. An ENGAGED request re-engages (and resets the watchdog) only once the
trip's cause has cleared (``LossOfControlWatchdog.cleared``; until then it is answered
TEMPORARILY_REJECTED, with the reason in a STATUSTEXT); an ENGAGED request while engaged
changes nothing. Neutral stabiliser is the safe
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
CUSTOM_MODE_BASE = 100


def custom_mode(mode: Mode) -> int:
    """HEARTBEAT custom_mode of a mode."""
    return CUSTOM_MODE_BASE + int(mode)


REQUESTABLE = (Mode.STANDBY, Mode.ENGAGED)
"""The modes a ground station may ask for; FAILSAFE and LOST_CONTROL are entered by the vehicle only."""


def mode_from_custom(custom: int) -> Mode | None:
    """The mode a custom_mode number names (100-103), or None."""
    if CUSTOM_MODE_BASE <= custom < CUSTOM_MODE_BASE + len(Mode):
        return Mode(custom - CUSTOM_MODE_BASE)
    return None


def pymavlink_mode_names() -> dict[int, str]:
    """custom_mode -> name, as pymavlink's custom mode map (``~/.pymavlink/custom_mode_map.json``) takes them."""
    return {custom_mode(m): m.name for m in Mode}
