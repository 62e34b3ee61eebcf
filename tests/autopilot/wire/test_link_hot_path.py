"""The lockstep hot path under faults, over real loopback UDP: a spin that reads ahead, one frame a
poll, and sends straight to ``sendto`` once the peer is settled (autopilot/wire/link.py)."""

from __future__ import annotations

import socket

from autopilot.core.scenario import Scenario
from autopilot.gcs.station import GroundStation
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.vehicle.state import VehicleState
from autopilot.wire.frames import ActuatorCommand
from autopilot.wire.link import LOCKSTEP_SPIN_S, MAVLINK, Link, _settled_peer, wait_readable
from autopilot.wire.sim_link import (
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
    actuator_frame_messages,
    sensor_frame_messages,
)
from autopilot.wire.tlog import TlogWriter
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port

FRAME_MS = [0, 15, 31, 46, 62, 78, 93, 109]
"""frame_time_ms(k) = floor(1000 k / 64) for k = 0..7."""


def _heartbeat():
    return MAVLINK.MAVLink_heartbeat_message(1, 8, 0, 0, 0, 3)


def _frames(n: int) -> list[list]:
    world = SimWorld(get_point("a"), 1, "none", 0)
    out = []
    for _ in range(n):
        out.append(sensor_frame_messages(world.sensor_frame(), hud=False))
        world.advance(ActuatorCommand(0.0, 0.0))
    return out


def _answers(link: Link, n: int) -> list[int]:
    got: list[int] = []
    for _ in range(4 * n):
        if len(got) >= n or not link.wait(2.0):
            break
        got += [m.time_usec // 1000 for m in link.recv_all() if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    return got


def _bridge_and_autopilot() -> tuple[Link, Link]:
    port = free_udp_port()
    bridge = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID, peers={1})
    autopilot = Link(f"udpout:127.0.0.1:{port}", 1, 1)
    autopilot.send(_heartbeat())
    assert bridge.wait(2.0) and bridge.recv_all()
    return bridge, autopilot


def test_a_strangers_datagram_that_ends_a_spin_is_stray_and_the_answer_behind_it_is_still_taken():
    bridge, autopilot = _bridge_and_autopilot()
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    stranger.bind(("127.0.0.1", 0))
    try:
        (ap_address,) = bridge.conn.clients
        stranger.sendto(_heartbeat().pack(MAVLINK.MAVLink(None, srcSystem=200, srcComponent=1)),
                        bridge.conn.port.getsockname())
        assert wait_readable([bridge.fileno()], 2.0)  # the stranger's datagram is queued first
        autopilot.send_many(actuator_frame_messages(0, ActuatorCommand(0.1, 0.0), 0))
        assert bridge.wait(2.0, spin_s=LOCKSTEP_SPIN_S)
        assert bridge._pending[1] == stranger.getsockname()  # the spin ended on the stranger's
        got = []
        for _ in range(4):
            if len(got) >= 3 or not bridge.wait(2.0, spin_s=LOCKSTEP_SPIN_S):
                break
            got += [(m.get_srcSystem(), m.get_type()) for m in bridge.recv_all()]
        assert got == [(200, "HEARTBEAT"), (1, "HIL_ACTUATOR_CONTROLS"), (1, "SERVO_OUTPUT_RAW")]
        c = bridge.counters
        assert (c.rx_datagrams, c.rx_stray_datagrams, c.rx_bad) == (3, 1, 0)
        # not a peer (sysid 200 is not in ``peers``): its address is not learned, replies stay direct
        assert bridge.conn.clients == {ap_address}
        assert _settled_peer(bridge.conn) == ap_address
    finally:
        stranger.close()
        bridge.close()
        autopilot.close()


def test_a_second_peer_on_a_udpin_link_takes_sends_off_the_direct_path_to_both_peers():
    bridge, first = _bridge_and_autopilot()
    second = Link(f"udpout:127.0.0.1:{bridge.conn.port.getsockname()[1]}", 1, 1)  # a restarted autopilot
    try:
        second.send(_heartbeat())
        assert bridge.wait(2.0, spin_s=LOCKSTEP_SPIN_S) and bridge.recv_all()
        assert len(bridge.conn.clients) == 2 and _settled_peer(bridge.conn) is None
        bridge.send(_heartbeat())  # through mavutil's write: to every client, as before the direct path
        for peer in (first, second):
            assert peer.wait(2.0)
            assert [m.get_type() for m in peer.recv_all()] == ["HEARTBEAT"]
        assert (bridge.counters.tx_messages, bridge.counters.tx_errors) == (1, 0)
    finally:
        for link in (bridge, first, second):
            link.close()


