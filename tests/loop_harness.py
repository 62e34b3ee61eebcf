"""Run the bridge and the flight computer for real over a link, each in its own thread
with its own socket (or serial device), for the end-to-end tests."""

from __future__ import annotations

import os
import select
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass

from autopilot.core.scenario import Scenario
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, FlightComputer
from autopilot.wire.link import Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID
from autopilot.wire.tlog import TlogWriter
from sim_bridge.bridge import Bridge, BridgeStats, TrueStateLog, read_true_log
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.demo import free_udp_port


@dataclass
class LoopRun:
    stats: BridgeStats
    log: dict
    fc: FlightComputer


class PtyNullModem:
    """Two pseudo-terminals whose masters are cross-connected: a serial cable in software.
    ``line(data, to_dev2)`` (optional) is the wire's fault: it returns what arrives of each chunk
    read from one end (``to_dev2``: travelling from ``dev1`` to ``dev2``)."""

    def __init__(self, line: Callable[[bytes, bool], bytes] | None = None) -> None:
        self._line = line
        self.m1, s1 = os.openpty()
        self.m2, s2 = os.openpty()
        for fd in (s1, s2):
            tty.setraw(fd)
        self.dev1, self.dev2 = os.ttyname(s1), os.ttyname(s2)
        self._slaves = (s1, s2)
        self._stop = False
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def _relay(self) -> None:
        peer = {self.m1: self.m2, self.m2: self.m1}
        while not self._stop:
            r, _, _ = select.select([self.m1, self.m2], [], [], 0.05)
            for fd in r:
                try:
                    data = os.read(fd, 4096)
                except OSError:
                    continue
                if self._line is not None:
                    data = self._line(data, fd == self.m1)
                os.write(peer[fd], data)

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        for fd in (self.m1, self.m2, *self._slaves):
            os.close(fd)


class ReplugNullModem:
    """A null modem whose second end can be unplugged and plugged in again, as a USB serial adapter:
    ``dev2`` is a symlink (as udev's /dev/serial/by-id names are) to a pseudo-terminal that ``unplug``
    hangs up and removes, and ``replug`` makes anew. While unplugged, what ``dev1`` sends is lost."""

    def __init__(self, dev2: str) -> None:
        self.m1, s1 = os.openpty()
        tty.setraw(s1)
        self.dev1, self.dev2 = os.ttyname(s1), dev2
        self._s1 = s1
        self._m2: int | None = None
        self._s2: int | None = None
        self._lock = threading.Lock()
        self.replug()
        self._stop = False
        self._thread = threading.Thread(target=self._relay, daemon=True)
        self._thread.start()

    def unplug(self) -> None:
        with self._lock:
            os.close(self._m2)
            os.close(self._s2)
            os.unlink(self.dev2)
            self._m2 = self._s2 = None

    def replug(self) -> None:
        with self._lock:
            self._m2, self._s2 = os.openpty()
            tty.setraw(self._s2)
            os.symlink(os.ttyname(self._s2), self.dev2)

    def _relay(self) -> None:
        while not self._stop:
            fds = [self.m1] if self._m2 is None else [self.m1, self._m2]
            try:  # not under the lock, which ``unplug`` would otherwise wait long for
                ready = select.select(fds, [], [], 0.02)[0]
            except (OSError, ValueError):  # an end closed by ``unplug`` meanwhile
                continue
            with self._lock:
                for fd in ready:
                    if fd not in (self.m1, self._m2):
                        continue
                    try:
                        data = os.read(fd, 4096)
                    except OSError:
                        continue
                    peer = self._m2 if fd == self.m1 else self.m1
                    if peer is not None:
                        os.write(peer, data)

    def close(self) -> None:
        self._stop = True
        self._thread.join()
        if self._m2 is not None:
            self.unplug()
        os.close(self.m1)
        os.close(self._s1)


