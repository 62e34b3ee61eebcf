"""Named series put on one timeline by zero-order hold, streaming: the samples of each quantity
in log order in, blocks of the base series' sample times out, each with every series' latest
sample at or before each time. ``report`` aligns a flight's quantities this way in bounded memory.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

REORDER_US = 1_000_000
"""A sample logged after base samples up to this much later than it (sender's time) is still held
at them; a base sample waits at most this long for the other series to pass it."""
MAX_PENDING = 8192
"""Samples a series keeps waiting for the base to reach them, and base samples waiting to be
resolved: the memory bound when a sender's clock runs far ahead of the others or stops."""
BLOCK = 1024
"""Base samples resolved together (numpy works on blocks)."""


@dataclass
class HeldBlock:
    """Consecutive base samples: their times and every series held at them."""

    t_us: np.ndarray
    values: dict[str, np.ndarray]
    """Numeric series (NaN before the first sample, and for a None)."""
    objects: dict[str, list]
    """Other series (None before the first sample)."""


class _Held:
    """One series: its samples not yet reached by the base (arrival order) and the latest one reached."""

    __slots__ = ("t", "v", "in_order", "held_t", "held_v", "max_t", "count", "numeric")

    def __init__(self, numeric: bool) -> None:
        self.t: list[int] = []
        self.v: list = []
        self.in_order = True
        self.held_t: int | None = None
        self.held_v = math.nan if numeric else None
        self.max_t: int | None = None
        self.count = 0
        self.numeric = numeric

    def add(self, t_us: int, value) -> bool:
        """Keep a sample; False if it replaced the last one (a resent frame, at the same time)."""
        if self.numeric and value is None:
            value = math.nan
        if self.count and t_us == self._last_t():
            if self.t:
                self.v[-1] = value
            else:
                self.held_v = value
            return False
        if self.t and t_us < self.t[-1]:
            self.in_order = False
        self.t.append(t_us)
        self.v.append(value)
        self.count += 1
        if self.max_t is None or t_us > self.max_t:
            self.max_t = t_us
        return True

    def _last_t(self) -> int | None:
        return self.t[-1] if self.t else self.held_t

    def _sort(self) -> None:
        if not self.in_order:  # a clock that went back: by time, arrival order kept among equal times
            order = sorted(range(len(self.t)), key=self.t.__getitem__)
            self.t, self.v = [self.t[i] for i in order], [self.v[i] for i in order]
            self.in_order = True

    def at(self, t_us: np.ndarray, keep_us: int) -> np.ndarray | list:
        """The latest sample at or before each time, then forget the samples no later query needs:
        those at or before ``keep_us`` (no later query is earlier), the last of them held."""
        if not self.t:
            return np.full(t_us.size, self.held_v) if self.numeric else [self.held_v] * t_us.size
        self._sort()
        pending = np.asarray(self.t, dtype=np.int64)
        idx = np.searchsorted(pending, t_us, side="right")  # 0: the one held already
        if self.held_t is not None:  # a sample logged late, older than the one held: the held one is later
            idx[(idx > 0) & (pending[idx - 1] < self.held_t)] = 0
        if self.numeric:
            out = np.asarray([self.held_v, *self.v], dtype=float)[idx]
        else:
            values = [self.held_v, *self.v]
            out = [values[i] for i in idx.tolist()]
        self._consume(int(np.searchsorted(pending, keep_us, side="right")))
        return out

    def _consume(self, n: int) -> None:
        """The first ``n`` waiting samples are reached: the last of them is held."""
        if n <= 0:
            return
        if self.held_t is None or self.t[n - 1] >= self.held_t:
            self.held_t, self.held_v = self.t[n - 1], self.v[n - 1]
        del self.t[:n], self.v[:n]

    def bound(self, keep: int) -> None:
        """Waiting for the base too long (its clock far ahead): the oldest are taken as reached."""
        if len(self.t) > keep:
            self._sort()
            self._consume(len(self.t) - keep // 2)


class HoldAligner:
    """Zero-order hold of named series at the times of one of them (``base``), streaming.

    ``add`` the samples (sender's time in us, value) in log order; ``on_block`` receives the base
    samples in arrival order, in blocks, each with every series' latest sample at or before its
    time (a sample at the same time as the series' previous one replaces it, as a resent frame).
    A base sample is resolved once every series expected has a sample later than it, or once the
    base is ``REORDER_US`` past it (a series that has stopped, or never starts), or at ``finish``.
    That is the hold over the whole log as long as no sample is logged ``REORDER_US`` after base
    samples later than it; a later one counts from where it is logged on. Memory: at most
    ``MAX_PENDING`` samples waiting per series."""

    def __init__(self, base: str, numeric: Iterable[str], objects: Iterable[str] = (),
                 on_block: Callable[[HeldBlock], None] | None = None, block: int = BLOCK,
                 reorder_us: int = REORDER_US, max_pending: int = MAX_PENDING) -> None:
        self.base = base
        self._series = {name: _Held(True) for name in numeric}
        self._series.update({name: _Held(False) for name in objects})
        if base not in self._series:
            raise ValueError(f"the base series {base!r} is not among the numeric series")
        self.on_block = on_block or (lambda blk: None)
        self.block, self.reorder_us, self.max_pending = block, reorder_us, max_pending
        self._base = self._series[base]
        self._queue: deque[int] = deque()
        self._next_try = block

    def seen(self, name: str) -> bool:
        """Whether ``name`` had a sample."""
        s = self._series.get(name)
        return s is not None and s.count > 0

    def add(self, name: str, t_us: int, value) -> None:
        s = self._series.get(name)
        if s is None:
            return
        if s.add(t_us, value) and s is self._base:
            self._queue.append(t_us)
            if len(self._queue) >= self._next_try:
                self._resolve(final=False)
        elif len(s.t) > self.max_pending:
            s.bound(self.max_pending)

    def finish(self) -> None:
        """The log has ended: resolve every base sample left."""
        self._resolve(final=True)

    def _ready(self, final: bool) -> int:
        """How many of the base samples waiting can be resolved now."""
        q = self._queue
        if final:
            return len(q)
        limits = [s.max_t for s in self._series.values()]
        settled = -math.inf if None in limits else min(limits)
        lagged = self._base.max_t - self.reorder_us
        limit = max(settled, lagged)
        n = 0
        for t in q:
            if t >= limit:
                break
            n += 1
        return max(n, len(q) - self.max_pending)

    def _resolve(self, final: bool) -> None:
        n = self._ready(final)
        q = self._queue
        # A base sample still to come is later than this (it is logged less than reorder_us after
        # the latest base sample); at the end none is.
        coming_us = None if final else self._base.max_t - self.reorder_us
        while n > 0:
            k = min(n, self.block)
            t_us = np.fromiter((q.popleft() for _ in range(k)), dtype=np.int64, count=k)
            # What the base samples after this block (waiting, or to come) may still ask for is kept:
            # a base sample logged late, earlier than this block's last, is held from its own time.
            keep_us = int(t_us.max())
            if q:
                keep_us = min(keep_us, min(q))
            if coming_us is not None:
                keep_us = min(keep_us, coming_us)
            values, objects = {}, {}
            for name, s in self._series.items():
                if s.numeric:
                    values[name] = s.at(t_us, keep_us)
                else:
                    objects[name] = s.at(t_us, keep_us)
            self.on_block(HeldBlock(t_us, values, objects))
            n -= k
        self._next_try = len(q) + self.block