def test_a_refused_direct_send_is_counted_dropped_and_the_link_sends_on_to_a_peer_that_returns():
    port = free_udp_port()
    peer = Link(f"udpin:127.0.0.1:{port}", 1, 1)
    link = Link(f"udpbcast:127.0.0.1:{port}", 2, 1)
    try:
        link.send(_heartbeat())  # broadcast: through mavutil
        assert peer.wait(2.0) and peer.recv_all()
        peer.send(_heartbeat())
        assert link.wait(2.0) and link.recv_all()  # learns the peer
        link.send(_heartbeat())  # mavutil connects the socket to that peer
        assert _settled_peer(link.conn) == link.conn.port.getpeername()
        assert peer.wait(2.0) and len(peer.recv_all()) == 1
        peer.close()
        link.send(_heartbeat())  # direct; the port is closed: ICMP port unreachable comes back
        assert wait_readable([link.fileno()], 2.0)  # the connected socket holds the refusal
        link.send(_heartbeat())  # sendto reports the refusal: dropped and counted, not raised
        assert link.counters.tx_errors == 1
        assert not link.wait(0.0, spin_s=LOCKSTEP_SPIN_S)  # the refusal was taken by that send
        assert link.read_once() is None and link.counters.rx_bad == 0
        peer = Link(f"udpin:127.0.0.1:{port}", 1, 1)  # the peer is back on its port
        link.send(_heartbeat())
        assert peer.wait(2.0) and [m.get_type() for m in peer.recv_all()] == ["HEARTBEAT"]
        assert (link.counters.tx_messages, link.counters.tx_errors) == (5, 1)
    finally:
        peer.close()
        link.close()


def test_a_burst_of_frames_beside_a_ground_station_is_answered_once_each_in_order():
    bridge, autopilot = _bridge_and_autopilot()
    gcs_port = free_udp_port()
    params, vehicle = ParamTable(), VehicleState()
    station = GroundStation(Link(f"udpin:127.0.0.1:{gcs_port}", 1, 1), params, vehicle)
    ground = Link(f"udpout:127.0.0.1:{gcs_port}", 255, 190)
    fc = FlightComputer(autopilot, PitchLoop(params), Scenario(), params, [station], vehicle)
    try:
        for msgs in _frames(8):
            bridge.send_many(msgs)
        for _ in range(5):
            ground.send(MAVLINK.MAVLink_param_request_read_message(1, 1, b"FS_TIMEOUT_MS", -1))
        taken = []
        for _ in range(40):
            if fc.decoder.stats.frames == 8:
                break
            before = fc.decoder.stats.frames
            fc.poll(0.05)
            taken.append(fc.decoder.stats.frames - before)
        assert fc.decoder.stats.frames == 8 and max(taken) == 1  # one frame a poll
        assert _answers(bridge, 8) == FRAME_MS  # each once, in order
        assert fc.decoder.stats.duplicates == 0
        values = []
        for _ in range(20):
            if len(values) >= 5 or not ground.wait(2.0):
                break
            values += [m.param_id for m in ground.recv_all() if m.get_type() == "PARAM_VALUE"]
        assert values == ["FS_TIMEOUT_MS"] * 5  # the station was served while the frames came
    finally:
        for link in (bridge, autopilot, station.link, ground):
            link.close()


def _tlog_packets(path) -> list[bytes]:
    data, packets, i = path.read_bytes(), [], 0
    while i < len(data):
        i += 8  # the record's timestamp
        length = 12 + data[i + 1] + (13 if data[i + 2] & MAVLINK.MAVLINK_IFLAG_SIGNED else 0)
        packets.append(data[i:i + length])
        i += length
    return packets


def test_several_and_broken_datagrams_cost_no_good_frame_and_the_tlog_holds_every_byte_sent(tmp_path):
    wire = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    wire.bind(("127.0.0.1", 0))
    autopilot = Link(f"udpout:127.0.0.1:{wire.getsockname()[1]}", 1, 1, TlogWriter(tmp_path / "ap.tlog"))
    params = ParamTable()
    fc = FlightComputer(autopilot, PitchLoop(params), Scenario(), params)
    try:
        fc.poll(0.0)  # the heartbeat: the test's socket learns the autopilot's address
        sent = [wire.recvfrom(65535)]
        address = sent[0][1]
        mav = MAVLINK.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)
        f0, f1, f2, f3 = (b"".join(m.pack(mav) for m in msgs) for msgs in _frames(4))
        for datagram in (f0 + f1, f2[:-5], b"\xfd\x09garbage", f2, f3):  # two frames; cut; junk; two good
            wire.sendto(datagram, address)
        for _ in range(20):
            if fc.decoder.stats.frames == 4:
                break
            fc.poll(0.05)
        c = autopilot.counters
        assert fc.decoder.stats.frames == 4
        assert (c.rx_datagrams, c.rx_partial, c.rx_stray_datagrams, c.rx_bad) == (5, 2, 1, 0)
        wire.setblocking(False)
        while True:
            try:
                sent.append(wire.recvfrom(65535))
            except BlockingIOError:
                break
        answered = [m.time_usec // 1000 for m in _parsed(b"".join(d for d, _ in sent))
                    if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
        assert answered == FRAME_MS[:4]
    finally:
        autopilot.close()
        wire.close()
    logged_out = [p for p in _tlog_packets(tmp_path / "ap.tlog") if p[5] == 1]  # sysid 1: the autopilot's
    assert b"".join(logged_out) == b"".join(d for d, _ in sent)  # every datagram sent, byte for byte
    assert len(logged_out) == c.tx_messages


def _parsed(data: bytes) -> list:
    mav = MAVLINK.MAVLink(None)
    return mav.parse_buffer(data) or []
