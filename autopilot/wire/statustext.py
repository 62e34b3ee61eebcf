"""STATUSTEXT as MAVLink 2 sends a long text: <= 50-byte chunks sharing one id."""

from __future__ import annotations

from autopilot.wire.link import MAVLINK

STATUSTEXT_CHUNK = 50


def split_statustext(text: str) -> list[bytes]:
    """<= 50-byte ASCII chunks; a text of exactly k*50 bytes gets an empty terminating chunk.

    A receiver knows a chunked text ended when a chunk contains a NUL, i.e. is shorter
    than 50 bytes (MAVLink STATUSTEXT.chunk_seq).
    """
    data = text.encode("ascii", errors="replace")
    if len(data) <= STATUSTEXT_CHUNK:
        return [data]
    chunks = [data[i:i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK:
        chunks.append(b"")
    return chunks


class StatusTexts:
    """Builds the STATUSTEXT messages of one sender: a multi-chunk text gets the next nonzero id."""

    def __init__(self) -> None:
        self._text_id = 0

    def messages(self, severity: int, text: str) -> list:
        severity = max(MAVLINK.MAV_SEVERITY_EMERGENCY, min(MAVLINK.MAV_SEVERITY_DEBUG, int(severity)))
        chunks = split_statustext(text)
        text_id = 0
        if len(chunks) > 1:
            self._text_id = self._text_id % 0xFFFF + 1
            text_id = self._text_id
        return [MAVLINK.MAVLink_statustext_message(severity, chunk, text_id, seq) for seq, chunk in enumerate(chunks)]


class StatusTextJoiner:
    """The receiving side of one sender: chunks of a multi-chunk text (same nonzero id, chunk_seq 0, 1, ...)
    joined into the text, which ends with a chunk shorter than 50 bytes (or at MAX_CHUNKS: a lost end
    chunk does not hold a text back for ever)."""

    MAX_CHUNKS = 5

    def __init__(self) -> None:
        self._id: int | None = None
        self._parts: list[str] = []

    def feed(self, msg) -> str | None:
        """The whole text once its last chunk has come, else None."""
        chunk = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
        chunk = chunk.split("\0", 1)[0]
        text_id = getattr(msg, "id", 0) or 0
        if text_id == 0:
            return chunk
        if text_id != self._id or getattr(msg, "chunk_seq", 0) == 0:
            self._id, self._parts = text_id, []
        self._parts.append(chunk)
        if len(chunk) < STATUSTEXT_CHUNK or len(self._parts) >= self.MAX_CHUNKS:
            text, self._id, self._parts = "".join(self._parts), None, []
            return text
        return None
