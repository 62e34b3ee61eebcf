"""``pitchloop monitor``: the dashboard state and rendering, against a live loop and crafted traffic."""

from __future__ import annotations

import contextlib
import io
import math
import random
import re
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from loop_harness import ReplugNullModem, free_udp_port
from pymavlink.generator import mavcrc
from rich.console import Console

from autopilot.core.geometry import pitch_from_quaternion
from autopilot.wire.frames import SERVO_LIMIT_RAD
from autopilot.wire.link import GCS_SYSTEM_ID, Link
from autopilot.wire.link import MAVLINK as M
from autopilot.wire.tlog import TlogWriter
from tools.cli import main
from tools.cli.monitor import run_monitor
from tools.demo import stop_child
from tools.monitor import (
    DASH,
    NO_VEHICLE_S,
    MonitorSession,
    MonitorState,
    feed_all,
    fmt_deg,
    fmt_num,
    render,
    sparkline,
)

EXE = [sys.executable, "-m", "tools.cli"]


def screen(state: MonitorState, now_s: float, width: int = 120) -> str:
    console = Console(record=True, width=width, file=io.StringIO())
    console.print(render(state, now_s))
    return console.export_text()


def line_with(text: str, label: str) -> str:
    lines = [ln for ln in text.splitlines() if label in ln]
    assert lines, f"no line with {label!r} in\n{text}"
    return lines[0]


class Vehicle:
    """Encodes messages as one (sysid, compid) stream would send them, sequence numbers included."""

    def __init__(self, sysid: int = 1, compid: int = 1, seq: int = 0) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.seq = seq

    def pack(self, msg) -> bytes:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # what MAVLink.send does after packing
        return buf


def decode(buffers) -> list:
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    out = []
    for buf in buffers:
        out += parser.parse_buffer(buf) or []
    return out


def attitude(pitch: float = 0.1, q: float = 0.0):
    return M.MAVLink_attitude_message(0, 0.0, pitch, 0.0, 0.0, q, 0.0)


# --- (1) the real processes on loopback ---------------------------------------------------------
@pytest.fixture
def live_loop(tmp_path):
    """sim (lockstep paced at 1x) + autopilot as OS processes; the monitor's Link on the GCS port."""
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    gcs = Link(f"udpin:127.0.0.1:{gcs_port}", 255, 190, TlogWriter(tmp_path / "monitor.tlog"))
    sim = subprocess.Popen([*EXE, "sim", "--listen", f"udpin:127.0.0.1:{sim_port}", "--point", "a", "--speed", "1",
                            "--duration", "8"], stderr=subprocess.DEVNULL)
    ap = subprocess.Popen([*EXE, "autopilot", "--sim", f"udpout:127.0.0.1:{sim_port}",
                           "--gcs", f"udpout:127.0.0.1:{gcs_port}"], stderr=subprocess.DEVNULL)
    try:
        yield gcs, tmp_path / "monitor.tlog"
    finally:
        for p in (sim, ap):
            stop_child(p)
        gcs.close()


