"""Faults the no-rate-sensor mode must survive (found in review; each failed before its fix).

- a gyro that is absent or failed (NaN pitchspeed) must not stop a loop that does not use it;
- a rejected pitch sample must not shorten the dt the rate estimator is given next;
- the command rate the law is given must respect PTCH_CMD_RATE, as it does with rate sensors;
- a DIFF_U_RATE inside its published range must not make a shipped law diverge.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_pitch_loop import _frame

from autopilot.core.timing import frame_time_ms
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import PARAM_BY_NAME, ParamTable
from autopilot.wire.frames import SensorFrame
from autopilot.wire.link import MAVLINK
from autopilot.wire.sim_link import (
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
    Rejected,
    SensorFrameDecoder,
    sensor_frame_messages,
)
from sim_bridge.envelope import POINT_B
from tools.closed_loop import run_closed_loop


def test_without_rate_sensors_a_nan_gyro_field_does_not_stop_the_loop():
    loop = PitchLoop(rate_sensors=False)
    for k in range(100):
        t = frame_time_ms(k)
        cmd = loop.step(_frame(theta=0.05 + 0.02 * t / 1000.0, q=math.nan, time_ms=t), engaged=k > 20)
    assert loop.status is not None and loop.status.engaged
    assert loop.status.q_rad_s == pytest.approx(0.02, abs=1e-6)
    assert cmd.u_rad != 0.0


def test_without_rate_sensors_a_rejected_pitch_sample_does_not_bias_the_rate_estimate():
    loop = PitchLoop(rate_sensors=False)
    q_true = 0.02
    for k in range(400):
        t = frame_time_ms(k)
        theta = 0.05 + q_true * t / 1000.0
        if k > 100 and k % 2:
            theta = math.nan  # every other sample lost: 31 ms between the samples that are taken
        loop.step(_frame(theta=theta, time_ms=t), engaged=False)
    # the estimate stays near the truth (measured on the reviewed code: 0.045 rad/s)
    assert loop.status.q_rad_s == pytest.approx(q_true, rel=0.1)


def test_without_rate_sensors_the_law_is_given_a_command_rate_within_ptch_cmd_rate():
    params = ParamTable()
    loop = PitchLoop(params, rate_sensors=False)
    rmax = params["PTCH_CMD_RATE"]
    worst = 0.0
    for k in range(64 * 4):
        theta_c = 0.21 if (k // 64) % 2 else -0.21  # ground-station steps, rate 0 as sent
        loop.step(_frame(k, theta=0.0), engaged=k > 10, command=(theta_c, 0.0))
        if loop.status.engaged:
            worst = max(worst, abs(loop.status.dtheta_c_used_rad_s))
    assert worst <= rmax  # measured on the reviewed code: 0.307 rad/s at the default DIFF_CMD_L


def test_pid_without_rate_sensors_holds_at_the_low_end_of_the_diff_u_rate_range():
    params = ParamTable()
    params.set("DIFF_U_RATE", PARAM_BY_NAME["DIFF_U_RATE"].lo)
    result = run_closed_loop(POINT_B, runs=2, seed=0, controller="pid", rate_sensors=False, params=params)
    assert not np.any(result.metrics.diverged)  # reviewed code: every run diverges at point b


@pytest.mark.parametrize("pitchspeed", [math.nan, math.inf, 50.0])
def test_the_sim_link_takes_a_frame_with_a_dead_gyro_only_for_a_loop_without_rate_sensors(pitchspeed):
    good = _frame(3, theta=0.05)
    frame = SensorFrame(good.time_boot_ms, good.pitch_rad, pitchspeed, good.press_abs_hpa, good.press_diff_hpa,
                        good.temperature_cdegc, good.airspeed_m_s, good.alt_m, good.climb_m_s)
    mav = MAVLINK.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)
    msgs = [mav.decode(bytearray(m.pack(mav))) for m in sensor_frame_messages(frame, hud=False)]
    with_gyro, without = SensorFrameDecoder(), SensorFrameDecoder(rate_required=False)
    out = [None, None]
    for msg in msgs:
        out = [with_gyro.feed(msg) or out[0], without.feed(msg) or out[1]]
    assert isinstance(out[0], Rejected) and "pitchspeed_rad_s" in out[0].reason
    assert isinstance(out[1], SensorFrame) and out[1].pitch_rad == pytest.approx(0.05)
    assert math.isnan(out[1].pitchspeed_rad_s)
