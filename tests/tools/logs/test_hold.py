"""The streamed zero-order hold equals the hold over whole arrays, in bounded memory."""

from __future__ import annotations

import math

import numpy as np

from tools.logs.hold import MAX_PENDING, HoldAligner


def _array_hold(samples: list[tuple[int, float]], at_us: np.ndarray) -> np.ndarray:
    """The report's hold before it streamed: a resent sample replaces the one before; the latest
    sample at or before each time by a stable sort (NaN before the first)."""
    t, v = [], []
    for ti, vi in samples:
        if t and t[-1] == ti:
            v[-1] = vi
        else:
            t.append(ti)
            v.append(vi)
    ts = np.asarray(t, dtype=np.int64)
    order = np.argsort(ts, kind="stable")
    idx = np.searchsorted(ts[order], at_us, side="right") - 1
    vals = np.asarray(v, dtype=float)[order]
    return np.where(idx >= 0, vals[np.clip(idx, 0, None)], np.nan)


def _interleaved(rng, n: int = 5000):
    """A 64 Hz base and three series at other rates, each in its own time order, logged up to half a
    second late against the others, with resent samples; one starts late, one stops early."""
    base = [(k * 15_625, math.sin(k)) for k in range(n)]
    fast = [(k * 5_000 + 7, float(k)) for k in range(n * 3)]
    slow = [(k * 250_000 + 3, float(k)) for k in range(20, n // 16)]
    stops = [(k * 20_000, -float(k)) for k in range(n // 4)]
    stops += [stops[-1]]  # a resent frame: the same time again
    events = []
    for name, samples in (("base", base), ("fast", fast), ("slow", slow), ("stops", stops)):
        lag = rng.uniform(0, 500_000)
        events += [(t + lag + rng.uniform(0, 1000) * (i % 2), i, name, t, v) for i, (t, v) in enumerate(samples)]
    events.sort(key=lambda e: (e[0], e[1]))  # log order, each series' own order kept
    return {"base": base, "fast": fast, "slow": slow, "stops": stops}, events


def test_the_streamed_hold_equals_the_hold_over_the_whole_log():
    rng = np.random.default_rng(0)
    series, events = _interleaved(rng)
    blocks = []
    aligner = HoldAligner("base", ("base", "fast", "slow", "stops"), on_block=blocks.append, block=256)
    for _, _, name, t, v in events:
        aligner.add(name, t, v)
    aligner.finish()
    got_t = np.concatenate([b.t_us for b in blocks])
    base_t = np.array([t for t, _ in series["base"]], dtype=np.int64)
    assert np.array_equal(got_t, base_t) and len(blocks) > 10
    for name, samples in series.items():
        got = np.concatenate([b.values[name] for b in blocks])
        assert np.array_equal(got, _array_hold(samples, base_t), equal_nan=True), name


def test_a_series_whose_clock_runs_far_ahead_is_held_in_bounded_memory():
    blocks = []
    aligner = HoldAligner("base", ("base", "ahead"), on_block=blocks.append)
    for k in range(3 * MAX_PENDING):
        aligner.add("ahead", 10**12 + k, float(k))  # never reached by the base
        aligner.add("base", k * 1000, 0.0)
        assert len(aligner._series["ahead"].t) <= MAX_PENDING and len(aligner._queue) <= MAX_PENDING
    aligner.finish()
    assert sum(b.t_us.size for b in blocks) == 3 * MAX_PENDING


def test_a_base_sample_logged_late_is_held_at_its_own_time_across_a_block():
    """A 50 Hz base whose every 7th sample is logged 0.8 s late (a link that reorders), beside a
    series in order: each late base sample, and the series at it, are the samples at its own time.
    Before, a block consumed every sample up to its last time, so a late base sample resolved in the
    next block was held at a later sample of the base and of the series (17 and 17 of 4000 here)."""
    n, late_after = 4000, 40
    log: list[tuple[str, int, float]] = []
    late: dict[int, int] = {}
    for k in range(n):
        log.append(("x", k * 20_000 + 5, float(k)))
        if k % 7 == 3:
            late[k + late_after] = k
        else:
            log.append(("base", k * 20_000, float(k)))
        if k in late:
            j = late.pop(k)
            log.append(("base", j * 20_000, float(j)))
    blocks = []
    aligner = HoldAligner("base", ("base", "x"), on_block=blocks.append)
    for name, t, v in log:
        aligner.add(name, t, v)
    aligner.finish()
    got_t = np.concatenate([b.t_us for b in blocks])
    assert got_t.size == n - len(late) and len(blocks) >= 3
    assert np.count_nonzero(np.diff(got_t) < 0) == (n - late_after) // 7 + 1  # each late one steps back
    for name in ("base", "x"):
        got = np.concatenate([b.values[name] for b in blocks])
        ref = _array_hold([(t, v) for s, t, v in log if s == name], got_t)
        assert np.array_equal(got, ref, equal_nan=True), name
    base = np.concatenate([b.values["base"] for b in blocks])
    assert np.array_equal(base, got_t / 20_000)  # every base sample holds its own value