@pytest.mark.system
def test_live_loop_shows_the_mode_pitch_command_and_sigma_the_loop_sent(live_loop):
    gcs, tlog_path = live_loop
    state = MonitorState()
    last: dict[str, object] = {}
    engaged_at = None
    deadline = time.monotonic() + 60.0  # the processes' start-up, which a loaded machine stretches, then 2 s
    while time.monotonic() < deadline:
        gcs.wait(0.05)
        now = time.monotonic()
        for m in gcs.recv_all():
            state.feed(m, now)
            kind = m.get_type()
            if kind == "NAMED_VALUE_FLOAT" and m.name == "sigma":
                last["sigma"] = m
            elif kind in ("ATTITUDE", "ATTITUDE_TARGET"):
                last[kind] = m
            elif kind == "HEARTBEAT" and m.custom_mode == 101 and engaged_at is None:
                engaged_at = now
        if engaged_at is not None and now - engaged_at > 0.6 and len(last) == 3:
            break
    assert engaged_at is not None, "the loop never reported ENGAGED"
    gcs.tlog.close()
    now = time.monotonic()
    text = screen(state, now)

    assert re.search(r"mode\s+ENGAGED", text), text
    assert "GENERIC (pitchloop)" in text
    pitch = fmt_deg(last["ATTITUDE"].pitch)
    command = fmt_deg(pitch_from_quaternion(last["ATTITUDE_TARGET"].q))
    row = re.search(r"pitch \[deg\]\s+(\S+)\s+(\S+)\s+(\S+)", text)
    assert row is not None, text
    assert (row[1], row[2]) == (pitch, command)
    assert row[3] == fmt_deg(last["ATTITUDE"].pitch - pitch_from_quaternion(last["ATTITUDE_TARGET"].q))
    sigma = re.search(r"sigma\s+(\S+)", text)
    assert sigma is not None and sigma[1] == fmt_num(last["sigma"].value)
    assert state.loss[(1, 1)].lost == 0  # loopback drops nothing
    rate = state.streams[(1, 1, "ATTITUDE")].rate_hz(now, state.rate_window_s)
    assert rate is not None and 5.0 < rate < 15.0  # 10 Hz by default
    assert re.search(r"ATTITUDE\s+\d+\s+\d+\.\d", text) and re.search(r"1/1 vehicle\s+\d+\s+0\s+0\.0%", text)
    assert re.search(r"pitch loop\s+fixed-wing flight", text) and "no vehicle heard" not in text

    # The same traffic, recorded by the monitor's link, played back from the tlog 20x faster.
    console = Console(record=True, width=120, file=io.StringIO())
    replayed = run_monitor(str(tlog_path), console=console, speed=20.0)
    replay_text = console.export_text()
    assert re.search(r"mode\s+ENGAGED", replay_text)
    assert replayed.pitch is not None and fmt_deg(replayed.pitch.value) == pitch
    assert fmt_num(replayed.named["sigma"].value) == fmt_num(last["sigma"].value)


# --- (2) a vehicle that sends much less --------------------------------------------------------
def test_ardupilot_vehicle_with_only_heartbeat_and_attitude_renders_dashes():
    gcs, plane = Vehicle(255, 190), Vehicle(1, 1)
    msgs = decode([
        gcs.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)),
        plane.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                               M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                               10, M.MAV_STATE_ACTIVE, 3)),
        plane.pack(attitude(math.radians(4.25))),
    ])
    state = feed_all(MonitorState(), ((m, 1.0 + 0.1 * i) for i, m in enumerate(msgs)))
    assert (state.vehicle_sysid, state.vehicle_compid) == (1, 1)  # not the ground station
    text = screen(state, 1.5)
    assert re.search(r"mode\s+10 \(AUTO\)", text), text  # the number, and ArduPlane's name for it
    assert re.search(r"armed\s+ARMED", text)
    assert DASH in line_with(text, "sigma")
    assert re.search(r"pitch \[deg\]\s+4\.25\s+" + DASH, text)
    for label in ("u_func", "u_dyn", "servo", "K1", "K2", "p (dynamic)", "Mach"):
        assert DASH in line_with(text, label), label
    assert "ARDUPILOTMEGA" in text and "pitchloop" not in line_with(text, "vehicle")
    screen(state, 100.0, width=60)  # narrow and stale: still renders


def test_the_servo_follows_the_vehicles_elevator_parameters():
    """ArduPlane's SERVO2_REVERSED and range, from its PARAM_VALUEs, set the elevator's PWM map."""
    plane = Vehicle(1, 1)
    heartbeat = M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 5, M.MAV_STATE_ACTIVE, 3)
    servo = M.MAVLink_servo_output_raw_message(0, 0, 1500, 1300, 1500, 1500, 1500, 1500, 1500, 1500)
    params = [M.MAVLink_param_value_message(name.encode(), value, M.MAV_PARAM_TYPE_REAL32, 3, i)
              for i, (name, value) in enumerate((("SERVO2_MIN", 1100.0), ("SERVO2_MAX", 1900.0),
                                                 ("SERVO2_REVERSED", 1.0)))]
    before = feed_all(MonitorState(), ((m, 0.1 * i) for i, m in enumerate(decode([plane.pack(heartbeat),
                                                                                    plane.pack(servo)]))))
    assert before.servo_cmd.value == pytest.approx(-0.4 * SERVO_LIMIT_RAD)  # 1500 +/- 500 us
    msgs = decode([plane.pack(heartbeat), *(plane.pack(m) for m in params), plane.pack(servo)])
    after = feed_all(MonitorState(), ((m, 0.1 * i) for i, m in enumerate(msgs)))
    assert after.servo_cmd.value == pytest.approx(0.5 * SERVO_LIMIT_RAD)  # 200 of 400 us below trim, reversed


