"""Gain scheduling: the fits (19)-(20), the per-model formulas, clamping to the design envelope."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.loop.scheduler import ENVELOPE_MACH, ENVELOPE_P_PSF, fitted_gains, model_gains
from sim_bridge.envelope import POINT_A, POINT_B


def test_k1_at_point_a_is_about_1p89_by_both_formulas():
    # Fit (19) at p = 200 psf, M = 0.4:
    # 221/120 + 1.821e-4*200 + 0.1394/0.7 - 0.9151*0.4 + 0.1763
    # = 1.841667 + 0.036420 + 0.199143 - 0.366040 + 0.176300 = 1.887490
    k1_fit = fitted_gains(200.0, 0.4).K1
    assert k1_fit == pytest.approx(1.887490, abs=1e-6)
    # Model: K1 = 44/h5 = 44/23.275 = 1.890440 (digest: 1.890 vs fit 1.888)
    k1_model, _ = model_gains(POINT_A.G, POINT_A.H)
    assert k1_model == pytest.approx(44.0 / 23.275, rel=1e-15)
    assert k1_model == pytest.approx(1.890440, abs=1e-6)
    assert k1_fit == pytest.approx(k1_model, rel=0.002)


def test_k2_fit_values_at_points_a_and_b():
    # (20) at a: 57.05/120 + 2.4181e-4*200 + 0.2333/0.7 - 1.114*0.4 + 0.1695
    #          = 0.475417 + 0.048362 + 0.333286 - 0.445600 + 0.169500 = 0.580964
    a, b = fitted_gains(200.0, 0.4), fitted_gains(900.0, 0.85)
    k2a, k1b, k2b = a.K2, b.K1, b.K2
    assert k2a == pytest.approx(0.580964, abs=1e-6)
    # (20) at b: 57.05/820 + 2.4181e-4*900 + 0.2333/0.25 - 1.114*0.85 + 0.1695
    #          = 0.069573 + 0.217629 + 0.933200 - 0.946900 + 0.169500 = 0.443002
    assert k2b == pytest.approx(0.443002, abs=1e-6)
    # (19) at b: 221/820 + 0.16389 + 0.5576 - 0.777835 + 0.1763 = 0.389467
    assert k1b == pytest.approx(0.389467, abs=1e-6)


def test_k2_model_formula_hand_values():
    # a: 0.2|g25 g52| = 0.2*433.03*0.03901 = 3.378500; 30|g52(g55+g22)| = 30*0.03901*1.30008 = 1.521484
    #    K2 = 0.613/23.275 * (3.378500 + 1.521484 + 15) = 0.524111
    _, k2a = model_gains(POINT_A.G, POINT_A.H)
    assert k2a == pytest.approx(0.613 / 23.275 * (3.378500 + 1.521484 + 15.0), rel=1e-6)
    assert k2a == pytest.approx(0.524111, abs=1e-6)
    # b: 0.2*903.7794*0.1119 = 20.226583; 30*0.1119*3.620277 = 12.153270
    #    K2 = 0.613/136.15 * (20.226583 + 12.153270 + 15) = 0.213322
    _, k2b = model_gains(POINT_B.G, POINT_B.H)
    assert k2b == pytest.approx(0.213322, abs=1e-6)


def test_gains_shrink_with_dynamic_pressure():
    # Proportionality principle: control effectiveness h5 grows with p, so K1 falls.
    assert fitted_gains(900.0, 0.85).K1 < fitted_gains(200.0, 0.4).K1
    assert model_gains(POINT_B.G, POINT_B.H)[0] < model_gains(POINT_A.G, POINT_A.H)[0]


def test_inside_envelope_nothing_is_clamped():
    g = fitted_gains(500.0, 0.6)
    assert g.p_psf == 500.0 and g.mach == 0.6
    assert not g.p_clamped and not g.mach_clamped
    assert fitted_gains(200.0, 0.85).p_clamped is False  # the corners themselves are inside


@pytest.mark.parametrize(("p", "m", "p_used", "m_used"), [
    (80.0, 1.1, 200.0, 0.85),  # the fits' singular point
    (100.0, 0.6, 200.0, 0.6),
    (2000.0, 0.3, 900.0, 0.40),
    (0.0, 0.0, 200.0, 0.40),
    (-50.0, 5.0, 200.0, 0.85),
])
def test_outside_envelope_inputs_are_clamped_and_reported(p, m, p_used, m_used):
    g = fitted_gains(p, m)
    assert g.p_psf == p_used and g.mach == m_used
    assert g.p_clamped == (p != p_used)
    assert g.mach_clamped == (m != m_used)
    ref = fitted_gains(p_used, m_used)
    assert g.K1 == ref.K1 and g.K2 == ref.K2


def test_never_divides_by_the_singular_terms_outside_the_envelope():
    # At p = 80, M = 1.1 the raw fits divide by zero; near them they blow up. Clamped, they
    # stay at the envelope corner values: all finite and within the corner range.
    p = np.array([80.0, 79.999, 80.001, 1e-300, -1e300, 1e300, 80.0])
    m = np.array([1.1, 1.1000001, 1.0999999, 1.1, 0.0, -1e300, 1e300])
    with np.errstate(all="raise"):  # any division by zero or overflow would raise
        g = fitted_gains(p, m)
    assert np.isfinite(g.K1).all() and np.isfinite(g.K2).all()
    k1_corners = [fitted_gains(pp, mm).K1 for pp in ENVELOPE_P_PSF for mm in ENVELOPE_MACH]
    k1 = g.K1
    assert (k1 >= min(k1_corners) - 1e-12).all() and (k1 <= max(k1_corners) + 1e-12).all()
    assert g.p_clamped.all()
    for pf, mf in ((80.0, 1.1), (80.0, 0.6), (500.0, 1.1)):
        gf = fitted_gains(pf, mf)
        assert math.isfinite(gf.K1) and math.isfinite(gf.K2)


def test_array_path_equals_float_path_bitwise():
    p = np.array([150.0, 200.0, 333.3, 512.0, 900.0, 1200.0])
    m = np.array([0.35, 0.4, 0.55, 0.7, 0.85, 0.95])
    g = fitted_gains(p, m)
    assert g.K1.shape == (6,)
    for i in range(6):
        gf = fitted_gains(float(p[i]), float(m[i]))
        k1_f, k2_f = gf.K1, gf.K2
        assert k1_f == g.K1[i] and k2_f == g.K2[i]
        assert gf.p_clamped == g.p_clamped[i] and gf.mach_clamped == g.mach_clamped[i]
    np.testing.assert_array_equal(g.p_clamped, [True, False, False, False, False, True])
    np.testing.assert_array_equal(g.mach_clamped, [True, False, False, False, False, True])


def test_k1_k2_positive_over_the_whole_envelope():
    p, m = np.meshgrid(np.linspace(200, 900, 15), np.linspace(0.4, 0.85, 10))
    g = fitted_gains(p.ravel(), m.ravel())
    assert (g.K1 > 0).all() and (g.K2 > 0).all()


def test_paper_schedule_is_the_fits_19_20_to_the_bit():
    from autopilot.loop.scheduler import PAPER_SCHEDULE

    for p, m in ((200.0, 0.4), (512.3, 0.61), (900.0, 0.85)):
        k1 = 221.0 / (p - 80.0) + 1.821e-4 * p + 0.1394 / (1.1 - m) - 0.9151 * m + 0.1763
        k2 = 57.05 / (p - 80.0) + 2.4181e-4 * p + 0.2333 / (1.1 - m) - 1.114 * m + 0.1695
        g = PAPER_SCHEDULE.gains(p, m)
        got1, got2 = g.K1, g.K2
        assert got1 == k1 and got2 == k2


@pytest.mark.parametrize(("change", "message"), [
    ({"k1": (0.0, 0.0, 0.0, 0.0, -1.0)}, "must be > 0"),
    ({"p_pole_psf": 250.0}, "outside the envelope"),
    ({"mach_pole": 0.8}, "outside the envelope"),
    ({"p_range_psf": (900.0, 200.0)}, "empty envelope"),
    ({"k2": (1.0, float("nan"), 0.0, 0.0, 1.0)}, "finite"),
    ({"k1": (1.0, 2.0)}, "5 coefficients"),
    # gains no float32 telemetry field holds: the flight computer crashed sending them
    ({"k1": (1e41, 0.0, 0.0, 0.0, 1.0)}, "at most 10000 over the whole envelope"),
    ({"k2": (0.0, 0.0, 0.0, 0.0, 2e4)}, "at most 10000"),
])
def test_a_schedule_that_could_fly_wrong_gains_is_refused(change, message):
    import dataclasses

    from autopilot.loop.scheduler import PAPER_SCHEDULE

    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PAPER_SCHEDULE, **change)


def test_schedule_files_round_trip_and_bad_files_say_why(tmp_path):
    import json

    from autopilot.loop.scheduler import PAPER_SCHEDULE, GainSchedule, load_schedule

    good = tmp_path / "s.json"
    good.write_text(json.dumps(PAPER_SCHEDULE.to_json()))
    assert load_schedule(good) == PAPER_SCHEDULE
    wrapped = tmp_path / "design.json"
    wrapped.write_text(json.dumps({"format": "pitchloop-design", "schedule": PAPER_SCHEDULE.to_json()}))
    assert load_schedule(wrapped) == PAPER_SCHEDULE
    assert load_schedule("levant2000") is PAPER_SCHEDULE
    assert isinstance(load_schedule("T38"), GainSchedule)
    cases = {"missing.json": None, "junk.json": "{not json", "list.json": "[1, 2]",
             "other.json": json.dumps({"format": "something-else"}),
             "old.json": json.dumps({**PAPER_SCHEDULE.to_json(), "version": 99}),
             "short.json": json.dumps({k: v for k, v in PAPER_SCHEDULE.to_json().items() if k != "k2"})}
    messages = {"missing.json": "no schedule file", "junk.json": "not JSON", "list.json": "JSON object",
                "other.json": "not a pitchloop gain schedule", "old.json": "version 99",
                "short.json": "malformed schedule"}
    for name, text in cases.items():
        path = tmp_path / name
        if text is not None:
            path.write_text(text)
        with pytest.raises(ValueError, match=messages[name]):
            load_schedule(path)


def test_airframe_parameters_replace_delilahs_ranges_only_for_that_table():
    from autopilot.params import PARAM_BY_NAME, ParamTable, airframe_specs, parse_overrides

    specs = airframe_specs({"PID_RATE_P": {"default": 2.0, "lo": 1.0, "hi": 3.0}})
    table = ParamTable(parse_overrides(["PID_RATE_P=2.5"], specs), specs)
    assert table["PID_RATE_P"] == 2.5 and table.spec("PID_RATE_P").hi == 3.0
    assert ParamTable()["PID_RATE_P"] == PARAM_BY_NAME["PID_RATE_P"].default
    with pytest.raises(ValueError):
        ParamTable({"PID_RATE_P": 2.5})  # Delilah's measured range still holds elsewhere
    with pytest.raises(ValueError, match="unknown parameter"):
        airframe_specs({"NOPE": {"default": 1, "lo": 0, "hi": 2}})
    with pytest.raises(ValueError, match="lo <= default <= hi"):
        airframe_specs({"PID_RATE_P": {"default": 5.0, "lo": 1.0, "hi": 3.0}})
    with pytest.raises(ValueError, match="numeric"):
        airframe_specs({"PID_RATE_P": {"default": 1.0}})
