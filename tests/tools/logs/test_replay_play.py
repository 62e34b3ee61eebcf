"""``replay play`` on the demo's real recording: the vehicle's messages, in order, at the recorded pace."""

from __future__ import annotations

import select
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
from loop_harness import free_udp_port

from autopilot.wire.link import MAVLINK, Link
from tools import cli
from tools.logs.reader import iter_records
from tools.replay_play import play


def _recorded(path, sysid: int = 1) -> list[tuple[float, bytes]]:
    return [(t, bytes(m.get_msgbuf())) for t, m in iter_records(path, sysids=(sysid,))]


class Listener:
    """A ground station's socket: every packet received, with its arrival time.

    The thread only takes datagrams off the socket (microseconds each) and they are parsed
    after the play, and the socket's buffer is 4 MiB (Linux's usual rmem_max) instead of the
    default 208 KiB: a recording's packets of one timestamp go out back to back, and a thread
    that shares the GIL with the sender fell behind those bursts on a slow machine until the
    kernel dropped packets (``RcvbufErrors``), a failure of the harness, not of ``play``.
    """

    def __init__(self) -> None:
        self.port = free_udp_port()
        self.link = Link(f"udpin:127.0.0.1:{self.port}", 255, 190)
        self.link.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self._datagrams: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        sock = self.link.conn.port
        while not self._stop.is_set():
            if select.select([sock], [], [], 0.02)[0]:
                try:
                    while True:
                        self._datagrams.append((time.monotonic(), sock.recvfrom(65536)[0]))
                except BlockingIOError:
                    pass

    @property
    def got(self) -> list[tuple[float, bytes, int]]:
        parser = MAVLINK.MAVLink(None)
        return [(t, bytes(m.get_msgbuf()), m.get_srcSystem())
                for t, data in self._datagrams for m in parser.parse_buffer(data) or []]

    def close(self) -> None:
        time.sleep(0.1)
        self._stop.set()
        self._thread.join()
        self.link.close()


@pytest.mark.system
@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_play_delivers_the_vehicles_messages_in_order_at_the_recorded_pace(demo_recording, speed):
    """Every vehicle packet arrives, in order, and none is sent ahead of the recorded pace.

    Only a lower bound on the timing is checked: ``play`` sleeps until each packet's due time
    (start + recorded offset / speed) and a sleep never ends early, so no packet can be
    written before it is due, however loaded the machine. An upper bound (played span within
    some percent of the recorded one) is a wall-clock limit that load breaks (it did: 0.42 s
    against 0.35 s +/- 20 %), so there is none. The due times are taken from the clock
    ``play`` itself reads (its first reading is its start) and compared with the same clock
    read at each write; the 1 us slack covers only float rounding of the monotonic-clock sums
    (a few ulp of a reading of ~1e5 s, about 1e-10 s), not any timing tolerance.
    """
    path = demo_recording / "autopilot-sim.tlog"
    recorded = _recorded(path)
    readings: list[float] = []

    def clock() -> float:
        readings.append(time.monotonic())
        return readings[-1]

    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    written: list[float] = []
    write = sender.conn.write

    def timed_write(buf) -> None:
        written.append(time.monotonic())
        write(buf)

    sender.conn.write = timed_write
    try:
        stats = play(str(path), sender, sysid=1, speed=speed, clock=clock)
    finally:
        sender.close()
        listener.close()
    assert stats.sent == len(recorded) == len(written)
    assert [pkt for _, pkt, _ in listener.got] == [pkt for _, pkt in recorded]
    assert {src for _, _, src in listener.got} == {1}
    start, t0 = readings[0], recorded[0][0]
    early = [k for k, ((t, _), w) in enumerate(zip(recorded, written, strict=True))
             if w < start + (t - t0) / speed - 1e-6]
    assert not early, early
    recorded_span = recorded[-1][0] - t0
    assert listener.got[-1][0] >= start + recorded_span / speed - 1e-6  # received after it was sent
    assert recorded_span > 1.0  # the demo's log (about 3.5 s) spans enough for the pace to show