def heartbeat(mav_type: int, custom: int, autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA):
    return M.MAVLink_heartbeat_message(mav_type, autopilot, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                                       | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                                       custom, M.MAV_STATE_ACTIVE, 3)


def test_a_submarine_is_no_fixed_wing_and_its_thruster_no_elevator():
    """An ArduSub's SERVO_OUTPUT_RAW drives thrusters: no servo angle is shown for it."""
    sub, gcs = Vehicle(1, 1), Vehicle(255, 190)
    servo = M.MAVLink_servo_output_raw_message(0, 0, 1500, 1700, 1500, 1500, 1500, 1500, 1500, 1500)
    msgs = decode([gcs.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)),
                   sub.pack(servo), sub.pack(heartbeat(M.MAV_TYPE_SUBMARINE, 2)), sub.pack(servo),
                   sub.pack(attitude(0.1))])
    state = feed_all(MonitorState(), ((m, 0.1 * i) for i, m in enumerate(msgs)))
    assert (state.vehicle_sysid, state.vehicle_compid) == (1, 1) and not state.vehicle_type().fixed_wing
    assert state.servo_cmd is None and state.servo_pwm is None and state.pitch.value == pytest.approx(0.1)
    text = screen(state, 1.0, width=200)
    assert "1/1 SUBMARINE, ARDUPILOTMEGA" in text and re.search(r"mode\s+2 \(ALT_HOLD\)", text)
    assert "pitch loop     not a fixed-wing pitch loop: MAV_TYPE_SUBMARINE, a submarine" in text
    assert DASH in line_with(text, "servo [deg]")


@pytest.mark.parametrize("mav_type", [M.MAV_TYPE_FIXED_WING, M.MAV_TYPE_VTOL_QUADROTOR, M.MAV_TYPE_VTOL_RESERVED2])
def test_a_quadplane_in_qland_hovers_and_in_fbwa_flies_as_a_plane(mav_type):
    plane = Vehicle(1, 1)
    state = feed_all(MonitorState(), ((m, 0.1) for m in decode([plane.pack(heartbeat(mav_type, 20))])))
    assert re.search(r"mode\s+20 \(QLAND\)", screen(state, 0.2, width=200))
    assert state.pitch_loop_text()[0].startswith("hover/VTOL: a quadplane's Q-mode")
    state.feed(decode([plane.pack(heartbeat(mav_type, 5))])[0], 0.3)
    assert state.pitch_loop_text() == ("fixed-wing flight", "green")


def test_no_vehicle_heard_is_said_after_a_few_seconds_with_what_was_heard():
    gcs = Vehicle(255, 190)
    state = MonitorState(link="udpin:0.0.0.0:14550", started_s=100.0)
    assert "no vehicle heard" not in screen(state, 100.0 + NO_VEHICLE_S - 0.5)
    assert state.no_vehicle_text(100.0 + NO_VEHICLE_S) == (
        "no vehicle heard on udpin:0.0.0.0:14550 in 3 s: nothing received (is the vehicle sending to this address?)")
    for m in decode([gcs.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))]):
        state.feed(m, 101.0)
    text = screen(state, 105.0, width=200)
    assert "no vehicle heard on udpin:0.0.0.0:14550 in 5 s: heard HEARTBEATs of 255/190 GCS" in text
    plane = Vehicle(1, 1)
    for m in decode([plane.pack(heartbeat(M.MAV_TYPE_FIXED_WING, 5))]):
        state.feed(m, 106.0)
    assert state.no_vehicle_text(107.0) == "" and "no vehicle heard" not in screen(state, 107.0)
    wanted = MonitorState(sysid=42, link="tcp:host:5760", started_s=0.0)
    assert wanted.no_vehicle_text(4.0).startswith("no HEARTBEAT of system 42 heard on tcp:host:5760 in 4 s")


