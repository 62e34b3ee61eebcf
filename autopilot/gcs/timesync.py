"""The MAVLink timesync protocol and PING, the answering side: requests are answered with the
flight computer's wall clock (passed in), answers (someone else's round trip) are not.
Details: docs/gcs.md, section "Module notes: autopilot/gcs/timesync.py".
"""

from __future__ import annotations

from collections.abc import Callable

from autopilot.wire.link import MAVLINK, Link


class TimesyncProtocol:
    """TIMESYNC requests answered with ``wall_clock_s`` (Unix time [s])."""

    def __init__(self, link: Link, wall_clock_s: Callable[[], float]) -> None:
        self.link = link
        self.wall_clock_s = wall_clock_s

    def handlers(self) -> dict[str, Callable[[object], None]]:
        return {"TIMESYNC": self.on_timesync, "PING": self.on_ping}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {}

    def on_timesync(self, msg) -> None:
        if msg.tc1 != 0:
            return
        self.link.send(MAVLINK.MAVLink_timesync_message(int(self.wall_clock_s() * 1e9), msg.ts1))

    def on_ping(self, msg) -> None:
        if msg.target_system != 0 or msg.target_component != 0:
            return
        self.link.send(MAVLINK.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                    msg.get_srcComponent()))
