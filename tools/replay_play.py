"""A recorded flight played back onto a link, headless (``play``; ``pitchloop replay play TLOG --out
LINK`` parses and prints in ``tools/cli/replay.py``): the vehicle's own packets, raw, at the
recorded (judged) timing or faster.
Details: docs/user_guide.md, section "Module notes: tools/replay_play.py".
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from autopilot.wire.link import Link
from tools.logs.reader import iter_records


@dataclass
class PlayStats:
    sent: int = 0
    first_offset_s: float | None = None
    last_offset_s: float | None = None
    wall_s: float = 0.0
    gaps_skipped: int = 0
    """Gaps longer than the bound: played at once."""
    gaps_backwards: int = 0
    """Records earlier than the one before (a clock stepped back, or a damaged timestamp): played at once."""
    skipped_s: float = 0.0
    """The time the skipped gaps claimed (not waited)."""


MIN_GAP_S = 5.0
"""The default bound is never below this: a 1 Hz HEARTBEAT (every log's slowest message), late, or a few lost."""
GAP_SAMPLE = 10_000


def plausible_gap_s(path: str, sysid: int) -> float:
    """The longest gap the log's own rhythm allows: 4 x the 99th percentile of its first
    GAP_SAMPLE gaps between the vehicle's records, at least MIN_GAP_S."""
    times = []
    for t_s, _ in iter_records(path, sysids=(sysid,), unknown=True):
        times.append(t_s)
        if len(times) > GAP_SAMPLE:
            break
    gaps = np.diff(np.asarray(times))
    gaps = gaps[gaps > 0]
    return max(MIN_GAP_S, 4.0 * float(np.percentile(gaps, 99))) if gaps.size else MIN_GAP_S


def check_options(speed: float, seek_s: float, until_s: float | None, pause_at_s: float | None,
                  pause_for_s: float, max_gap_s: float | None = None) -> None:
    """Refuse options that are out of range or could not act (ValueError naming the option)."""
    if max_gap_s is not None and not (math.isfinite(max_gap_s) and max_gap_s > 0):
        raise ValueError(f"--max-gap must be a finite number of seconds > 0, got {max_gap_s!r}")
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(f"--speed must be a finite number > 0, got {speed!r}")
    if until_s is not None and not until_s > seek_s:
        raise ValueError(f"--until ({until_s:g} s) must be after --seek ({seek_s:g} s)")
    if pause_for_s and pause_at_s is None:
        raise ValueError(f"--pause-for {pause_for_s:g} needs --pause-at: there is no pause to hold")


def play(path: str, link: Link, sysid: int, speed: float = 1.0, seek_s: float = 0.0,
         until_s: float | None = None, pause_at_s: float | None = None, pause_for_s: float = 0.0,
         max_gap_s: float | None = None, sleep=time.sleep, clock=time.monotonic) -> PlayStats:
    """Send ``sysid``'s recorded packets from offset ``seek_s`` to ``until_s`` at ``speed`` x, each gap
    between records waited only if it is in [0, ``max_gap_s``] (default ``plausible_gap_s``)."""
    check_options(speed, seek_s, until_s, pause_at_s, pause_for_s, max_gap_s)
    bound_s = plausible_gap_s(path, sysid) if max_gap_s is None else max_gap_s
    stats = PlayStats()
    prev_s: float | None = None
    offset = 0.0  # along the judged timeline
    t_wall0 = t_off0 = None
    paused = pause_at_s is None
    for t_s, msg in iter_records(path, sysids=(sysid,), unknown=True):
        if prev_s is not None:
            gap = t_s - prev_s
            if gap < 0:
                stats.gaps_backwards += 1
            elif gap > bound_s:
                stats.gaps_skipped += 1
                stats.skipped_s += gap
            else:
                offset += gap
        prev_s = t_s
        if offset < seek_s:
            continue
        if until_s is not None and offset > until_s:
            break
        if t_wall0 is None:
            t_wall0, t_off0 = clock(), offset
        if not paused and offset >= pause_at_s:
            paused = True
            sleep(pause_for_s)
            t_wall0 += pause_for_s
        delay = t_wall0 + (offset - t_off0) / speed - clock()
        if delay > 0:
            sleep(delay)
        link.conn.write(msg.get_msgbuf())
        link.counters.tx_messages += 1
        stats.sent += 1
        if stats.first_offset_s is None:
            stats.first_offset_s = offset
        stats.last_offset_s = offset
    stats.wall_s = clock() - t_wall0 if t_wall0 is not None else 0.0
    return stats