def test_the_monitor_says_no_vehicle_heard_on_its_own_clock(capsys):
    """On a real link that nothing sends to: the monitor's clock is injected, so the few seconds
    pass at once (the wait on the socket is bounded by what that clock says is left)."""
    ticks = iter(range(0, 10**6))
    url = f"udpin:127.0.0.1:{free_udp_port()}"
    state = run_monitor(url, duration_s=2 * NO_VEHICLE_S, clock=lambda: float(next(ticks)))
    assert state.heartbeat is None and state.started_s is not None
    out = capsys.readouterr().out
    assert f"no vehicle heard on {url} in" in out and "nothing received" in out


def test_sysid_option_picks_the_vehicle():
    a, b = Vehicle(1, 1), Vehicle(42, 1)
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                     0, M.MAV_STATE_STANDBY, 3)
    msgs = decode([a.pack(hb), b.pack(hb), a.pack(attitude(0.5)), b.pack(attitude(-0.25))])
    state = feed_all(MonitorState(sysid=42), ((m, 0.0) for m in msgs))
    assert state.vehicle_sysid == 42 and state.pitch.value == pytest.approx(-0.25)
    assert state.other_systems == {1: 2}


# --- (3) losses from sequence numbers ---------------------------------------------------------
def test_sequence_gaps_count_losses_per_source_not_per_message_type():
    plane = Vehicle(1, 1, seq=250)  # the sequence wraps at 256 inside the run
    packets = [plane.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3))]
    packets += [plane.pack(attitude(0.01 * k)) for k in range(20)]
    received = [p for i, p in enumerate(packets) if i not in (5, 6, 14)]  # drop 3 of the 20 ATTITUDE
    state = feed_all(MonitorState(), ((m, 0.05 * i) for i, m in enumerate(decode(received))))
    loss = state.loss[(1, 1)]
    assert (loss.received, loss.lost, loss.duplicates) == (18, 3, 0)
    assert state.streams[(1, 1, "ATTITUDE")].count == 17
    text = screen(state, 1.0)
    assert re.search(r"1/1 vehicle\s+18\s+3\s+14\.3%", text) and re.search(r"total\s+18\s+3\s+14\.3%", text)
    assert re.search(r"ATTITUDE\s+17\s+\S+\s*│", text), text  # no loss charged to a message type

    # The same packet twice is a duplicate, not 255 losses (mavloss's figure there)
    plane.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, 0, 0, 0, 3))  # lost
    after = plane.pack(attitude())
    for m in decode([after, after]):
        state.feed(m, 2.0)
    assert (loss.received, loss.lost, loss.duplicates) == (20, 4, 1)
    assert "1 duplicate (a sequence number again): not lost" in screen(state, 2.0)


def test_a_radios_own_packets_count_no_loss():
    """A SiK radio's RADIO_STATUS (51/68) numbers its packets its own way: pymavlink leaves it out."""
    radio = Vehicle(ord("3"), ord("D"))
    buffers = []
    for k in range(5):
        radio.mav.seq = 7 * k
        buffers.append(radio.pack(M.MAVLink_radio_status_message(200, 180, 90, 10, 20, 0, 0)))
    state = feed_all(MonitorState(), ((m, 0.1 * k) for k, m in enumerate(decode(buffers))))
    assert state.loss == {} and state.streams[(51, 68, "RADIO_STATUS")].count == 5


def test_rates_over_the_sliding_window():
    plane = Vehicle()
    msgs = decode([plane.pack(attitude()) for _ in range(100)])
    state = feed_all(MonitorState(), ((m, 0.1 * i) for i, m in enumerate(msgs)))  # 10 Hz for 10 s
    assert state.streams[(1, 1, "ATTITUDE")].rate_hz(9.95, 5.0) == pytest.approx(10.0, abs=0.3)
    assert state.streams[(1, 1, "ATTITUDE")].rate_hz(30.0, 5.0) == 0.0  # silent for 20 s


