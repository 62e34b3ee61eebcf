"""Two cases of ``bench/bench_reliability.py``: a ground-station flood during a real-time
flight, and a lockstep simulator killed and replaced mid-flight.

``flood``: the paper scenario at point a in real time (``tools.demo.run_demo``, the two processes),
with a ground-station link (``udpin``) that a raw socket floods with PARAM_REQUEST_LIST from system
SYSID at RATE datagrams/s for DURATION s from 1 s after the start; against the same flight without the
flood. Reported: failsafes, RMS e, the bytes the flooding address sent and got back, the autopilot's
shed counter (its exit line).

``restart``: ``pitchloop autopilot`` with a ground-station link, a lockstep ``pitchloop sim --speed 1``;
4 s in, the simulator is killed (SIGKILL). A ground-station client times, from the kill, the first
HEARTBEAT in FAILSAFE and the first SERVO_OUTPUT_RAW at neutral (1500 us); then a new simulator flies
the paper scenario from its clock's 0 to its end, and the client sees ENGAGED again. No restart of the
autopilot.
"""

from __future__ import annotations

import contextlib
import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

from autopilot.vehicle.modes import Mode, mode_from_custom
from autopilot.wire.link import MAVLINK as M
from autopilot.wire.link import Link
from autopilot.wire.sim_link import SIM_PWM
from sim_bridge.bridge import read_true_log
from sim_bridge.envelope import get_point
from tools.demo import free_udp_port, run_demo, stop_child, true_log_metrics
from tools.flight_setup import FlightSetup

EXE = [sys.executable, "-m", "tools.cli"]


def _flood(port: int, sysid: int, rate_hz: float, duration_s: float, start_s: float, result: dict) -> None:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=190)
    packet = mav.param_request_list_encode(1, 1).pack(mav)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    sent = got = n = 0
    time.sleep(start_s)
    t0 = time.monotonic()
    try:
        while (now := time.monotonic()) - t0 < duration_s:
            due = int((now - t0) * rate_hz)
            while n < due:
                try:
                    sock.sendto(packet, ("127.0.0.1", port))
                    sent += len(packet)
                except (BlockingIOError, ConnectionRefusedError):
                    pass
                n += 1
            try:
                while True:
                    got += len(sock.recv(65536))
            except (BlockingIOError, ConnectionRefusedError):
                pass
            time.sleep(0.002)
        end = time.monotonic() + 0.5  # what the flood triggered that is still on its way
        while time.monotonic() < end:
            try:
                got += len(sock.recv(65536))
            except (BlockingIOError, ConnectionRefusedError):
                time.sleep(0.01)
    finally:
        sock.close()
    result.update(requests=n, bytes_sent=sent, bytes_back=got, wall_s=time.monotonic() - t0)


def _flight(out: Path, flood: dict | None) -> dict:
    port = free_udp_port()
    result: dict = {}
    thread = None
    if flood is not None:
        thread = threading.Thread(target=_flood, args=(port, flood["sysid"], flood["rate_hz"], flood["duration_s"],
                                                       flood["start_s"], result), daemon=True)
        thread.start()
    rec = run_demo(out, FlightSetup(get_point("a")), realtime=True, gcs=[f"udpin:127.0.0.1:{port}"])
    if thread is not None:
        thread.join()
    log = (out / "autopilot.log").read_text()
    shed = re.search(r"(\d+) ground-station requests shed", log)
    return {"rms_e_deg": rec["metrics"]["rms_error_deg"]["mean"], "modes": rec["autopilot_modes"],
            "failsafes": sum("FAILSAFE" in m for m in rec["autopilot_modes"]),
            "shed": int(shed.group(1)) if shed else None, "flood": result}


def flood_case(out: Path, sysids=(77, 255), rate_hz: float = 5000.0, duration_s: float = 8.0) -> dict:
    """The undisturbed real-time flight, then one flooded from each system id."""
    results = {"clean": _flight(out / "clean", None)}
    print(f"flood: undisturbed real-time flight at a: RMS e {results['clean']['rms_e_deg']:.4f} deg, "
          f"failsafes {results['clean']['failsafes']}", flush=True)
    for sysid in sysids:
        r = _flight(out / f"flood{sysid}", {"sysid": sysid, "rate_hz": rate_hz, "duration_s": duration_s,
                                             "start_s": 1.0})
        f = r["flood"]
        r["rms_ratio"] = r["rms_e_deg"] / results["clean"]["rms_e_deg"]
        r["bytes_ratio"] = f["bytes_back"] / f["bytes_sent"] if f.get("bytes_sent") else None
        results[f"sysid{sysid}"] = r
        print(f"flood from system {sysid}: {f['requests']} PARAM_REQUEST_LIST in {f['wall_s']:.1f} s; "
              f"failsafes {r['failsafes']}; RMS e {r['rms_e_deg']:.4f} deg ({r['rms_ratio']:.2f} x); "
              f"bytes back {f['bytes_back']} for {f['bytes_sent']} sent ({r['bytes_ratio']:.3f} x); "
              f"shed {r['shed']}", flush=True)
    return results


