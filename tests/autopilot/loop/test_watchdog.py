"""The loss-of-control watchdog: unit facts of its leaky timer, then the closed loop in simulated time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.core.scenario import PAPER, Scenario
from autopilot.core.timing import frame_time_ms
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.loop.watchdog import DT_MAX_US, LossOfControlWatchdog, WatchdogStatus
from autopilot.params import PARAM_BY_NAME, ParamTable
from autopilot.wire.frames import ActuatorCommand
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld

ERR_MAX = PARAM_BY_NAME["WD_ERR_MAX"].default
PITCH_MAX = PARAM_BY_NAME["WD_PITCH_MAX"].default
BAD_ERR = ERR_MAX + 0.1  # theta_c = 0, theta = this: |e| beyond the bound, |theta| within PITCH_MAX
assert BAD_ERR < PITCH_MAX
K0 = 128  # engagement frame of the unit tests (t = 2 s)


def _timer_watchdog(params: ParamTable | None = None) -> LossOfControlWatchdog:
    """A watchdog without the convergence allowance or the oscillation bound, for the facts of its
    leaky timer on the error and pitch bounds."""
    params = params if params is not None else ParamTable()
    params.set("WD_ALLOW_MS", 0)
    params.set("WD_RMS_MAX", PARAM_BY_NAME["WD_RMS_MAX"].hi)
    return LossOfControlWatchdog(params)


def _t(k: int) -> float:
    """Sensor time of 64 Hz frame k, as the flight computer gets it (whole milliseconds)."""
    return frame_time_ms(k) / 1000.0


def _feed(wd: LossOfControlWatchdog, pattern: list[bool], k0: int = K0, engaged: bool = True,
          theta_bad: float = BAD_ERR) -> list[WatchdogStatus]:
    """One frame per entry from 64 Hz frame k0: theta beyond the bound where True, 0 where False."""
    return [wd.step(_t(k0 + i), theta_bad if bad else 0.0, 0.0, engaged) for i, bad in enumerate(pattern)]


def test_a_sustained_error_trips_exactly_after_wd_time_ms_not_before():
    # 500 ms is 32 frames of 15.625 ms exactly, so time_boot_ms(k + 32) - time_boot_ms(k) = 500 for any k;
    # 31 frames span 484 or 485 ms. The first violating frame has held 0 ms.
    wd = _timer_watchdog()
    statuses = _feed(wd, [True] * 40)
    assert [s.tripped for s in statuses] == [False] * 32 + [True] * 8
    assert statuses[0].held_s == 0.0
    assert statuses[31].held_s in (0.484, 0.485) and statuses[32].held_s == 0.5
    assert "pitch error" in statuses[32].reason and "0.50 s" in statuses[32].reason
    assert statuses[32].error_rad == pytest.approx(BAD_ERR)


def test_the_same_from_an_odd_frame_and_for_the_pitch_bound():
    # |theta| beyond WD_PITCH_MAX with theta_c following it: only the pitch bound is violated.
    wd = _timer_watchdog()
    theta = PITCH_MAX + 0.05
    statuses = [wd.step(_t(K0 + 3 + i), theta, theta - 0.01, True) for i in range(33)]
    assert [s.tripped for s in statuses].index(True) == 32
    assert statuses[32].reason.startswith("pitch ") and "error" not in statuses[32].reason


@pytest.mark.parametrize("theta, theta_c", [(math.nan, 0.0), (0.0, math.nan), (math.inf, 0.0)])
def test_non_finite_input_counts_as_a_violation(theta, theta_c):
    wd = _timer_watchdog()
    statuses = [wd.step(_t(K0 + i), theta, theta_c, True) for i in range(33)]
    assert not statuses[31].tripped and statuses[32].tripped
    assert "non-finite" in statuses[32].reason


def test_a_violation_shorter_than_wd_time_ms_does_not_trip():
    wd = _timer_watchdog()
    statuses = _feed(wd, [True] * 31 + [False] * 200)
    assert not any(s.tripped for s in statuses)
    assert statuses[-1].held_s == 0.0  # 484 ms up, then 200 frames down: back to zero


def test_the_leaky_timer_trips_a_pattern_that_violates_three_quarters_of_the_time():
    # 10 ms frames, 3 violating then 1 clear: each 4-frame cycle adds +3 - 1 = 2 intervals = 20 ms.
    # At violating frame 4c + 2 the timer holds 20 c + 20 ms: 500 ms first at c = 24, frame 98.
    wd = _timer_watchdog()
    statuses = [wd.step(0.01 * i, BAD_ERR if i % 4 != 3 else 0.0, 0.0, True) for i in range(120)]
    assert [s.tripped for s in statuses].index(True) == 98
    assert statuses[98].held_s == pytest.approx(0.5)


def test_a_pattern_violating_half_the_time_never_trips():
    # 1 on, 1 off: the timer goes 0, 10 ms, 0, 10 ms, ... forever.
    wd = _timer_watchdog()
    statuses = [wd.step(0.01 * i, BAD_ERR if i % 2 == 0 else 0.0, 0.0, True) for i in range(2000)]
    assert not any(s.tripped for s in statuses)
    assert max(s.held_s for s in statuses) == pytest.approx(0.01)


def test_not_engaged_never_trips_and_engaging_starts_the_timer_at_zero():
    wd = _timer_watchdog()
    assert not any(s.tripped or s.held_s for s in _feed(wd, [True] * 400, engaged=False))
    statuses = _feed(wd, [True] * 33, k0=K0 + 400)
    assert [s.tripped for s in statuses].index(True) == 32


def test_a_short_break_in_the_engagement_resumes_its_timer():
    """STANDBY then ENGAGED within the clearing time is the same engagement: 469 ms held before
    the break, the 31 ms still missing (three frames at most) after it trip (a fresh timer would need 32
    frames)."""
    wd = _timer_watchdog()
    _feed(wd, [True] * 31)
    rest = _feed(wd, [True] * 10, k0=K0 + 31, engaged=False)
    assert not any(s.tripped for s in rest) and rest[-1].held_s == pytest.approx(0.469, abs=0.002)
    statuses = _feed(wd, [True] * 31, k0=K0 + 41)
    assert [s.tripped for s in statuses].index(True) <= 3


def test_off_for_the_clearing_time_the_next_engagement_starts_afresh():
    """Off, with the pitch within WD_PITCH_MAX, for max(WD_TIME_MS, WD_RMS_TAU_MS) = 2 s: the timer is
    dropped; a pitch beyond WD_PITCH_MAX while off restarts that count."""
    wd = _timer_watchdog()
    _feed(wd, [True] * 31)
    _feed(wd, [False] * 130, k0=K0 + 31, engaged=False)  # 2.02 s off, counted from its second frame
    statuses = _feed(wd, [True] * 33, k0=K0 + 161)
    assert [s.tripped for s in statuses].index(True) == 32
    wd = _timer_watchdog()
    _feed(wd, [True] * 31)
    _feed(wd, [False] * 100, k0=K0 + 31, engaged=False)
    _feed(wd, [True], k0=K0 + 131, engaged=False, theta_bad=PITCH_MAX + 0.1)
    _feed(wd, [False] * 40, k0=K0 + 132, engaged=False)
    statuses = _feed(wd, [True] * 31, k0=K0 + 172)
    assert [s.tripped for s in statuses].index(True) <= 3


def test_a_trip_latches_until_reset():
    wd = _timer_watchdog()
    _feed(wd, [True] * 33)
    after = _feed(wd, [False] * 100, k0=K0 + 33) + _feed(wd, [False] * 10, k0=K0 + 133, engaged=False)
    assert all(s.tripped and "pitch error" in s.reason for s in after)
    wd.reset()
    statuses = _feed(wd, [False] * 5 + [True] * 32, k0=K0 + 143)
    assert not any(s.tripped for s in statuses) and statuses[0].reason == ""


def test_a_frame_gap_counts_at_most_dt_max():
    # Two violating frames 5 s apart: the gap counts as DT_MAX_US (0.1 s), not as 5 s.
    wd = _timer_watchdog()
    wd.step(2.0, BAD_ERR, 0.0, True)
    s = wd.step(7.0, BAD_ERR, 0.0, True)
    assert not s.tripped and s.held_s == DT_MAX_US / 1e6


def test_parameter_changes_take_effect_at_the_next_step():
    params = ParamTable()
    wd = _timer_watchdog(params)
    theta = 0.15  # within the default 10 deg = 0.1745 rad
    assert not any(s.held_s for s in [wd.step(_t(K0 + i), theta, 0.0, True) for i in range(40)])
    params.set("WD_ERR_MAX", 0.1)
    params.set("WD_TIME_MS", 100)  # 100 ms = 6.4 frames: 7 intervals (109 ms) from the first violation
    statuses = [wd.step(_t(K0 + 40 + i), theta, 0.0, True) for i in range(8)]
    assert [s.tripped for s in statuses] == [False] * 7 + [True]
    params.set("WD_ENABLE", 0)
    wd.reset()
    assert not any(s.tripped for s in [wd.step(_t(K0 + 48 + i), theta, 0.0, True) for i in range(100)])


def test_the_error_bound_counts_only_after_the_convergence_allowance():
    """WD_ALLOW_MS (2 s) after the first engaged frame the error starts to count; the pitch bound
    counts from engagement; a standby and re-engage starts the allowance again."""
    params = ParamTable()
    params.set("WD_RMS_MAX", PARAM_BY_NAME["WD_RMS_MAX"].hi)  # the error bound's own timing
    wd = LossOfControlWatchdog(params)
    allowance_frames = 128  # 2 s at 64 Hz
    statuses = _feed(wd, [True] * (allowance_frames + 40))
    assert [s.tripped for s in statuses].index(True) == allowance_frames + 32
    assert all(s.held_s == 0.0 for s in statuses[:allowance_frames + 1])
    wd.reset()
    _feed(wd, [False] * 10, k0=K0 + 400, engaged=False)
    again = _feed(wd, [True] * (allowance_frames + 40), k0=K0 + 410)
    assert [s.tripped for s in again].index(True) == allowance_frames + 32
    wd.reset()
    pitch = _feed(wd, [True] * 40, k0=K0 + 800, theta_bad=PITCH_MAX + 0.05)
    assert [s.tripped for s in pitch].index(True) == 32 and pitch[32].reason.startswith("pitch ")


def test_the_defaults_are_the_loss_of_control_definition():
    """10 deg of error after 2 s, 30 deg of pitch, 0.5 s on the leaky timer (tools/metrics.py's "diverged")."""
    assert math.degrees(ERR_MAX) == pytest.approx(10.0, abs=1e-4)
    assert math.degrees(PITCH_MAX) == pytest.approx(30.0, abs=1e-4)
    assert PARAM_BY_NAME["WD_ALLOW_MS"].default == 2000 and PARAM_BY_NAME["WD_TIME_MS"].default == 500


def _fly(point_id: str, scenario: Scenario, bias_rad_s2: float = 0.0, seed: int = 0) -> list[WatchdogStatus]:
    """Fly one run in simulated time, stepping the watchdog on the loop's per-frame measured theta and
    theta_c as the flight computer does (tools/closed_loop.py's frame loop, one vehicle)."""
    params = ParamTable()
    world = SimWorld(get_point(point_id), 1, "paper-mc", seed, bias_rad_s2,
                     x0=np.broadcast_to(scenario.initial_state(), (1, 5)))
    loop = PitchLoop(params, "hybrid", make_profile(scenario.profile))
    wd = LossOfControlWatchdog(params)
    out = []
    for k in range(scenario.n_frames + 1):
        frame = world.sensor_frame()
        engaged = scenario.engaged(frame.time_s)
        command = loop.step(frame, engaged)
        out.append(wd.step(frame.time_s, loop.status.theta_rad, loop.status.theta_c_rad, engaged))
        if k < scenario.n_frames:
            world.advance(ActuatorCommand.from_controls(*command.to_controls()))
    return out


def test_closed_loop_a_bias_beyond_the_controls_authority_trips_within_a_second():
    # PTCH_K1_SCALE=10 (the watchdog's first probe) depends on that parameter's range; a pitching-moment bias
    # depends on no parameter. The law keeps |u| <= PTCH_U_MAX = 0.209 rad (eq. 15); at point a that
    # is H[4] * 0.209 = 4.86 rad/s^2 of pitch acceleration, so a 10 rad/s^2 bias leaves at least
    # 5.1 rad/s^2 uncancelled: from trim (theta 7.1 deg), 1/2 * 5.1 * t^2 reaches the 30 deg pitch
    # bound (0.40 rad more) at t = 0.40 s (sooner with help from the initial q and the command, later
    # with the airframe's damping). Engaged from t = 0, the pitch then stays beyond the bound (inside
    # the 2 s allowance only the pitch bound counts), so the watchdog trips WD_TIME_MS = 0.5 s
    # later: within 1.2 s of engagement.
    point = get_point("a")
    assert point.H[4] * PARAM_BY_NAME["PTCH_U_MAX"].default < 5.0
    statuses = _fly("a", Scenario(engage_s=0.0, duration_s=2.0), bias_rad_s2=10.0)
    trip = [s.tripped for s in statuses].index(True)
    assert statuses[trip].reason.startswith("pitch ") and statuses[trip].reason.endswith("for 0.50 s")
    assert statuses[trip].time_s < 1.2


@pytest.mark.parametrize("point_id", ["a", "b"])
def test_closed_loop_the_paper_scenario_never_trips_nor_starts_the_timer(point_id):
    # The paper's scenario errs by tenths of a degree (docs/results.md), far inside 10 deg.
    statuses = _fly(point_id, PAPER)
    assert not any(s.tripped for s in statuses)
    assert max(s.held_s for s in statuses) == 0.0
    assert max(abs(s.error_rad) for s in statuses) < 0.1 * ERR_MAX


def _past_the_allowance(w) -> int:
    """Fly 130 good frames (2.08 s engaged: past WD_ALLOW_MS); the sensor time of the last [ms]."""
    for k in range(1, 131):
        w.frame(16 * k)
    return 16 * 130


def test_the_flight_computer_goes_to_lost_control_with_a_critical_text_and_a_neutral_servo():
    """Wired into FlightComputer: a sustained pitch error trips LOST_CONTROL on that very frame
    (the answer is neutral), a CRITICAL STATUSTEXT goes out, it never recovers by itself, and a
    ground station re-engages only once the cause has cleared: the pitch within WD_PITCH_MAX with
    the loop off for WD_RMS_TAU_MS (2 s, longer than WD_TIME_MS)."""
    from test_link_trust import _Wire

    from autopilot.vehicle.modes import Mode
    from autopilot.vehicle.state import SetMode

    w = _Wire()
    try:
        t = 0
        for _ in range(130):  # engaged for the 2 s convergence allowance (WD_ALLOW_MS)
            t += 16
            w.frame(t)
        assert w.fc.vehicle.mode == Mode.ENGAGED
        answers = []
        for _ in range(40):  # pitch 0.5 rad (28.6 deg) against a command of about 0: beyond 10 deg
            t += 16
            answers.append(w.frame(t, pitch=0.5))
            if w.fc.vehicle.mode != Mode.ENGAGED:
                break
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL
        assert len(answers) == 33 and answers[-1] == 0.0  # tripped after 32 frames = 500 ms
        assert any(text.startswith("mode LOST_CONTROL: pitch error") for text in w.texts)
        for _ in range(40):  # good frames again (640 ms): no recovery by itself, and no re-engaging yet
            t += 16
            assert w.frame(t) == 0.0
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and w.fc.vehicle.engage_refusal
        w.fc.apply(SetMode(Mode.ENGAGED))
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and w.fc.watchdog.status.tripped
        assert any(text.startswith("ENGAGED refused: 0.6") and "since lost control (pitch error" in text
                   for text in w.texts)
        for _ in range(90):  # 2.08 s with the loop off in all
            t += 16
            assert w.frame(t) == 0.0
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and not w.fc.vehicle.engage_refusal
        w.fc.apply(SetMode(Mode.ENGAGED))
        t += 16
        w.frame(t)
        assert w.fc.vehicle.mode == Mode.ENGAGED and not w.fc.watchdog.status.tripped
    finally:
        w.close()


def test_an_engaged_request_every_250_ms_does_not_keep_a_lost_loop_from_tripping():
    """ENGAGED while engaged changes nothing: the watchdog's timer is not reset (a request
    every 250 ms once kept a 22 deg error flying)."""
    from test_link_trust import _Wire

    from autopilot.vehicle.modes import Mode
    from autopilot.vehicle.state import SetMode

    w = _Wire()
    try:
        t = _past_the_allowance(w)
        for k in range(40):
            if k % 16 == 0:  # every 256 ms of sensor time
                w.fc.apply(SetMode(Mode.ENGAGED))
            t += 16
            w.frame(t, pitch=0.5)
            if w.fc.vehicle.mode != Mode.ENGAGED:
                break
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and k == 32
        assert w.fc.vehicle.counters.get("mode_engaged") == 1  # the scenario's engagement only
    finally:
        w.close()


def test_standby_then_engaged_does_not_buy_a_lost_loop_a_new_allowance():
    """STANDBY and ENGAGED in one read of the ground-station link, every 1.5 s: the loop is never seen
    off for the clearing time, so the engagement resumes (no new 2 s allowance) and a 28.6 deg error
    trips LOST_CONTROL as if the requests had not been sent."""
    from test_link_trust import _Wire

    from autopilot.vehicle.modes import Mode
    from autopilot.vehicle.state import SetMode

    w = _Wire()
    try:
        t = _past_the_allowance(w)
        for k in range(640):  # 10 s
            if k % 96 == 20:  # before the trip at frame 32, and every 1.5 s after
                w.fc.apply(SetMode(Mode.STANDBY))
                w.fc.apply(SetMode(Mode.ENGAGED))
            t += 16
            w.frame(t, pitch=0.5)
            if w.fc.vehicle.mode == Mode.LOST_CONTROL:
                break
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and k == 32
    finally:
        w.close()


def _sine_errors(wd: LossOfControlWatchdog, amplitude_rad: float, seconds: float, hz: float = 2.0):
    """Frames from engagement (t = 2 s) with theta = amplitude * sin(2 pi hz t) against theta_c = 0."""
    n = int(seconds * 64)
    return [wd.step(_t(K0 + i), amplitude_rad * math.sin(2 * math.pi * hz * i / 64), 0.0, True) for i in range(n)]


def test_a_sustained_oscillation_below_the_error_bound_trips_on_its_rms():
    # 9 deg amplitude: never beyond WD_ERR_MAX (10 deg), RMS 6.36 deg > WD_RMS_MAX (5 deg). The mean
    # square starts at the end of the 2 s allowance (time constant 2 s) and passes 25 deg^2, 62 % of
    # 40.5, 1.93 s later (-2 ln(1 - 25/40.5)), give or take its ripple at twice the 2 Hz.
    statuses = _sine_errors(LossOfControlWatchdog(), math.radians(9.0), 6.0)
    assert max(abs(s.error_rad) for s in statuses) < ERR_MAX
    assert all(s.rms_rad == 0.0 for s in statuses[:128])  # nothing counts inside the allowance
    trip = [s.tripped for s in statuses].index(True)
    assert statuses[trip].reason.startswith("pitch error RMS")
    assert 2.0 + 1.8 + 0.5 <= trip / 64 <= 2.0 + 2.05 + 0.5  # and WD_TIME_MS (0.5 s) on the timer
    assert statuses[trip].rms_rad == pytest.approx(math.radians(9.0 / math.sqrt(2)), rel=0.25)


def test_chattering_with_an_rms_below_the_bound_never_trips():
    # 6.5 deg amplitude (RMS 4.6 deg, above the twisting law's 4.3 deg in a 30 ft/s gust) for 20 s.
    statuses = _sine_errors(LossOfControlWatchdog(), math.radians(6.5), 20.0)
    assert not any(s.tripped for s in statuses)
    assert max(s.rms_rad for s in statuses) < PARAM_BY_NAME["WD_RMS_MAX"].default


def test_the_rms_counts_only_while_engaged_and_restarts_at_each_new_engagement():
    params = ParamTable()
    params.set("WD_TIME_MS", 1000)  # measure the mean square without tripping; clearing time 2 s
    wd = LossOfControlWatchdog(params)
    first = _sine_errors(wd, math.radians(9.0), 4.0)
    assert first[-1].rms_rad > math.radians(4.0)  # 2 s after the allowance: 79 % of 6.36 deg
    rest = [wd.step(_t(K0 + 300 + i), 0.0, 0.0, False) for i in range(64)]
    assert rest[-1].rms_rad == first[-1].rms_rad  # 1 s off: resting, not decaying, not dropped
    back = wd.step(_t(K0 + 364), math.radians(1.0), 0.0, True)
    assert back.rms_rad == first[-1].rms_rad and not back.tripped  # resumed: no new allowance
    off = [wd.step(_t(K0 + 365 + i), 0.0, 0.0, False) for i in range(130)]
    assert off[-1].rms_rad == 0.0  # 2 s off: dropped
    again = [wd.step(_t(K0 + 495 + i), math.radians(1.0), 0.0, True) for i in range(128 + 64)]
    assert all(x.rms_rad == 0.0 for x in again[:128])  # a new allowance, nothing counted
    # one second after it, a 1 deg error from an empty mean square: 1 deg * sqrt(1 - e^-0.5) = 0.63 deg
    assert math.degrees(again[-1].rms_rad) == pytest.approx(0.627, abs=0.01)


def test_an_engagements_allowance_is_the_one_it_began_with():
    """Raising WD_ALLOW_MS in flight does not switch the error and RMS bounds off for the running engagement."""
    params = ParamTable()
    wd = LossOfControlWatchdog(params)
    _feed(wd, [False] * 64)
    params.set("WD_ALLOW_MS", 60000)
    statuses = _feed(wd, [True] * 200, k0=K0 + 64)
    assert any(s.tripped for s in statuses)


def test_a_short_large_excursion_trips_through_the_rms_it_leaves_behind():
    # 15.7 deg for 0.3 s after the allowance: the error bound alone never trips (0.3 s < 0.5 s), but the
    # mean square passes 25 deg^2 after 0.21 s and stays above it for 0.6 s after the error has gone
    # (34 deg^2 decaying with 2 s), so the RMS bound holds for WD_TIME_MS.
    statuses = _feed(LossOfControlWatchdog(), [False] * 128 + [True] * 19 + [False] * 100)
    trip = [s.tripped for s in statuses].index(True)
    assert statuses[trip].reason.startswith("pitch error RMS") and 128 + 19 + 10 < trip < 128 + 19 + 45
    params = ParamTable()
    params.set("WD_RMS_MAX", PARAM_BY_NAME["WD_RMS_MAX"].hi)
    assert not any(s.tripped for s in _feed(LossOfControlWatchdog(params), [False] * 128 + [True] * 19 + [False] * 100))


def test_lost_control_is_not_left_by_failsafe_nor_by_a_failsafe_recovery():
    """FAILSAFE is never a request (out of LOST_CONTROL its recovery would re-engage the lost loop), and
    good frames after a sensor outage in LOST_CONTROL re-engage nothing: only the ground station does."""
    from test_link_trust import _Wire

    from autopilot.vehicle.modes import Mode
    from autopilot.vehicle.state import SetMode

    w = _Wire()
    try:
        t = _past_the_allowance(w)
        while w.fc.vehicle.mode == Mode.ENGAGED:
            t += 16
            w.frame(t, pitch=0.5)
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL
        w.fc.apply(SetMode(Mode.FAILSAFE))
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL
        assert any(text.startswith("FAILSAFE refused: FAILSAFE is the vehicle's own verdict") for text in w.texts)
        for _ in range(8):  # a sensor outage past FS_TIMEOUT_MS
            t += 16
            assert w.frame(t, pitch=float("nan")) == 0.0
        for _ in range(int(w.params["FS_RECOVER_N"]) + 200):  # then good frames, well past the clearing time
            t += 16
            assert w.frame(t) == 0.0
        assert w.fc.vehicle.mode == Mode.LOST_CONTROL and w.fc.watchdog.status.tripped
        assert "mode_engaged" not in w.fc.vehicle.counters or w.fc.vehicle.counters["mode_engaged"] == 1
        # STANDBY and FAILSAFE in one read: FAILSAFE stays refused after STANDBY.
        refusal = w.fc.vehicle.mode_refusal(Mode.FAILSAFE)
        w.fc.apply(SetMode(Mode.STANDBY))
        w.fc.apply(SetMode(Mode.FAILSAFE, refusal))
        assert w.fc.vehicle.mode == Mode.STANDBY
    finally:
        w.close()


def test_a_failsafe_shorter_than_the_clearing_time_resumes_the_engagement():
    """A sensor outage is not a new engagement: the mean square of e and the allowance survive it, so
    that an oscillation cut by outages still trips (a reset would restart the 2 s allowance each time)."""
    from test_link_trust import _Wire

    from autopilot.vehicle.modes import Mode

    w = _Wire()
    try:
        t = _past_the_allowance(w)
        for _ in range(60):  # about 4 deg of error: under both bounds, the mean square grows
            t += 16
            w.frame(t, pitch=0.07)
        before = w.fc.watchdog.status
        assert 0.02 < before.rms_rad < PARAM_BY_NAME["WD_RMS_MAX"].default and not before.tripped
        for _ in range(8):
            t += 16
            w.frame(t, pitch=float("nan"))
        assert w.fc.vehicle.mode == Mode.FAILSAFE
        while w.fc.vehicle.mode == Mode.FAILSAFE:
            t += 16
            w.frame(t, pitch=0.07)
        assert w.fc.vehicle.mode == Mode.ENGAGED
        after = w.fc.watchdog.status
        # One step on: the gap decays the mean square by at most DT_MAX_US; a reset would read 0 (allowance).
        assert after.time_s > before.time_s and after.rms_rad > 0.9 * before.rms_rad
    finally:
        w.close()