def test_a_replayed_log_whose_clock_stalls_or_races_keeps_the_monitor_bounded():
    """A log played back gives the monitor its recorded times: 20,000 messages at one time (a clock
    that stalled) or at 4 kHz kept every arrival in the rate window and every error in the trend."""
    from tools.monitor import MAX_RATE_TIMES, MAX_TREND, StreamStats

    plane = Vehicle()
    msgs = decode([plane.pack(attitude()) for _ in range(20)])
    state = feed_all(MonitorState(), ((msgs[i % 20], 100.0) for i in range(20_000)))
    stats = state.streams[(1, 1, "ATTITUDE")]
    assert stats.count == 20_000 and len(stats.times) == 1 and len(state.trend) <= MAX_TREND
    fast = StreamStats(first_s=0.0)
    for k in range(40_000):
        fast.add(k / 4000.0)  # 4 kHz for 10 s: 20,000 arrivals in the 5 s window
        fast.rate_hz(k / 4000.0, 5.0)
    assert len(fast.times) <= MAX_RATE_TIMES
    assert fast.rate_hz(10.0, 5.0) == pytest.approx(4000.0, rel=0.01)


# --- (4) garbage and unexpected input ----------------------------------------------------------
def raw_frame(msg_id: int, payload: bytes, seq: int = 0, sysid: int = 1, compid: int = 1) -> bytes:
    """A MAVLink 2 frame with a valid CRC around an arbitrary payload (random field values)."""
    header = bytes([0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid,
                    msg_id & 0xFF, (msg_id >> 8) & 0xFF, msg_id >> 16])
    crc = mavcrc.x25crc(header[1:] + payload)
    cls = M.mavlink_map.get(msg_id)
    crc.accumulate(bytes([cls.crc_extra if cls is not None else 0]))
    return header + payload + struct.pack("<H", crc.crc)


def test_garbage_unknown_and_malformed_messages_never_crash_it():
    rng = random.Random(4)
    plane = Vehicle()
    buffers = [plane.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, 0, 7, 0, 3)),
               raw_frame(0xABCDE, b"unknown id", seq=1)]
    buffers += [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(200)]
    ids = [0, 1, 30, 36, 74, 83, 93, 251, 253]
    for k in range(600):  # known ids, random payloads: NaN, inf, huge, odd strings and enums
        msg_id = rng.choice(ids)
        size = rng.randrange(1, 60)
        buffers.append(raw_frame(msg_id, bytes(rng.randrange(256) for _ in range(size)), seq=k + 2))
    buffers.append(plane.pack(M.MAVLink_named_value_float_message(0, b"sigma", float("nan"))))
    buffers.append(plane.pack(M.MAVLink_attitude_target_message(0, 0, [0.0, 0.0, 0.0, 0.0], 0, 0, 0, 0)))
    buffers.append(plane.pack(M.MAVLink_statustext_message(4, b"x" * 50, 7, 0)))  # a chunk that never ends
    msgs = decode(buffers)
    kinds = {m.get_type() for m in msgs}
    assert "BAD_DATA" in kinds and "UNKNOWN_703710" in kinds
    odd = [None, object(), 42, SimpleNamespace(get_type=lambda: "ATTITUDE"),
           SimpleNamespace(get_type=lambda: "HEARTBEAT", get_srcSystem=lambda: 1, get_srcComponent=lambda: 1,
                           get_seq=lambda: "x", type="?", custom_mode=None)]
    state = MonitorState()
    for i, m in enumerate([*msgs, *odd]):
        state.feed(m, 0.01 * i)
    state.feed(attitude(), float("nan"))  # even a broken clock
    for width in (120, 80, 40):
        text = screen(state, 10.0, width)
        assert "pitchloop monitor" in text
    assert state.bad_data > 0


def test_sparkline_spans_minimum_to_maximum():
    assert sparkline([0.0, 0.5, 1.0, None]) == "▁▅█ "
    assert sparkline([None, None]) == ""
    assert sparkline([2.0, 2.0]) == "▅▅"


# --- the command --------------------------------------------------------------------------------
def test_monitor_command_headless_with_duration_prints_one_screen(capsys):
    """--duration ends the monitor by itself (a monitor that ignored it would never return), and
    not before the duration has passed; no upper wall-clock bound, which a loaded machine breaks."""
    t0 = time.monotonic()
    assert main(["monitor", f"udpin:127.0.0.1:{free_udp_port()}", "--duration", "0.3"]) == 0
    assert time.monotonic() - t0 >= 0.3
    out = capsys.readouterr().out
    assert "pitchloop monitor" in out and re.search(r"mode\s+" + DASH, out)


