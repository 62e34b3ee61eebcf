"""Tracking metrics on synthetic traces with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools.metrics import compute_metrics, servo_reversals

T = np.arange(641) / 64.0  # 0..10 s at 64 Hz, the paper scenario's frame instants
ENGAGE_S = 2.0
D = math.radians


def _metrics(e_deg, eq_deg=None, v=None, theta_c=0.03):
    e = np.atleast_2d(e_deg) * np.ones((1, T.size))
    n = e.shape[0]
    theta_c_rad = np.full((n, T.size), theta_c)
    eq = np.zeros_like(e) if eq_deg is None else np.atleast_2d(eq_deg) * np.ones((1, T.size))
    v_rad = np.zeros_like(e) if v is None else np.atleast_2d(v)
    return compute_metrics(T, theta_c_rad + np.radians(e), theta_c_rad, 0.01 + np.radians(eq),
                           np.full((n, T.size), 0.01), v_rad, ENGAGE_S)


def test_constant_error_gives_that_rms_and_max():
    m = _metrics(np.full(T.size, 0.05), eq_deg=np.full(T.size, -0.2))
    assert m.rms_error_deg[0] == pytest.approx(0.05, rel=1e-9)
    assert m.max_error_deg[0] == pytest.approx(0.05, rel=1e-9)
    assert m.q_rms_error_deg_s[0] == pytest.approx(0.2, rel=1e-9)
    assert m.convergence_time_s[0] == 0.0  # |e| < 0.1 deg from engagement on
    assert not m.diverged[0]


def test_sine_error_rms_is_amplitude_over_root_two():
    # 1 Hz sine of amplitude 0.04 deg over the [5, 10] s window: 5 whole periods sampled at
    # 64 Hz plus one extra sample at t = 10 s where sin = 0. Exact: 0.04 sqrt(160/321) = 0.02824.
    e = 0.04 * np.sin(2 * np.pi * T)
    m = _metrics(e)
    assert m.rms_error_deg[0] == pytest.approx(0.04 * math.sqrt(160 / 321), rel=1e-9)
    assert m.rms_error_deg[0] == pytest.approx(0.04 / math.sqrt(2), rel=0.002)
    assert m.max_error_deg[0] == pytest.approx(0.04, rel=1e-9)  # sin(pi/2) is sampled (t = 5.25 s)


def test_metric_window_is_5_to_10_s():
    e = np.where(T < 5.0, 3.0, 0.01)  # large error only before the window
    m = _metrics(e)
    assert m.rms_error_deg[0] == pytest.approx(0.01, rel=1e-9)
    assert m.max_error_deg[0] == pytest.approx(0.01, rel=1e-9)


def test_convergence_time_after_engagement():
    # |e| = 1 deg until t = 4 s, then 0.05 deg: the last bad sample is t = 4 - 1/64, so the
    # error stays below 0.1 deg from t = 4 s on, 2 s after engagement at 2 s.
    e = np.where(T < 4.0, 1.0, 0.05)
    assert _metrics(e).convergence_time_s[0] == pytest.approx(2.0, abs=1e-12)
    # Before engagement the error does not count.
    e2 = np.where(T < 2.0, 5.0, 0.05)
    assert _metrics(e2).convergence_time_s[0] == 0.0


def test_never_converged_is_nan_and_summary_says_none():
    e = np.full(T.size, 0.05)
    e[-1] = 0.2  # bad at the very last sample
    m = _metrics(e)
    assert math.isnan(m.convergence_time_s[0])
    assert m.summary()["convergence_time_s"] == {"mean": None, "worst": None}


def _stretch(level_deg, start_s, length_s):
    e = np.full(T.size, 0.05)
    t = T
    e[(t >= start_s) & (t < start_s + length_s)] = level_deg
    return e


def test_diverged_is_loss_of_control_as_the_watchdog_defines_it():
    """The default watchdog's rule on the truth: |e| > 10 deg or its RMS over 2 s > 5 deg after the
    2 s allowance, or |theta| > 30 deg, for 0.5 s of its leaky timer (32 frame intervals at 64 Hz);
    non-finite at once."""
    cases = {
        "nominal": (np.full(T.size, 0.05), False),
        "10.5 deg held 1 s from t = 5 s": (_stretch(10.5, 5.0, 1.0), True),
        "10.5 deg for 0.25 s: a transient": (_stretch(10.5, 5.0, 0.25), False),
        # 10 deg for 0.6 s: not beyond the error bound (for longer than WD_TIME_MS), and its RMS is over
        # 5 deg only from 0.58 s to about 0.68 s (26 deg^2 decaying with 2 s).
        "exactly 10 deg for 0.6 s: not beyond": (_stretch(10.0, 5.0, 0.6), False),
        "6 deg held 3 s: the RMS passes 5 deg at 2.37 s, held 0.5 s": (_stretch(6.0, 5.0, 3.0), True),
        "20 deg within the allowance (engaged at 2 s, until 3.9 s)": (_stretch(20.0, 2.5, 1.4), False),
        "20 deg from 3.5 s: counts from 4 s, 0.5 s held by 4.5 s": (_stretch(20.0, 3.5, 1.2), True),
        "pitch 35 deg within the allowance: the model's validity is left": (_stretch(35.0, 2.5, 1.0), True),
        "50 deg before engagement": (_stretch(50.0, 0.5, 1.0), False),
    }
    nan = np.full(T.size, 0.05)
    nan[200] = np.nan
    cases["one NaN"] = (nan, True)
    m = _metrics(np.vstack([e for e, _ in cases.values()]))
    assert dict(zip(cases, m.diverged.tolist(), strict=True)) == {k: want for k, (_, want) in cases.items()}
    assert m.summary()["diverged_runs"] == 5


def test_summary_mean_and_worst_over_runs():
    m = _metrics(np.vstack([np.full(T.size, 0.01), np.full(T.size, 0.03)]))
    s = m.summary()
    assert s["rms_error_deg"]["mean"] == pytest.approx(0.02, rel=1e-9)
    assert s["rms_error_deg"]["worst"] == pytest.approx(0.03, rel=1e-9)
    assert set(s) == {"rms_error_deg", "max_error_deg", "q_rms_error_deg_s", "servo_reversals_per_s",
                      "convergence_time_s", "diverged_runs"}


def test_servo_reversals_on_a_crafted_trace():
    # steps: 0 1 2 1 0 0 1 1 2 2 3 -> diffs + + - - 0 + 0 + 0 +: reversals at +->- and -->+ (the
    # pause of 0 in between does not reset the direction) = 2
    v = np.array([0, 1, 2, 1, 0, 0, 1, 1, 2, 2, 3]) * 0.0035
    assert servo_reversals(v) == 2
    assert servo_reversals(np.array([0.0, 0.0, 0.0])) == 0
    assert servo_reversals(np.array([0.0, 1.0, 0.0, 1.0, 0.0])) == 3
    np.testing.assert_array_equal(servo_reversals(np.array([[0.0, 1, 0], [0, 1, 2]])), [1, 0])


def test_servo_reversals_per_second_over_the_window():
    # In [5, 10] s (321 samples, span 5 s): v goes up for 32 frames then down for 32, repeatedly;
    # that is a reversal every 0.5 s, 10 in the window (at 5.5, 6.0, ..., 10.0 s) -> 2 per s.
    k = np.arange(T.size) - 320
    v = 0.0035 * np.abs(((k + 16) % 64) - 32)  # triangle wave, period 64 frames, peaks at k % 32 == 16
    v = np.where(T >= 5.0, v, 0.0)
    m = _metrics(np.zeros(T.size), v=v)
    window = v[T >= 5.0]
    assert servo_reversals(window) == 10
    assert m.servo_reversals_per_s[0] == pytest.approx(10 / 5.0, rel=1e-12)


def test_empty_window_is_an_error():
    with pytest.raises(ValueError, match="no samples in the metric window"):
        compute_metrics(T[:100], np.zeros(100), np.zeros(100), np.zeros(100), np.zeros(100), np.zeros(100),
                        ENGAGE_S)


# --- the same metrics, streamed (report's per-segment running metrics) ---------------------------
def _blocks(n: int, rng) -> list[slice]:
    """``range(n)`` cut at random places, single samples and empty blocks included."""
    cuts = np.sort(rng.integers(0, n + 1, size=12))
    edges = [0, *cuts.tolist(), n]
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]


def _trace(rng, n: int = 1500, nan_at: int | None = None):
    t = np.arange(n) / 64.0 + rng.uniform(-0.003, 0.003, n)  # a jittery clock, 23 s
    theta_c = 0.03 + 0.01 * np.sin(t)
    theta = theta_c + np.radians(0.3) * np.exp(-t / 4.0) * np.cos(5.0 * t) + rng.normal(0.0, 2e-4, n)
    q = rng.normal(0.0, 0.01, n)
    dtheta_c = 0.01 * np.cos(t)
    v = np.round(rng.normal(0.0, 0.02, n), 3)  # repeated values: steps of no direction
    if nan_at is not None:
        theta[nan_at] = np.nan
    return t, theta, theta_c, q, dtheta_c, v


@pytest.mark.parametrize(("seed", "nan_at", "window_s"), [(0, None, (3.0, 8.0)), (1, None, (0.0, 30.0)),
                                                          (2, 400, (3.0, 8.0)), (3, 1400, (5.0, 6.0))])
def test_running_metrics_fed_in_blocks_equal_the_array_metrics_of_the_same_samples(seed, nan_at, window_s):
    """RunningMetrics is compute_metrics streamed: exact sums (fsum's partials) for the RMS, and each
    other step element by element the array one's, so they agree to the bit, NaN included."""
    from tools.metrics import RunningMetrics

    rng = np.random.default_rng(seed)
    t, theta, theta_c, q, dtheta_c, v = _trace(rng, nan_at=nan_at)
    ref = compute_metrics(t, theta, theta_c, q, dtheta_c, v, 0.0, window_s)
    run = RunningMetrics(0.0, window_s)
    for sl in _blocks(t.size, rng):
        run.add(t[sl], theta[sl], theta_c[sl], q[sl], dtheta_c[sl], v[sl])
    got = run.result()
    for name in ref.__dataclass_fields__:
        assert np.array_equal(getattr(got, name), getattr(ref, name), equal_nan=True), name
    assert got.summary() == ref.summary() or nan_at is not None


def test_running_metrics_see_a_loss_of_control_and_a_window_without_samples():
    from tools.metrics import RunningMetrics

    t = np.arange(2000) / 64.0
    theta = np.radians(12.0) * np.sin(0.5 * t)  # +-12 deg about a command of 0: beyond WD_ERR_MAX, it trips
    args = (t, theta, np.zeros_like(t), np.zeros_like(t), np.zeros_like(t), np.zeros_like(t))
    run = RunningMetrics(0.0, (3.0, 8.0))
    for k in range(0, t.size, 100):
        run.add(*(a[k:k + 100] for a in args))
    ref = compute_metrics(*args, 0.0, (3.0, 8.0))
    assert ref.diverged[0] and run.result().diverged[0]
    assert run.result().error_rms_peak_deg[0] == ref.error_rms_peak_deg[0]
    empty = RunningMetrics(0.0, (100.0, 101.0))
    empty.add(*args)
    with pytest.raises(ValueError, match="no samples in the metric window"):
        empty.result()


@pytest.mark.parametrize("seed", range(4))
def test_the_exact_running_sum_is_fsum_of_all_its_values(seed):
    from tools.metrics import ExactSum

    rng = np.random.default_rng(seed)
    values = (rng.normal(size=3000) * 10.0 ** rng.integers(-20, 20, size=3000)).tolist()
    total = ExactSum()
    for k in range(0, len(values), 257):
        total.add(values[k:k + 257])
    assert total.value() == math.fsum(values)


def test_the_exact_running_sum_keeps_fsums_nan_inf_and_overflow():
    from tools.metrics import ExactSum

    for values in ([1.0, math.nan, 2.0], [1.0, math.inf, 2.0], [math.inf, 3.0, math.nan]):
        total = ExactSum()
        total.add(values)
        assert math.isnan(total.value()) == math.isnan(math.fsum(values)) and (
            math.isnan(total.value()) or total.value() == math.fsum(values))
    total = ExactSum()
    total.add([1e308, 1e308])
    with pytest.raises(OverflowError):
        total.value()
