"""Hostile inputs around airframes: schedule files, their airframe parameters, a schedule for
the wrong aircraft, the report's and design's options. Real components
throughout, no JSBSim flight longer than a couple of seconds.

The project rule every test here leans on: bad input gets a clear one-line error (the
``pitchloop`` entry point turns ValueError, KeyError and OSError into one line and exit code
2; anything else is a traceback) and the servo never sees an out-of-range command.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from autopilot.loop.scheduler import PAPER_SCHEDULE, GainSchedule, load_schedule
from autopilot.params import ParamTable, airframe_specs, schedule_specs
from autopilot.wire.frames import SERVO_LIMIT_RAD
from tools import cli
from tools.report import ReportOptions, build_report


def _schedule_file(tmp_path, name: str, **changes) -> str:
    path = tmp_path / f"{name}.json"
    path.write_text(json.dumps({**PAPER_SCHEDULE.to_json(), **changes}))
    return str(path)


def _one_line_error(capsys, prefix: str) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith(prefix), err
    assert "\n" not in err, err
    return err


# --------------------------------------------------------------------------- schedule files


def test_a_schedule_whose_gain_overflows_to_infinity_in_the_envelope_is_refused():
    """c0 = c1 = 1e308: every coefficient is finite, but K1 = 1e308/(p - 80) + 1e308 p is inf
    at every p in [200, 900]. The check "K1 > 0 over the envelope" passes (inf > 0), and the
    flight computer then computes a non-finite u every frame and holds 0: the aircraft is not
    flown at all (simulate at point a: RMS e 5.8 deg, 'diverged 0'), with no error anywhere."""
    with pytest.raises(ValueError, match="schedule 'huge'"):
        GainSchedule("huge", (1e308, 1e308, 0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0, 1.0))


def test_a_params_section_that_is_not_an_object_is_a_one_line_error(tmp_path, capsys):
    """``"params": [1, 2]`` in a schedule file: airframe_specs calls .items() on it and the
    AttributeError escapes ``pitchloop simulate`` as a traceback."""
    path = _schedule_file(tmp_path, "params-list", params=[1, 2])
    assert cli.main(["simulate", "--schedule", path, "--duration", "5"]) == 2
    err = _one_line_error(capsys, "pitchloop simulate: error:")
    assert "params" in err


def test_an_integer_too_large_for_a_float_in_a_schedule_is_a_one_line_error(tmp_path):
    """JSON reads 1e400 as inf (refused: "finite"), but the integer literal 10**400 stays a
    Python int; math.isfinite() on it raises OverflowError, which no command catches."""
    path = tmp_path / "bigint.json"
    text = json.dumps(PAPER_SCHEDULE.to_json()).replace("221.0", "1" + "0" * 400)
    path.write_text(text)
    with pytest.raises(ValueError, match="finite"):
        load_schedule(path)


def test_an_envelope_of_the_wrong_length_names_the_file_and_the_field(tmp_path):
    """``"p_range_psf": [200]`` gives "not enough values to unpack (expected 2, got 1)": no file,
    no field, no hint at what is wrong."""
    path = _schedule_file(tmp_path, "short-range", p_range_psf=[200.0])
    with pytest.raises(ValueError, match="p_range_psf") as info:
        load_schedule(path)
    assert "short-range.json" in str(info.value)


# --------------------------------------------------------------------------- airframe parameters


def test_an_airframe_file_cannot_give_an_integer_parameter_a_fractional_value():
    """WD_ENABLE is a switch (integer: 0 off, 1 on) and ParamTable.set rounds integer values; a
    schedule file's default of 0.5 is stored as 0.5 (neither on nor off), because the defaults
    bypass the rounding."""
    try:
        specs = airframe_specs({"WD_ENABLE": {"default": 0.5, "lo": 0.0, "hi": 1.0}})
    except ValueError:
        return  # refused: fine
    value = ParamTable(specs=specs)["WD_ENABLE"]
    assert value == round(value), value


def test_an_airframe_file_cannot_raise_u_max_beyond_the_servos_travel():
    """PTCH_U_MAX is U_M, the largest control the law admits (eq. 15); Delilah's range ends at
    the servo's travel, SERVO_LIMIT_RAD = 0.446 rad. A schedule file may set it to 3 rad: the law
    then lets u_dyn wind up to 3 rad while the loop clips the output at 0.446 rad."""
    with pytest.raises(ValueError, match="PTCH_U_MAX"):
        airframe_specs({"PTCH_U_MAX": {"default": 3.0, "lo": 0.0, "hi": 10.0}})
    assert SERVO_LIMIT_RAD == 0.446


# --------------------------------------------------------------------------- the schedule's airframe


def test_a_schedule_made_for_another_airframe_is_refused(capsys):
    """The shipped T38 file says "aircraft": "T38"; ``simulate --plant delilah --schedule T38``
    flies Delilah with the T-38's K1 (4 to 17 against Delilah's 0.3 to 1.9) without a word:
    RMS e 2.1 deg at point a instead of 0.013 ("diverged 0"). ``envelope`` refuses an
    --aircraft that does not match its design file; simulate and demo check nothing."""
    assert cli.main(["simulate", "--plant", "delilah", "--schedule", "T38", "--duration", "5"]) == 2
    err = _one_line_error(capsys, "pitchloop simulate: error:")
    assert "T38" in err


# --------------------------------------------------------------------------- report --schedule


def _design_with_lambda(tmp_path, lam: float) -> str:
    path = tmp_path / "lambda.json"
    path.write_text(json.dumps({"format": "pitchloop-design", "aircraft": "delilah",
                                "schedule": PAPER_SCHEDULE.to_json(),
                                "params": {"PTCH_LAMBDA": {"default": lam, "lo": 4.1, "hi": 10.0},
                                           "PID_TCONST": {"default": 0.35, "lo": 0.19, "hi": 1.0}}}))
    return str(path)


def test_report_recomputes_sigma_with_the_schedule_files_lambda(demo_recording, tmp_path):
    """``report --schedule FILE`` takes K1, K2 from the file but sigma from Delilah's
    PTCH_LAMBDA = 7, not the file's own (6 here): ParamTable(opts.params) without the file's
    specs. The autopilot, simulate and refly all fly the file's Lambda."""
    schedule = _design_with_lambda(tmp_path, 6.0)
    assert schedule_specs(schedule)["PTCH_LAMBDA"].default == 6.0
    rep = build_report(demo_recording / "sim.tlog", ReportOptions(schedule=schedule))
    assert "PTCH_LAMBDA = 6 " in rep.sources["sigma"], rep.sources["sigma"]


