"""A scripted ground station (``ScriptedPilot``): asks the vehicle for modes at given flight times
(``ModeStep``; ``--mode-at T=MODE``), as a pilot would from MAVProxy, timed on the vehicle's
ATTITUDE ``time_boot_ms`` and repeated until the HEARTBEAT shows the mode.
Details: docs/user_guide.md, section "Module notes: tools/mode_script.py".
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from autopilot.vehicle.modes import Mode, custom_mode, mode_from_custom
from autopilot.wire.link import AUTOPILOT_SYSTEM_ID, GCS_COMPONENT_ID, GCS_SYSTEM_ID, MAVLINK, Link

RETRY_S = 0.2
POLL_S = 0.005
ATTITUDE_HZ = 50.0


@dataclass(frozen=True)
class ModeStep:
    at_s: float
    """Flight time (the vehicle's time_boot_ms, s)."""
    mode: Mode


class ScriptedPilot:
    """The script's ground station on a ``udpin`` link the autopilot sends its telemetry to."""

    def __init__(self, url: str, steps: list[ModeStep], vehicle: int = AUTOPILOT_SYSTEM_ID) -> None:
        self.steps = sorted(steps, key=lambda s: s.at_s)
        self.vehicle = vehicle
        self.link = Link(url, GCS_SYSTEM_ID, GCS_COMPONENT_ID, name="mode script")
        self.flight_s: float | None = None
        self.mode: Mode | None = None
        self.done: list[tuple[float, Mode]] = []
        """(flight time the vehicle was seen in the mode, mode), one per step."""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mode-script", daemon=True)
        self._last_request = -float("inf")
        self._rate_asked = False

    def __enter__(self) -> ScriptedPilot:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.link.conn.close()

    def _run(self) -> None:
        while not self._stop.is_set() and len(self.done) < len(self.steps):
            self.link.wait(POLL_S)
            for msg in self.link.recv_all():
                self._read(msg)
            self._act()

    def _read(self, msg) -> None:
        if msg.get_srcSystem() != self.vehicle:
            return
        if not self._rate_asked:
            self._rate_asked = True
            self.link.send(MAVLINK.MAVLink_command_long_message(
                self.vehicle, 1, MAVLINK.MAV_CMD_SET_MESSAGE_INTERVAL, 0, MAVLINK.MAVLINK_MSG_ID_ATTITUDE,
                1e6 / ATTITUDE_HZ, 0, 0, 0, 0, 0))
        kind = msg.get_type()
        if kind == "ATTITUDE":
            self.flight_s = msg.time_boot_ms / 1000.0
        elif kind == "HEARTBEAT":
            self.mode = mode_from_custom(msg.custom_mode)

    def _act(self) -> None:
        step = self.steps[len(self.done)]
        if self.flight_s is None or self.flight_s < step.at_s:
            return
        if self.mode == step.mode and self._last_request > -float("inf"):
            self.done.append((self.flight_s, step.mode))
            self._last_request = -float("inf")
            return
        now = time.monotonic()
        if now - self._last_request >= RETRY_S:
            self._last_request = now
            self.link.send(MAVLINK.MAVLink_set_mode_message(self.vehicle, MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                            custom_mode(step.mode)))
