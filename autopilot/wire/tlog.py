"""Telemetry logs (.tlog): each record an 8-byte big-endian uint64 of microseconds since
the Unix epoch, then one raw MAVLink packet (signature included), as MAVProxy writes them.

pymavlink's own logging writes nothing on UDP links and never logs sent packets, so
every link here records both directions itself. Records are flushed at least once a
second, so a crash loses at most a second.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

FLUSH_INTERVAL_S = 1.0


class SecondFlusher:
    """Flushes a file when its last flush is a second old: at most a second of records is lost."""

    def __init__(self, f) -> None:
        self._f = f
        self._last_flush = time.monotonic()

    def flush_if_due(self) -> None:
        now = time.monotonic()
        if now - self._last_flush >= FLUSH_INTERVAL_S:
            self._f.flush()
            self._last_flush = now


class TlogWriter:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")  # noqa: SIM115 - held open for the process lifetime
        self._flusher = SecondFlusher(self._f)
        self.records = 0

    def write(self, packet: bytes, unix_time_s: float | None = None) -> None:
        t_us = int((time.time() if unix_time_s is None else unix_time_s) * 1e6)
        self._f.write(struct.pack(">Q", t_us) + bytes(packet))
        self.records += 1
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush if the last flush is a second old; the owner calls this from its loop too,
        so records never wait in the buffer longer than a second, writes or no writes."""
        self._flusher.flush_if_due()

    def close(self) -> None:
        if not self._f.closed:
            self._f.flush()
            self._f.close()