class SlowSerialLine:
    """A null modem of two ptys carrying ``bytes_per_s`` each way, full duplex, as a UART at that
    rate (10 bits a byte): one relay thread per direction, and bytes the receiver has no room for
    are lost (an overrun), so a writer is slowed by the line, never blocked by a reader that lags."""

    def __init__(self, bytes_per_s: float) -> None:
        self.bytes_per_s = bytes_per_s
        self.m1, s1 = os.openpty()
        self.m2, s2 = os.openpty()
        for fd in (s1, s2):
            tty.setraw(fd)
        for fd in (self.m1, self.m2):
            os.set_blocking(fd, False)
        self.dev1, self.dev2 = os.ttyname(s1), os.ttyname(s2)
        self._slaves = (s1, s2)
        self.overrun = 0
        self._stop = False
        self._threads = [threading.Thread(target=self._relay, args=pair, daemon=True)
                         for pair in ((self.m1, self.m2), (self.m2, self.m1))]
        for t in self._threads:
            t.start()

    def _relay(self, src: int, dst: int) -> None:
        chunk = max(1, int(self.bytes_per_s * 0.002))  # 2 ms of the line at a time
        while not self._stop:
            if not select.select([src], [], [], 0.05)[0]:
                continue
            try:
                data = os.read(src, chunk)
            except OSError:
                continue
            time.sleep(len(data) / self.bytes_per_s)
            try:
                self.overrun += len(data) - os.write(dst, data)
            except BlockingIOError:
                self.overrun += len(data)

    def close(self) -> None:
        self._stop = True
        for t in self._threads:
            t.join()
        for fd in (self.m1, self.m2, *self._slaves):
            os.close(fd)


def fly(tmp_path, point: str = "a", seed: int = 0, noise: str = "paper-mc", controller: str = "hybrid",
        scenario: Scenario | None = None, speed: float | None = None, realtime: bool = False,
        drop: float = 0.0, urls: tuple[str, str] | None = None, params: ParamTable | None = None,
        bias: float = 0.0, tlogs: bool = False, rate_sensors: bool = True,
        texts: list[tuple[float | None, str]] | None = None) -> LoopRun:
    """Fly one scenario with the bridge and the flight computer on their own links. ``texts``
    collects what the flight computer says, each with the sensor time of the frame it said it on."""
    scenario = scenario or Scenario()
    if urls is None:
        port = free_udp_port()
        urls = (f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}")
    params = params or ParamTable()
    sim_tlog = TlogWriter(tmp_path / "sim.tlog") if tlogs else None
    ap_tlog = TlogWriter(tmp_path / "autopilot-sim.tlog") if tlogs else None
    sim_link = Link(urls[0], SIM_SYSTEM_ID, SIM_COMPONENT_ID, sim_tlog)
    ap_link = Link(urls[1], AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, ap_tlog)
    loop = PitchLoop(params, controller, make_profile(scenario.profile), rate_sensors)
    log = None
    if texts is not None:
        def log(text: str) -> None:
            status = fc.watchdog.status
            texts.append((None if status is None else status.time_s, text))
    fc = FlightComputer(ap_link, loop, scenario, params, log=log)
    stop = threading.Event()
    errors: list[BaseException] = []

    def run_fc() -> None:
        try:
            fc.run(stop.is_set)
        except BaseException as exc:  # reported to the test below
            errors.append(exc)

    thread = threading.Thread(target=run_fc, daemon=True)
    thread.start()
    world = SimWorld(get_point(point), 1, noise, seed, bias, x0=scenario.initial_state()[None, :])
    true_log = TrueStateLog(tmp_path / "true_state.csv")
    bridge = Bridge(sim_link, world, scenario, realtime=realtime, speed=speed, drop_rate=drop,
                    drop_seed=seed + 1, true_log=true_log)
    try:
        bridge.wait_for_autopilot(10.0)
        stats = bridge.run()
    finally:
        true_log.close()
        stop.set()
        thread.join(10.0)
        sim_link.close()
        ap_link.close()
    if errors:
        raise errors[0]
    return LoopRun(stats, read_true_log(tmp_path / "true_state.csv"), fc)