class _Watcher:
    """A ground-station client: the autopilot's HEARTBEAT mode and SERVO_OUTPUT_RAW, timestamped."""

    def __init__(self, port: int) -> None:
        self.link = Link(f"udpout:127.0.0.1:{port}", 255, 190)
        self.events: list[tuple[float, str, object]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with contextlib.suppress(OSError):  # refused while the vehicle's port is down
                    self.link.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                next_hb = now + 0.5
            if self.link.wait(0.01):
                for msg in self.link.recv_all():
                    t = time.monotonic()
                    if msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1:
                        self.events.append((t, "mode", mode_from_custom(msg.custom_mode)))
                    elif msg.get_type() == "SERVO_OUTPUT_RAW" and msg.get_srcSystem() == 1:
                        self.events.append((t, "servo_us", msg.servo2_raw))

    def first(self, kind: str, after_s: float, pred) -> float | None:
        return next((t for t, k, v in self.events if k == kind and t >= after_s and pred(v)), None)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.link.close()


def restart_case(out: Path, kill_after_s: float = 4.0) -> dict:
    """Kill a lockstep simulator at --speed 1 ``kill_after_s`` into its flight (2 s after it engaged); a new
    one flies the scenario to its end."""
    out.mkdir(parents=True, exist_ok=True)
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    ap_cmd = [*EXE, "autopilot", "--sim", f"udpout:127.0.0.1:{sim_port}", "--gcs", f"udpin:127.0.0.1:{gcs_port}"]

    def sim_cmd(tag: str) -> list[str]:
        return [*EXE, "sim", "--listen", f"udpin:127.0.0.1:{sim_port}", "--point", "a", "--speed", "1",
                "--true-log", str(out / f"true_state_{tag}.csv")]

    with open(out / "autopilot.log", "w") as ap_err, open(out / "sim1.log", "w") as s1, \
            open(out / "sim2.log", "w") as s2:
        ap = subprocess.Popen(ap_cmd, stderr=ap_err)
        watcher = _Watcher(gcs_port)
        first = second = None
        try:
            started = time.monotonic()
            first = subprocess.Popen(sim_cmd("first"), stderr=s1)
            deadline = started + 60.0
            while watcher.first("mode", started, lambda m: m == Mode.ENGAGED) is None and time.monotonic() < deadline:
                time.sleep(0.05)  # engaged at 2 s of the flight (the processes' start-up aside)
            time.sleep(kill_after_s - 2.0)
            killed = time.monotonic()
            first.send_signal(signal.SIGKILL)
            first.wait()
            time.sleep(2.0)
            failsafe = watcher.first("mode", killed, lambda m: m == Mode.FAILSAFE)
            neutral = watcher.first("servo_us", killed, lambda us: us == SIM_PWM.trim_us)
            restarted = time.monotonic()
            second = subprocess.Popen(sim_cmd("second"), stderr=s2)
            second_rc = second.wait(120)
            time.sleep(0.5)
            engaged_again = watcher.first("mode", restarted, lambda m: m == Mode.ENGAGED)
            alive = ap.poll() is None
        finally:
            watcher.close()
            for child in (first, second, ap):
                if child is not None:
                    stop_child(child)
    log = read_true_log(out / "true_state_second.csv")
    summary = true_log_metrics(log, 2.0).summary()
    result = {"failsafe_after_kill_s": None if failsafe is None else failsafe - killed,
              "neutral_after_kill_s": None if neutral is None else neutral - killed,
              "second_sim_exit": second_rc, "second_frames": int(log["frame"].size),
              "engaged_again_after_start_s": None if engaged_again is None else engaged_again - restarted,
              "second_rms_e_deg": summary["rms_error_deg"]["mean"],
              "autopilot_alive_at_end": alive}
    print("restart: " + json.dumps(result), flush=True)
    return result


def autopilot_restart_case(out: Path, kill_after_s: float = 4.0, down_s: float = 1.0) -> dict:
    """The other end: the autopilot killed (SIGKILL) mid-flight under a lockstep simulator at --speed 1, a new
    autopilot started ``down_s`` later; the simulator resends the frame it waits on and flies on with it."""
    out.mkdir(parents=True, exist_ok=True)
    port, gcs_port = free_udp_port(), free_udp_port()
    sim = [*EXE, "sim", "--listen", f"udpin:127.0.0.1:{port}", "--point", "a", "--speed", "1",
           "--true-log", str(out / "true_state.csv")]

    def autopilot() -> list[str]:
        return [*EXE, "autopilot", "--sim", f"udpout:127.0.0.1:{port}", "--gcs", f"udpin:127.0.0.1:{gcs_port}",
                "--exit-idle", "2"]

    with open(out / "sim.log", "w") as s, open(out / "autopilot1.log", "w") as a1, \
            open(out / "autopilot2.log", "w") as a2:
        watcher = _Watcher(gcs_port)
        started = time.monotonic()
        child = subprocess.Popen(sim, stderr=s)
        first = subprocess.Popen(autopilot(), stderr=a1)
        second = None
        try:
            while watcher.first("mode", started, lambda m: m == Mode.ENGAGED) is None \
                    and time.monotonic() < started + 60.0:
                time.sleep(0.05)
            time.sleep(kill_after_s - 2.0)
            first.send_signal(signal.SIGKILL)
            first.wait()
            time.sleep(down_s)
            restarted = time.monotonic()
            second = subprocess.Popen(autopilot(), stderr=a2)
            sim_rc = child.wait(120)
            engaged = watcher.first("mode", restarted, lambda m: m == Mode.ENGAGED)
        finally:
            watcher.close()
            for c in (child, first, second):
                if c is not None:
                    stop_child(c)
    line = (out / "sim.log").read_text().strip().splitlines()[-1]
    result = {"sim_exit": sim_rc, "engaged_after_new_autopilot_s": None if engaged is None else engaged - restarted,
              "sim_line": line}
    print("autopilot restart: " + json.dumps(result), flush=True)
    return result
