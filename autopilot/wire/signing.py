"""MAVLink 2 signature checking that verifies before it remembers.

``VerifyingMAVLink`` is pymavlink's parser with ``check_signature`` replaced, so that one forged
packet cannot record a future timestamp and lock the genuine station out as replays.
Details: docs/gcs.md, section "Module notes: autopilot/wire/signing.py".
"""

from __future__ import annotations

import hashlib
import hmac
import struct

from autopilot.wire.dialect import MAVLINK

SIGNATURE_LEN = 6
"""Bytes of the truncated SHA-256 at the end of a signed packet."""
SIGNATURE_BLOCK_LEN = 13
"""link id (1) + timestamp (6) + signature (6)."""
NEW_STREAM_WINDOW = 6000 * 1000
"""How far a new stream's timestamp may lag ours: one minute in 10 us units."""
_TIMESTAMP = struct.Struct("<IH")  # 48-bit little-endian timestamp as low 32 and high 16 bits


def packet_timestamp(msgbuf: bytes | bytearray) -> int:
    """The signing timestamp of a signed packet (10 us units since 2015-01-01)."""
    low, high = _TIMESTAMP.unpack(bytes(msgbuf[-12:-6]))
    return low | high << 32


def signature_matches(secret_key: bytes, msgbuf: bytes | bytearray) -> bool:
    """True if the packet's 6-byte signature is SHA-256(key + packet without it), truncated."""
    digest = hashlib.sha256(bytes(secret_key) + bytes(msgbuf[:-SIGNATURE_LEN])).digest()
    return hmac.compare_digest(digest[:SIGNATURE_LEN], bytes(msgbuf[-SIGNATURE_LEN:]))


def check_signature(signing: MAVLINK.MAVLinkSigning, msgbuf: bytes | bytearray,
                    src_system: int, src_component: int) -> bool:
    """Verify a signed packet against ``signing``'s key, then its replay rules; record it only if both pass."""
    if signing.secret_key is None or len(msgbuf) < SIGNATURE_BLOCK_LEN:
        return False
    if not signature_matches(signing.secret_key, msgbuf):
        return False
    timestamp = packet_timestamp(msgbuf)
    stream = (msgbuf[-SIGNATURE_BLOCK_LEN], src_system, src_component)
    last = signing.stream_timestamps.get(stream)
    if last is not None:
        if timestamp <= last:
            return False
    elif timestamp + NEW_STREAM_WINDOW < signing.timestamp:
        return False
    signing.stream_timestamps[stream] = timestamp
    signing.timestamp = max(signing.timestamp, timestamp)
    return True


class VerifyingMAVLink(MAVLINK.MAVLink):
    """pymavlink's MAVLink 2 encoder/decoder of the project's dialect (``autopilot.wire.dialect``),
    with ``check_signature`` above."""

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        return check_signature(self.signing, msgbuf, srcSystem, srcComponent)
