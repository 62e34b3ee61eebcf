"""The sim link believes only its paired peer, and bad input costs no good frame.

Each defect a probe found is pinned here with the numbers it failed with:
- one 0xFD datagram swallowed the next ~265 bytes (the lockstep bridge stalled ~1 s);
- a frame from sysid 99 with a huge timestamp froze the servo at 12.8 deg;
- duplicate, old and far-future time_boot_ms were accepted as new frames;
- a 20 % lossy lockstep link took 87 s for a 10 s flight with 19 failsafe cycles.
"""

from __future__ import annotations

import random
import socket
import threading

import numpy as np
import pytest
from loop_harness import PtyNullModem, fly, free_udp_port

from autopilot.core.scenario import Scenario
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import FlightComputer
from autopilot.vehicle.modes import Mode
from autopilot.wire.frames import ActuatorCommand, SensorFrame
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, LOCKSTEP_SPIN_S, MAVLINK, Link
from autopilot.wire.sim_link import (
    MAX_FRAME_STEP_MS,
    RESYNC_FRAMES,
    SIM_COMPONENT_ID,
    SIM_SYSTEM_ID,
    ActuatorFrameDecoder,
    Duplicate,
    Rejected,
    SensorFrameDecoder,
    actuator_frame_messages,
    decode_actuator_frame,
    sensor_frame_messages,
    servo_report_message,
    sim_heartbeat_message,
)
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld

SIM_MAV = MAVLINK.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=SIM_COMPONENT_ID)


def _decoded(msg, mav=SIM_MAV):
    return mav.decode(bytearray(msg.pack(mav)))


def _frame_msgs(t_ms: int, pitch: float = 0.01) -> list:
    frame = SimWorld(get_point("a"), 1, "none", 0).sensor_frame()
    frame.time_boot_ms, frame.pitch_rad = t_ms, pitch
    return sensor_frame_messages(frame, hud=False)


def _feed(decoder: SensorFrameDecoder, t_ms: int, pitch: float = 0.01, mav=SIM_MAV):
    out = None
    for msg in _frame_msgs(t_ms, pitch):
        out = decoder.feed(_decoded(msg, mav))
    return out


# --- framing ------------------------------------------------------------------------------------
def _udp_pair():
    port = free_udp_port()
    server = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID, peers={AUTOPILOT_SYSTEM_ID})
    client = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    return port, server, client


def _recv(link: Link, n: int) -> list:
    got: list = []
    while len(got) < n and link.wait(2.0):
        got += link.recv_all()
    return got


def test_a_one_byte_0xfd_datagram_costs_no_frame_and_gets_no_reply():
    port, server, client = _udp_pair()
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as stray:
            stray.bind(("127.0.0.1", 0))
            stray.sendto(b"\xfd", ("127.0.0.1", port))
            assert server.wait(2.0)
            assert server.recv_all() == []
            client.send_many(_frame_msgs(16))
            got = _recv(server, 2)
            assert [m.get_type() for m in got] == ["SCALED_PRESSURE", "ATTITUDE"]
            assert server.counters.rx_partial == 1 and server.counters.rx_stray_datagrams == 1
            # The bridge answers only the autopilot, never the stray sender.
            server.send(MAVLINK.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3))
            stray.settimeout(0.2)
            try:
                stray.recvfrom(100)
                raise AssertionError("the stray sender got a reply")
            except TimeoutError:
                pass
            assert [m.get_type() for m in _recv(client, 1)] == ["HEARTBEAT"]
    finally:
        server.close()
        client.close()


def test_a_datagram_ending_inside_a_frame_is_not_joined_to_the_next():
    port, server, client = _udp_pair()
    try:
        first = bytes(MAVLINK.MAVLink_heartbeat_message(0, 0, 0, 0, 0, 3).pack(client.mav))
        client.conn.write(first[:7])  # the header's start only: the rest never comes
        client.send_many(_frame_msgs(16))
        got = _recv(server, 2)
        assert [m.get_type() for m in got] == ["SCALED_PRESSURE", "ATTITUDE"]
        assert server.counters.rx_partial == 1
    finally:
        server.close()
        client.close()


def _packets(mav, n: int) -> list[bytes]:
    return [bytes(MAVLINK.MAVLink_attitude_message(16 * k, 0.0, 0.01 * k, 0.0, 0.0, 0.0, 0.0).pack(mav))
            for k in range(n)]


