"""The flight computer's pitch loop: standby, non-finite inputs, dt from timestamps, command clipping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core import units
from autopilot.core.air_data import impact_pressure_pa
from autopilot.core.atmosphere import isa
from autopilot.core.timing import FRAME_PERIOD_S, frame_time_ms
from autopilot.laws.base import ControlStatus
from autopilot.loop.pitch_loop import CONTROLLERS, DT_MAX_S, DT_MIN_S, PitchLoop
from autopilot.params import ParamTable
from autopilot.wire.frames import SERVO_LIMIT_RAD, SensorFrame

ALT_M = units.ft_to_m(4376.0)  # point a
MACH = 0.4


def _frame(k: int | None = None, theta: float = 0.1, q: float = 0.0, time_ms: int | None = None,
           alt_m: float = ALT_M, mach: float = MACH) -> SensorFrame:
    """A float sensor frame at the given ISA altitude and Mach (what one vehicle sends)."""
    s = isa(alt_m)
    return SensorFrame(
        time_boot_ms=time_ms if time_ms is not None else frame_time_ms(k),
        pitch_rad=theta, pitchspeed_rad_s=q,
        press_abs_hpa=s.pressure_pa / 100.0,
        press_diff_hpa=impact_pressure_pa(s.pressure_pa, mach) / 100.0,
        temperature_cdegc=round(units.k_to_cdegc(s.temperature_k)),
        airspeed_m_s=mach * s.speed_of_sound_m_s, alt_m=alt_m, climb_m_s=0.0)


def test_standby_outputs_a_zero_command():
    loop = PitchLoop()
    for k in range(20):
        cmd = loop.step(_frame(k, theta=0.2 * (-1) ** k, q=0.3), engaged=False)
        assert cmd.u_rad == 0.0 and cmd.du_rad_s == 0.0
        assert loop.status.engaged is False and loop.status.controller is None
    # Air data and the schedule are still computed in standby: p = 0.7 * 86295 * 0.16 Pa = 201.9 psf.
    assert loop.status.air.p_psf == pytest.approx(201.86, abs=0.01)
    assert loop.status.air.mach == pytest.approx(0.4, rel=1e-12)
    assert not loop.status.gains.p_clamped


def test_standby_outputs_zero_on_run_arrays():
    loop = PitchLoop()
    f = _frame(0)
    arr = SensorFrame(f.time_boot_ms, np.array([0.1, -0.2]), np.array([0.0, 0.1]),
                      np.full(2, f.press_abs_hpa), np.full(2, f.press_diff_hpa),
                      np.full(2, f.temperature_cdegc), np.full(2, f.airspeed_m_s), np.full(2, ALT_M), np.zeros(2))
    cmd = loop.step(arr, engaged=False)
    np.testing.assert_array_equal(cmd.u_rad, [0.0, 0.0])


def test_standby_outputs_zero_even_with_nan_pitch():
    cmd = PitchLoop().step(_frame(0, theta=math.nan), engaged=False)
    assert cmd.u_rad == 0.0 and cmd.du_rad_s == 0.0


def test_engagement_starts_the_command_at_the_measured_pitch_bumplessly():
    loop = PitchLoop()
    for k in range(5):
        loop.step(_frame(k, theta=0.1), engaged=False)
    cmd = loop.step(_frame(5, theta=0.1), engaged=True)
    s = loop.status
    assert s.engaged and s.theta_c_rad == 0.1  # PaperRamp starts at the measured pitch
    assert s.dtheta_c_rad_s == pytest.approx(-math.radians(3.52))  # toward 2 deg = 0.0349 rad
    assert s.controller.terms["u_dyn"] == 0.0  # u_dyn starts at 0 at engagement
    # Only u_func: e = 0, sigma = q - dtheta_c = 0.061436 rad/s, K1 = fit (19) at 201.9 psf = 1.8597
    # u = -K1 [0.05 * 0.061436 + 0.02 (sqrt(0.061436) + 0.061436)] = -1.85975 * 0.0092578 = -0.017217
    sigma = math.radians(3.52)
    k1 = s.gains.K1
    assert k1 == pytest.approx(1.8597, abs=1e-4)
    assert cmd.u_rad == pytest.approx(-k1 * (0.05 * sigma + 0.02 * (math.sqrt(sigma) + sigma)), rel=1e-12)
    assert cmd.u_rad == pytest.approx(-0.017217, abs=1e-6)


def test_nan_pitch_never_leaves_the_loop():
    loop = PitchLoop()
    last = None
    for k in range(10):
        last = loop.step(_frame(k, theta=0.15), engaged=True)
    for k in range(10, 20):
        cmd = loop.step(_frame(k, theta=math.nan), engaged=True)
        assert math.isfinite(cmd.u_rad) and math.isfinite(cmd.du_rad_s)
        assert abs(cmd.u_rad) <= SERVO_LIMIT_RAD
        assert cmd.u_rad == last.u_rad  # holds the last safe command
        assert cmd.du_rad_s == 0.0  # and does not ramp it


def test_nan_pitch_on_one_run_holds_only_that_run():
    loop = PitchLoop()
    f = _frame(0)

    def arr(k, th):
        return SensorFrame(frame_time_ms(k), np.array(th), np.zeros(2), np.full(2, f.press_abs_hpa),
                           np.full(2, f.press_diff_hpa), np.full(2, f.temperature_cdegc),
                           np.full(2, f.airspeed_m_s), np.full(2, ALT_M), np.zeros(2))

    for k in range(10):
        prev = loop.step(arr(k, [0.15, 0.15]), engaged=True)
    cmd = loop.step(arr(10, [np.nan, 0.15]), engaged=True)
    assert np.isfinite(cmd.u_rad).all() and np.isfinite(cmd.du_rad_s).all()
    assert cmd.u_rad[0] == prev.u_rad[0] and cmd.du_rad_s[0] == 0.0
    assert cmd.u_rad[1] != prev.u_rad[1]


def test_loop_recovers_after_a_single_nan_pitch_sample():
    loop = PitchLoop()
    for k in range(10):
        loop.step(_frame(k, theta=0.15), engaged=True)
    held = loop.step(_frame(10, theta=math.nan), engaged=True)
    for k in range(11, 40):
        cmd = loop.step(_frame(k, theta=0.15), engaged=True)
    assert cmd.u_rad != held.u_rad


def test_nan_pitch_at_engagement_commands_neutral_not_full_deflection():
    loop = PitchLoop()
    loop.step(_frame(0, theta=math.nan), engaged=False)
    cmd = loop.step(_frame(1, theta=math.nan), engaged=True)
    assert cmd.u_rad == 0.0


def test_nan_air_data_never_leaves_the_loop():
    loop = PitchLoop()
    for k in range(5):
        loop.step(_frame(k, theta=0.15), engaged=True)
    bad = _frame(5, theta=0.15)
    bad = SensorFrame(bad.time_boot_ms, bad.pitch_rad, 0.0, math.nan, math.nan, bad.temperature_cdegc,
                      bad.airspeed_m_s, bad.alt_m, 0.0)
    cmd = loop.step(bad, engaged=True)
    assert math.isfinite(cmd.u_rad) and abs(cmd.u_rad) <= SERVO_LIMIT_RAD


def test_dt_comes_from_timestamps_and_is_bounded():
    loop = PitchLoop()
    assert loop.frame_dt_s(1000) == FRAME_PERIOD_S  # first sample: the nominal 1/64 s
    assert loop.frame_dt_s(1015) == pytest.approx(0.015, abs=1e-15)  # 64 Hz in whole ms: 15 or 16 ms
    assert loop.frame_dt_s(1031) == pytest.approx(0.016, abs=1e-15)
    assert loop.frame_dt_s(1031) == DT_MIN_S == 0.001  # repeated timestamp
    assert loop.frame_dt_s(1000) == DT_MIN_S  # time going backwards
    assert loop.frame_dt_s(6000) == DT_MAX_S == 0.1  # a 5 s gap
    loop.reset()
    assert loop.frame_dt_s(99999) == FRAME_PERIOD_S


def test_loop_status_reports_the_bounded_dt():
    loop = PitchLoop()
    loop.step(_frame(time_ms=0), engaged=True)
    loop.step(_frame(time_ms=2000), engaged=True)
    assert loop.status.dt_s == DT_MAX_S
    loop.step(_frame(time_ms=2000), engaged=True)
    assert loop.status.dt_s == DT_MIN_S
    cmd = loop.step(_frame(time_ms=2016), engaged=True)
    assert loop.status.dt_s == pytest.approx(0.016) and math.isfinite(cmd.u_rad)


@pytest.mark.parametrize(("command", "expected"), [
    ((1.0, 5.0), (0.21, 0.175)),
    ((-1.0, -5.0), (-0.21, -0.175)),
    ((0.05, 0.01), (0.05, 0.01)),
])
def test_external_command_is_clipped_to_the_command_bounds(command, expected):
    loop = PitchLoop()
    loop.step(_frame(0), engaged=True, command=command)
    assert loop.status.theta_c_rad == expected[0]
    assert loop.status.dtheta_c_rad_s == expected[1]


def test_command_bounds_are_the_parameters():
    params = ParamTable({"PTCH_CMD_MAX": 0.1, "PTCH_CMD_RATE": 0.05})
    loop = PitchLoop(params)
    loop.step(_frame(0), engaged=True, command=(0.3, -0.3))
    assert (loop.status.theta_c_rad, loop.status.dtheta_c_rad_s) == (0.1, -0.05)
    params.set("PTCH_CMD_MAX", 0.2)  # a PARAM_SET takes effect on the next frame
    loop.step(_frame(1), engaged=True, command=(0.3, -0.3))
    assert loop.status.theta_c_rad == 0.2


def test_command_within_servo_travel_for_extreme_inputs():
    loop = PitchLoop()
    for k in range(200):
        cmd = loop.step(_frame(k, theta=3.0, q=50.0), engaged=True)
        assert abs(cmd.u_rad) <= SERVO_LIMIT_RAD and math.isfinite(cmd.du_rad_s)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_the_command_is_what_the_law_reports(controller):
    loop = PitchLoop(controller=controller)
    for k in range(3):
        command = loop.step(_frame(k, theta=0.1, q=0.02), engaged=True)
        s = loop.status.controller
        assert type(s) is ControlStatus
        assert command.u_rad == s.u_rad and command.du_rad_s == s.du_dt_rad_s


def test_unknown_controller_is_rejected():
    with pytest.raises(ValueError, match="controller must be one of hybrid"):
        PitchLoop(controller="lqr")


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_without_rate_sensors_hostile_frames_never_reach_the_servo(controller):
    # Pitch jumps of up to 3 rad, NaN samples, repeated, backward and 2 s forward timestamps,
    # Mach and altitude anywhere: the estimators' state must never turn the command non-finite.
    rng = np.random.default_rng(9)
    loop = PitchLoop(controller=controller, rate_sensors=False)
    t_ms = 0
    for k in range(600):
        t_ms = max(0, t_ms + int(rng.choice([16, 15, 0, -40, 2000], p=[0.6, 0.3, 0.04, 0.03, 0.03])))
        theta = float(rng.choice([0.05, 3.0 * rng.uniform(-1, 1), math.nan], p=[0.7, 0.25, 0.05]))
        frame = _frame(theta=theta, time_ms=t_ms, alt_m=rng.uniform(0.0, 15000.0), mach=rng.uniform(0.1, 1.5))
        cmd = loop.step(frame, engaged=k > 20)
        assert math.isfinite(cmd.u_rad) and math.isfinite(cmd.du_rad_s)
        assert abs(cmd.u_rad) <= SERVO_LIMIT_RAD
        assert math.isfinite(loop.status.q_rad_s) or not math.isfinite(theta)


def test_without_rate_sensors_the_rate_estimate_recovers_after_a_gap_and_a_pitch_jump():
    loop = PitchLoop(rate_sensors=False)
    t_ms, q_true = 0, 0.02  # a steady pitch-up at 0.02 rad/s
    for k in range(200):
        t_ms = frame_time_ms(k)
        loop.step(_frame(theta=0.05 + q_true * t_ms / 1000.0, time_ms=t_ms), engaged=False)
    assert loop.status.q_rad_s == pytest.approx(q_true, abs=1e-9)  # exact on a ramp
    gap_ms = t_ms + 100  # one lost frame burst, then the pitch is 0.3 rad off (a re-levelled AHRS)
    for k in range(64):
        t = gap_ms + frame_time_ms(k)
        loop.step(_frame(theta=0.35 + q_true * t / 1000.0, time_ms=t), engaged=False)
    assert loop.status.q_rad_s == pytest.approx(q_true, abs=1e-6)  # within a second


def test_engaged_beyond_the_command_bound_the_command_ramps_in_from_the_measured_pitch():
    """At 23 deg (a 2 rad/s^2 bias holds point a's nose there) the profile starts at the
    measured pitch; the bound |theta_c| <= PTCH_CMD_MAX opens to it at engagement and closes at
    PTCH_CMD_RATE, so theta_c comes back inside as a ramp with its rate, never an 11 deg step."""
    loop = PitchLoop()
    theta0 = math.radians(23.0)
    cmax, rmax = loop.params["PTCH_CMD_MAX"], loop.params["PTCH_CMD_RATE"]
    seen, dts = [], []
    for k in range(128):
        loop.step(_frame(k, theta=theta0), engaged=True)
        seen.append((loop.status.theta_c_rad, loop.status.dtheta_c_rad_s))
        dts.append(loop.status.dt_s)  # 15 or 16 ms: the frames' integer-ms timestamps
    assert seen[0][0] == theta0  # bumpless: the measured pitch
    steps = np.diff([c for c, _ in seen])
    assert np.all(steps <= 1e-12) and np.all(steps >= -rmax * np.array(dts[1:]) - 1e-12)
    closing = [r for c, r in seen[1:] if c > cmax + 1e-9]
    assert closing and all(r == -rmax for r in closing)  # the command's rate is the bound's
    assert seen[-1][0] == pytest.approx(cmax)  # inside after (23 deg - 12 deg) / 10 deg/s = 1.1 s


def test_a_two_rad_s2_bias_at_point_a_is_flown_without_loss_of_control():
    """A 2 rad/s^2 bias: the pitch at engagement is 23 deg; the command ramps in from it."""
    from sim_bridge.envelope import get_point
    from tools.closed_loop import run_closed_loop

    for bias in (2.0, -2.0):
        s = run_closed_loop(get_point("a"), runs=5, bias_rad_s2=bias).metrics.summary()
        assert s["diverged_runs"] == 0, bias