def test_seek_until_and_pause_choose_the_window(demo_recording):
    path = demo_recording / "autopilot-sim.tlog"
    recorded = _recorded(path)
    t0 = recorded[0][0]
    span = recorded[-1][0] - t0
    seek, until = 0.25 * span, 0.75 * span
    want = [pkt for t, pkt in recorded if seek <= t - t0 <= until]
    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    try:
        start = time.monotonic()
        stats = play(str(path), sender, sysid=1, speed=4.0, seek_s=seek, until_s=until,
                     pause_at_s=0.5 * span, pause_for_s=0.3)
        wall = time.monotonic() - start
    finally:
        sender.close()
        listener.close()
    assert [pkt for _, pkt, _ in listener.got] == want
    assert stats.sent == len(want)
    # The pause holds on top of the paced window: the packets' own span at 4 x (a lockstep log's
    # records come in bursts, so the window's packets may span less than the window).
    times = [t - t0 for t, _ in recorded if seek <= t - t0 <= until]
    paused = 0.3 if any(t > 0.5 * span for t in times) else 0.0
    assert wall >= paused + (times[-1] - times[0]) / 4.0 * 0.8


def test_play_command_on_an_empty_file_says_so(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    rc = cli.main(["replay", "play", str(empty), "--out", f"udpout:127.0.0.1:{free_udp_port()}"])
    assert rc == 2
    assert "empty" in capsys.readouterr().err


class FakeTime:
    """``play``'s clock and sleep: time passes only when it sleeps, so the total wait is exact."""

    def __init__(self) -> None:
        self.now = 1000.0
        self.slept = 0.0

    def clock(self) -> float:
        return self.now

    def sleep(self, s: float) -> None:
        self.now += s
        self.slept += s


def test_one_timestamp_moved_by_a_million_seconds_costs_no_wait(demo_recording, tmp_path):
    from test_tlog_reader import shift_times

    src = demo_recording / "autopilot-sim.tlog"
    moved = tmp_path / "moved.tlog"
    shift_times(src, moved, 1000, 1000, 1e6)
    recorded = _recorded(src)
    span = recorded[-1][0] - recorded[0][0]
    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    fake = FakeTime()
    try:
        stats = play(str(moved), sender, sysid=1, sleep=fake.sleep, clock=fake.clock)
    finally:
        sender.close()
        listener.close()
    assert stats.sent == len(recorded)
    assert fake.slept <= span + 1e-6  # never longer than the log's real span


def test_a_gap_beyond_the_bound_is_played_at_once_and_reported(demo_recording, tmp_path, capsys):
    from test_tlog_reader import shift_times

    src = demo_recording / "autopilot-sim.tlog"
    stepped = tmp_path / "stepped.tlog"
    shift_times(src, stepped, 2000, None, 3600.0)  # the host clock steps an hour mid-flight
    recorded = _recorded(src)
    span = recorded[-1][0] - recorded[0][0]
    fake = FakeTime()
    sender = Link(f"udpout:127.0.0.1:{free_udp_port()}", 255, 190)
    try:
        stats = play(str(stepped), sender, sysid=1, sleep=fake.sleep, clock=fake.clock)
    finally:
        sender.close()
    assert stats.sent == len(recorded) and stats.gaps_skipped == 1 and stats.skipped_s >= 3600.0
    assert fake.slept <= span + 1e-6
    fake = FakeTime()
    sender = Link(f"udpout:127.0.0.1:{free_udp_port()}", 255, 190)
    try:  # a bound above the step: the hour is waited (and would be at 1 x; here at 3600 x)
        stats = play(str(stepped), sender, sysid=1, speed=3600.0, max_gap_s=4000.0, sleep=fake.sleep,
                     clock=fake.clock)
    finally:
        sender.close()
    assert stats.gaps_skipped == 0 and fake.slept >= 1.0
    rc = cli.main(["replay", "play", str(stepped), "--out", f"udpout:127.0.0.1:{free_udp_port()}",
                   "--speed", "50"])
    assert rc == 0 and "1 gaps longer than the bound" in capsys.readouterr().err


def test_a_udpin_server_waits_for_its_client_and_sends_it_every_message(demo_recording):
    """``--out udpin:``: the server learns where to send from what a client sends. The client (a
    ground station's socket) speaks only after the playback has started, and still gets every one of
    the vehicle's packets, in order. Before the fix ``play`` never read its link, so it sent nothing
    at all while counting every message as sent."""
    path = demo_recording / "autopilot-gcs0.tlog"
    recorded = [pkt for _, pkt in _recorded(path)]
    port = free_udp_port()
    server = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    result: list = []
    player = threading.Thread(target=lambda: result.append(play(str(path), server, sysid=1, speed=20.0)),
                              daemon=True)
    player.start()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    client.bind(("127.0.0.1", 0))
    heartbeat = MAVLINK.MAVLink(None, srcSystem=255, srcComponent=190).heartbeat_encode(
        MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    datagrams: list[bytes] = []
    try:
        while player.is_alive() or select.select([client], [], [], 0.2)[0]:
            client.sendto(heartbeat.pack(MAVLINK.MAVLink(None, 255, 190)), ("127.0.0.1", port))
            while select.select([client], [], [], 0.05)[0]:
                datagrams.append(client.recv(65536))
    finally:
        player.join()
        server.close()
        client.close()
    parser = MAVLINK.MAVLink(None)
    got = [bytes(m.get_msgbuf()) for data in datagrams for m in parser.parse_buffer(data) or []]
    assert len(recorded) > 100  # not vacuous: the demo's ground-station log holds about 500 packets
    assert result[0].sent == len(recorded)
    assert got == recorded


@pytest.mark.parametrize("sig, rc", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_tiny_speed_waits_without_overflowing_and_ctrl_c_or_a_kill_stops_it(demo_recording, sig, rc):
    """``--speed 1e-300`` is a finite speed > 0, so it is accepted: the second packet is due some
    1e297 s after the first. That wait used to go to ``time.sleep`` whole, which raised
    OverflowError (a traceback, exit code 1); now it is slept in slices like any wait, and Ctrl-C
    or SIGTERM ends it (exit code 128 + the signal, one line, no traceback), also when the process
    started with SIGINT ignored, as a background job's does (CI ran it so, and it never stopped).
    The signal is sent once the first packet has arrived, so the playback is in that wait."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "replay", "play",
                             str(demo_recording / "autopilot-gcs0.tlog"), "--out", f"udpout:127.0.0.1:{port}",
                             "--speed", "1e-300"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        assert select.select([listener], [], [], 120.0)[0], "no packet from the playback"
        first = listener.recv(65536)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        listener.close()
    assert first[0] == MAVLINK.PROTOCOL_MARKER_V2
    assert "Traceback" not in err and "OverflowError" not in err
    assert proc.returncode == rc and "interrupted" in err


def test_a_seek_past_the_end_of_the_log_says_so(demo_recording, capsys):
    """It exited 1 with only "sent 0 messages": the error says where the log ends."""
    from tools.cli import main

    path = demo_recording / "autopilot-sim.tlog"
    listener = Listener()
    try:
        assert main(["replay", "play", str(path), "--out", f"udpout:127.0.0.1:{listener.port}",
                     "--seek", "1000"]) == 1
    finally:
        listener.close()
    err = capsys.readouterr().err
    assert "error: --seek 1000 s is past the end of the vehicle's records (" in err
    span = float(err.split("records (")[1].split(" s along")[0])
    recorded = _recorded(path)
    assert span == pytest.approx(recorded[-1][0] - recorded[0][0], abs=0.01)