def test_a_monitor_on_an_unplugged_serial_device_says_so_until_it_is_plugged_back(tmp_path):
    """A telemetry radio pulled out: the screen says the device is lost (not only "no vehicle"), and the
    monitor opens the device again by itself when it is back."""
    modem = ReplugNullModem(str(tmp_path / "ttyUSB0"))
    session = MonitorSession(f"{modem.dev2},57600", refresh_hz=20.0)
    console = Console(record=True, width=160, file=io.StringIO())

    def text() -> str:
        console.print(session.screen())
        return console.export_text()

    try:
        session.pump_period()
        assert "serial device" not in text()
        modem.unplug()
        for _ in range(10):
            session.pump_period()
        assert f"serial device {modem.dev2},57600 lost: opening it again every 0.5 s" in text()
        modem.replug()
        for _ in range(20):
            session.pump_period()
        assert "serial device" not in text()
        assert session.source.link.counters.device_reopened == 1
    finally:
        session.close()
        modem.close()


def write_tlog(path: Path, span_s: float = 0.6, n: int = 13) -> None:
    plane, t0 = Vehicle(), 1_700_000_000.0
    w = TlogWriter(path)
    w.write(plane.pack(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC,
                                                   M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 102, M.MAV_STATE_CRITICAL, 3)),
            t0)
    for k in range(n):
        w.write(plane.pack(attitude(0.01 * k)), t0 + span_s * (k + 1) / n)
    w.close()


def test_tlog_plays_at_its_recorded_pace(tmp_path):
    path = tmp_path / "flight.tlog"
    write_tlog(path)
    console = Console(record=True, width=120, file=io.StringIO())
    t0 = time.monotonic()
    state = run_monitor(str(path), console=console)
    elapsed = time.monotonic() - t0
    # 0.6 s recorded: played at its pace the last record cannot come before 0.6 s have passed, so
    # only that lower bound is checked (0.5 leaves room for the clock readings' order); an upper
    # bound would be a wall-clock limit that a loaded machine breaks.
    assert elapsed > 0.5, elapsed
    assert state.streams[(1, 1, "ATTITUDE")].count == 13
    text = console.export_text()
    assert re.search(r"mode\s+FAILSAFE", text) and re.search(r"failsafe\s+FAILSAFE", text)
    assert re.search(r"pitch \[deg\]\s+" + re.escape(fmt_deg(0.12)), text)


def test_empty_and_truncated_tlogs_give_a_message_not_a_traceback(tmp_path, capsys):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    assert main(["monitor", str(empty)]) == 2
    assert "empty" in capsys.readouterr().err
    full = tmp_path / "full.tlog"
    write_tlog(full, span_s=0.05)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(full.read_bytes()[:-20])  # the last record cut in the middle
    assert main(["monitor", str(cut)]) == 0
    out = capsys.readouterr().out
    assert re.search(r"ATTITUDE\s+12\s", out), out  # what came before the cut
    assert "truncated" in out and "end of tlog" in out


@pytest.mark.system
def test_ctrl_c_exits_cleanly():
    port = free_udp_port()
    proc = subprocess.Popen([*EXE, "monitor", f"udpin:127.0.0.1:{port}"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Ctrl-C once the monitor is watching, not after a fixed sleep that a loaded machine outlasts
    # mid-import: play a vehicle to it until its ground-station heartbeat (sent from its polling
    # loop, once a second, to the peer it has heard) comes back. The 60 s only ends a wait for a
    # monitor that never answers; it is no limit on how fast it starts.
    plane = Vehicle()
    hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, 0, 0, M.MAV_STATE_ACTIVE, 3)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(0.1)
        answered, deadline = False, time.monotonic() + 60.0
        while not answered and proc.poll() is None and time.monotonic() < deadline:
            s.sendto(plane.pack(hb), ("127.0.0.1", port))
            with contextlib.suppress(TimeoutError):
                got = decode([s.recv(512)])
                answered = any(m.get_type() == "HEARTBEAT" and m.get_srcSystem() == GCS_SYSTEM_ID for m in got)
    assert answered, "the monitor never answered"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)  # a hang guard: CI once took over 10 s here under load
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "pitchloop monitor" in out
