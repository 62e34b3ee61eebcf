"""Parameter ranges that mean something: every value the table accepts flies.

The ranges in ``autopilot/params.py`` come from ``python -m bench.param_ranges`` (its JSON is
``docs/param_ranges.json``): 20-run Monte Carlo searches at points a and b, ends 80 % of
the way to the measured limit and kept only where the mean RMS error stays <= 1.5 x
nominal. These tests guard the result with one run per case (seed 0): the one-run float
path gives the same numbers as a run of the vectorised Monte Carlo (tests/tools/test_closed_loop.py),
and costs a tenth of it, so each end of each range can be flown at a and b in the time budget.
"""

from __future__ import annotations

import functools
import json
import math

import numpy as np
import pytest
from paths import ROOT

from autopilot.param_region import from_unit, region_rules, to_unit
from autopilot.params import FLIGHT_PARAM_NAMES, PARAM_BY_NAME, ParamTable
from sim_bridge.envelope import get_point
from tools import cli
from tools.closed_loop import run_closed_loop

RANGES_JSON = ROOT / "docs" / "param_ranges.json"
FLIGHT = FLIGHT_PARAM_NAMES
POINTS = ("a", "b")
FAIL_RATIO = 2.0
"""The sweep's failure criterion (mean RMS error 2 x nominal); its ends were chosen at <= 1.5 x."""
MODES = {"hybrid": ("hybrid", True), "hybrid-diff": ("hybrid", False), "pid": ("pid", True),
         "relay": ("relay", True), "pid-diff": ("pid", False)}


def mode_of(name: str) -> str:
    """The loop that reads the parameter, as the sweep flies it (bench/param_ranges.py)."""
    if name.startswith("PID_"):
        return "pid"
    if name.startswith("DIFF_"):
        return "hybrid-diff"
    return "relay" if name == "PTCH_RELAY_GAIN" else "hybrid"


def fly(point_id: str, mode: str, overrides: dict[str, float]) -> tuple[float, int]:
    """One run (seed 0) of the paper scenario with paper-mc noise: (RMS error [deg], diverged runs)."""
    controller, rate_sensors = MODES[mode]
    result = run_closed_loop(get_point(point_id), runs=1, seed=0, controller=controller,
                             rate_sensors=rate_sensors, params=ParamTable(overrides))
    summary = result.metrics.summary()
    return summary["rms_error_deg"]["mean"], summary["diverged_runs"]


@functools.cache
def nominal_rms_deg(point_id: str, mode: str) -> float:
    rms, diverged = fly(point_id, mode, {})
    assert diverged == 0
    return rms


def test_k1_scale_10_is_refused_with_one_line_naming_parameter_range_and_value(capsys):
    spec = PARAM_BY_NAME["PTCH_K1_SCALE"]
    assert spec.hi < 10.0  # 10 diverged 20 of 20 runs at point a (RMS 21.5 deg) when the table still accepted it
    rc = cli.main(["simulate", "--point", "a", "--runs", "20", "--param", "PTCH_K1_SCALE=10"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1, err
    assert err == f"pitchloop simulate: error: --param: PTCH_K1_SCALE must be in [{spec.lo:g}, {spec.hi:g}], got '10'\n"


def test_the_table_carries_the_ranges_the_sweep_proposed():
    doc = json.loads(RANGES_JSON.read_text())
    assert set(doc["params"]) == set(FLIGHT)
    for name in FLIGHT:
        spec = PARAM_BY_NAME[name]
        assert [spec.lo, spec.hi] == doc["params"][name]["range"], name
        assert spec.lo <= spec.default <= spec.hi, name
        assert doc["params"][name]["default"] == spec.default, name
    assert doc["combinations"]["failed_per_round"][-1] == 0


@pytest.mark.parametrize("name", FLIGHT)
def test_each_end_of_the_range_flies_one_at_a_time_at_a_and_b(name):
    spec = PARAM_BY_NAME[name]
    mode = mode_of(name)
    for point_id in POINTS:
        for value in (spec.lo, spec.hi):
            rms, diverged = fly(point_id, mode, {name: value})
            assert diverged == 0, (name, value, point_id)
            assert rms < FAIL_RATIO * nominal_rms_deg(point_id, mode), (name, value, point_id, rms)
            if mode == "hybrid-diff":  # the PID flies the same estimates and must keep control
                assert fly(point_id, "pid-diff", {name: value})[1] == 0, (name, value, point_id)


def _random_inside(rng: np.random.Generator, names: tuple[str, ...]) -> dict[str, float]:
    """Each parameter anywhere in its range: half the draws below the default, half above, log-uniform."""
    out = {}
    for name in names:
        spec = PARAM_BY_NAME[name]
        end = spec.lo if rng.random() < 0.5 else spec.hi
        frac = rng.random()
        if end > 0.0:
            out[name] = spec.default * (end / spec.default) ** frac
        else:
            out[name] = spec.default + frac * (end - spec.default)
    return out


def _into_region(values: dict[str, float]) -> dict[str, float]:
    """The same direction from the defaults, drawn in toward them until each law's score is at most 1
    (the score is linear along a ray in z, autopilot/param_region.py): a combination of the region."""
    out = dict(values)
    for rule in region_rules():
        names = [n for n in rule.names if n in values]
        if not names:
            continue
        full = {n: values.get(n, PARAM_BY_NAME[n].default) for n in rule.names}
        score = rule.score(full, PARAM_BY_NAME)
        if score > 0.99:
            for n in names:
                out[n] = from_unit(PARAM_BY_NAME[n], to_unit(PARAM_BY_NAME[n], values[n]) * 0.99 / score)
    return out


HYBRID = tuple(n for n in FLIGHT if n.startswith("PTCH_") and n != "PTCH_RELAY_GAIN")
COMBINATIONS = (
    *(("hybrid", HYBRID, seed) for seed in (1, 2, 3, 4)),
    ("hybrid-diff", HYBRID + ("DIFF_U_RATE", "DIFF_DELAY_S", "DIFF_CMD_L"), 5),
    ("pid", tuple(n for n in FLIGHT if n.startswith("PID_")), 6),
)


@pytest.mark.parametrize(("mode", "names", "seed"), COMBINATIONS, ids=lambda v: v if isinstance(v, str) else None)
def test_fixed_random_combinations_inside_the_validated_region_fly_at_a_and_b(mode, names, seed):
    """Random directions in the ranges, drawn into the validated region (``fly`` checks it): no run
    loses control, one seed, at a and b (the region's own validation is docs/parameters.md's)."""
    overrides = _into_region(_random_inside(np.random.default_rng(seed), names))
    for point_id in POINTS:
        rms, diverged = fly(point_id, mode, overrides)
        assert diverged == 0, (point_id, overrides)
        assert math.isfinite(rms)
