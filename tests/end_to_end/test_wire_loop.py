"""End-to-end: the bridge and the flight computer over real loopback UDP and a serial pty pair."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from loop_harness import PtyNullModem, ReplugNullModem, SlowSerialLine, fly, free_udp_port

from autopilot.core.scenario import Scenario
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import ParamTable
from autopilot.vehicle.flight_computer import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, FlightComputer
from autopilot.vehicle.modes import Mode
from autopilot.wire.frames import command_to_control, control_to_command
from autopilot.wire.link import Link
from autopilot.wire.sim_link import SIM_COMPONENT_ID, SIM_SYSTEM_ID, decode_actuator_frame, sensor_frame_messages
from sim_bridge.envelope import get_point
from sim_bridge.world import SimWorld
from tools.closed_loop import run_closed_loop
from tools.demo import true_log_metrics
from tools.logs.reader import iter_records, scan

# In-process against over-the-wire, bit for bit, through the plant's expm-derived matrices:
# CI runs this module again under a second BLAS kernel (.ci/run).
pytestmark = pytest.mark.float_sensitive

STATE_COLUMNS = ("theta_rad", "q_rad_s", "x1_ft_s", "x2_ft_s", "x3_ft", "x4_rad", "x5_rad_s", "v_rad")


def _assert_same_trajectory(log: dict, result) -> None:
    assert np.array_equal(log["theta_rad"], result.theta_rad[0])
    assert np.array_equal(log["q_rad_s"], result.q_rad_s[0])
    assert np.array_equal(log["v_rad"], result.v_rad[0])
    x = np.stack([log[c] for c in STATE_COLUMNS[2:7]], axis=1)
    assert np.array_equal(x, result.x[0])
    # The commands the bridge received are the in-process commands as the wire carries them
    # (float32 of u / 0.446 rad); the final frame is measured only.
    wire_u = control_to_command(command_to_control(result.u_rad[0]))
    assert np.array_equal(log["u_rad"][:-1], wire_u[:-1])


@pytest.mark.parametrize("point, bound_deg", [("a", 0.03), ("b", 0.06)])
def test_lockstep_udp_run_is_bit_identical_to_in_process_run_and_tracks(tmp_path, point, bound_deg):
    run = fly(tmp_path, point=point, seed=3)
    result = run_closed_loop(get_point(point), runs=1, seed=3)
    _assert_same_trajectory(run.log, result)
    metrics = true_log_metrics(run.log, Scenario().engage_s).summary()
    assert metrics["diverged_runs"] == 0
    assert metrics["rms_error_deg"]["mean"] <= bound_deg
    assert run.stats.frames == Scenario().n_frames + 1
    # A loaded machine can delay an answer past the bridge's 20 ms resend: that costs a duplicate
    # answer, never a different flight (the trajectory above is bit-identical either way).
    assert set(run.stats.refused) <= {"duplicate or older answer"}
    assert run.fc.vehicle.counters["sensor_rejected"] == 0


def test_lockstep_udp_run_without_rate_sensors_is_bit_identical_to_in_process_and_keeps_the_true_rate(tmp_path):
    run = fly(tmp_path, point="b", seed=3, rate_sensors=False)
    assert run.fc.decoder.rate_required is False  # a dead gyro would not reject this autopilot's frames
    result = run_closed_loop(get_point("b"), runs=1, seed=3, rate_sensors=False)
    _assert_same_trajectory(run.log, result)
    # the sim link carries the command's own rate, so the bridge's true log scores against the truth
    assert np.array_equal(run.log["dtheta_c_rad_s"][:-1], result.dtheta_c_rad_s[0, :-1].astype(np.float32))
    assert true_log_metrics(run.log, Scenario().engage_s).summary()["rms_error_deg"]["mean"] <= 0.10


def test_lockstep_result_does_not_depend_on_pacing(tmp_path):
    short = Scenario(duration_s=2.5)
    runs = {}
    for label, speed in (("1x", 1.0), ("10x", 10.0), ("unpaced", None)):
        d = tmp_path / label
        d.mkdir()
        runs[label] = fly(d, point="a", seed=5, scenario=short, speed=speed).log
    for label in ("1x", "10x"):
        for column in (*STATE_COLUMNS, "u_rad", "theta_c_rad"):
            assert np.array_equal(runs[label][column], runs["unpaced"][column]), (label, column)


def test_serial_link_over_a_pty_pair_completes_the_paper_scenario(tmp_path):
    modem = PtyNullModem()
    try:
        run = fly(tmp_path, point="a", seed=1, urls=(f"{modem.dev1},115200", f"{modem.dev2},115200"))
    finally:
        modem.close()
    result = run_closed_loop(get_point("a"), runs=1, seed=1)
    _assert_same_trajectory(run.log, result)
    assert run.stats.frames == Scenario().n_frames + 1


class _LosePressure:
    """A serial line that corrupts one byte of every 5th SCALED_PRESSURE the simulator sends (its CRC
    then fails), leaving the rest of the frame, ATTITUDE included, intact: on a serial line a frame's
    messages are lost one by one, never as one datagram."""

    HEADER = bytes([SIM_SYSTEM_ID, SIM_COMPONENT_ID, 29, 0, 0])  # sysid, compid, msgid 29 (24 bits)

    def __init__(self) -> None:
        self.seen = self.corrupted = 0

    def __call__(self, data: bytes, to_autopilot: bool) -> bytes:
        if not to_autopilot:
            return data
        out = bytearray(data)
        i = out.find(self.HEADER)
        while i >= 5:
            if out[i - 5] == 0xFD:
                self.seen += 1
                if self.seen % 5 == 0:
                    out[i + 5] ^= 0xFF  # the first payload byte
                    self.corrupted += 1
            i = out.find(self.HEADER, i + 1)
        return bytes(out)


def test_lockstep_serial_flight_that_loses_pressure_messages_is_the_flight_without_loss(tmp_path):
    """A frame whose SCALED_PRESSURE was lost on the line is not flown on the last frame's pressure
    (16 ms older, so different air data and gains): in lockstep the autopilot waits for the bridge's
    whole resend, and the flight is bit for bit the in-process one."""
    line = _LosePressure()
    modem = PtyNullModem(line)
    try:
        run = fly(tmp_path, point="a", seed=1, urls=(f"{modem.dev1},115200", f"{modem.dev2},115200"))
    finally:
        modem.close()
    # 641 frames: every 5th pressure is lost, so about 128 frames wait for a resend (its copy may be hit too)
    assert line.corrupted >= 100
    assert run.fc.decoder.stats.reasons["SCALED_PRESSURE of the frame lost: waiting for its resend"] >= 100
    assert run.stats.resends >= 100
    _assert_same_trajectory(run.log, run_closed_loop(get_point("a"), runs=1, seed=1))
    assert run.stats.frames == Scenario().n_frames + 1
    assert run.fc.vehicle.counters["sensor_rejected"] == 0


def test_lockstep_over_a_57600_baud_line_resends_few_frames_and_flies_the_same_flight(tmp_path):
    """At 57600 baud (5760 bytes/s) a frame (about 62 bytes) and its answer (about 93) take at least 27 ms
    on the line, more than the 20 ms resend floor: a fixed 20 ms timer resent every frame (and the copies
    queued behind it). The resend interval follows the measured round trip, so only the first frames,
    before it is measured, are resent."""
    modem = SlowSerialLine(5760.0)
    short = Scenario(duration_s=2.5)
    try:
        run = fly(tmp_path, point="a", seed=1, scenario=short,
                  urls=(f"{modem.dev1},57600", f"{modem.dev2},57600"))
    finally:
        modem.close()
    assert run.stats.frames == short.n_frames + 1
    assert run.stats.resends < run.stats.frames / 4
    assert run.fc.vehicle.mode != Mode.FAILSAFE and run.fc.vehicle.counters.get("mode_failsafe", 0) == 0
    _assert_same_trajectory(run.log, run_closed_loop(get_point("a"), runs=1, seed=1, scenario=short))


@pytest.mark.system
def test_real_time_loop_with_20_percent_drops_each_way_holds_at_point_a(tmp_path):
    run = fly(tmp_path, point="a", seed=2, realtime=True, drop=0.2, scenario=Scenario(duration_s=6.0))
    # 385 frames with a 20 % chance each: far more than 30 are dropped each way (binomial mean 77).
    assert run.stats.sent_dropped > 30
    assert run.stats.received_dropped > 30
    theta_c = np.where(np.isfinite(run.log["theta_c_rad"]), run.log["theta_c_rad"], run.log["theta_rad"])
    engaged = run.log["time_s"] >= 2.5
    err_deg = np.degrees(np.abs(run.log["theta_rad"] - theta_c))[engaged]
    assert err_deg.max() < 1.0  # far from the 10 deg divergence limit; the nominal max is ~0.1 deg
    assert run.fc.vehicle.counters["sensor_frames"] < Scenario(duration_s=6.0).n_frames


def test_failsafe_on_stale_sensors_servo_neutral_then_recovers_after_good_frames(tmp_path):
    """Frames stop for 250 ms (> FS_TIMEOUT_MS = 100): failsafe with a neutral servo; after
    FS_RECOVER_N = 32 good frames the loop engages again."""
    port = free_udp_port()
    sim = Link(f"udpin:127.0.0.1:{port}", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    ap = Link(f"udpout:127.0.0.1:{port}", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID)
    params = ParamTable()
    fc = FlightComputer(ap, PitchLoop(params), Scenario(), params)
    world = SimWorld(get_point("a"), 1, "none", 0, x0=Scenario().initial_state()[None, :])
    fc.poll(0.0)  # heartbeat: the bridge side learns the autopilot's address
    assert sim.wait(2.0) and sim.recv_all()

    def exchange() -> float:
        sim.send_many(sensor_frame_messages(world.sensor_frame()))
        fc.poll(0.5)
        while True:
            frames = [decode_actuator_frame(m) for m in sim.recv_all()]
            frames = [f for f in frames if f is not None]
            if frames:
                world.advance(frames[-1].command)
                return float(frames[-1].command.u_rad)
            assert sim.wait(2.0)

    try:
        for _ in range(150):
            exchange()
        assert fc.vehicle.mode == Mode.ENGAGED
        time.sleep(0.25)
        fc.poll(0.0)
        assert fc.vehicle.mode == Mode.FAILSAFE
        assert "no sensor frame" in fc.vehicle.failsafe_reason
        u_failsafe = [exchange() for _ in range(31)]
        assert u_failsafe == [0.0] * 31  # neutral until FS_RECOVER_N good frames
        assert fc.vehicle.mode == Mode.FAILSAFE
        exchange()
        assert fc.vehicle.mode == Mode.ENGAGED
        assert exchange() != 0.0
    finally:
        sim.close()
        ap.close()


@pytest.mark.system
def test_demo_runs_both_processes_over_udp_and_exits_cleanly(tmp_path):
    out = tmp_path / "demo"
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--point", "a", "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "RMS theta error" in proc.stdout
    for name in ("sim.tlog", "autopilot-sim.tlog", "true_state.csv", "demo.png", "summary.json"):
        assert (out / name).stat().st_size > 0, name


def _demo_in_flight(tmp_path) -> subprocess.Popen:
    """A paced demo in its own process group, once its flight has been logging for a second."""
    proc = subprocess.Popen([sys.executable, "-m", "tools.cli", "demo", "--speed", "1", "--out", str(tmp_path / "d")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    deadline = time.monotonic() + 60
    while not (tmp_path / "d" / "true_state.csv").exists() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    return proc


def _nothing_left_of(proc: subprocess.Popen) -> None:
    time.sleep(0.5)
    with pytest.raises(ProcessLookupError):
        os.killpg(proc.pid, 0)  # no process of the group is left


@pytest.mark.system
def test_ctrl_c_on_the_demo_stops_both_children(tmp_path):
    """SIGINT to the demo's process group (what a terminal's Ctrl-C does) leaves nothing running."""
    proc = _demo_in_flight(tmp_path)
    os.killpg(proc.pid, signal.SIGINT)
    proc.wait(30)
    _nothing_left_of(proc)


@pytest.mark.system
def test_a_kill_of_the_demo_alone_stops_both_children(tmp_path):
    """SIGTERM to the demo's process only (`kill PID`): it stops its children before it ends (143)."""
    proc = _demo_in_flight(tmp_path)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 143
    _nothing_left_of(proc)