def test_on_serial_an_inserted_0xfd_costs_no_frame_and_a_corrupted_byte_only_its_own():
    pty = PtyNullModem()
    a = Link(f"{pty.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    b = Link(f"{pty.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    try:
        pkts = _packets(a.mav, 30)
        # A byte inserted between frames: its false length field claims up to 265 bytes, so the
        # frames after it wait for those bytes to come (as in any MAVLink parser: the header has
        # no checksum); then they are all read, none lost.
        a.conn.write(b"".join(pkts[:3]) + b"\xfd" + b"".join(pkts[3:]))
        got = _recv(b, 30)
        assert [m.time_boot_ms for m in got] == [16 * k for k in range(30)]
        assert b.counters.rx_resync >= 1
        pkts = pkts[:10]
        corrupted = bytearray(pkts[4])
        corrupted[12] ^= 0xFF  # inside frame 4's payload: its CRC fails
        a.conn.write(b"".join(pkts[:4]) + bytes(corrupted) + b"".join(pkts[5:]))
        got = _recv(b, 9)
        assert [m.time_boot_ms for m in got] == [16 * k for k in range(10) if k != 4]
    finally:
        a.close()
        b.close()
        pty.close()


# --- sensor frames: only the simulator, only in sequence ---------------------------------------
def test_sensor_frames_only_from_the_simulators_system_and_component():
    decoder = SensorFrameDecoder()
    other_comp = MAVLINK.MAVLink(None, srcSystem=SIM_SYSTEM_ID, srcComponent=99)
    assert _feed(decoder, 16, mav=other_comp) is None
    assert decoder.stats.foreign == 2 and decoder.stats.frames == 0
    assert isinstance(_feed(decoder, 16), SensorFrame)


def test_duplicate_old_and_far_future_time_boot_ms_are_not_new_frames():
    decoder = SensorFrameDecoder()
    assert isinstance(_feed(decoder, 1000), SensorFrame)
    assert _feed(decoder, 1000) == Duplicate(1000)  # a resend: answered again, not flown again
    assert _feed(decoder, 984) is None  # older
    assert _feed(decoder, 1000 + 10 * 365 * 86400 * 1000 % 2**32) is None  # ten years ahead (wrapped to u32)
    assert _feed(decoder, 1000 + MAX_FRAME_STEP_MS + 1) is None
    assert decoder.stats.out_of_sequence == 3 and decoder.stats.duplicates == 1
    assert decoder.reject_reasons["time_boot_ms went back"] == 1
    assert decoder.reject_reasons["time_boot_ms jumped ahead"] == 2
    assert isinstance(_feed(decoder, 1016), SensorFrame)  # the genuine sequence goes on


def test_a_new_clock_is_believed_only_after_a_run_of_consistent_frames():
    """A simulator restarted (time back to 0) is followed after RESYNC_FRAMES frames; one stray
    frame in between, or the old sequence going on, never moves the clock."""
    decoder = SensorFrameDecoder()
    assert isinstance(_feed(decoder, 50_000), SensorFrame)
    results = [_feed(decoder, 16 * k) for k in range(RESYNC_FRAMES)]
    assert results[:-1] == [None] * (RESYNC_FRAMES - 1)
    assert decoder.stats.resyncs == 1 and isinstance(results[-1], SensorFrame)


def test_a_lockstep_simulator_restarted_at_once_is_flown_from_its_resent_first_frame():
    """A simulator restarted within the silence window waits at its new clock and resends that frame:
    its ids keep the link alive, so no silence says it is new. RESYNC_FRAMES copies, with nothing of
    the old clock between them, make it a new simulator (before, its resends were refused for ever)."""
    decoder = SensorFrameDecoder()
    for k in range(1, 64):
        assert isinstance(_feed(decoder, 16 * k), SensorFrame)
    copies = [_feed(decoder, 0) for _ in range(RESYNC_FRAMES)]
    assert copies[:-1] == [None] * (RESYNC_FRAMES - 1)
    assert isinstance(copies[-1], SensorFrame) and copies[-1].time_boot_ms == 0 and decoder.restarted
    assert decoder.reject_reasons["time_boot_ms went back"] == RESYNC_FRAMES - 1
    assert decoder.stats.resyncs == 1
    assert isinstance(_feed(decoder, 15), SensorFrame)  # and its flight goes on from there


def test_a_stale_frame_resent_while_the_old_clock_resends_too_is_never_taken():
    """The old simulator still there (its frame resent as a lockstep simulator does while it waits):
    a replayed older frame, however often copied, does not start a new flight."""
    decoder = SensorFrameDecoder()
    for k in range(1, 64):
        assert isinstance(_feed(decoder, 16 * k), SensorFrame)
    for _ in range(4):
        assert [_feed(decoder, 512) for _ in range(RESYNC_FRAMES - 1)] == [None] * (RESYNC_FRAMES - 1)
        assert _feed(decoder, 16 * 63) == Duplicate(16 * 63)
    assert not decoder.restarted and decoder.stats.resyncs == 0
    assert isinstance(_feed(decoder, 16 * 64), SensorFrame)


def test_a_frame_with_a_bad_field_is_rejected_and_does_not_move_the_sequence():
    decoder = SensorFrameDecoder()
    assert isinstance(_feed(decoder, 16), SensorFrame)
    bad = _feed(decoder, 32, pitch=float("nan"))
    assert bad == Rejected(32, "pitch_rad not finite")
    assert _feed(decoder, 32, pitch=float("nan")) == bad  # its resend is judged (and answered) again
    assert isinstance(_feed(decoder, 32), SensorFrame)  # a good copy of that frame is taken
    assert isinstance(_feed(decoder, 48), SensorFrame)


def test_one_intruding_frame_from_the_simulators_ids_cannot_stop_the_flight():
    """The reliability probe's datagram: ATTITUDE 1 ms after the frame the autopilot waits for,
    from 2:1. With a NaN pitch it is refused and moves nothing; with valid values it is taken, and
    the genuine frame then comes as the lockstep simulator's resend: taken at its second copy."""
    decoder = SensorFrameDecoder()
    assert isinstance(_feed(decoder, 1000), SensorFrame)
    assert isinstance(_feed(decoder, 1017, pitch=float("nan")), Rejected)
    assert isinstance(_feed(decoder, 1016), SensorFrame)
    assert isinstance(_feed(decoder, 1033), SensorFrame)  # the intruder, valid this time
    assert _feed(decoder, 1032) is None  # the genuine frame, first copy: older than the last taken
    assert isinstance(_feed(decoder, 1032), SensorFrame)  # its resend: contested, taken
    assert decoder.stats.contested == 1
    assert isinstance(_feed(decoder, 1047), SensorFrame)  # and the flight goes on


def test_the_simulators_heartbeat_and_servo_report_are_read():
    decoder = SensorFrameDecoder()
    decoder.feed(_decoded(sim_heartbeat_message(lockstep=True)))
    decoder.feed(_decoded(servo_report_message(16, 0.1)))
    _feed(decoder, 32)
    assert decoder.lockstep is True
    r = decoder.servo_report
    assert (r.frame_time_boot_ms, r.applied_time_boot_ms) == (32, 16)
    assert abs(r.v_rad - 0.1) <= 0.446 / 500  # PWM resolution: 1 us of 500 per 0.446 rad


# --- actuator frames: only the autopilot, only for a frame sent ---------------------------------
def _actuator(t_ms: int, u_rad: float, mav) -> object:
    msgs = actuator_frame_messages(t_ms, ActuatorCommand(u_rad, 0.0), 0, servo_raw=False)
    return mav.decode(bytearray(msgs[0].pack(mav)))


def test_a_spoofed_actuator_frame_is_refused_by_reason():
    ap = MAVLINK.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
    spoof = MAVLINK.MAVLink(None, srcSystem=99, srcComponent=1)
    decoder = ActuatorFrameDecoder()
    decoder.sent_ms = 1000
    assert decoder.feed(_actuator(1000, 0.01, ap)) is not None
    # The probe's frame: another system id, a huge timestamp, 12.8 deg.
    assert decoder.feed(_actuator(2**40, 0.2234, spoof)) is None
    assert decoder.feed(_actuator(2**40, 0.2234, ap)) is None  # the right id, but no such frame was sent
    assert decoder.feed(_actuator(1000, 0.2234, ap)) is None  # a second answer to the same frame
    assert decoder.latest.command.u_rad == decode_actuator_frame(_actuator(1000, 0.01, ap)).command.u_rad
    assert decoder.stats.reasons == {"from 99:1, not the autopilot": 1, "answers no frame sent": 1,
                                     "duplicate or older answer": 1}


class _LossyProxy:
    """A UDP relay between the autopilot and the bridge that drops a fraction of datagrams each
    way (seeded), and can inject datagrams of its own towards either end."""

    def __init__(self, bridge_port: int, drop: float, seed: int = 3) -> None:
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.port = self.front.getsockname()[1]
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.bridge = ("127.0.0.1", bridge_port)
        self.autopilot: tuple | None = None
        self.drop, self.rng = drop, random.Random(seed)
        self.dropped = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.05)
            for sock in ready:
                data, addr = sock.recvfrom(65535)
                if sock is self.front:
                    self.autopilot = addr
                if self.rng.random() < self.drop:
                    self.dropped += 1
                    continue
                if sock is self.front:
                    self.back.sendto(data, self.bridge)
                elif self.autopilot is not None:
                    self.front.sendto(data, self.autopilot)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.front.close()
        self.back.close()


@pytest.mark.system
def test_lockstep_through_20_percent_loss_each_way_flies_the_same_flight_without_failsafe(tmp_path):
    scenario = Scenario(duration_s=4.0)
    clean = fly(tmp_path / "clean", scenario=scenario)
    port = free_udp_port()
    proxy = _LossyProxy(port, 0.2)
    try:
        lossy = fly(tmp_path / "lossy", scenario=scenario,
                    urls=(f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{proxy.port}"))
    finally:
        proxy.close()
    assert proxy.dropped > 0.15 * 2 * scenario.n_frames  # about 0.2 of the frames' datagrams each way
    assert lossy.stats.resends > 0
    assert "mode_failsafe" not in lossy.fc.vehicle.counters
    assert lossy.fc.vehicle.counters["resends_answered"] > 0
    for name in ("theta_rad", "q_rad_s", "v_rad", "u_rad", "theta_c_rad"):
        np.testing.assert_array_equal(lossy.log[name], clean.log[name])


def test_spoofed_actuator_frames_during_a_flight_do_not_move_the_servo(tmp_path):
    """The probe's attack on the bridge: frames from sysid 99 with a huge timestamp at 12.8 deg."""
    scenario = Scenario(duration_s=3.0)
    clean = fly(tmp_path / "clean", scenario=scenario)
    port = free_udp_port()
    spoof = MAVLINK.MAVLink(None, srcSystem=99, srcComponent=1)
    stop = threading.Event()

    def attack() -> None:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            while not stop.wait(0.002):
                s.sendto(bytes(_actuator(2**40, 0.2234, spoof).get_msgbuf()), ("127.0.0.1", port))

    attacker = threading.Thread(target=attack, daemon=True)
    attacker.start()
    try:
        attacked = fly(tmp_path / "attacked", scenario=scenario,
                       urls=(f"udpin:127.0.0.1:{port}", f"udpout:127.0.0.1:{port}"))
    finally:
        stop.set()
        attacker.join(2.0)
    assert attacked.stats.refused.get("from 99:1, not the autopilot", 0) > 0
    for name in ("theta_rad", "v_rad", "u_rad"):
        np.testing.assert_array_equal(attacked.log[name], clean.log[name])


# --- failsafe --------------------------------------------------------------------------------
class _Wire:
    """A flight computer on a real socket, fed frames by hand on sensor time."""

    def __init__(self, params: ParamTable | None = None) -> None:
        port = free_udp_port()
        self.sim = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
        self.ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
        self.params = params or ParamTable()
        self.texts: list[str] = []
        self.fc = FlightComputer(self.ap, PitchLoop(self.params), Scenario(engage_s=0.0), self.params,
                                 log=self.texts.append)
        self.fc.poll(0.0)
        assert self.sim.wait(2.0) and self.sim.recv_all()
        self.world = SimWorld(get_point("a"), 1, "none", 0, x0=Scenario().initial_state()[None, :])

    def frame(self, t_ms: int, pitch: float | None = None, before: list | None = None) -> float:
        """Send frame ``t_ms`` (lockstep heartbeat first) and return the u [rad] that answers it."""
        frame = self.world.sensor_frame()
        frame.time_boot_ms = t_ms
        if pitch is not None:
            frame.pitch_rad = pitch
        self.sim.send_many([sim_heartbeat_message(True), *(before or []), *sensor_frame_messages(frame)])
        while True:
            self.fc.poll(0.5)
            answers = [f for m in self.sim.recv_all() if (f := decode_actuator_frame(m)) is not None]
            if answers:
                assert answers[-1].answered_ms == t_ms
                return float(answers[-1].command.u_rad)

    def close(self) -> None:
        self.sim.close()
        self.ap.close()


def test_lockstep_failsafe_runs_on_the_sensor_clock_neutral_then_n_consecutive_good_frames():
    w = _Wire()
    try:
        t = 0
        for _ in range(20):
            t += 16
            w.frame(t)
        assert w.fc.vehicle.mode == Mode.ENGAGED and w.fc.decoder.lockstep is True
        w.fc.check_failsafe(1e9)  # any wall-clock stall: the lockstep world waited too
        assert w.fc.vehicle.mode == Mode.ENGAGED
        held = [w.frame(t := t + 16, pitch=float("nan")) for _ in range(6)]  # 96 ms of bad frames
        assert w.fc.vehicle.mode == Mode.ENGAGED and len(set(held)) == 1  # the last command, held
        w.frame(t := t + 16, pitch=float("nan"))  # 112 ms > FS_TIMEOUT_MS = 100 of sensor time
        assert w.fc.vehicle.mode == Mode.FAILSAFE
        assert w.fc.vehicle.failsafe_reason == "no good sensor frame for 112 ms (sensor time)"
        n = int(w.params["FS_RECOVER_N"])
        assert [w.frame(t := t + 16) for _ in range(n - 5)] == [0.0] * (n - 5)
        w.frame(t := t + 16, pitch=float("nan"))  # one bad frame: the count starts again
        assert [w.frame(t := t + 16) for _ in range(n - 1)] == [0.0] * (n - 1)
        assert w.fc.vehicle.mode == Mode.FAILSAFE
        assert w.frame(t := t + 16) != 0.0
        assert w.fc.vehicle.mode == Mode.ENGAGED
        assert any(text.startswith("mode FAILSAFE: no good sensor frame") for text in w.texts)
    finally:
        w.close()


def test_a_simulator_restarted_at_once_is_flown_as_a_new_flight_by_the_flight_computer():
    w = _Wire()
    try:
        for k in range(1, 21):
            w.frame(16 * k)
        assert w.fc.vehicle.mode == Mode.ENGAGED
        frame = w.world.sensor_frame()
        frame.time_boot_ms = 0
        answered = []
        for _ in range(RESYNC_FRAMES):  # the new simulator's first frame, resent while it waits
            w.sim.send_many([sim_heartbeat_message(True), *sensor_frame_messages(frame)])
            w.fc.poll(0.5)
            answered += [f.answered_ms for m in w.sim.recv_all() if (f := decode_actuator_frame(m)) is not None]
        assert answered == [0]  # refused until its last copy, then answered once
        assert "new simulator: a new flight" in w.texts
        assert w.fc.vehicle.mode == Mode.ENGAGED  # engaged again by the scenario, on the new clock
        frames = w.fc.decoder.stats.frames
        w.frame(16)  # the new flight goes on (``frame`` returns once 16 is answered)
        assert w.fc.decoder.stats.frames == frames + 1
    finally:
        w.close()


def test_a_flight_computer_left_idle_after_a_lockstep_flight_sleeps_instead_of_spinning():
    """Frames answered back to back make the poll spin (LOCKSTEP_SPIN_S) for the next one; once a
    poll finds nothing in its whole timeout, the ones after it sleep (before, every idle poll spun
    3 ms of its 5, on a 2-core machine)."""
    w = _Wire()
    try:
        spins = []
        for k in range(1, 21):
            w.frame(16 * k)
            spins.append(w.fc._spin_s)
        assert max(spins) == LOCKSTEP_SPIN_S
        w.fc.poll(0.005)  # the simulator has stopped: nothing comes
        assert w.fc._spin_s == 0.0
        spins = []
        for k in range(21, 41):  # each sent right after the answer to the one before: spinning again
            w.frame(16 * k)
            spins.append(w.fc._spin_s)
        assert max(spins) == LOCKSTEP_SPIN_S
    finally:
        w.close()


def test_one_stray_stale_servo_report_does_not_trip_the_failsafe():
    w = _Wire()
    try:
        for k in range(1, 21):  # frame 15's report is a stray one: the command of t = 0, 240 ms old
            applied = 0 if k == 15 else 16 * k - 16
            w.frame(16 * k, before=[servo_report_message(applied, 0.0)])
        assert w.fc.vehicle.mode == Mode.ENGAGED and "mode_failsafe" not in w.fc.vehicle.counters
    finally:
        w.close()


def test_loss_of_the_autopilot_to_simulator_direction_is_detected_from_the_servo_report():
    w = _Wire()
    try:
        t = 0
        for _ in range(10):
            t += 16
            w.frame(t, before=[servo_report_message(t - 16, 0.0)])
        assert w.fc.vehicle.mode == Mode.ENGAGED
        stuck = t - 16
        for _ in range(5):  # the servo still applies the command of frame `stuck`: 32 to 96 ms old
            t += 16
            w.frame(t, before=[servo_report_message(stuck, 0.0)])
        assert w.fc.vehicle.mode == Mode.ENGAGED
        t += 16
        w.frame(t, before=[servo_report_message(stuck, 0.0)])  # 112 ms: one stale report is not enough
        assert w.fc.vehicle.mode == Mode.ENGAGED
        t += 16
        assert w.frame(t, before=[servo_report_message(stuck, 0.0)]) == 0.0  # the second in a row
        assert w.fc.vehicle.mode == Mode.FAILSAFE
        assert w.fc.vehicle.failsafe_reason == f"actuator link lost: the servo applies a command {t - stuck} ms old"
    finally:
        w.close()


def test_a_realtime_bridge_puts_the_servo_at_neutral_when_commands_stop(tmp_path):
    """Real time, autopilot-to-simulator direction dead: the servo must not hold an old command."""
    from sim_bridge.bridge import Bridge
    from sim_bridge.world import SimWorld as World

    port = free_udp_port()
    link = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    try:
        bridge = Bridge(link, World(get_point("a"), 1, "none", 0), Scenario(duration_s=1.0, engage_s=0.0),
                        realtime=True)
        bridge.actuators.sent_ms = 0
        ap = MAVLINK.MAVLink(None, srcSystem=AUTOPILOT_SYSTEM_ID, srcComponent=AUTOPILOT_COMPONENT_ID)
        bridge.actuators.feed(_actuator(0, 0.1, ap))
        used = bridge._latest
        assert bridge._command_for(0, used).u_rad == used.command.u_rad
        for k in range(1, 7):  # 6 frames = 93.75 ms: the last command is held
            bridge.world.advance(ActuatorCommand(0.0, 0.0))
            assert bridge._command_for(k, used).u_rad == used.command.u_rad
        bridge.world.advance(ActuatorCommand(0.0, 0.0))  # 109 ms > COMMAND_TIMEOUT_MS = 100
        assert bridge._command_for(7, used) == ActuatorCommand(0.0, 0.0)
        assert bridge.stats.neutral_commands == 1
    finally:
        link.close()


def test_the_simulators_end_of_flight_puts_the_autopilot_in_standby_not_failsafe():
    """After its last frame the simulator says the simulation has ended: STANDBY at once, and the
    silence that follows (a wall-clock stall, here) makes no FAILSAFE."""
    w = _Wire()
    try:
        t = 0
        for _ in range(20):
            t += 16
            w.frame(t)
        assert w.fc.vehicle.mode == Mode.ENGAGED
        w.sim.send(sim_heartbeat_message(True, ended=True))
        for _ in range(50):
            w.fc.poll(0.1)
            if w.fc.vehicle.mode != Mode.ENGAGED:
                break
        assert w.fc.vehicle.mode == Mode.STANDBY and w.fc.vehicle.u_rad == 0.0
        assert w.texts[-1] == "mode STANDBY: simulation ended"
        w.fc.check_failsafe(1e9)
        assert w.fc.vehicle.mode == Mode.STANDBY and "mode_failsafe" not in w.fc.vehicle.counters
    finally:
        w.close()


def test_the_bridge_logs_a_long_autopilot_text_whole_on_one_line():
    """A text over 50 bytes crosses the link in chunks (STATUSTEXT id, chunk_seq): the simulator's log
    holds it as the autopilot said it, not cut into two lines mid-word."""
    from autopilot.wire.statustext import StatusTexts
    from sim_bridge.bridge import Bridge

    _, server, client = _udp_pair()
    lines: list[str] = []
    try:
        bridge = Bridge(server, SimWorld(get_point("a"), 1, "none", 0), Scenario(), log=lines.append)
        long_text = "mode FAILSAFE: actuator link lost: the servo applies a command 375 ms old"
        texts = StatusTexts()
        client.send_many(texts.messages(2, long_text))  # 73 bytes: two chunks
        client.send_many(texts.messages(6, "mode STANDBY: simulation ended"))
        client.send_many(texts.messages(4, "x" * 100))  # exactly two full chunks and an empty one
        while len(lines) < 3 and server.wait(2.0):
            bridge._take_commands()
        assert lines == [f"autopilot [2]: {long_text}", "autopilot [6]: mode STANDBY: simulation ended",
                         f"autopilot [4]: {'x' * 100}"]
    finally:
        server.close()
        client.close()
