"""The loop's clock: 64 Hz frames, and the timestamps frame k carries on the wire."""

from __future__ import annotations

FRAME_RATE_HZ = 64
FRAME_PERIOD_S = 1.0 / FRAME_RATE_HZ


def frame_time_ms(frame_index: int) -> int:
    """time_boot_ms of frame k at 64 Hz (whole milliseconds, as ATTITUDE carries it)."""
    return (frame_index * 1000) // FRAME_RATE_HZ


def frame_time_us(frame_index: int) -> int:
    """Exact microseconds of frame k at 64 Hz (15625 us per frame)."""
    return frame_index * 1_000_000 // FRAME_RATE_HZ
