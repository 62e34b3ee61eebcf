"""The lockstep bridge's resend interval (``sim_bridge.bridge.ResendTimer``): RFC 6298's rule, floored and capped."""

from __future__ import annotations

import pytest

from sim_bridge.bridge import RESEND_MAX_S, RESEND_S, ResendTimer


def test_a_fast_link_keeps_the_20_ms_floor():
    timer = ResendTimer()
    for _ in range(100):
        timer.answered(0.0003)  # a UDP round trip on loopback
    assert timer.wait_s == RESEND_S


def test_a_slow_line_waits_its_round_trip_plus_four_deviations():
    timer = ResendTimer()
    timer.answered(0.030)  # first sample: mean 30 ms, deviation 15 ms (half of it): 90 ms, capped
    assert timer.wait_s == RESEND_MAX_S
    for _ in range(200):
        timer.answered(0.030)  # a steady line: the deviation decays towards 0
    assert timer.wait_s == pytest.approx(0.030, abs=1e-6)


def test_the_wait_never_exceeds_the_cap_below_the_autopilots_silence_limit():
    timer = ResendTimer()
    for _ in range(10):
        timer.answered(2.0)  # a frame answered after a long stall of the autopilot
    assert timer.wait_s == RESEND_MAX_S
    assert 10 * RESEND_MAX_S <= 0.5  # PEER_SILENCE_S: a live bridge resends at least ten times within it
    for _ in range(100):
        timer.answered(0.0003)  # back to a fast link: back to the floor
    assert timer.wait_s == RESEND_S
