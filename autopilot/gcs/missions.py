"""The MAVLink mission protocol (https://mavlink.io/en/services/mission.html), answered empty.

pitchloop flies a pitch command, not waypoints: a download gets MISSION_COUNT 0, an
upload MISSION_ACK UNSUPPORTED, a clear MISSION_ACK ACCEPTED (there is nothing to
clear), so a ground station moves on. An upload or a clear from a station that may
not control is answered MISSION_ACK DENIED. AUTOPILOT_VERSION has no mission bit.
"""

from __future__ import annotations

from collections.abc import Callable

from autopilot.wire.link import MAVLINK, Link


class MissionProtocol:
    """MISSION_REQUEST_LIST, MISSION_COUNT (an upload) and MISSION_CLEAR_ALL, each answered for its mission_type."""

    def __init__(self, link: Link) -> None:
        self.link = link

    def handlers(self) -> dict[str, Callable[[object], None]]:
        return {"MISSION_REQUEST_LIST": self.on_request_list, "MISSION_COUNT": self.on_upload,
                "MISSION_CLEAR_ALL": self.on_clear_all}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {"MISSION_COUNT": self.refuse, "MISSION_CLEAR_ALL": self.refuse}

    def on_request_list(self, msg) -> None:
        self.link.send(MAVLINK.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                       msg.mission_type))

    def on_upload(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_UNSUPPORTED)

    def on_clear_all(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_ACCEPTED)

    def refuse(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_DENIED)

    def _ack(self, msg, result: int) -> None:
        self.link.send(MAVLINK.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                     msg.mission_type))
