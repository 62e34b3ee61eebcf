"""The JSBSim plant: its trim, repeatable flights, the two-process demo bit for bit, and the
command line that chooses it (``tools/cli/options.py``, ``sim_bridge/plant_choice.py``,
``tools/schedule_choice.py``).

Real JSBSim throughout (a 6 s flight takes a few tenths of a second in process). The gain
schedule is a file made here in the ``pitchloop design`` format, with an airframe default of
its own for one of the hybrid law's parameters, so nothing depends on the coefficients of the
shipped ``T38.json`` and a command that ignored the file's parameters would not match.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys

import numpy as np
import pytest

import autopilot.loop.scheduler
from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import GainSchedule, load_schedule
from autopilot.params import ParamTable, schedule_specs
from autopilot.wire.frames import ActuatorCommand, command_to_control, control_to_command
from sim_bridge.bridge import read_true_log
from sim_bridge.envelope import FlightPoint
from sim_bridge.jsbsim_plant import JsbsimPlant, JsbsimPoint
from sim_bridge.plant_choice import describe, plant_argv
from sim_bridge.servo import SERVO_RATE_HZ
from sim_bridge.world import SimWorld
from tools import cli
from tools.cli.options import add_plant_arguments, point_from_args
from tools.closed_loop import run_closed_loop
from tools.schedule_choice import design_points

POINT = JsbsimPoint("T38", 15000.0, 0.6)
SHORT = Scenario(duration_s=4.0)
TRACES = ("theta_rad", "q_rad_s", "theta_c_rad", "dtheta_c_rad_s", "q_used_rad_s", "u_rad", "v_rad", "sigma", "x")
STATE_COLUMNS = ("x1_ft_s", "x2_ft_s", "x3_ft", "x4_rad", "x5_rad_s")


def _design_file(path, points=((15000.0, 0.6), (5000.0, 0.4))):
    """A schedule file in the ``pitchloop design`` format: constant K1, K2 over a wide envelope."""
    schedule = GainSchedule("test-T38", (0.0, 0.0, 0.0, 0.0, 11.0), (0.0, 0.0, 0.0, 0.0, 2.4),
                            p_range_psf=(100.0, 1500.0), mach_range=(0.2, 0.95))
    rows = [{"id": JsbsimPoint("T38", h, m).id, "altitude_ft": h, "mach": m,
             "p_psf": JsbsimPoint("T38", h, m).p_psf} for h, m in points]
    path.write_text(json.dumps({"format": "pitchloop-design", "aircraft": "T38", "schedule": schedule.to_json(),
                                "points": rows, "params": {"PTCH_LAMBDA": {"default": 6.0, "lo": 4.1, "hi": 10.0}}}))
    return path


@pytest.fixture(scope="module")
def schedule_file(tmp_path_factory):
    return _design_file(tmp_path_factory.mktemp("schedule") / "T38-test.json")


@pytest.fixture(scope="module")
def schedule(schedule_file):
    return load_schedule(schedule_file)


def _params(schedule_file) -> ParamTable:
    """The parameters the autopilot flies with ``--schedule schedule_file``."""
    specs = schedule_specs(schedule_file)
    assert specs["PTCH_LAMBDA"].default == 6.0
    return ParamTable(specs=specs)


# --------------------------------------------------------------------------- the plant


def test_trim_is_level_and_steady():
    plant = JsbsimPlant(POINT, 1.0 / SERVO_RATE_HZ)
    trim = plant.trim
    assert trim.mach == pytest.approx(0.6, abs=1e-9)
    assert trim.h_ft == pytest.approx(15000.0, abs=1e-6)
    assert trim.theta_rad == pytest.approx(trim.alpha_rad, abs=1e-9)  # level: flight path angle 0
    udot, wdot, hdot, thetadot, qdot = plant.airframes[0].derivatives(np.zeros(5), 0.0)
    assert abs(udot) < 1e-2 and abs(wdot) < 1e-2  # ft/s^2
    assert abs(hdot) < 1e-6 and abs(thetadot) < 1e-9 and abs(qdot) < 1e-6


def test_trim_holds_open_loop_and_the_scenario_starts_off_it():
    """From the trim with the servo at neutral, a second of flight stays level; the paper
    scenario starts 0.02 rad above the trimmed pitch with q = -0.05 rad/s."""
    world = SimWorld(POINT, 1, "none", 0, x0=np.zeros((1, 5)))
    for _ in range(64):
        world.advance(ActuatorCommand(0.0, 0.0))
    du, dw, dh, dtheta, q = world.plant.columns()
    assert abs(dh) < 0.1 and abs(dtheta) < 1e-3 and abs(q) < 1e-3 and abs(du) < 0.01 and abs(dw) < 0.01
    start = SimWorld(POINT, 1, "none", 0, x0=Scenario().initial_state()[None, :])
    assert start.plant.theta_rad[0] == pytest.approx(start.plant.trim.theta_rad + 0.02, abs=1e-12)
    assert start.plant.q_rad_s[0] == pytest.approx(-0.05, abs=1e-12)


def test_a_frame_through_property_nodes_is_a_frame_through_property_names():
    """``Airframe.run`` sets and reads its per-sample properties through nodes looked up once;
    the same frames through ``fdm[name]`` (JSBSim's own interface) give the same bits."""
    fast = JsbsimPlant(POINT, 1.0 / SERVO_RATE_HZ).airframes[0]
    ref = JsbsimPlant(POINT, 1.0 / SERVO_RATE_HZ).airframes[0]
    for a in (fast, ref):
        a.set_state(Scenario().initial_state())
    rng = np.random.default_rng(0)
    k = ref.config.elevator_norm_per_rad
    c, trim, fdm = ref.config, ref.trim, ref.fdm
    integral = 0.0
    for _ in range(40):
        v = rng.uniform(-0.05, 0.05, 8).tolist()
        gust = rng.uniform(-5.0, 5.0, 8).tolist()
        got = fast.run(v, gust)
        # the held axes by property names (HeldAxes.step reads and writes through nodes)
        fdm["fcs/aileron-cmd-norm"] = min(max(-(c.aileron_per_rad * fdm["attitude/phi-rad"]
                                                + c.aileron_per_rad_s * fdm["velocities/p-rad_sec"]), -1.0), 1.0)
        fdm["fcs/rudder-cmd-norm"] = min(max(-c.rudder_per_rad_s * fdm["velocities/r-rad_sec"], -1.0), 1.0)
        e = trim.mach - fdm["velocities/mach"]
        unclipped = trim.throttle_norm + c.throttle_per_mach * e + integral
        throttle = min(max(unclipped, 0.0), 1.0)
        if throttle == unclipped:
            integral += c.throttle_per_mach_s * e * ref.dt_frame_s(8)
        for name in c.throttles:
            fdm[name] = throttle
        want = []
        for vj, gj in zip(v, gust, strict=True):
            ref.fdm["fcs/elevator-cmd-norm"] = k * vj
            ref.fdm["atmosphere/wind-down-fps"] = gj
            ref.fdm.run()
            want.append((ref.fdm["attitude/theta-rad"], ref.fdm["velocities/q-rad_sec"]))
        assert got == want
    assert fast.state() == ref.state()


def test_a_bias_is_refused_by_the_plant():
    world = SimWorld(POINT, 1, "none", 0, bias_rad_s2=0.1)
    with pytest.raises(ValueError, match="bias"):
        world.advance(ActuatorCommand(0.0, 0.0))


# --------------------------------------------------------------------------- repeatable flights


def test_same_seed_gives_the_same_flight_bit_for_bit(schedule):
    one = run_closed_loop(POINT, seed=4, scenario=SHORT, schedule=schedule)
    two = run_closed_loop(POINT, seed=4, scenario=SHORT, schedule=schedule)
    for name in TRACES:
        assert np.array_equal(getattr(one, name), getattr(two, name), equal_nan=True), name
    other = run_closed_loop(POINT, seed=5, scenario=SHORT, schedule=schedule)
    assert not np.array_equal(one.theta_rad, other.theta_rad)


def test_single_run_equals_each_run_of_three_without_noise(schedule):
    """Each run is its own JSBSim instance: with no sensor noise (the one thing that differs
    by run) the three runs of a vectorised flight are each the single run, bit for bit."""
    one = run_closed_loop(POINT, runs=1, noise="none", scenario=SHORT, schedule=schedule)
    three = run_closed_loop(POINT, runs=3, noise="none", scenario=SHORT, schedule=schedule)
    for name in TRACES:
        for run in range(3):
            assert np.array_equal(getattr(one, name)[0], getattr(three, name)[run], equal_nan=True), (name, run)


def test_noisy_runs_of_one_flight_differ(schedule):
    r = run_closed_loop(POINT, runs=2, seed=1, scenario=SHORT, schedule=schedule)
    assert not np.array_equal(r.theta_rad[0], r.theta_rad[1])


# --------------------------------------------------------------------------- two processes


@pytest.mark.system
def test_demo_over_udp_is_bit_identical_to_the_in_process_run(tmp_path, schedule_file, schedule):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--plant", "jsbsim", "--aircraft", "T38",
                           "--duration", "6", "--schedule", str(schedule_file), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    result = run_closed_loop(POINT, seed=0, scenario=Scenario(duration_s=6.0), schedule=schedule,
                             params=_params(schedule_file))
    log = read_true_log(out / "true_state.csv")
    assert log["frame"].size == 6 * 64 + 1
    for name in ("theta_rad", "q_rad_s", "v_rad"):
        assert np.array_equal(log[name], getattr(result, name)[0]), name
    assert np.array_equal(np.stack([log[c] for c in STATE_COLUMNS], axis=1), result.x[0])
    wire_u = control_to_command(command_to_control(result.u_rad[0]))
    assert np.array_equal(log["u_rad"][:-1], wire_u[:-1])
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["id"], summary["altitude_ft"], summary["mach"]) == (POINT.id, 15000.0, 0.6)
    assert summary["p_psf"] == pytest.approx(POINT.p_psf)
    assert summary["diverged_runs"] == 0
    assert "plant jsbsim, T38 trimmed at 15000 ft, Mach 0.6" in (out / "sim.log").read_text()
    assert "gain schedule test-T38" in (out / "autopilot.log").read_text()


