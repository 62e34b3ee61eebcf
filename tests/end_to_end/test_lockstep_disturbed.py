"""The lockstep reliability acceptance flight: the two real processes in lockstep paced at 1 x; during the flight
one datagram holding the byte 0xFD reaches the simulator's port and the autopilot is stopped
(SIGSTOP) for 300 ms. The true-state log must be identical, byte for byte, to the undisturbed
flight's: a stray byte costs no frame, and a stalled flight computer is no outage in lockstep.
(Before: the byte stalled the bridge about 1 s and FAILSAFE took RMS e from 0.0134 to 0.23 deg;
a 138 ms host stall triggered FAILSAFE and pitch jumped from 2.0 to 5.9 deg.)"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from loop_harness import free_udp_port

from tools.demo import stop_child

DURATION_S = 3.0


def _fly(out: Path, disturb: bool) -> tuple[bytes, str]:
    out.mkdir(parents=True, exist_ok=True)
    port = free_udp_port()
    exe = [sys.executable, "-m", "tools.cli"]
    sim = subprocess.Popen([*exe, "sim", "--listen", f"udpin:127.0.0.1:{port}", "--speed", "1",
                            "--duration", repr(DURATION_S), "--true-log", str(out / "true.csv")],
                           stderr=open(out / "sim.log", "w"))  # noqa: SIM115 - closed with the process
    ap = subprocess.Popen([*exe, "autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--exit-idle", "2"],
                          stderr=open(out / "autopilot.log", "w"))  # noqa: SIM115
    try:
        if disturb:
            _wait_for_flight(out / "true.csv", frames=64)  # about 1 s into the flight
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                s.sendto(b"\xfd", ("127.0.0.1", port))
            time.sleep(0.2)
            os.kill(ap.pid, signal.SIGSTOP)
            time.sleep(0.3)
            os.kill(ap.pid, signal.SIGCONT)
        assert sim.wait(120) == 0, (out / "sim.log").read_text()
    finally:
        stop_child(sim)
        stop_child(ap)
    return (out / "true.csv").read_bytes(), (out / "autopilot.log").read_text()


def _wait_for_flight(path: Path, frames: int) -> None:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") > frames:
            return
        time.sleep(0.02)
    raise AssertionError("the flight did not start")


@pytest.mark.system
def test_a_stray_byte_and_a_300_ms_autopilot_stall_leave_the_lockstep_flight_unchanged(tmp_path):
    clean, _ = _fly(tmp_path / "clean", disturb=False)
    disturbed, log = _fly(tmp_path / "disturbed", disturb=True)
    assert clean.count(b"\n") == round(DURATION_S * 64) + 2  # header and frames 0..n
    assert disturbed == clean
    assert "FAILSAFE" not in log and "mode ENGAGED" in log
