"""How much ground-station work one link may cause: a budget per poll and rate limits per request.

The control loop comes first; every answered request kind is metered by token buckets
(``RequestLimiter``) per sender and per link, so a flood's cost is bounded and no amplifier.
Details: docs/gcs.md, section "Module notes: autopilot/gcs/limits.py".
"""

from __future__ import annotations

from dataclasses import dataclass

MESSAGES_PER_POLL = 64
"""Ground-station messages a link may have handled per poll: at ~50 us each, 3 ms of a 15.6 ms frame."""
BYTES_PER_POLL = 8192
"""Bytes a link may have read per poll (one datagram more may end past it): garbage costs pymavlink's
parser about 0.15 us a byte, so 1-2 ms; 1.6 MB/s at 200 polls a second, far above any ground station."""


@dataclass(frozen=True)
class Rate:
    """A token bucket's refill rate [1/s] and depth (the burst taken at once)."""

    per_s: float
    burst: float


LIST_KINDS = frozenset({"PARAM_REQUEST_LIST", "MISSION_REQUEST_LIST"})
"""Requests answered with a whole list."""

SENDER_RATES = {True: {"list": Rate(1.0, 3.0), "other": Rate(200.0, 100.0)},
                False: {"list": Rate(0.1, 1.0), "other": Rate(20.0, 20.0)}}
"""Per sender and kind, for a sender that may steer (True) and one that may not (False). 200/s covers
SET_ATTITUDE_TARGET at 50 Hz and an FTP download's reads; a MAVProxy fetching missing
parameters one by one asks a few dozen at once (the burst)."""

LINK_RATES = {"list": Rate(2.0, 4.0), "other": Rate(400.0, 200.0)}
"""Per link and kind, all senders together: what one datagram can trigger is at most a burst of each."""

UNMETERED = frozenset({"HEARTBEAT"})
"""Never answered, so never limited (a ground station's heartbeat is its liveness)."""


class _Bucket:
    __slots__ = ("tokens", "t_s")

    def __init__(self, burst: float, t_s: float) -> None:
        self.tokens, self.t_s = burst, t_s

    def refill(self, rate: Rate, now_s: float) -> bool:
        """Bring the bucket to ``now_s``; True if it holds a whole token."""
        self.tokens = min(rate.burst, self.tokens + max(now_s - self.t_s, 0.0) * rate.per_s)
        self.t_s = now_s
        return self.tokens >= 1.0


class RequestLimiter:
    """Token buckets per (sender, kind) and per kind for one link's requests.

    At most 255 senders x the dialect's message kinds buckets: bounded whatever arrives."""

    def __init__(self) -> None:
        self._senders: dict[tuple[int, str], _Bucket] = {}
        self._link: dict[str, _Bucket] = {}

    def allow(self, kind: str, sender: int, may_steer: bool, now_s: float) -> bool:
        """True if the request may be answered now (a token is then taken from both buckets)."""
        if kind in UNMETERED:
            return True
        cls = "list" if kind in LIST_KINDS else "other"
        mine, shared = SENDER_RATES[may_steer][cls], LINK_RATES[cls]
        b = self._senders.get((sender, kind))
        if b is None:
            b = self._senders[(sender, kind)] = _Bucket(mine.burst, now_s)
        link = self._link.get(kind)
        if link is None:
            link = self._link[kind] = _Bucket(shared.burst, now_s)
        ok_mine, ok_link = b.refill(mine, now_s), link.refill(shared, now_s)
        if not (ok_mine and ok_link):
            return False
        b.tokens -= 1.0
        link.tokens -= 1.0
        return True
