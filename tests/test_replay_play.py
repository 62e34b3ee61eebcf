"""``replay play`` on the demo's real recording: the vehicle's messages, in order, at the recorded pace."""

from __future__ import annotations

import threading
import time

import pytest
from loop_harness import free_udp_port

from autopilot.wire.link import Link
from tools import cli
from tools.replay_play import play
from tools.tlog import iter_records


def _recorded(path, sysid: int = 1) -> list[tuple[float, bytes]]:
    return [(t, bytes(m.get_msgbuf())) for t, m in iter_records(path, sysids=(sysid,))]


class Listener:
    """A ground station's socket: every packet received, with its arrival time."""

    def __init__(self) -> None:
        self.port = free_udp_port()
        self.link = Link(f"udpin:127.0.0.1:{self.port}", 255, 190)
        self.got: list[tuple[float, bytes, int]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.link.wait(0.02):
                for m in self.link.recv_all():
                    self.got.append((time.monotonic(), bytes(m.get_msgbuf()), m.get_srcSystem()))

    def close(self) -> None:
        time.sleep(0.1)
        self._stop.set()
        self._thread.join()
        self.link.close()


@pytest.mark.parametrize("speed", [1.0, 10.0])
def test_play_delivers_the_vehicles_messages_in_order_at_the_recorded_pace(demo_recording, speed):
    path = demo_recording / "autopilot-sim.tlog"
    recorded = _recorded(path)
    listener = Listener()
    sender = Link(f"udpout:127.0.0.1:{listener.port}", 255, 190)
    try:
        stats = play(str(path), sender, sysid=1, speed=speed)
    finally:
        sender.close()
        listener.close()
    assert stats.sent == len(recorded)
    assert [pkt for _, pkt, _ in listener.got] == [pkt for _, pkt in recorded]
    assert {src for _, _, src in listener.got} == {1}
    recorded_span = recorded[-1][0] - recorded[0][0]
    played_span = listener.got[-1][0] - listener.got[0][0]
    assert played_span == pytest.approx(recorded_span / speed, rel=0.2)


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
    assert wall >= 0.3 + (until - seek) / 4.0 * 0.8  # the pause holds on top of the paced window


def test_play_command_on_an_empty_file_says_so(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    rc = cli.main(["replay", "play", str(empty), "--out", f"udpout:127.0.0.1:{free_udp_port()}"])
    assert rc == 2
    assert "empty" in capsys.readouterr().err
