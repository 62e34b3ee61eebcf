"""What the flight computer knows about itself, shared with the ground-station side.

The flight-computer process owns one ``VehicleState`` and updates it every frame;
the ground-station link only reads it (telemetry) and returns requests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from autopilot.loop.pitch_loop import LoopStatus
from autopilot.vehicle.modes import REQUESTABLE, Mode


@dataclass
class VehicleState:
    mode: Mode = Mode.STANDBY
    hil: bool = True
    """Flying the simulator (HEARTBEAT base_mode HIL_ENABLED)."""
    controller: str = "hybrid"
    loop: LoopStatus | None = None
    u_rad: float = 0.0
    """The servo command last sent [rad]."""
    failsafe_reason: str = ""
    engage_refusal: str = ""
    """Why an ENGAGED request would be refused ("" if it would not): the loss-of-control watchdog's
    ``cleared()`` as of the last sensor frame (a parameter change counts from the next frame)."""
    sensors_healthy: bool = False
    rate_sensors: bool = True
    """q and dtheta_c/dt come from rate sensors (False: from the differentiators: no gyro on board)."""
    intended_mode: Mode | None = None
    """The mode a ground station last asked for and was granted (CURRENT_MODE's intended mode)."""
    counters: dict[str, int] = field(default_factory=dict)
    """Named event counters (rejected frames, bad packets, unsigned commands, ...)."""

    def count(self, name: str, n: int = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    @property
    def armable(self) -> bool:
        """The pre-arm check of SYS_STATUS: in STANDBY or ENGAGED, an arm (ENGAGED) request would fly
        the loop now. False in FAILSAFE and LOST_CONTROL, the vehicle's verdicts (out of LOST_CONTROL a
        ground station may still re-engage once the cause has cleared: a recovery, not an arm)."""
        return self.mode in REQUESTABLE and not self.mode_refusal(Mode.ENGAGED)

    def mode_refusal(self, mode: Mode) -> str:
        """Why a ground station's request for ``mode`` is refused now ("" if it is not): the one
        answer the COMMAND_ACK and the flight computer both give. ENGAGED waits for good sensor
        frames, for FAILSAFE's own recovery (``FS_RECOVER_N`` good frames: an arm must not skip it)
        and while a loss of control has not cleared; a request for ENGAGED while engaged changes
        nothing. FAILSAFE and LOST_CONTROL are never requests (``autopilot.vehicle.modes.REQUESTABLE``:
        the ground-station side refuses them first, and so does the flight computer)."""
        if mode not in REQUESTABLE:
            return f"{mode.name} is the vehicle's own verdict, never a request"
        if mode != Mode.ENGAGED or self.mode == Mode.ENGAGED:
            return ""
        if self.mode == Mode.FAILSAFE:
            return (f"FAILSAFE ({self.failsafe_reason or 'sensors or actuator link'}) re-engages by itself "
                    "after FS_RECOVER_N good frames")
        if not self.sensors_healthy:
            return "no good sensor frames: nothing to fly the loop on"
        return self.engage_refusal


@dataclass(frozen=True)
class SetMode:
    """A ground station asked for a mode."""

    mode: Mode
    refused: str = ""
    """Why its COMMAND_ACK already refused it ("" if it did not): the flight computer refuses it too,
    whatever the requests before it in the same read changed, so that the ACK is what happens."""


@dataclass(frozen=True)
class SetAttitudeTarget:
    """A ground station or companion set the pitch command (rate None: derive it as 0)."""

    theta_c_rad: float
    dtheta_c_rad_s: float | None
