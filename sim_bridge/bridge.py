"""The simulator at the far end of the sim link (``pitchloop sim`` runs one: ``sim_bridge/process.py``):
lockstep (result independent of pacing and of resent frames) or free-running real time at 64 Hz
with optional frame drops; the true state is written to a CSV log, bit for bit.
Details: docs/sim_link.md, section "Module notes: sim_bridge/bridge.py".
"""

from __future__ import annotations

import csv
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.core.timing import FRAME_PERIOD_S, frame_time_us
from autopilot.wire.frames import ActuatorCommand
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, LOCKSTEP_SPIN_S, Link
from autopilot.wire.sim_link import (
    SIM_HEARTBEAT_RATE_HZ,
    SIM_HUD_RATE_HZ,
    SIM_SERVO_RAW_RATE_HZ,
    ActuatorFrame,
    ActuatorFrameDecoder,
    SensorTimeRate,
    run0,
    sensor_frame_messages,
    servo_report_message,
    sim_heartbeat_message,
    true_state_messages,
)
from autopilot.wire.statustext import StatusTextJoiner
from autopilot.wire.tlog import SecondFlusher
from sim_bridge.world import SimWorld

TRUE_LOG_COLUMNS = ("frame", "time_s", "theta_rad", "q_rad_s", "x1_ft_s", "x2_ft_s", "x3_ft", "x4_rad", "x5_rad_s",
                    "v_rad", "u_rad", "du_rad_s", "theta_c_rad", "dtheta_c_rad_s", "command_frame")
HELLO_TIMEOUT_S = 30.0
RESEND_S = 0.02
"""Lockstep: send a frame again when its answer has not come in this long (a round trip is 0.2-0.5 ms);
the floor of the resend interval, which follows the measured round trip (``ResendTimer``)."""
RESEND_MAX_S = 0.05
"""The longest resend interval: ten resends within the autopilot's 0.5 s silence limit (PEER_SILENCE_S in
autopilot/vehicle/flight_computer.py). The resends are the simulator's sign of life while it waits: at
0.1 s, five datagrams lost in a row on a link losing 20 % each way made a silence failsafe."""
ANSWER_TIMEOUT_S = 10.0
COMMAND_TIMEOUT_MS = 100
"""Real time: a command answering a frame older than this (simulated time) is not held: neutral."""


class BridgeError(RuntimeError):
    pass


@dataclass
class BridgeStats:
    frames: int = 0
    sent_dropped: int = 0
    received_dropped: int = 0
    commands: int = 0
    stale_commands: int = 0
    neutral_commands: int = 0
    """Real-time frames flown with the servo at neutral: no command, or none fresh enough."""
    resends: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    """Refused actuator messages by reason (foreign ids, not finite, answering no frame sent, repeats):
    the bridge's ``ActuatorFrameDecoder`` counts, the same record."""
    autopilot_texts: int = 0
    latency_s: list[float] = field(default_factory=list)
    """Wall time from sending a sensor frame to receiving the actuator frame that answers it
    (kept only with ``Bridge(keep_timing=True)``: two floats a frame, for benchmarks)."""
    answer_times_s: list[float] = field(default_factory=list)
    """Wall (monotonic) time each answering actuator frame arrived: its spacing is the output
    period (only with ``keep_timing``)."""


class TrueStateLog:
    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "w")  # noqa: SIM115 - held for the run
        self._f.write(",".join(TRUE_LOG_COLUMNS) + "\n")
        self._flusher = SecondFlusher(self._f)

    def write(self, values: list) -> None:
        self._f.write(",".join(repr(float(v)) if isinstance(v, float) else str(v) for v in values) + "\n")
        self._flusher.flush_if_due()

    def close(self) -> None:
        self._f.close()


