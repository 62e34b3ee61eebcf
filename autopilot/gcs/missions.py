"""The MAVLink mission protocol (https://mavlink.io/en/services/mission.html), answered empty.

pitchloop flies a pitch command, not waypoints: a download gets MISSION_COUNT 0, an
upload MISSION_ACK UNSUPPORTED (of no items, ACCEPTED: ArduPilot's clear), a clear
MISSION_ACK ACCEPTED (there is nothing to clear), a request of an item MISSION_ACK
INVALID_SEQUENCE (there is none), an item sent unasked MISSION_ACK UNSUPPORTED and
MISSION_SET_CURRENT a MISSION_CURRENT of no mission, so a ground station moves on
instead of waiting for its time-out. An upload or a clear from a station that may not
control is answered MISSION_ACK DENIED. AUTOPILOT_VERSION has no mission bit.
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
                "MISSION_CLEAR_ALL": self.on_clear_all, "MISSION_REQUEST_INT": self.on_request_item,
                "MISSION_REQUEST": self.on_request_item, "MISSION_ITEM_INT": self.on_item,
                "MISSION_ITEM": self.on_item, "MISSION_SET_CURRENT": self.on_set_current}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {"MISSION_COUNT": self.refuse, "MISSION_CLEAR_ALL": self.refuse}

    def on_request_list(self, msg) -> None:
        self.link.send(MAVLINK.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                       msg.mission_type))

    def on_upload(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_ACCEPTED if msg.count == 0 else MAVLINK.MAV_MISSION_UNSUPPORTED)

    def on_request_item(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_INVALID_SEQUENCE)

    def on_item(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_UNSUPPORTED)

    def on_set_current(self, msg) -> None:
        self.link.send(MAVLINK.MAVLink_mission_current_message(0, 0, MAVLINK.MISSION_STATE_NO_MISSION))

    def on_clear_all(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_ACCEPTED)

    def refuse(self, msg) -> None:
        self._ack(msg, MAVLINK.MAV_MISSION_DENIED)

    def _ack(self, msg, result: int) -> None:
        self.link.send(MAVLINK.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result,
                                                     getattr(msg, "mission_type", 0)))
