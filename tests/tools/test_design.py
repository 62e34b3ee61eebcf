"""``pitchloop design``: trim, linearisation, per-model gains and the (19)-(20) fit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from autopilot.core import units
from autopilot.loop.scheduler import PAPER_SCHEDULE, load_schedule, model_gains
from autopilot.params import ParamTable, airframe_specs, schedule_specs
from sim_bridge.envelope import grid_points
from sim_bridge.jsbsim_plant import JsbsimError, JsbsimPoint
from tools.cli import main
from tools.design import DELILAH, delilah_check, delilah_models, design, fit_warnings, grid, jsbsim_model

# The fit is a LAPACK least-squares solve and the modes come from eigvals: run again under
# another OpenBLAS kernel (.ci/run); every assertion has a tolerance, none compares bits.
pytestmark = pytest.mark.float_sensitive


def test_delilah_models_come_back_from_the_finite_differences_and_k1_is_44_over_h5():
    models = delilah_models()
    assert len(models) == 42
    for m, pt in zip(models, grid_points(), strict=True):
        # The plant is linear: central differences are exact up to rounding (steps ~1, entries ~1e3).
        np.testing.assert_allclose(m.point.G, pt.G, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(m.point.H, pt.H, rtol=1e-12)
    record = design(models, DELILAH, "test", 200.0)
    check = delilah_check(record)
    assert check["K1_vs_44_over_h5_max_rel"] < 0.01  # the acceptance bound; it is ~1e-13
    assert check["K1_vs_44_over_h5_max_rel"] < 1e-9


def test_delilah_fit_uses_the_papers_poles_and_fits_the_models_within_six_percent():
    record = design(delilah_models(), DELILAH, "test", 200.0)
    s = record["schedule"]
    assert s["p_pole_psf"] == pytest.approx(80.0) and s["mach_pole"] == pytest.approx(1.1)
    # Measured: K1 max 5.5 %, K2 max 2.0 % on the reconstructed models (docs/jsbsim.md).
    assert record["fit"]["K1_max_rel_residual"] < 0.06
    assert record["fit"]["K2_max_rel_residual"] < 0.025
    # At the paper's own point a, the fit and (19) agree to within the reconstruction's spread.
    sched = load_schedule_from_record(record)
    a = sched.gains(200.0, 0.40).K1
    assert a == pytest.approx(PAPER_SCHEDULE.gains(200.0, 0.40).K1, rel=0.10)


def load_schedule_from_record(record: dict):
    from autopilot.loop.scheduler import GainSchedule

    return GainSchedule.from_json(record["schedule"])


@pytest.fixture(scope="module")
def t38_models():
    points = grid((5000.0, 15000.0, 25000.0), (0.6, 0.75, 0.9), (200.0, 900.0), "T38")
    return [jsbsim_model(p) for p in points]


def test_t38_linearisation_has_the_papers_structure(t38_models):
    assert len(t38_models) == 7
    g = units.G0_FT_S2
    for m in t38_models:
        th = m.theta0_rad
        G, H = m.point.G, m.point.H
        # Kinematics and gravity in body axes with w down (the paper's a and b show the same):
        # d(udot)/d(theta) = -g cos(theta0), d(wdot)/d(theta) = -g sin(theta0). JSBSim's gravity is
        # WGS-84's, up to 0.8 % below g0 at the equator at altitude.
        assert G[1, 3] / G[0, 3] == pytest.approx(math.tan(th), rel=1e-3)
        assert -g * 1.0 < G[0, 3] / math.cos(th) < -g * 0.99
        np.testing.assert_allclose(G[3], [0, 0, 0, 0, 1], atol=1e-9)  # theta-dot = q
        assert G[2, 0] == pytest.approx(math.sin(th), abs=1e-4)  # h-dot row: sin, -cos, 0, V, 0
        assert G[2, 1] == pytest.approx(-math.cos(th), abs=1e-4)
        assert G[2, 3] > 500.0  # the true airspeed, ft/s
        assert H[4] > 0.0  # positive servo output pitches the nose up
        assert m.stable
        sp = m.modes()["short_period"]
        assert 0.5 < sp["omega_rad_s"] < 10.0 and 0.1 < sp["zeta"] < 1.0
        k1, _ = model_gains(G, H)
        assert k1 == pytest.approx(44.0 / H[4], rel=1e-15)


def test_t38_control_power_grows_with_dynamic_pressure(t38_models):
    by_p = sorted(t38_models, key=lambda m: m.point.p_psf)
    h5 = [m.point.H[4] for m in by_p]
    assert h5[-1] > 2.0 * h5[0]


def test_design_cli_writes_a_schedule_the_autopilot_loads(tmp_path, capsys):
    out = tmp_path / "t38.json"
    rc = main(["design", "--aircraft", "T38", "--altitudes", "5000", "15000", "25000", "--machs", "0.6", "0.75", "0.9",
               "--json", str(out)])
    assert rc == 0
    record = json.loads(out.read_text())
    assert record["format"] == "pitchloop-design" and len(record["points"]) == 7
    sched = load_schedule(out)
    for r in record["points"]:
        k1 = sched.gains(r["p_psf"], r["mach"]).K1
        assert k1 == pytest.approx(r["K1_fit"], rel=1e-12)
        assert k1 == pytest.approx(r["K1"], rel=0.15)
    assert "residual max" in capsys.readouterr().out
    assert len(record["warnings"]) == 1 and "7 models for the 5 coefficients" in record["warnings"][0]
    assert set(record["params"]) == {"PID_RATE_P", "PID_RATE_I", "PID_RATE_D", "PID_RATE_FF", "PID_REF_EAS"}
    assert "pitchloop tune --law pid --aircraft T38" in record["params_source"]
    ParamTable(None, schedule_specs(out))  # the PID's airframe ranges load with the schedule


def test_design_refuses_too_few_points_and_leaves_out_an_untrimmable_one(capsys, tmp_path):
    assert main(["design", "--aircraft", "T38", "--altitudes", "15000", "--machs", "0.6", "0.7"]) == 2
    assert "needs at least 5" in capsys.readouterr().err
    with pytest.raises(JsbsimError, match="cannot trim"):
        jsbsim_model(JsbsimPoint("T38", 45000.0, 0.25))
    # sea level at Mach 0.2 is 59 psf: inside --p-range 50 900 but too slow to trim level
    out = tmp_path / "d.json"
    assert main(["design", "--aircraft", "T38", "--altitudes", "0", "5000", "--machs", "0.2", "0.5", "0.6", "0.7",
                 "--p-range", "50", "900", "--json", str(out)]) == 0
    err = capsys.readouterr().err
    record = json.loads(out.read_text())
    assert record["untrimmed"] == ["T38-h00.0-m20"]
    assert "cannot trim the T38 for level flight at 0 ft, Mach 0.2: left out" in err
    assert len(record["points"]) == 6


def test_shipped_t38_schedule_loads_with_its_pid_parameters():
    sched = load_schedule("T38")
    assert sched.name == "T38"
    specs = schedule_specs("T38")
    table = ParamTable(None, specs)
    if "PID_RATE_P" in specs:  # the tuned PID, outside Delilah's measured range
        assert table["PID_RATE_P"] == specs["PID_RATE_P"].default
    assert schedule_specs(PAPER_SCHEDULE.name) == {}


def test_design_gives_an_airframe_the_pids_ranges_scaled_by_its_control_power():
    """The shipped T-38 design, given to the step that replaced tools/tune_pid.py's scaling: the
    same ratio (10.4, h5 at Delilah's middle point over the T-38's) and reference airspeed."""
    from autopilot.loop.scheduler import read_schedule_file
    from autopilot.params import PARAM_BY_NAME
    from tools.design import airframe_pid_params

    record = read_schedule_file("T38")
    params, source = airframe_pid_params(record)
    assert "times 10.4 (h5 at h00-m60 / h5 at T38-h05.0-m65)" in source
    assert "times 10.4," in record["params_source"] and "tuned at T38-h05.0-m65" in record["params_source"]
    for name in ("PID_RATE_P", "PID_RATE_I", "PID_RATE_FF"):
        assert params[name]["hi"] == pytest.approx(PARAM_BY_NAME[name].hi * 10.4, rel=1e-3)
    assert params["PID_REF_EAS"]["default"] == record["params"]["PID_REF_EAS"]["default"]
    ParamTable(None, airframe_specs(params))  # a table the autopilot takes


def test_a_fit_its_residuals_cannot_check_is_said():
    """Five T-38 models at one altitude fitted the five coefficients exactly ("residual 0.00 %") and the
    schedule claimed p 209-677 psf x M 0.5-0.9, mostly without a model: the design says both."""
    models = delilah_models()
    assert fit_warnings(models) == []  # 42 models over 7 altitudes and 6 Mach numbers
    one_altitude = [m for m in models if m.point.altitude_ft == models[0].point.altitude_ft]
    warnings = fit_warnings(one_altitude)
    assert len(warnings) == 2 and f"{len(one_altitude)} models for the 5 coefficients" in warnings[0]
    assert "every model at one altitude" in warnings[1]