def read_true_log(path: str | Path) -> dict[str, np.ndarray]:
    """A ``TrueStateLog`` CSV as float arrays by column (values round-trip bit for bit)."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if len(rows) < 2:
        raise ValueError(f"{path}: no frames in the true-state log")
    header, data = rows[0], rows[1:]
    return {name: np.array([float(r[i]) for r in data]) for i, name in enumerate(header)}


class ResendTimer:
    """How long the lockstep bridge waits for an answer before it resends a frame: TCP's smoothed round
    trip and deviation (RFC 6298), the wait their mean + 4 deviations, between ``floor_s`` and
    ``ceiling_s``. Each frame's round trip counts from its first copy, resent or not (a line slower than
    the floor would otherwise have every frame resent and never measure one). On a slow line (a serial
    link at 57600 baud: a 27 ms round trip) a fixed 20 ms resend put a copy of every frame on the line
    behind the frame itself, and each copy's answer behind the answer: the line filled with copies and
    lockstep ran at a third of its speed. On a fast link the wait stays at the floor."""

    __slots__ = ("floor_s", "ceiling_s", "wait_s", "_srtt_s", "_rttvar_s")

    def __init__(self, floor_s: float = RESEND_S, ceiling_s: float = RESEND_MAX_S) -> None:
        self.floor_s, self.ceiling_s = floor_s, max(floor_s, ceiling_s)
        self.wait_s = floor_s
        self._srtt_s: float | None = None
        self._rttvar_s = 0.0

    def answered(self, round_trip_s: float) -> None:
        """A frame answered this long after its first copy was sent."""
        srtt = self._srtt_s
        if srtt is None:
            srtt, var = round_trip_s, 0.5 * round_trip_s
        else:
            var = 0.75 * self._rttvar_s + 0.25 * abs(srtt - round_trip_s)
            srtt = 0.875 * srtt + 0.125 * round_trip_s
        self._srtt_s, self._rttvar_s = srtt, var
        self.wait_s = min(max(self.floor_s, srtt + 4.0 * var), self.ceiling_s)


class Bridge:
    """Runs one scenario on ``world`` against the autopilot at the other end of ``link``."""

    def __init__(self, link: Link, world: SimWorld, scenario: Scenario, *, realtime: bool = False,
                 speed: float | None = None, drop_rate: float = 0.0, drop_seed: int = 1,
                 true_log: TrueStateLog | None = None, send_truth: bool = False, keep_timing: bool = False,
                 log=lambda text: None,
                 autopilot_ids: tuple[int, int] = (AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID),
                 command_timeout_ms: float = COMMAND_TIMEOUT_MS, resend_s: float = RESEND_S,
                 answer_timeout_s: float = ANSWER_TIMEOUT_S) -> None:
        if world.n_runs != 1:
            raise ValueError("the bridge simulates one vehicle (n_runs = 1)")
        if not 0.0 <= drop_rate < 1.0:
            raise ValueError(f"drop_rate must be in [0, 1), got {drop_rate!r}")
        if speed is not None and not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.link, self.world, self.scenario = link, world, scenario
        self.realtime, self.speed = realtime, speed
        self.drop_rate = drop_rate
        self._rng = random.Random(drop_seed)
        self.true_log = true_log
        self.send_truth = send_truth
        self.stats = BridgeStats()
        self.log = log
        link.on_device_event = lambda severity, text: log(text)
        self.actuators = ActuatorFrameDecoder(*autopilot_ids)
        self.stats.refused = self.actuators.stats.reasons
        self.autopilot_ids = autopilot_ids
        self.command_timeout_ms = command_timeout_ms
        self.resend_s, self.answer_timeout_s = resend_s, answer_timeout_s
        self.resend_timer = ResendTimer(resend_s)
        self.keep_timing = keep_timing
        self._sent: tuple[int, float] | None = None
        self._hud_rate = SensorTimeRate(SIM_HUD_RATE_HZ)
        self._heartbeat_rate = SensorTimeRate(SIM_HEARTBEAT_RATE_HZ)
        self._report_rate = SensorTimeRate(SIM_SERVO_RAW_RATE_HZ)
        self._frame_msgs: list = []
        self._texts = StatusTextJoiner()
        self._spin_s = LOCKSTEP_SPIN_S if not realtime and speed is None else 0.0

    def _drop(self) -> bool:
        return self.drop_rate > 0.0 and self._rng.random() < self.drop_rate

    def _take_commands(self, answering_ms: int | None = None) -> None:
        """Take the actuator frames that have arrived; with ``answering_ms``, stop after the read
        holding the one that answers that sensor frame (later reads are taken next time)."""
        for msgs in self.link.recv_reads():
            answered = False
            for msg in msgs:
                answered = self._take(msg, answering_ms) or answered
            if answered:
                return

    @property
    def _latest(self) -> ActuatorFrame | None:
        return self.actuators.latest

    def _take(self, msg, answering_ms: int | None) -> bool:
        """One message; True if it is the actuator frame answering ``answering_ms``."""
        kind = msg.get_type()
        if kind == "STATUSTEXT":
            self._autopilot_text(msg)
            return False
        if kind != "HIL_ACTUATOR_CONTROLS":
            return False
        if self.realtime and self._drop():
            self.stats.received_dropped += 1
            return False
        frame = self.actuators.feed(msg)
        if frame is None:
            return False
        s = self.stats
        s.commands += 1
        sent = self._sent
        if sent is not None and frame.time_usec == sent[0] * 1000:
            now = time.monotonic()
            s.latency_s.append(now - sent[1])
            s.answer_times_s.append(now)
            self._sent = None
        return answering_ms is not None and frame.time_usec == answering_ms * 1000

    def _autopilot_text(self, msg) -> None:
        """The autopilot's mode changes and failsafes, in the simulator's log too."""
        if (msg.get_srcSystem(), msg.get_srcComponent()) != self.autopilot_ids:
            return
        self.stats.autopilot_texts += 1
        chunk = msg.text if isinstance(msg.text, str) else bytes(msg.text).decode("ascii", "replace")
        # a long text comes in 50-byte chunks: log it whole, on one line
        text = self._texts.feed(self.autopilot_ids, getattr(msg, "id", 0) or 0, getattr(msg, "chunk_seq", 0) or 0,
                                chunk.split("\0", 1)[0])
        if text is not None:
            self.log(f"autopilot [{msg.severity}]: {text}")

    def wait_for_autopilot(self, timeout_s: float = HELLO_TIMEOUT_S) -> None:
        """udpin only replies to a peer that spoke first: wait for the autopilot's first message."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.link.wait(0.1) and self.link.recv_all():
                return
        raise BridgeError(f"no message from the autopilot on {self.link.url} within {timeout_s:g} s")

    def _send_frame(self):
        """Frame k's datagram (see ``autopilot.wire.sim_link``), kept whole for a resend.

        With ``send_truth`` the true state follows in a second datagram: the autopilot answers
        the first before it reads the second, so the truth is off the lockstep's critical path.
        """
        w = self.world
        frame = w.sensor_frame()
        ms = frame.time_boot_ms
        msgs = []
        if self._heartbeat_rate.due(ms):
            msgs.append(sim_heartbeat_message(lockstep=not self.realtime))
        if self._report_rate.due(ms):
            latest = self._latest
            msgs.append(servo_report_message(latest.answered_ms if latest is not None else 0,
                                             run0(w.servo.v_rad)))
        msgs += sensor_frame_messages(frame, hud=self._hud_rate.due(ms))
        self._frame_msgs = [msgs]
        self.actuators.sent_ms = ms
        if self.realtime and self._drop():
            self.stats.sent_dropped += 1
        else:
            self.link.send_many(msgs)
            if self.keep_timing:
                self._sent = (ms, time.monotonic())
        if self.send_truth:
            theta, q, _, v = w.true_state()
            truth = true_state_messages(frame_time_us(w.frame_index), theta, q, v, run0(frame.alt_m))
            self._frame_msgs.append(truth)
            self.link.send_many(truth)
        return frame

    def _true_row(self, k: int, command: ActuatorCommand, used: ActuatorFrame | None) -> list | None:
        """Frame k's row of the true-state log, taken before the world advances (None: no log)."""
        if self.true_log is None:
            return None
        w = self.world
        theta, q, x, v = w.true_state()
        return [k, w.time_s, theta, q, *x, v, float(command.u_rad), float(command.du_rad_s),
                float(used.theta_c_rad) if used else math.nan, float(used.dtheta_c_rad_s) if used else math.nan,
                (used.time_usec // 1000) if used else -1]

    def _write_row(self, row: list | None) -> None:
        if row is not None:
            self.true_log.write(row)

    def _await_answer(self, frame) -> ActuatorFrame:
        want = frame.time_boot_ms * 1000
        timer = self.resend_timer
        sent = now = time.monotonic()
        deadline = now + self.answer_timeout_s
        next_resend = now + timer.wait_s
        while True:
            if self.link.wait(max(0.0, min(0.01, next_resend - now)), self._spin_s):
                self._take_commands(frame.time_boot_ms)
                latest = self._latest
                if latest is not None and latest.time_usec == want:
                    timer.answered(time.monotonic() - sent)
                    return latest
            now = time.monotonic()
            if now >= deadline:
                raise BridgeError(f"no actuator frame answered t = {frame.time_boot_ms} ms "
                                  f"within {self.answer_timeout_s:g} s: is the autopilot running?")
            if now >= next_resend:
                for datagram in self._frame_msgs:
                    self.link.send_many(datagram)
                self.stats.resends += 1
                next_resend = now + timer.wait_s

    def run(self) -> BridgeStats:
        """Fly the scenario. Frame k's true-log row is written after frame k + 1 is sent, while
        the autopilot works on it (in lockstep the row would otherwise wait on the critical path)."""
        n = self.scenario.n_frames
        t_start = time.monotonic()
        row = None
        try:
            for k in range(n + 1):
                if self.realtime or self.speed:
                    rate = 1.0 if self.realtime else self.speed
                    delay = t_start + k * FRAME_PERIOD_S / rate - time.monotonic()
                    if delay > 0:
                        self._sleep_taking_commands(delay)
                frame = self._send_frame()
                self._write_row(row)
                row = None
                self.link.flush_log()
                if self.realtime:
                    # The servo's first sample comes 1/512 s after the frame: take what has arrived by then.
                    self._sleep_taking_commands(1.0 / 512.0)
                    used = self._latest
                    command = self._command_for(k, used)
                else:
                    used = self._await_answer(frame)
                    command = used.command
                row = self._true_row(k, command, used)
                if k < n:
                    self.world.advance(command)
                self.stats.frames += 1
        finally:
            self._write_row(row)
        # The flight is over: say so, so that the autopilot stands by instead of failing safe
        # on the silence that follows (never dropped: it is not a frame).
        self.link.send(sim_heartbeat_message(lockstep=not self.realtime, ended=True))
        self.link.flush_log()
        return self.stats

    def _command_for(self, k: int, used: ActuatorFrame | None) -> ActuatorCommand:
        """The answer to this frame; else the last command held at the end of its ramp while it is
        younger than ``command_timeout_ms``; else neutral."""
        now_ms = self.world.sensor_frame_time_ms()
        if used is None or now_ms - used.answered_ms > self.command_timeout_ms:
            self.stats.neutral_commands += 1
            return ActuatorCommand(0.0, 0.0)
        if used.answered_ms == now_ms:
            return used.command
        self.stats.stale_commands += 1
        return ActuatorCommand(float(used.command.at(FRAME_PERIOD_S)), 0.0)

    def _sleep_taking_commands(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            if self.link.wait(left):
                self._take_commands()
