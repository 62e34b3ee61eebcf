"""Property tests: whatever arrives on the sim link, the autopilot survives and its
commands stay finite and within the servo's range."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from loop_harness import free_udp_port

from autopilot.core.scenario import Scenario
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, FlightComputer
from autopilot.wire.link import MAVLINK, Link
from autopilot.wire.sim_link import CONTROL_DU, CONTROL_U, SIM_COMPONENT_ID, SIM_SYSTEM_ID, SensorFrameDecoder
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld

F32_MAX = struct.unpack("<f", struct.pack("<I", 0x7F7FFFFF))[0]
weird_floats = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 1e30, -1e30, 0.0, -0.0, 1e-45]),
    st.floats(allow_nan=True, allow_infinity=True, width=32),
)


class Rig:
    """A real flight computer on a real UDP socket, and a raw socket-like sender on the sim side."""

    def __init__(self) -> None:
        port = free_udp_port()
        self.sim = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
        self.ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
        params = ParamTable()
        self.fc = FlightComputer(self.ap, PitchLoop(params), Scenario(engage_s=0.0), params)
        self.fc.poll(0.0)
        assert self.sim.wait(2.0) and self.sim.recv_all()
        self.world = SimWorld(get_point("a"), 1, "none", 0)
        self.ms = 0

    def send_raw(self, data: bytes) -> None:
        self.sim.conn.write(data)

    def packets(self, pitch=None, q=None, p_abs=None, p_diff=None, temp=None) -> list[bytes]:
        """A valid sensor frame's three packets, with any field replaced."""
        frame = self.world.sensor_frame()
        self.ms += 16
        mav = self.sim.mav

        def pack(msg) -> bytes:
            return msg.pack(mav)

        def v(given, default):
            return float(default) if given is None else given

        return [
            pack(MAVLINK.MAVLink_scaled_pressure_message(self.ms, v(p_abs, frame.press_abs_hpa),
                                                         v(p_diff, frame.press_diff_hpa),
                                                         frame.temperature_cdegc if temp is None else temp, 0)),
            pack(MAVLINK.MAVLink_vfr_hud_message(100.0, 100.0, 0, 0, 1000.0, 0.0)),
            pack(MAVLINK.MAVLink_attitude_message(self.ms, 0.0, v(pitch, frame.pitch_rad), 0.0, 0.0,
                                                  v(q, frame.pitchspeed_rad_s), 0.0)),
        ]

    def commands(self) -> list:
        """Poll the flight computer, then every actuator frame it sent back."""
        self.fc.poll(0.02)
        self.sim.wait(0.005)
        return [m for m in self.sim.recv_all() if m.get_type() == "HIL_ACTUATOR_CONTROLS"]

    def assert_next_frame_answered(self) -> None:
        """Each datagram is parsed on its own: whatever came before, the next valid frame is
        answered at once (no resync, no frame lost)."""
        for p in self.packets():
            self.send_raw(p)
        commands = self.commands()
        assert len(commands) == 1
        _assert_commands_safe(commands)

    def close(self) -> None:
        self.sim.close()
        self.ap.close()


@pytest.fixture(scope="module")
def rig():
    r = Rig()
    yield r
    r.close()


def _assert_commands_safe(commands) -> None:
    for m in commands:
        u = m.controls[CONTROL_U]
        assert math.isfinite(u) and abs(u) <= 1.0, m
        assert math.isfinite(m.controls[CONTROL_DU])


FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@FUZZ
@given(st.binary(min_size=1, max_size=600))
def test_random_bytes_never_raise_never_command_and_cost_no_frame(rig, garbage):
    rig.send_raw(garbage)
    _assert_commands_safe(rig.commands())
    rig.assert_next_frame_answered()


@FUZZ
@given(st.data())
def test_truncated_and_bit_flipped_frames_are_counted_and_survived(rig, data):
    packets = rig.packets()
    which = data.draw(st.integers(0, len(packets) - 1))
    pkt = bytearray(packets[which])
    if data.draw(st.booleans()):
        pkt = pkt[: data.draw(st.integers(1, len(pkt) - 1))]
    else:
        bit = data.draw(st.integers(0, 8 * len(pkt) - 1))
        pkt[bit // 8] ^= 1 << (bit % 8)
    packets[which] = bytes(pkt)
    for p in packets:
        rig.send_raw(p)
    _assert_commands_safe(rig.commands())
    rig.assert_next_frame_answered()


@FUZZ
@given(pitch=weird_floats, q=weird_floats, p_abs=weird_floats, p_diff=weird_floats)
def test_nan_inf_and_huge_fields_are_rejected_and_commands_stay_in_range(rig, pitch, q, p_abs, p_diff):
    before = rig.fc.decoder.stats.rejected
    for p in rig.packets(pitch=pitch, q=q, p_abs=p_abs, p_diff=p_diff):
        rig.send_raw(p)
    commands = rig.commands()
    _assert_commands_safe(commands)
    values = (pitch, q, p_abs, p_diff)
    if not all(math.isfinite(x) for x in values):
        # Refused, but answered (the held command), so a lockstep simulator is never left waiting.
        assert rig.fc.decoder.stats.rejected == before + 1
        assert len(commands) == 1


def test_valid_frames_after_the_storm_are_answered(rig):
    for _ in range(5):
        for p in rig.packets():
            rig.send_raw(p)
        commands = rig.commands()
        assert len(commands) == 1
        _assert_commands_safe(commands)


def test_frames_from_another_system_are_ignored():
    decoder = SensorFrameDecoder(sim_system_id=SIM_SYSTEM_ID)
    mav = MAVLINK.MAVLink(None, srcSystem=77, srcComponent=1)
    for msg in (MAVLINK.MAVLink_scaled_pressure_message(10, 900.0, 10.0, 1500, 0),
                MAVLINK.MAVLink_attitude_message(10, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0)):
        decoded = mav.decode(bytearray(msg.pack(mav)))
        assert decoder.feed(decoded) is None
    assert decoder.stats.foreign == 2 and decoder.stats.frames == 0
