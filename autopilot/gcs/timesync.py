"""The MAVLink timesync protocol (https://mavlink.io/en/services/timesync.html) and PING, the answering side.

A TIMESYNC request (tc1 = 0) is answered with our time in tc1 [ns] and the request's ts1, as
MAVProxy's ``ping`` uses it; an answer (tc1 != 0) is someone else's round trip, not ours
to answer. Our time is the flight computer's wall clock, passed in (no GPS).

A PING request (target system and component 0: everyone) is answered with its time_usec and
seq, addressed to its sender, as the message's definition says; a PING addressed to someone
is an answer, not ours to answer.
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