# --------------------------------------------------------------------------- the command line


def _parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_plant_arguments(parser)
    parser.add_argument("--bias", type=float, default=0.0)
    return parser.parse_args(argv)


def test_plant_options_give_the_point_and_plant_argv_gives_them_back():
    p = point_from_args(_parse(["--plant", "jsbsim", "--altitude-ft", "22000.5", "--mach", "0.71"]))
    assert isinstance(p, JsbsimPoint) and (p.aircraft, p.altitude_ft, p.mach) == ("T38", 22000.5, 0.71)
    back = point_from_args(_parse(plant_argv(p)))
    assert (back.aircraft, back.altitude_ft, back.mach) == (p.aircraft, p.altitude_ft, p.mach)
    default = point_from_args(_parse(["--plant", "jsbsim"]))
    assert (default.altitude_ft, default.mach) == (15000.0, 0.6)
    delilah = point_from_args(_parse([]))
    assert isinstance(delilah, FlightPoint) and delilah.id == "a"
    assert point_from_args(_parse(plant_argv(point_from_args(_parse(["--point", "b"]))))).id == "b"
    assert "plant jsbsim, T38" in describe(p) and "plant delilah, point a" in describe(delilah)


@pytest.mark.parametrize("argv, message", [
    (["--plant", "jsbsim", "--bias", "0.1"], "--bias 0.1: a pitching-moment bias has no input on the JSBSim plant"),
    (["--altitude-ft", "3000"], "--altitude-ft sets the JSBSim plant's trim: give it with --plant jsbsim"),
    (["--mach", "0.5"], "--mach sets the JSBSim plant's trim"),
    (["--aircraft", "T38"], "--aircraft sets the JSBSim plant's trim"),
    (["--plant", "jsbsim", "--point", "b"], "--point b names a Delilah model"),
])
def test_options_of_the_other_plant_are_refused(argv, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        point_from_args(_parse(argv))


def _one_line_error(capsys, prefix: str) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    return lines[0]


@pytest.mark.parametrize("command", ["simulate", "sim", "demo"])
def test_a_bias_with_jsbsim_is_one_line_before_anything_starts(tmp_path, capsys, command):
    out = tmp_path / "out"
    extra = {"simulate": [], "sim": ["--true-log", str(out / "t.csv")], "demo": ["--out", str(out)]}[command]
    assert cli.main([command, "--plant", "jsbsim", "--bias", "0.1", *extra]) == 2
    line = _one_line_error(capsys, f"pitchloop {command}: error: --bias 0.1:")
    assert "no input on the JSBSim plant" in line
    assert not out.exists()  # no log, no child, no folder


def test_jsbsim_options_with_the_delilah_plant_are_one_line(capsys):
    assert cli.main(["simulate", "--altitude-ft", "3000"]) == 2
    _one_line_error(capsys, "pitchloop simulate: error: --altitude-ft sets the JSBSim plant's trim")


def test_an_unknown_aircraft_is_one_line(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["simulate", "--plant", "jsbsim", "--aircraft", "F16"])
    assert exc.value.code == 2
    assert "argument --aircraft: invalid choice: 'F16'" in _one_line_error(capsys, "pitchloop simulate: error:")


@pytest.mark.parametrize("command", ["simulate", "demo"])
def test_a_condition_jsbsim_cannot_trim_is_one_line(tmp_path, capsys, schedule_file, command):
    """45,000 ft at Mach 0.25 is far below the T-38's stall speed there: JSBSim's trim fails."""
    out = tmp_path / "out"
    extra = ["--out", str(out)] if command == "demo" else []
    rc = cli.main([command, "--plant", "jsbsim", "--altitude-ft", "45000", "--mach", "0.25",
                   "--schedule", str(schedule_file), *extra])
    assert rc == 2
    _one_line_error(capsys, f"pitchloop {command}: error: JSBSim cannot trim the T38 for level flight at "
                            "45000 ft, Mach 0.25")
    assert not out.exists()


def test_no_shipped_schedule_for_the_aircraft_names_pitchloop_design(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(autopilot.loop.scheduler, "SCHEDULES_DIR", tmp_path)  # nothing ships
    assert cli.main(["simulate", "--plant", "jsbsim"]) == 2
    line = _one_line_error(capsys, "pitchloop simulate: error: no gain schedule ships for the T38")
    assert "`pitchloop design`" in line and "--schedule FILE" in line


def test_the_shipped_schedule_named_after_the_aircraft_is_the_default(tmp_path, monkeypatch, capsys):
    _design_file(tmp_path / "T38.json")
    monkeypatch.setattr(autopilot.loop.scheduler, "SCHEDULES_DIR", tmp_path)
    out = tmp_path / "rec.json"
    assert cli.main(["simulate", "--plant", "jsbsim", "--duration", "5", "--json", str(out)]) == 0
    assert json.loads(out.read_text())["id"] == POINT.id


def test_simulate_flies_the_schedule_files_gains_and_parameters(tmp_path, schedule_file, schedule):
    out = tmp_path / "rec.json"
    assert cli.main(["simulate", "--plant", "jsbsim", "--schedule", str(schedule_file), "--duration", "6",
                     "--json", str(out)]) == 0
    rec = json.loads(out.read_text())
    result = run_closed_loop(POINT, seed=0, scenario=Scenario(duration_s=6.0), schedule=schedule,
                             params=_params(schedule_file))
    assert rec["metrics"]["rms_error_deg"]["mean"] == float(result.metrics.rms_error_deg[0])
    default = run_closed_loop(POINT, seed=0, scenario=Scenario(duration_s=6.0), schedule=schedule)
    assert rec["metrics"]["rms_error_deg"]["mean"] != float(default.metrics.rms_error_deg[0])


def test_envelope_with_jsbsim_flies_the_design_files_points(tmp_path, schedule_file):
    assert [p.id for p in design_points(str(schedule_file))] == ["T38-h15.0-m60", "T38-h05.0-m40"]
    out = tmp_path / "env.json"
    rc = cli.main(["envelope", "--plant", "jsbsim", "--schedule", str(schedule_file), "--runs", "1",
                   "--duration", "6", "--json", str(out)])
    assert rc == 0
    records = json.loads(out.read_text())["points"]
    assert [(r["id"], r["altitude_ft"], r["mach"]) for r in records] == [
        ("T38-h15.0-m60", 15000.0, 0.6), ("T38-h05.0-m40", 5000.0, 0.4)]
    assert all(r["diverged_runs"] == 0 for r in records)


def test_envelope_with_jsbsim_needs_a_design_file(tmp_path, capsys):
    plain = tmp_path / "plain.json"
    plain.write_text(json.dumps(autopilot.loop.scheduler.PAPER_SCHEDULE.to_json()))
    for schedule in ("levant2000", str(plain)):
        assert cli.main(["envelope", "--plant", "jsbsim", "--schedule", schedule, "--runs", "1"]) == 2
        _one_line_error(capsys, "pitchloop envelope: error:")


def test_a_gust_reaches_the_jsbsim_plant_as_a_downward_wind(schedule, schedule_file):
    """A 1-cosine gust of 20 ft/s at 6 s (``simulate --gust 20``): the air moves down, so the
    angle of attack falls by about atan(20/630) = 1.8 deg at its peak; the law rejects it."""
    from sim_bridge.disturbances import OneMinusCosineGust

    calm = run_closed_loop(POINT, noise="none", params=_params(schedule_file), schedule=schedule)
    gusty = run_closed_loop(POINT, noise="none", params=_params(schedule_file), schedule=schedule,
                            gust=OneMinusCosineGust(20.0, 6.0, 1.0))
    t = calm.time_s
    before = t < 6.0
    np.testing.assert_array_equal(gusty.theta_rad[:, before], calm.theta_rad[:, before])
    after = (t > 6.0) & (t < 7.5)
    assert np.abs(gusty.theta_rad[:, after] - calm.theta_rad[:, after]).max() > 1e-4
    assert gusty.metrics.summary()["rms_error_deg"]["mean"] < 0.10
    assert gusty.metrics.summary()["diverged_runs"] == 0
