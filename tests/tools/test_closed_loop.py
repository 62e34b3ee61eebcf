"""The closed loop in simulated time: determinism, the paper's acceptance, float-vs-array agreement."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from autopilot.core.scenario import PAPER, Scenario
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.wire.frames import SERVO_LIMIT_RAD, ActuatorCommand, SensorFrame
from sim_bridge.envelope import POINT_A, POINT_B
from sim_bridge.servo import MAX_STEPS, STEP_RAD
from sim_bridge.world import SimWorld
from tools.closed_loop import run_closed_loop

# Every trajectory runs through the plant's Ad and Bd (expm, BLAS-dependent last bits), and the
# float-vs-array and 1-vs-n checks are bit for bit: CI runs them again under a second kernel.
pytestmark = pytest.mark.float_sensitive

SHORT = Scenario(duration_s=5.25)  # the metric window starts at 5 s; a shorter run cannot be scored
MC_RUNS = 20


def _assert_servo_command_sane(result):
    assert np.isfinite(result.u_rad).all()
    assert np.abs(result.u_rad).max() <= SERVO_LIMIT_RAD
    assert np.abs(result.v_rad).max() <= MAX_STEPS * STEP_RAD + 1e-12  # 0.4445 rad


@pytest.fixture(scope="module")
def mc_a():
    return run_closed_loop(POINT_A, runs=MC_RUNS, seed=1, noise="paper-mc")


@pytest.fixture(scope="module")
def mc_b():
    return run_closed_loop(POINT_B, runs=MC_RUNS, seed=1, noise="paper-mc")


def test_same_seed_gives_identical_arrays():
    r1 = run_closed_loop(POINT_A, runs=3, seed=5, scenario=SHORT)
    r2 = run_closed_loop(POINT_A, runs=3, seed=5, scenario=SHORT)
    for name in ("theta_rad", "q_rad_s", "theta_c_rad", "dtheta_c_rad_s", "u_rad", "v_rad", "x"):
        np.testing.assert_array_equal(getattr(r1, name), getattr(r2, name), err_msg=name)
    np.testing.assert_array_equal(r1.sigma, r2.sigma)  # NaN before engagement in both


def test_different_seeds_give_different_runs():
    r1 = run_closed_loop(POINT_A, runs=2, seed=5, scenario=SHORT)
    r2 = run_closed_loop(POINT_A, runs=2, seed=6, scenario=SHORT)
    assert not np.array_equal(r1.theta_rad, r2.theta_rad)
    assert not np.array_equal(r1.u_rad, r2.u_rad)
    # Runs inside one Monte Carlo batch see different noise too.
    assert not np.array_equal(r1.u_rad[0], r1.u_rad[1])


def test_shapes_and_time_base():
    r = run_closed_loop(POINT_A, runs=2, scenario=SHORT)
    n = SHORT.n_frames + 1  # 337 frame instants, 0..5.25 s
    assert n == 337
    assert r.time_s.shape == (n,) and r.time_s[-1] == 5.25
    assert r.theta_rad.shape == r.u_rad.shape == r.v_rad.shape == (2, n)
    assert r.x.shape == (2, n, 5)
    pre = r.time_s < 2.0
    assert (r.u_rad[:, pre] == 0.0).all()  # open loop, servo at neutral, before engagement


@pytest.mark.parametrize(("which", "rms_bound"), [("a", 0.03), ("b", 0.06)])
def test_paper_acceptance_hybrid_monte_carlo(which, rms_bound, mc_a, mc_b):
    # Paper section V: 100 Monte Carlo runs track "remarkably well"; here 20 runs with the
    # section V noise (q white 0.1 deg/s, theta Gauss-Markov 0.01 deg, 2 s) must not diverge and
    # keep the mean RMS pitch error over the 5..10 s hold within 0.03 deg (a) / 0.06 deg (b).
    r = mc_a if which == "a" else mc_b
    m = r.metrics
    assert r.theta_rad.shape[0] == MC_RUNS
    assert not m.diverged.any()
    assert m.rms_error_deg.mean() <= rms_bound
    assert np.isfinite(m.rms_error_deg).all()
    _assert_servo_command_sane(r)


def test_monte_carlo_tracks_the_2_deg_hold(mc_a):
    # After the ramp (reached at about 3.8 s) theta_c holds 2 deg; true pitch follows it.
    hold = mc_a.time_s >= 5.0
    np.testing.assert_array_equal(mc_a.theta_c_rad[:, hold], np.radians(2.0))
    assert np.abs(np.degrees(mc_a.theta_rad[:, hold]) - 2.0).max() < 0.2


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
def test_no_rate_sensors_does_not_diverge(point):
    r = run_closed_loop(point, runs=1, seed=2, rate_sensors=False)
    assert not r.metrics.diverged.any()
    _assert_servo_command_sane(r)


@pytest.mark.parametrize("point", [POINT_A, POINT_B], ids=["a", "b"])
@pytest.mark.parametrize("controller", ["hybrid", "pid"])
def test_without_rate_sensors_tracking_is_within_a_tenth_of_a_degree(point, controller):
    # Required: the primary problem (no q, no dtheta_c/dt measured) within 0.10 deg RMS at a and b;
    # the 100-run means are 0.0186 / 0.0467 deg for hybrid (docs/results.md).
    r = run_closed_loop(point, runs=1, seed=2, controller=controller, rate_sensors=False)
    assert not r.metrics.diverged.any()
    assert r.metrics.rms_error_deg[0] < 0.10


def test_without_rate_sensors_metrics_use_the_true_command_rate_and_keep_the_estimates():
    r = run_closed_loop(POINT_A, runs=1, seed=2, rate_sensors=False)
    ramp = np.radians(3.52)
    engaged = r.time_s >= r.scenario.engage_s
    # the profile's rate: -3.52 deg/s on the ramp down from the trim pitch, then 0; never an estimate
    assert set(np.round(r.dtheta_c_rad_s[0, engaged] / ramp, 12)) == {-1.0, 0.0}
    est_err = r.dtheta_c_used_rad_s[0] - r.dtheta_c_rad_s[0]
    first = np.flatnonzero(engaged)[0]
    assert est_err[first] == pytest.approx(ramp)  # the estimate starts from 0 at engagement
    assert np.abs(est_err[r.time_s >= 5.0]).max() < 1e-12  # and is exact on the hold (implicit scheme)
    window = (r.time_s >= 5.0) & (r.time_s <= 10.0)
    q_metric = np.sqrt(np.mean(np.degrees(r.q_rad_s - r.dtheta_c_rad_s)[0, window] ** 2))
    assert r.metrics.q_rms_error_deg_s[0] == pytest.approx(q_metric, rel=1e-12)
    assert not np.array_equal(r.q_used_rad_s, r.q_rad_s)


def test_pid_baseline_on_point_a_does_not_diverge():
    r = run_closed_loop(POINT_A, runs=1, seed=2, controller="pid")
    assert not r.metrics.diverged.any()
    _assert_servo_command_sane(r)


def test_pid_baseline_with_gains_tracks_on_point_a():
    # Explicit small rate gains (independent of the table's defaults, the low ends of their ranges):
    # the baseline must act and track.
    params = ParamTable({"PID_RATE_P": 0.13, "PID_RATE_I": 1.5, "PID_RATE_FF": 0.05})
    r = run_closed_loop(POINT_A, runs=1, seed=2, controller="pid", params=params)
    assert not r.metrics.diverged.any()
    assert np.abs(r.u_rad).max() > 0.01
    assert r.metrics.rms_error_deg[0] < 1.0
    _assert_servo_command_sane(r)


def test_short_scenario_can_be_flown_and_has_no_metrics():
    r = run_closed_loop(POINT_A, runs=1, scenario=Scenario(duration_s=4.0))
    assert r.metrics is None and r.time_s[-1] == 4.0


def _array_frame(frame: SensorFrame) -> SensorFrame:
    """A one-vehicle float frame as a vectorised frame of one run ((1,) arrays)."""
    values = {}
    for f in dataclasses.fields(SensorFrame):
        v = getattr(frame, f.name)
        if f.name == "time_boot_ms":
            values[f.name] = v
        else:
            values[f.name] = np.array([v], dtype=np.int64 if f.name == "temperature_cdegc" else np.float64)
    return SensorFrame(**values)


@pytest.mark.parametrize("rate_sensors", [True, False])
def test_one_run_vectorised_loop_equals_float_loop_bit_for_bit(rate_sensors):
    world = SimWorld(POINT_A, 1, "paper-mc", 3, x0=PAPER.initial_state()[None, :])
    loop_arr = PitchLoop(controller="hybrid", profile=make_profile(PAPER.profile), rate_sensors=rate_sensors)
    loop_flt = PitchLoop(controller="hybrid", profile=make_profile(PAPER.profile), rate_sensors=rate_sensors)
    n_frames = 400  # 2 s open loop + 4.25 s engaged
    for _ in range(n_frames):
        frame = world.sensor_frame()
        engaged = PAPER.engaged(frame.time_s)
        assert isinstance(frame.pitch_rad, float)  # one run: the world measures on floats
        cmd_a = loop_arr.step(_array_frame(frame), engaged)
        cmd_f = loop_flt.step(frame, engaged)
        assert isinstance(cmd_f.u_rad, float)
        u_a = np.broadcast_to(cmd_a.u_rad, (1,))[0]
        du_a = np.broadcast_to(cmd_a.du_rad_s, (1,))[0]
        assert np.float64(cmd_f.u_rad).tobytes() == np.float64(u_a).tobytes(), world.frame_index
        assert np.float64(cmd_f.du_rad_s).tobytes() == np.float64(du_a).tobytes(), world.frame_index
        ctrl_f, ctrl_a = loop_flt.status.controller, loop_arr.status.controller
        if ctrl_f is not None:
            assert np.float64(ctrl_f.sigma).tobytes() == np.float64(ctrl_a.sigma[0]).tobytes()
        world.advance(ActuatorCommand.from_controls(*cmd_a.to_controls()))
    assert world.frame_index == n_frames
    assert np.abs(world.log.arrays()["u_rad"]).max() > 0.0  # the loop really commanded something


def test_every_closed_loop_run_keeps_the_command_finite_and_in_travel(mc_a, mc_b):
    for r in (mc_a, mc_b):
        _assert_servo_command_sane(r)
        assert np.isfinite(r.theta_rad).all()
