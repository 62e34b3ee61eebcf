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
from pymavlink import mavutil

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
    timeline_s: float = 0.0
    """How far the vehicle's records reached along the judged timeline (what ``--seek`` counts in)."""


MIN_GAP_S = 5.0
"""The default bound is never below this: a 1 Hz HEARTBEAT (every log's slowest message), late, or a few lost."""
GAP_SAMPLE = 10_000
WAIT_SLICE_S = 0.1
"""The longest single sleep. A wait is slept in slices: between them a UDP server (``udpin``) reads what
its clients sent, which is how it learns where to send; and a wait of any length (a tiny ``--speed``,
a long ``--pause-for``) stays within what ``time.sleep`` accepts."""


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


def serves(link: Link) -> bool:
    """The link is a UDP server (``udpin``): it sends only to the clients it has heard from."""
    return isinstance(link.conn, mavutil.mavudp) and bool(link.conn.udp_server)


def wait_for_client(link: Link) -> None:
    """Block until a UDP server link has heard from a client (what it reads is dropped)."""
    while not link.conn.clients:
        link.wait(WAIT_SLICE_S)
        link.recv_all()


def _wait_until(deadline: float, link: Link, server: bool, sleep, clock) -> None:
    """Sleep until ``clock()`` reaches ``deadline``, in slices of at most ``WAIT_SLICE_S``; a UDP server
    reads its clients' packets between them."""
    while True:
        left = deadline - clock()
        if not left > 0:
            return
        sleep(min(left, WAIT_SLICE_S))
        if server:
            link.recv_all()


def play(path: str, link: Link, sysid: int, speed: float = 1.0, seek_s: float = 0.0,
         until_s: float | None = None, pause_at_s: float | None = None, pause_for_s: float = 0.0,
         max_gap_s: float | None = None, sleep=time.sleep, clock=time.monotonic) -> PlayStats:
    """Send ``sysid``'s recorded packets from offset ``seek_s`` to ``until_s`` at ``speed`` x, each gap
    between records waited only if it is in [0, ``max_gap_s``] (default ``plausible_gap_s``).

    On a UDP server link (``udpin``) the playback starts when a client has sent a packet (before that
    the server has nowhere to send), and it goes on reading what clients send, so one that connects
    later gets the rest."""
    check_options(speed, seek_s, until_s, pause_at_s, pause_for_s, max_gap_s)
    server = serves(link)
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
            if server:
                wait_for_client(link)
            t_wall0, t_off0 = clock(), offset
        if not paused and offset >= pause_at_s:
            paused = True
            _wait_until(clock() + pause_for_s, link, server, sleep, clock)
            t_wall0 += pause_for_s
        _wait_until(t_wall0 + (offset - t_off0) / speed, link, server, sleep, clock)
        link.conn.write(msg.get_msgbuf())
        link.counters.tx_messages += 1
        stats.sent += 1
        if stats.first_offset_s is None:
            stats.first_offset_s = offset
        stats.last_offset_s = offset
    stats.wall_s = clock() - t_wall0 if t_wall0 is not None else 0.0
    stats.timeline_s = offset
    return stats
