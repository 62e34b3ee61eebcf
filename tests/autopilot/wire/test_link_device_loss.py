"""A serial device that goes away (an unplugged USB adapter, a hung-up line) or a TCP peer that closes,
and comes back: the link closes it, says so once, sleeps instead of spinning on the failing read, and
opens it again."""

from __future__ import annotations

import contextlib
import socket
import time

from loop_harness import ReplugNullModem

from autopilot.vehicle.flight_computer import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID
from autopilot.wire.dialect import MAVLINK
from autopilot.wire.link import GCS_COMPONENT_ID, GCS_SYSTEM_ID, REOPEN_S, UDP_CLIENTS_MAX, Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID


def _heartbeat(link: Link):
    return link.mav.heartbeat_encode(MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_GENERIC, 0, 0, 0)


def _received(link: Link, timeout_s: float = 2.0) -> list:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        link.wait(0.02)
        got = link.recv_all()
        if got:
            return got
    return []


def _poll_for(link: Link, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        link.wait(0.01)
        link.recv_all()


def test_unplugged_serial_device_is_closed_said_once_and_reopened_when_it_returns(tmp_path):
    modem = ReplugNullModem(str(tmp_path / "ttyUSB0"))
    far = Link(f"{modem.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID, name="far")
    near = Link(f"{modem.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="sim")
    events: list[tuple[str, str]] = []
    near.on_device_event = lambda severity, text: events.append((severity, text))
    try:
        far.send(_heartbeat(far))
        assert [m.get_type() for m in _received(near)] == ["HEARTBEAT"]

        modem.unplug()
        cpu0 = time.process_time()
        _poll_for(near, 3 * REOPEN_S)
        cpu_s = time.process_time() - cpu0
        assert near.device_lost
        # One loss, not a failed read counted as bad data on every poll (the old link counted
        # 660,000 in 3 s and spun at 66 % CPU); the reopen attempts while the device is absent say nothing.
        assert near.counters.device_lost == 1 and near.counters.rx_bad == 0
        assert len(events) == 1 and events[0][0] == "critical"
        assert "serial device" in events[0][1] and "lost" in events[0][1] and "again every 0.5 s" in events[0][1]
        # 1.5 s of polling a lost device sleeps: a spinning loop would take about 1.5 s of CPU.
        assert cpu_s < 0.5
        near.send(_heartbeat(near))  # dropped and counted, not raised
        assert near.counters.tx_errors == 1

        modem.replug()
        _poll_for(near, 2 * REOPEN_S)
        assert not near.device_lost and near.counters.device_reopened == 1
        assert events[1] == ("info", f"sim link: serial device {modem.dev2} open again")
        far.send(_heartbeat(far))
        assert [m.get_type() for m in _received(near)] == ["HEARTBEAT"]
        near.send(_heartbeat(near))
        assert [m.get_type() for m in _received(far)] == ["HEARTBEAT"]
        assert len(events) == 2
    finally:
        near.close()
        far.close()
        modem.close()


def test_a_second_loss_after_traffic_resumed_is_said_again(tmp_path):
    """Each loss the user can act on is said: after bytes came through again, a new loss is new news."""
    modem = ReplugNullModem(str(tmp_path / "ttyACM0"))
    far = Link(f"{modem.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    near = Link(f"{modem.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="gcs0")
    events: list[str] = []
    near.on_device_event = lambda severity, text: events.append(text)
    try:
        for _ in range(2):
            modem.unplug()
            _poll_for(near, REOPEN_S)
            modem.replug()
            _poll_for(near, 2 * REOPEN_S)
            far.send(_heartbeat(far))
            assert _received(near)
        assert near.counters.device_lost == 2 and near.counters.device_reopened == 2
        assert [("lost" in t, "open again" in t) for t in events] == [(True, False), (False, True)] * 2
    finally:
        near.close()
        far.close()
        modem.close()


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listener(port: int = 0) -> socket.socket:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    return srv


def _accepted(srv: socket.socket, link: Link, seconds: float) -> socket.socket:
    """The link's connection to ``srv``, accepted while the link polls (its reconnect does not block)."""
    srv.setblocking(False)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        try:
            conn, _ = srv.accept()
            return conn
        except BlockingIOError:
            link.wait(0.01)
            link.recv_all()
    raise AssertionError("the link did not connect")


def test_a_tcp_peer_that_closes_is_said_once_and_connected_to_again_without_spinning(capsys):
    """ArduPilot SITL's TCP port 5760 stopped and started again: pymavlink's TCP reader printed "EOF on TCP
    socket" and returned at once on every read of the closed socket, for ever (115,000 lines and a spinning
    core a second); the link closes it, says so once and connects again every 0.5 s, never blocking a poll."""
    srv = _listener()
    port = srv.getsockname()[1]
    link = Link(f"tcp:127.0.0.1:{port}", GCS_SYSTEM_ID, GCS_COMPONENT_ID, name="gcs0")
    events: list[tuple[str, str]] = []
    link.on_device_event = lambda severity, text: events.append((severity, text))
    peer = MAVLINK.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
    heartbeat = MAVLINK.MAVLink_heartbeat_message(MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_GENERIC,
                                                  0, 0, 0, 3)
    try:
        conn = _accepted(srv, link, 2.0)
        conn.sendall(heartbeat.pack(peer))
        assert [m.get_type() for m in _received(link)] == ["HEARTBEAT"]
        conn.close()
        srv.close()  # nothing listens: every reconnect is refused
        cpu0 = time.process_time()
        _poll_for(link, 3 * REOPEN_S)
        cpu_s = time.process_time() - cpu0
        assert link.device_lost and link.counters.device_lost == 1 and link.counters.rx_bad == 0
        assert events == [("critical", f"gcs0 link: TCP connection to 127.0.0.1:{port} lost (closed by the peer); "
                                       "connecting again every 0.5 s")]
        assert cpu_s < 0.5
        link.send(_heartbeat(link))
        assert link.counters.tx_errors == 1

        srv = _listener(port)
        conn = _accepted(srv, link, 3.0)
        _poll_for(link, 2 * REOPEN_S)
        assert not link.device_lost and events[1] == ("info", f"gcs0 link: TCP connection to 127.0.0.1:{port} "
                                                              "connected again")
        conn.sendall(heartbeat.pack(peer))
        assert [m.get_type() for m in _received(link)] == ["HEARTBEAT"]
        link.send(_heartbeat(link))
        conn.settimeout(2.0)
        assert conn.recv(4096)[:1] == b"\xfd"  # a MAVLink 2 frame
        conn.close()
        assert "EOF on TCP" not in capsys.readouterr().out
    finally:
        link.close()
        srv.close()


_GCS = MAVLINK.MAVLink(None, srcSystem=GCS_SYSTEM_ID, srcComponent=GCS_COMPONENT_ID)


def _gcs_heartbeat() -> bytes:
    """A ground station's HEARTBEAT, packed as it goes on the wire."""
    return MAVLINK.MAVLink_heartbeat_message(MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_AUTOPILOT_INVALID,
                                             0, 0, 0, 3).pack(_GCS)


def _tcpin_server() -> tuple[int, Link, list[str]]:
    """A ``tcpin:`` link on a free loopback port, and the list its device events go to."""
    port = free_tcp_port()
    link = Link(f"tcpin:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="gcs0")
    events: list[str] = []
    link.on_device_event = lambda severity, text: events.append(text)
    return port, link, events


def test_a_tcpin_server_lets_a_client_that_closed_go_and_serves_the_next():
    """`--gcs tcpin:...` (a vehicle's TCP port, as SITL's 5760): pymavlink's server kept reading the first
    client's closed socket, so no second ground station could ever connect."""
    port, link, events = _tcpin_server()
    try:
        for _ in range(2):
            client = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            client.sendall(_gcs_heartbeat())
            assert [m.get_type() for m in _received(link)] == ["HEARTBEAT"]
            link.send(_heartbeat(link))
            assert client.recv(4096)[:1] == b"\xfd"
            client.close()
            _poll_for(link, 0.2)
        assert [t.startswith("gcs0 link: TCP client 127.0.0.1:") and t.endswith(" connected") for t in events] \
            == [True, False] * 2
        assert events[1] == events[3] == "gcs0 link: TCP client gone; listening for the next"
        assert link.counters.rx_bad == 0
    finally:
        link.close()


def _address(link: Link) -> tuple[str, int]:
    return "127.0.0.1", link.conn.port.getsockname()[1]


def test_a_udp_server_sends_to_at_most_its_client_table_and_a_new_sender_takes_the_oldest_place():
    """Every sender of one valid message became a client sent every message for ever: 1000 of them
    failed the flight safe. The table holds UDP_CLIENTS_MAX; a new sender takes the place of the client
    heard longest ago, so a station whose NAT gives it a new port each time, or one that comes to a
    table others filled, is answered (a sender refused a place was still obeyed, and blind)."""
    server = Link("udpin:127.0.0.1:0", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    port = server.conn.port.getsockname()[1]
    senders = [Link(f"udpout:127.0.0.1:{port}", 100 + i, 1) for i in range(UDP_CLIENTS_MAX + 4)]
    try:
        for s in senders:
            s.send(_heartbeat(s))
            assert _received(server)
        assert server.conn.clients == {_address(s) for s in senders[4:]}
        assert server.counters.rx_clients_replaced == 4 and server.counters.rx_clients_refused == 0
        server.send(_heartbeat(server))
        assert [bool(_received(s, 0.3)) for s in senders] == [False] * 4 + [True] * UDP_CLIENTS_MAX
    finally:
        for link in (server, *senders):
            link.close()


def test_on_a_signed_link_a_signed_station_is_never_displaced_by_an_unsigned_sender():
    key = bytes(range(32))
    server = Link("udpin:127.0.0.1:0", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    server.setup_signing(key, allow_unsigned=lambda mav, msgid: True)
    port = server.conn.port.getsockname()[1]
    unsigned = Link(f"udpout:127.0.0.1:{port}", 100, 1)
    signed = [Link(f"udpout:127.0.0.1:{port}", GCS_SYSTEM_ID, GCS_COMPONENT_ID) for _ in range(UDP_CLIENTS_MAX + 1)]
    for s in signed:
        s.setup_signing(key)
    try:
        unsigned.send(_heartbeat(unsigned))
        assert _received(server)
        for s in signed[:UDP_CLIENTS_MAX]:
            s.send(_heartbeat(s))
            assert _received(server)
        # the unsigned client, though heard first, made way for the eighth signed station
        assert server.conn.clients == {_address(s) for s in signed[:UDP_CLIENTS_MAX]}
        unsigned.send(_heartbeat(unsigned))
        assert _received(server)
        assert server.counters.rx_clients_refused == 1 and _address(unsigned) not in server.conn.clients
        signed[-1].send(_heartbeat(signed[-1]))  # a signed newcomer: the signed station heard longest ago goes
        assert _received(server)
        assert server.conn.clients == {_address(s) for s in signed[1:]}
    finally:
        for link in (server, unsigned, *signed):
            link.close()


def test_a_message_with_a_field_its_type_cannot_hold_is_dropped_and_counted_the_rest_sent():
    """A gain of 1e41 in NAMED_VALUE_FLOAT (float32) raised OverflowError out of the send, and the
    flight computer died mid-flight: the message is dropped and counted, the others go."""
    rx = Link("udpin:127.0.0.1:0", GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    tx = Link(f"udpout:127.0.0.1:{rx.conn.port.getsockname()[1]}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    try:
        tx.send_many([MAVLINK.MAVLink_named_value_float_message(0, b"K1", 1e41), _heartbeat(tx),
                      MAVLINK.MAVLink_servo_output_raw_message(0, 0, 70000, *([1500] * 7))])
        assert tx.counters.tx_unpackable == 2 and tx.counters.tx_messages == 1
        assert [m.get_type() for m in _received(rx)] == ["HEARTBEAT"]
    finally:
        rx.close()
        tx.close()


def test_a_ground_station_link_that_fails_again_unannounced_never_leaves_a_closed_descriptor_polled():
    """A TCP ground station that connects, stays silent for 1.2 s and closes, again and again: from the
    second loss on nothing is said (no byte came between), and the flight computer kept select()ing the
    closed descriptor: EBADF, and `pitchloop autopilot` exited. Every change of a link's descriptor now
    renews the poll set, which after each poll holds only descriptors the links have."""
    import threading

    from autopilot.core.scenario import Scenario
    from autopilot.gcs.station import GroundStation
    from autopilot.loop.pitch_loop import PitchLoop
    from autopilot.params import ParamTable
    from autopilot.vehicle.flight_computer import FlightComputer
    from autopilot.vehicle.state import VehicleState

    srv = _listener()
    srv.settimeout(0.2)
    port = srv.getsockname()[1]
    done = threading.Event()

    def silent_station() -> None:
        while not done.is_set():
            try:
                conn, _ = srv.accept()
            except OSError:
                continue
            done.wait(1.2)
            conn.close()

    params, vehicle = ParamTable(), VehicleState()
    sim = Link("udpin:127.0.0.1:0", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="sim")
    gcs = Link(f"tcp:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="gcs0")
    texts: list[str] = []
    fc = FlightComputer(sim, PitchLoop(params), Scenario(), params, [GroundStation(gcs, params, vehicle)],
                        vehicle, log=texts.append)
    thread = threading.Thread(target=silent_station, daemon=True)
    thread.start()
    try:
        end = time.monotonic() + 5.0
        while time.monotonic() < end and gcs.counters.device_lost < 3:
            fc.poll(0.005)
            assert set(fc._fds or ()) <= {sim.fileno(), gcs.fileno()}
        assert gcs.counters.device_lost >= 3 and gcs.counters.device_reopened >= 2
        assert sum("lost" in t for t in texts) == 1  # said once: no byte came between the losses
    finally:
        done.set()
        thread.join()
        srv.close()
        sim.close()
        gcs.close()


def test_serial_device_names_with_colons_are_whole_names_unless_a_baud_follows():
    from autopilot.wire.link import serial_device

    by_path = "/dev/serial/by-path/pci-0000:00:14.0-usb-0:1.0-port0"
    assert serial_device(by_path) is None  # the device itself, at the default baud
    assert serial_device(f"{by_path},921600") == (by_path, 921600)
    assert serial_device("/dev/ttyUSB0:57600") == ("/dev/ttyUSB0", 57600)
    assert serial_device("udpin:0.0.0.0:14550") is None


def test_a_second_tcpin_client_is_closed_at_once_not_served_when_the_first_leaves():
    """While one client is served, a second one's connection sat in the kernel's backlog and its requests
    were acted on whenever the first left (4 s later in the review; it could be hours): it is closed at
    once, said once, and the first client is served on."""
    port, link, events = _tcpin_server()
    first = socket.create_connection(("127.0.0.1", port), timeout=2.0)
    try:
        first.sendall(_gcs_heartbeat())
        assert [m.get_type() for m in _received(link)] == ["HEARTBEAT"]
        for _ in range(2):
            late = socket.create_connection(("127.0.0.1", port), timeout=2.0)
            late.sendall(_gcs_heartbeat())  # a request that must never be acted on
            _poll_for(link, 0.2)
            # closed by the vehicle: an end of stream, or a reset (its request was never read)
            with contextlib.suppress(ConnectionResetError):
                assert late.recv(4096) == b""
            late.close()
        assert link.counters.rx_clients_refused == 2 and link.counters.rx_messages == 1
        assert sum("refused: one client at a time" in t for t in events) == 1
        first.sendall(_gcs_heartbeat())
        assert [m.get_type() for m in _received(link)] == ["HEARTBEAT"]
        first.close()
        _poll_for(link, 0.3)
        assert link.counters.rx_messages == 2  # nothing of the refused clients came after the first left
    finally:
        first.close()
        link.close()
