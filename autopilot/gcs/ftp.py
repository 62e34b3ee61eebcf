"""MAVLink FTP (https://mavlink.io/en/services/ftp.html), answered with a NAK: pitchloop has no files to serve.

A ground station that tries FTP first (MAVProxy fetches parameters by FTP) gets a NAK at
once and falls back instead of timing out: FILE_NOT_FOUND for a request naming a path,
FAIL for any other. TerminateSession and ResetSessions are ACKed, as ArduPilot and PX4 do:
there is no session to end, so ending them succeeds. AUTOPILOT_VERSION has no FTP capability bit.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Sequence

from autopilot.vehicle.state import VehicleState
from autopilot.wire.link import MAVLINK, Link

# Payload header: seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8, offset u32.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_PAYLOAD_LEN = 251
FTP_OP_ACK = 128
FTP_OP_NAK = 129
FTP_SESSION_OPCODES = frozenset({1, 2})
"""TerminateSession, ResetSessions."""
FTP_ERR_FAIL = 1
FTP_ERR_FILE_NOT_FOUND = 10
FTP_PATH_OPCODES = frozenset({3, 4, 8, 10, 11, 12, 13, 14})
"""ListDirectory, OpenFileRO, RemoveFile, RemoveDirectory, OpenFileWO, TruncateFile, Rename, CalcFileCRC32."""


def ftp_reply_payload(request_payload: Sequence[int], opcode: int, data: bytes = b"") -> bytes:
    """The ACK or NAK answering a MAVLink FTP request: seq + 1, same session, req_opcode = request opcode."""
    head = bytes(bytearray(request_payload[:FTP_HEADER.size])).ljust(FTP_HEADER.size, b"\0")
    seq, session, request, _size, _req, _burst, _pad, offset = FTP_HEADER.unpack(head)
    header = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, opcode, len(data), request, 0, 0, offset)
    return (header + data).ljust(FTP_PAYLOAD_LEN, b"\0")


def ftp_nak_payload(request_payload: Sequence[int], error: int) -> bytes:
    """The NAK answering a MAVLink FTP request, with its error code."""
    return ftp_reply_payload(request_payload, FTP_OP_NAK, bytes([error]))


class FtpProtocol:
    """FILE_TRANSFER_PROTOCOL: every request NAKed, counted in ``gcs_ftp_nak``."""

    def __init__(self, link: Link, vehicle: VehicleState) -> None:
        self.link = link
        self.vehicle = vehicle

    def handlers(self) -> dict[str, Callable[[object], None]]:
        return {"FILE_TRANSFER_PROTOCOL": self.on_request}

    def refusals(self) -> dict[str, Callable[[object], None]]:
        return {}

    def on_request(self, msg) -> None:
        opcode = msg.payload[3] if len(msg.payload) > 3 else 0
        if opcode in FTP_SESSION_OPCODES:
            payload = ftp_reply_payload(msg.payload, FTP_OP_ACK)
            self.vehicle.count("gcs_ftp_ack")
        else:
            error = FTP_ERR_FILE_NOT_FOUND if opcode in FTP_PATH_OPCODES else FTP_ERR_FAIL
            payload = ftp_nak_payload(msg.payload, error)
            self.vehicle.count("gcs_ftp_nak")
        self.link.send(MAVLINK.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), payload))
