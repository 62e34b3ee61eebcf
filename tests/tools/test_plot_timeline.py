"""The plot's bounded timeline: samples while they fit, then per-column minimum and maximum."""

from __future__ import annotations

import numpy as np
import pytest

from tools.plot_timeline import MinMaxTimeline


def _fill(tl: MinMaxTimeline, t: np.ndarray, values: dict, rng) -> None:
    edges = [0, *np.sort(rng.integers(0, t.size, size=40)).tolist(), t.size]
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        tl.add(t[a:b], {k: v[a:b] for k, v in values.items()})


@pytest.mark.parametrize("n", [7, 64, 65, 1000, 100_003])
def test_the_timeline_never_holds_more_columns_than_its_bound_and_each_column_is_its_samples_extremes(n):
    rng = np.random.default_rng(n)
    t = np.arange(n) * 0.01
    x = rng.normal(size=n)
    x[rng.integers(0, n, size=max(1, n // 50))] = np.nan  # NaN samples are no extreme
    flag = rng.random(n) < 0.01
    tl = MinMaxTimeline(("x",), ("flag",), max_columns=64)
    _fill(tl, t, {"x": x, "flag": flag}, rng)
    assert tl.columns <= 64 and tl.samples == n
    m = tl.per_column
    assert tl.exact == (n <= 64) and (m == 1 or n > 32 * m)  # the columns are at least half full
    groups = [slice(k, min(k + m, n)) for k in range(0, n, m)]
    assert tl.columns == len(groups)
    with np.errstate(all="ignore"):
        lo = [np.nanmin(x[g]) if np.isfinite(x[g]).any() else np.nan for g in groups]
        hi = [np.nanmax(x[g]) if np.isfinite(x[g]).any() else np.nan for g in groups]
    assert np.array_equal(tl.lo("x"), lo, equal_nan=True) and np.array_equal(tl.hi("x"), hi, equal_nan=True)
    assert np.array_equal(tl.any("flag"), [flag[g].any() for g in groups])
    assert np.array_equal(tl.time_s, t[::m]) and np.array_equal(tl.end_s, [t[g][-1] for g in groups])
    assert np.nanmax(tl.hi("x")) == np.nanmax(x) and np.nanmin(tl.lo("x")) == np.nanmin(x)


def test_an_exact_timeline_gives_its_samples_and_a_decimated_one_refuses_to():
    tl = MinMaxTimeline(("x",), ("flag",), max_columns=8)
    tl.add(np.arange(8.0), {"x": np.arange(8.0), "flag": np.arange(8) % 2 == 0})
    assert np.array_equal(tl.values("x"), np.arange(8.0)) and tl.values("flag").tolist() == [True, False] * 4
    tl.add(np.array([8.0]), {"x": np.array([8.0]), "flag": np.array([False])})
    with pytest.raises(ValueError, match="decimated"):
        tl.values("x")


def test_pixel_columns_merge_by_time_and_keep_every_extreme():
    rng = np.random.default_rng(5)
    n = 50_000
    t = np.arange(n) * 0.02
    x = rng.normal(size=n)
    tl = MinMaxTimeline(("x",), ("flag",), max_columns=2000)
    _fill(tl, t, {"x": x, "flag": np.zeros(n, dtype=bool)}, rng)
    cols = tl.pixel_columns(300)
    assert cols.time_s.size <= 300 and np.all(np.diff(cols.time_s) > 0)
    assert cols.hi("x").max() == x.max() and cols.lo("x").min() == x.min()
