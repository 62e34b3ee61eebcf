"""A flight's series for a plot, in bounded memory: the samples themselves while they fit in
``max_columns`` columns, then the minimum and maximum of each column (a pixel column of the
plot), as flight-review tools draw a long log. The envelope holds every sample: no peak is lost.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

PLOT_COLUMNS = 2000
"""Columns of a report's plot timeline: more than the 800 pixels of the plot's width at 80 dpi."""


@dataclass(frozen=True)
class Columns:
    """Columns of a timeline as a plot draws them: each one's first time and its extremes."""

    time_s: np.ndarray
    low: dict[str, np.ndarray]
    high: dict[str, np.ndarray]

    def lo(self, name: str) -> np.ndarray:
        return self.low[name]

    def hi(self, name: str) -> np.ndarray:
        return self.high[name]

    def any(self, flag: str) -> np.ndarray:
        return self.high[flag] > 0.5


class MinMaxTimeline:
    """Samples appended in blocks, kept as at most ``max_columns`` columns of ``per_column`` samples
    each (a power of two): each column's first and last sample time and, per series, its smallest
    and largest finite value (NaN: none finite). It starts at one sample a column; when the columns
    are full the neighbours merge pairwise and ``per_column`` doubles, so the log's length need not
    be known in advance. Flags (booleans) keep "any" as the maximum and "all" as the minimum."""

    def __init__(self, names: Iterable[str], flags: Iterable[str] = (), max_columns: int = PLOT_COLUMNS) -> None:
        if max_columns < 2 or max_columns % 2:
            raise ValueError(f"max_columns must be even and >= 2, got {max_columns}")
        self.names, self.flags = tuple(names), tuple(flags)
        self.max_columns = max_columns
        self.per_column = 1
        self.samples = 0
        self._n = 0  # complete columns
        every = self.names + self.flags
        self._t0, self._t1 = np.empty(max_columns), np.empty(max_columns)
        self._lo = {k: np.empty(max_columns) for k in every}
        self._hi = {k: np.empty(max_columns) for k in every}
        self._open: dict[str, tuple[float, float]] = {}  # the column being filled: name -> (lo, hi)
        self._open_count = 0
        self._open_t = (0.0, 0.0)

    def add(self, time_s: np.ndarray, values: dict[str, np.ndarray]) -> None:
        """A block of samples: their times [s] and each series' values (flags as booleans)."""
        time_s = np.asarray(time_s, dtype=float)
        cols = {k: np.asarray(values[k], dtype=float) for k in self.names + self.flags}
        i, n = 0, time_s.size
        self.samples += n
        while i < n:
            if self._open_count:  # finish the open column first
                take = min(self.per_column - self._open_count, n - i)
                self._fold_open(time_s[i:i + take], {k: v[i:i + take] for k, v in cols.items()})
                i += take
                if self._open_count == self.per_column:
                    self._commit_open()
                continue
            if self._n == self.max_columns:
                self._merge()
            m = self.per_column
            whole = min((n - i) // m, self.max_columns - self._n)
            if whole:
                j = i + whole * m
                at = slice(self._n, self._n + whole)
                self._t0[at] = time_s[i:j:m]
                self._t1[at] = time_s[i + m - 1:j:m]
                for k, v in cols.items():
                    block = v[i:j].reshape(whole, m)
                    self._lo[k][at] = np.fmin.reduce(block, axis=1)
                    self._hi[k][at] = np.fmax.reduce(block, axis=1)
                self._n += whole
                i = j
            elif self._n < self.max_columns:  # fewer than a column's samples left: open one
                self._fold_open(time_s[i:], {k: v[i:] for k, v in cols.items()})
                i = n

    def _fold_open(self, t: np.ndarray, cols: dict[str, np.ndarray]) -> None:
        if not self._open_count:
            self._open_t = (float(t[0]), float(t[-1]))
            self._open = {k: (float(np.fmin.reduce(v)), float(np.fmax.reduce(v))) for k, v in cols.items()}
        else:
            self._open_t = (self._open_t[0], float(t[-1]))
            self._open = {k: (float(np.fmin(lo, np.fmin.reduce(cols[k]))), float(np.fmax(hi, np.fmax.reduce(cols[k]))))
                          for k, (lo, hi) in self._open.items()}
        self._open_count += t.size

    def _commit_open(self) -> None:
        if self._n == self.max_columns:
            self._merge()
        k = self._n
        self._t0[k], self._t1[k] = self._open_t
        for name, (lo, hi) in self._open.items():
            self._lo[name][k], self._hi[name][k] = lo, hi
        self._n += 1
        self._open_count = 0

    def _merge(self) -> None:
        """Neighbouring columns pairwise into one: half the columns, twice the samples each (only
        between columns: none is open then)."""
        half = self._n // 2
        self._t0[:half] = self._t0[0:self._n:2]
        self._t1[:half] = self._t1[1:self._n:2]
        for k in self._lo:
            self._lo[k][:half] = np.fmin(self._lo[k][0:self._n:2], self._lo[k][1:self._n:2])
            self._hi[k][:half] = np.fmax(self._hi[k][0:self._n:2], self._hi[k][1:self._n:2])
        self._n = half
        self.per_column *= 2

    # --- reading ---------------------------------------------------------------------------
    @property
    def columns(self) -> int:
        """Columns held, the one still filling included."""
        return self._n + (1 if self._open_count else 0)

    @property
    def exact(self) -> bool:
        """Every column is one sample: the series are the samples themselves."""
        return self.per_column == 1

    def _with_open(self, done: np.ndarray, last: float) -> np.ndarray:
        out = done[:self._n].copy()
        return np.append(out, last) if self._open_count else out

    @property
    def time_s(self) -> np.ndarray:
        """Each column's first sample time [s]."""
        return self._with_open(self._t0, self._open_t[0])

    @property
    def end_s(self) -> np.ndarray:
        """Each column's last sample time [s]."""
        return self._with_open(self._t1, self._open_t[1])

    def lo(self, name: str) -> np.ndarray:
        """Each column's smallest finite value of ``name`` (NaN where none is finite)."""
        return self._with_open(self._lo[name], self._open.get(name, (np.nan, np.nan))[0])

    def hi(self, name: str) -> np.ndarray:
        """Each column's largest finite value of ``name`` (NaN where none is finite)."""
        return self._with_open(self._hi[name], self._open.get(name, (np.nan, np.nan))[1])

    def any(self, flag: str) -> np.ndarray:
        """Whether a flag was set in any sample of each column."""
        return self.hi(flag) > 0.5

    def values(self, name: str) -> np.ndarray:
        """The samples of ``name`` (booleans for a flag): only while the timeline is ``exact``."""
        if not self.exact:
            raise ValueError(f"the timeline is decimated ({self.per_column} samples a column): "
                             "use lo() and hi(), or more columns")
        v = self.hi(name)
        return v > 0.5 if name in self.flags else v

    def pixel_columns(self, n: int) -> Columns:
        """The columns merged into at most ``n`` of equal time (a plot's pixel columns): the
        plot's work and memory then depend on its width, not on the log's length."""
        t = self.time_s
        names = self.names + self.flags
        if t.size <= n:
            return Columns(t, {k: self.lo(k) for k in names}, {k: self.hi(k) for k in names})
        span = float(self.end_s[-1] - t[0])
        idx = np.clip(((t - t[0]) / span * n).astype(np.int64) if span > 0 else np.zeros(t.size, np.int64), 0, n - 1)
        idx = np.maximum.accumulate(idx)  # a column earlier than the one before (a clock that went back) joins it
        starts = np.flatnonzero(np.diff(idx, prepend=-1))
        return Columns(t[starts], {k: np.fmin.reduceat(self.lo(k), starts) for k in names},
                       {k: np.fmax.reduceat(self.hi(k), starts) for k in names})