@pytest.mark.system
def test_demo_refuses_an_unknown_point_before_starting_a_child(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--point", "zz", "--out", str(tmp_path / "d")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert "pitchloop demo: error: unknown flight point 'zz'" in proc.stderr
    assert not (tmp_path / "d").exists()


@pytest.mark.system
def test_demo_reports_a_child_that_dies(tmp_path):
    """An autopilot that cannot start (a ground-station link it refuses) is reported in one
    line with the child's own error, exit code 1."""
    proc = subprocess.run([sys.executable, "-m", "tools.cli", "demo", "--gcs", "nowhere", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("pitchloop demo: error: autopilot exited early with code 2 "
                                                   "(pitchloop autopilot: error: argument --gcs:"), proc.stderr


def test_unplugged_serial_sim_link_fails_safe_says_so_and_flies_again_when_plugged_back(tmp_path):
    """The simulator's USB serial adapter is pulled out mid-flight and put back: the autopilot says the
    device is lost, fails safe on the silence (servo neutral), sleeps instead of spinning on the dead
    device, opens it again when it returns, and engages again after FS_RECOVER_N good frames."""
    modem = ReplugNullModem(str(tmp_path / "ttyUSB0"))
    sim = Link(f"{modem.dev1},115200", SIM_SYSTEM_ID, SIM_COMPONENT_ID)
    ap = Link(f"{modem.dev2},115200", AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID, name="sim")
    params = ParamTable()
    texts: list[str] = []
    fc = FlightComputer(ap, PitchLoop(params), Scenario(), params, log=texts.append)
    world = SimWorld(get_point("a"), 1, "none", 0, x0=Scenario().initial_state()[None, :])

    def exchange() -> float:
        sim.send_many(sensor_frame_messages(world.sensor_frame()))
        for _ in range(100):
            fc.poll(0.02)
            frames = [f for f in (decode_actuator_frame(m) for m in sim.recv_all()) if f is not None]
            if frames:
                world.advance(frames[-1].command)
                return float(frames[-1].command.u_rad)
        raise AssertionError("no answer to a frame in 2 s")

    try:
        for _ in range(200):
            exchange()
        assert fc.vehicle.mode == Mode.ENGAGED
        modem.unplug()
        cpu0 = time.process_time()
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            sim.send_many(sensor_frame_messages(world.sensor_frame()))  # lost on the unplugged line
            fc.poll(0.005)
        cpu_s = time.process_time() - cpu0
        assert fc.vehicle.mode == Mode.FAILSAFE and fc.vehicle.u_rad == 0.0
        assert any("simulator silent" in t and "link lost" in t for t in texts)
        assert ap.counters.device_lost == 1 and ap.counters.rx_bad == 0
        assert cpu_s < 0.75  # about 1.5 s of CPU when it spun on the dead device
        lost = [t for t in texts if "serial device" in t]
        assert len(lost) == 1 and f"{modem.dev2} lost" in lost[0]

        modem.replug()
        for _ in range(100):  # opening a device flushes its input: frames before that are lost
            fc.poll(0.02)
            if not ap.device_lost:
                break
        u = [exchange() for _ in range(60)]
        assert ap.counters.device_reopened == 1
        assert any(t == f"sim link: serial device {modem.dev2} open again" for t in texts)
        assert fc.vehicle.mode == Mode.ENGAGED
        assert u[0] == 0.0 and u[-1] != 0.0  # neutral until it engaged again
    finally:
        sim.close()
        ap.close()
        modem.close()


@pytest.mark.system
def test_sigterm_to_the_sim_closes_its_logs_with_every_frame_flown(tmp_path):
    """`kill PID` of `pitchloop sim` mid-flight: exit 143 with a line that says so, and the true-state log
    and the tlog closed whole (no row cut short, nothing held in a buffer lost), as Ctrl-C does."""
    port = free_udp_port()
    exe = [sys.executable, "-m", "tools.cli"]
    ap = subprocess.Popen([*exe, "autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--exit-idle", "5"],
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    true_log, tlog = tmp_path / "true_state.csv", tmp_path / "sim.tlog"
    sim = subprocess.Popen([*exe, "sim", "--listen", f"udpin:127.0.0.1:{port}", "--realtime", "--duration", "60",
                            "--true-log", str(true_log), "--tlog", str(tlog)],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not (true_log.exists() and true_log.stat().st_size > 0) and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(1.5)
        sim.send_signal(signal.SIGTERM)
        assert sim.wait(30) == 143
        assert "terminated (SIGTERM); logs closed" in sim.stderr.read()
    finally:
        for proc in (sim, ap):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    rows = true_log.read_text().splitlines()
    header = rows[0].split(",")
    assert len(rows) > 64 and all(len(r.split(",")) == len(header) for r in rows[1:])
    assert scan(tlog).problems() == []
    # Every frame of a row was sent, and logged, before the row was written: the tlog's buffer reached the file.
    assert sum(1 for _ in iter_records(tlog, types=["ATTITUDE"])) >= len(rows) - 1
