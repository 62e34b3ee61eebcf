"""The stepper servo's chain of effects on crafted 512 Hz command sequences (paper section III)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from sim_bridge.servo import MAX_STEPS, SERVO_RATE_HZ, STEP_RAD, STOP_SAMPLES, StepperServo


def _steps(servo: StepperServo, commands) -> list[int]:
    """Step count after each sample of ``commands`` (run 0)."""
    out = []
    for u in commands:
        servo.sample(u)
        out.append(int(servo.steps[0]))
    return out


def test_constants_follow_the_paper():
    assert STEP_RAD == 0.0035  # 0.2 deg
    assert SERVO_RATE_HZ / 32 == STOP_SAMPLES == 16  # 1/32 s at 512 Hz
    assert MAX_STEPS == 127  # floor(0.446 / 0.0035) = floor(127.43)


def test_constant_command_reaches_ten_steps_in_ten_samples_and_stays():
    s = StepperServo()
    trace = _steps(s, [0.035] * 30)  # 0.035 rad = 10 steps of 0.0035 rad, one step per sample
    assert trace[:10] == list(range(1, 11))
    assert trace[10:] == [10] * 20
    assert s.v_rad[0] == pytest.approx(0.035, abs=1e-15)
    assert s.reversals[0] == 0


def test_command_within_half_a_step_does_not_move():
    s = StepperServo()
    assert _steps(s, [0.49 * STEP_RAD, -0.49 * STEP_RAD] * 20) == [0] * 40
    assert s.reversals[0] == 0  # no direction was ever required, so no reversal either
    # Just over half a step moves by one step, then is within half a step of v and stops.
    assert _steps(s, [0.51 * STEP_RAD] * 5) == [1] * 5


def test_reversal_stops_the_output_for_exactly_16_samples():
    s = StepperServo()
    _steps(s, [0.035] * 10)  # v = 10 steps, last direction +1
    trace = _steps(s, [-0.035] * 40)
    # The reversing sample counts as the first of 16 stopped samples; v moves on the 17th.
    assert trace[:16] == [10] * 16
    assert trace[16:36] == list(range(9, -11, -1))
    assert trace[36:] == [-10] * 4
    assert s.reversals[0] == 1


def test_further_reversal_during_the_stop_restarts_it():
    s = StepperServo()
    _steps(s, [0.035] * 10)  # v = 10 steps, moving up
    down = _steps(s, [0.0] * 5)  # reversal at sample 1 of 16: stopped
    assert down == [10] * 5
    # sign(u - v) flips back to +1 during the stop: a new 16-sample stop starts now.
    up = _steps(s, [0.05] * 20)  # 0.05 rad is 14.3 steps
    assert up[:16] == [10] * 16
    assert up[16:] == [11, 12, 13, 14]
    assert s.reversals[0] == 2


def test_repeated_reversals_keep_the_output_frozen():
    s = StepperServo()
    _steps(s, [0.035] * 10)
    # A command that flips every 10 samples keeps restarting the stop: v never moves.
    flips = ([0.0] * 10 + [0.07] * 10) * 4
    assert _steps(s, flips) == [10] * len(flips)
    assert s.reversals[0] == 8
    # After the last reversal the stop runs out (16 samples) and v moves toward u = 0.07.
    after = _steps(s, [0.07] * 20)
    assert after[:6] == [10] * 6  # 10 of the 16 stopped samples were already spent
    assert after[6:10] == [11, 12, 13, 14]


def test_command_of_one_radian_saturates_at_127_steps():
    s = StepperServo()
    trace = _steps(s, [1.0] * 200)
    assert trace[126] == 127 and trace[-1] == 127
    assert max(trace) == 127
    assert s.v_rad[0] == pytest.approx(0.4445, abs=1e-12)  # 127 * 0.0035, inside the 0.446 rad travel
    s2 = StepperServo()
    _steps(s2, [-1.0] * 200)
    assert s2.v_rad[0] == pytest.approx(-0.4445, abs=1e-12)


def test_output_stays_on_the_step_grid():
    s = StepperServo()
    rng = np.random.default_rng(1)
    for u in rng.uniform(-0.3, 0.3, 2000):
        v = s.sample(u)[0]
        assert v / STEP_RAD == pytest.approx(round(v / STEP_RAD), abs=1e-9)


def test_nan_command_never_puts_nan_on_the_output():
    # v is an integer step count, so it cannot become NaN. But see the next test.
    s = StepperServo()
    _steps(s, [0.035] * 10)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # numpy: invalid value encountered in cast
        for _ in range(5):
            v = s.sample(np.nan)
            assert np.isfinite(v).all()
            assert abs(v[0]) <= 0.4445 + 1e-12


def test_non_finite_commands_hold_the_output_and_do_not_count_as_a_direction():
    s = StepperServo()
    _steps(s, [0.035] * 10)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no invalid-cast warning either
        for bad in (np.nan, np.inf, -np.inf):
            s.sample(bad)
    assert s.steps[0] == 10 and s.last_direction[0] == 1 and s.stop_left[0] == 0
    s.sample(0.0)  # the next real reversal still stops the servo for 1/32 s
    assert s.steps[0] == 10 and s.stop_left[0] == 15


def test_runs_are_independent():
    rng = np.random.default_rng(7)
    u = rng.uniform(-0.1, 0.1, (300, 4))
    u[:, 2] = 1.0  # one run saturates
    u[:, 3] = 0.0  # one run sits still
    vec = StepperServo(4)
    singles = [StepperServo(1) for _ in range(4)]
    for k in range(u.shape[0]):
        v = vec.sample(u[k])
        for r in range(4):
            assert singles[r].sample(u[k, r])[0] == v[r]
    for r in range(4):
        assert singles[r].reversals[0] == vec.reversals[r]
    assert vec.steps[2] == 127 and vec.steps[3] == 0


def test_reset_returns_to_neutral_and_forgets_direction():
    s = StepperServo()
    _steps(s, [0.035] * 10)
    s.reset()
    assert s.steps[0] == 0 and s.last_direction[0] == 0 and s.stop_left[0] == 0
    assert _steps(s, [-0.0105] * 3) == [-1, -2, -3]  # no stop: the direction history is gone


def test_bad_configuration_is_rejected_by_name():
    with pytest.raises(ValueError, match="step_rad"):
        StepperServo(step_rad=0.0)
    with pytest.raises(ValueError, match="n_runs"):
        StepperServo(n_runs=0)
