"""The sim link carries display data at display rates, and a lockstep peer may poll before sleeping."""

from __future__ import annotations

import math
import socket
import time

import pytest

from autopilot.core.scenario import Scenario
from autopilot.core.timing import frame_time_ms
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.wire.frames import ActuatorCommand
from autopilot.wire.link import LOCKSTEP_SPIN_S, MAVLINK, Link, wait_readable
from autopilot.wire.sim_link import (
    SIM_HUD_RATE_HZ,
    SIM_SERVO_RAW_RATE_HZ,
    SIM_SYSTEM_ID,
    SensorFrameDecoder,
    SensorTimeRate,
    actuator_frame_messages,
    sensor_frame_messages,
)
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port


def _due_frames(rate_hz: float, seconds: float = 1.0) -> list[int]:
    gate = SensorTimeRate(rate_hz)
    return [k for k in range(round(64 * seconds)) if gate.due(frame_time_ms(k))]


def test_sensor_time_rate_says_yes_on_the_first_frame_of_each_period():
    # 4 Hz: periods start at 0, 250, 500, 750 ms = frames 0, 16, 32, 48 (k * 1000 / 64 exactly).
    assert _due_frames(SIM_HUD_RATE_HZ) == [0, 16, 32, 48]
    # 10 Hz: the first frame at or after 100 j ms: frame 7 is 109 ms, 13 is 203 ms, 20 is 312 ms ...
    assert _due_frames(SIM_SERVO_RAW_RATE_HZ) == [0, 7, 13, 20, 26, 32, 39, 45, 52, 58]
    assert len(_due_frames(SIM_SERVO_RAW_RATE_HZ, 10.0)) == 100


def test_sensor_time_rate_says_no_to_a_resent_frame_and_rejects_bad_rates():
    gate = SensorTimeRate(4.0)
    assert gate.due(250) and not gate.due(250) and not gate.due(265) and gate.due(500)
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="rate_hz"):
            SensorTimeRate(bad)


class _Pair:
    """A bridge-side and an autopilot-side Link on loopback."""

    def __init__(self) -> None:
        port = free_udp_port()
        self.bridge = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, 1)
        self.autopilot = Link(f"udpout:127.0.0.1:{port}", 1, 1)
        self.autopilot.send(MAVLINK.MAVLink_heartbeat_message(1, 8, 0, 0, 0, 3))
        assert self.bridge.wait(2.0) and self.bridge.recv_all()

    def close(self) -> None:
        self.bridge.close()
        self.autopilot.close()


@pytest.fixture
def pair():
    p = _Pair()
    yield p
    p.close()


def test_a_frame_without_vfr_hud_keeps_the_last_hud_values(pair):
    world = SimWorld(get_point("a"), 1, "none", 0)
    decoder = SensorFrameDecoder()
    frames = []
    for k in range(3):
        pair.bridge.send_many(sensor_frame_messages(world.sensor_frame(), hud=k == 0))
        assert pair.autopilot.wait(2.0)
        kinds = []
        for msg in pair.autopilot.recv_all():
            kinds.append(msg.get_type())
            if (f := decoder.feed(msg)) is not None:
                frames.append(f)
        assert kinds == (["SCALED_PRESSURE", "VFR_HUD", "ATTITUDE"] if k == 0 else ["SCALED_PRESSURE", "ATTITUDE"])
        world.advance(ActuatorCommand(0.0, 0.0))
    assert len(frames) == 3
    hud = frames[0].airspeed_m_s, frames[0].alt_m
    assert all(math.isfinite(v) for v in hud)
    assert all((f.airspeed_m_s, f.alt_m) == hud for f in frames[1:])


def test_a_frame_before_any_vfr_hud_has_nan_display_fields(pair):
    pair.bridge.send_many(sensor_frame_messages(SimWorld(get_point("a"), 1, "none", 0).sensor_frame(), hud=False))
    assert pair.autopilot.wait(2.0)
    decoder = SensorFrameDecoder()
    frames = [f for m in pair.autopilot.recv_all() if (f := decoder.feed(m)) is not None]
    assert len(frames) == 1 and math.isnan(frames[0].airspeed_m_s) and math.isnan(frames[0].climb_m_s)
    assert math.isfinite(frames[0].pitch_rad)


def test_actuator_frame_carries_servo_output_raw_only_when_asked(pair):
    command = ActuatorCommand(0.1, 0.0)
    pair.autopilot.send_many(actuator_frame_messages(15, command, 0, servo_raw=False))
    pair.autopilot.send_many(actuator_frame_messages(31, command, 0, servo_raw=True))
    got = []
    while len(got) < 3 and pair.bridge.wait(2.0):
        got += [m.get_type() for m in pair.bridge.recv_all()]
    assert got == ["HIL_ACTUATOR_CONTROLS", "HIL_ACTUATOR_CONTROLS", "SERVO_OUTPUT_RAW"]