def test_report_checks_param_against_the_schedule_files_ranges(demo_recording, tmp_path, capsys):
    """``report --schedule FILE --param PID_TCONST=1`` is refused against Delilah's range
    [0.19, 0.51] though the file allows [0.19, 1] (as for T38.json), where ``simulate`` and
    ``replay refly`` with the same --schedule accept it."""
    schedule = _design_with_lambda(tmp_path, 7.0)
    rc = cli.main(["report", str(demo_recording / "sim.tlog"), "--schedule", schedule, "--param", "PID_TCONST=1"])
    assert rc == 0, capsys.readouterr().err


# --------------------------------------------------------------------------- pitchloop design


def test_design_for_delilah_refuses_grid_options_it_ignores(capsys):
    """``design --aircraft delilah --altitudes 5000 --machs 0.3`` prints the full 42-model
    design: the grid options are ignored, where plant_choice's rule is that options of the
    other plant are refused, not ignored."""
    assert cli.main(["design", "--aircraft", "delilah", "--altitudes", "5000", "--machs", "0.3"]) == 2
    _one_line_error(capsys, "pitchloop design: error:")


def test_a_servo_command_from_a_hostile_schedule_stays_in_range():
    """A finite but absurd schedule (K1 ~ 1e297) is refused: its gains overflowed the float32
    telemetry and crashed the flight computer. The largest it accepts (GAIN_MAX everywhere) still
    gives the servo finite commands within its travel."""
    from autopilot.loop.pitch_loop import PitchLoop
    from autopilot.loop.scheduler import GAIN_MAX
    from sim_bridge.envelope import get_point
    from sim_bridge.world import SimWorld

    with pytest.raises(ValueError, match="at most 10000"):
        GainSchedule("absurd", (1e300, 0.0, 0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0, 1.0))
    sched = GainSchedule("largest", (0.0, 0.0, 0.0, 0.0, GAIN_MAX), (0.0, 0.0, 0.0, 0.0, GAIN_MAX))
    world = SimWorld(get_point("a"), 1, "none", 0)
    loop = PitchLoop(schedule=sched)
    for k in range(64 * 3):
        cmd = loop.step(world.sensor_frame(), engaged=k >= 64)
        assert math.isfinite(cmd.u_rad) and abs(cmd.u_rad) <= SERVO_LIMIT_RAD
        world.advance(cmd)
    assert np.isfinite(world.plant.theta_rad).all()


def test_shipped_names_are_case_blind_and_a_directory_is_not_a_schedule(tmp_path, capsys):
    assert load_schedule("t38").name == "T38"
    with pytest.raises(ValueError, match="a directory"):
        load_schedule(tmp_path)
    with pytest.raises(SystemExit) as exc:  # refused as an argument, before the design is made
        cli.main(["design", "--aircraft", "delilah", "--json", str(tmp_path)])
    assert exc.value.code == 2
    _one_line_error(capsys, "pitchloop design: error: argument --json:")


def test_airframe_files_cannot_reach_failsafe_or_watchdog_or_widen_a_scheduled_laws_range():
    with pytest.raises(ValueError, match="not the airframe's to set"):
        airframe_specs({"FS_TIMEOUT_MS": {"default": 0.0, "lo": 0.0, "hi": 10.0}})
    with pytest.raises(ValueError, match="within its measured"):
        airframe_specs({"PTCH_LAMBDA": {"default": -1.0, "lo": -5.0, "hi": 10.0}})
    with pytest.raises(ValueError, match="cannot be negative"):
        airframe_specs({"PID_RATE_P": {"default": 0.0, "lo": -1.0, "hi": 1.0}})
    narrowed = airframe_specs({"PTCH_LAMBDA": {"default": 6.0, "lo": 5.0, "hi": 8.0}})
    assert ParamTable(specs=narrowed)["PTCH_LAMBDA"] == 6.0
