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
    """The receiving side: chunks of a multi-chunk text (MAVLink 2: one nonzero id per text, chunk_seq 0,
    1, ...) joined into the text, which ends with a chunk shorter than 50 bytes (or at MAX_CHUNKS: a lost
    end chunk does not hold a text back for ever). Texts of several senders, or interleaved, are kept
    apart by (sender, id); at most MAX_PENDING are waiting, so a sender inventing ids grows nothing."""

    MAX_CHUNKS = 5
    MAX_PENDING = 16

    def __init__(self) -> None:
        self._parts: dict[tuple, list[str]] = {}

    def feed(self, sender: tuple, text_id: int, chunk_seq: int, chunk: str) -> str | None:
        """The whole text once its last chunk has come (a text of id 0 is whole), else None.
        ``chunk``: the chunk's text, decoded and cut at its first NUL by the caller."""
        if not text_id:
            return chunk
        key = (sender, text_id)
        parts = [] if chunk_seq == 0 else self._parts.get(key, [])
        parts.append(chunk)
        if len(chunk) < STATUSTEXT_CHUNK or len(parts) >= self.MAX_CHUNKS:
            self._parts.pop(key, None)
            return "".join(parts)
        if key not in self._parts and len(self._parts) >= self.MAX_PENDING:
            self._parts.clear()
        self._parts[key] = parts
        return None