def test_recv_reads_yields_each_datagram_before_reading_the_next(pair):
    world = SimWorld(get_point("a"), 1, "none", 0)
    for _ in range(2):
        pair.bridge.send_many(sensor_frame_messages(world.sensor_frame(), hud=False))
    assert pair.autopilot.wait(2.0)
    reads = pair.autopilot.recv_reads()
    first = next(reads)
    assert [m.get_type() for m in first] == ["SCALED_PRESSURE", "ATTITUDE"]
    rest = [m.get_type() for msgs in reads for m in msgs]
    assert rest in ([], ["SCALED_PRESSURE", "ATTITUDE"])  # the second datagram, if it has arrived
    assert pair.autopilot.counters.rx_messages == 2 + len(rest)


def test_wait_readable_with_spin_sees_waiting_data_and_times_out_without():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        assert not wait_readable([rx.fileno()], 0.01, spin_s=0.005)
        assert not wait_readable([rx.fileno()], 0.0, spin_s=0.005)  # the spin never outlasts the timeout
        tx.sendto(b"x", rx.getsockname())
        assert wait_readable([rx.fileno()], 2.0, spin_s=0.0005)
        assert wait_readable([rx.fileno()], 2.0)
    finally:
        rx.close()
        tx.close()


def test_autopilot_polls_only_while_frames_come_right_after_its_answers(pair):
    params = ParamTable()
    fc = FlightComputer(pair.autopilot, PitchLoop(params), Scenario(), params)
    frame = SimWorld(get_point("a"), 1, "none", 0).sensor_frame()
    fc.on_frame(frame, time.monotonic())
    assert fc._spin_s == 0.0  # nothing answered yet
    fc.on_frame(frame, fc._answered_wall + 0.0001)  # an unpaced lockstep bridge: back within 0.1 ms
    assert fc._spin_s == LOCKSTEP_SPIN_S
    fc.on_frame(frame, fc._answered_wall + 0.0156)  # real time or paced: a frame period later
    assert fc._spin_s == 0.0


def test_a_spinning_wait_keeps_the_datagram_it_read_for_the_next_read_once(pair):
    world = SimWorld(get_point("a"), 1, "none", 0)
    assert not pair.autopilot.wait(0.002, spin_s=0.001)  # nothing sent: the spin and the wait time out
    for _ in range(2):
        pair.bridge.send_many(sensor_frame_messages(world.sensor_frame(), hud=False))
        world.advance(ActuatorCommand(0.0, 0.0))
    assert pair.autopilot.wait(2.0, spin_s=LOCKSTEP_SPIN_S)
    assert pair.autopilot.wait(0.0, spin_s=LOCKSTEP_SPIN_S)  # a kept datagram is still readable, not read twice
    got = []
    while len(got) < 4 and pair.autopilot.wait(2.0, spin_s=LOCKSTEP_SPIN_S):
        got += [(m.get_type(), getattr(m, "time_boot_ms", None)) for m in pair.autopilot.recv_all()]
    assert got == [("SCALED_PRESSURE", 0), ("ATTITUDE", 0), ("SCALED_PRESSURE", 15), ("ATTITUDE", 15)]
    c = pair.autopilot.counters
    assert (c.rx_datagrams, c.rx_messages, c.rx_bad) == (2, 4, 0)
    assert pair.autopilot.read_once() is None


def test_a_poll_answers_one_frame_and_leaves_the_next_datagram_to_the_next_poll(pair):
    world = SimWorld(get_point("a"), 1, "none", 0)
    params = ParamTable()
    fc = FlightComputer(pair.autopilot, PitchLoop(params), Scenario(), params)
    for _ in range(3):
        pair.bridge.send_many(sensor_frame_messages(world.sensor_frame(), hud=False))
        world.advance(ActuatorCommand(0.0, 0.0))
    answered = []
    deadline = time.monotonic() + 5.0
    while len(answered) < 3 and time.monotonic() < deadline:
        before = fc.decoder.stats.frames
        fc.poll(0.05)
        assert fc.decoder.stats.frames - before <= 1
        if fc.decoder.stats.frames != before:
            answered.append(fc.decoder.stats.frames)
    assert answered == [1, 2, 3]
    answers = []
    while len(answers) < 3 and pair.bridge.wait(2.0):
        answers += [m.time_usec // 1000 for m in pair.bridge.recv_all() if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    assert answers == [0, 15, 31]
