"""Real ground stations, from the registry, against ``pitchloop demo``: MAVSDK-Python with its defaults
(system 245) and MAVProxy with its defaults (255), as a drone developer would connect them.

Each test flies the demo in real time (``--speed 1``) with one ground-station link to the client.
What each client can and cannot do with a generic autopilot is in docs/gcs.md ("Clients").
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from paths import ROOT

from tools.demo import free_udp_port, stop_child

DEMO_S = 25.0
"""Flight time of the demo: long enough for every step, the clients' connect sequences included."""


def start_demo(tmp_path: Path, port: int) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tools.cli", "demo", "--speed", "1", "--duration", str(DEMO_S),
                             "--noise", "none", "--gcs", f"udpout:127.0.0.1:{port}", "--out", str(tmp_path / "demo")],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


async def until(read, ok, timeout_s: float = 10.0):
    """Poll ``read()`` (a coroutine function) until ``ok(value)``; the last value."""
    deadline = time.monotonic() + timeout_s
    value = await read()
    while not ok(value) and time.monotonic() < deadline:
        await asyncio.sleep(0.1)
        value = await read()
    return value


@pytest.mark.system
def test_mavsdk_with_its_defaults_discovers_reads_arms_and_sets_parameters(tmp_path):
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.asyncio.mavsdk import Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.param import ParamAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    async def fly(port: int) -> dict:
        config = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        async with Mavsdk(config) as m:
            await m.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=20.0)
            assert system is not None, "no autopilot discovered"
            param, telemetry, action = ParamAsync(system), TelemetryAsync(system), ActionAsync(system)
            out = {"system_id": await system.get_system_id()}
            out["attitude"] = await until(telemetry.attitude_euler, lambda a: a.timestamp_us > 0)
            out["fs_timeout"] = await param.get_param_int("FS_TIMEOUT_MS")
            await param.set_param_int("FS_TIMEOUT_MS", 150)
            out["fs_timeout_set"] = await param.get_param_int("FS_TIMEOUT_MS")
            await param.set_param_float("PTCH_LAMBDA", 7.5)
            out["lambda_set"] = await param.get_param_float("PTCH_LAMBDA")
            out["health"] = await until(telemetry.health, lambda h: h.is_armable)
            await action.disarm()
            out["disarmed"] = await until(telemetry.armed, lambda a: not a)
            out["health_disarmed"] = await telemetry.health()
            await action.arm()
            out["armed"] = await until(telemetry.armed, bool)
            return out

    port = free_udp_port()
    demo = start_demo(tmp_path, port)
    try:
        got = asyncio.run(asyncio.wait_for(fly(port), 60.0))
    finally:
        stop_child(demo)
    assert got["system_id"] == 1 and math.isfinite(got["attitude"].pitch_deg)
    assert (got["fs_timeout"], got["fs_timeout_set"], got["lambda_set"]) == (100, 150, 7.5)
    assert got["disarmed"] is False and got["armed"] is True
    for health in (got["health"], got["health_disarmed"]):
        assert health.is_armable and health.is_gyrometer_calibration_ok
        # no accelerometer, magnetometer, position estimate or home: none claimed
        assert not (health.is_accelerometer_calibration_ok or health.is_magnetometer_calibration_ok
                    or health.is_local_position_ok or health.is_global_position_ok or health.is_home_position_ok)


class Console:
    """MAVProxy's console on pipes: send a line, wait for a line of output printed since the last send."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "PYTHONPATH": str(ROOT)}
        self.proc = subprocess.Popen(args, cwd=cwd, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        self.seen: list[str] = []
        self.mark = 0
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def send(self, command: str) -> None:
        self.mark = len(self.seen)
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def expect(self, text: str, timeout_s: float = 15.0) -> str:
        """The first line holding ``text`` since the last send (or the start), waiting for it."""
        deadline = time.monotonic() + timeout_s
        i = self.mark
        while True:
            for line in self.seen[i:]:
                if text in line:
                    return line
            i = len(self.seen)
            if time.monotonic() > deadline:
                raise AssertionError(f"MAVProxy never printed {text!r}; it printed:\n" + "\n".join(self.seen[-40:]))
            with contextlib.suppress(queue.Empty):
                self.seen.append(self.lines.get(timeout=0.1))


@pytest.mark.system
def test_mavproxy_sets_modes_by_name_arms_and_sets_parameters(tmp_path):
    pytest.importorskip("MAVProxy")
    mavproxy = Path(sys.executable).with_name("mavproxy.py")
    port = free_udp_port()
    demo = start_demo(tmp_path, port)
    console = Console([sys.executable, str(mavproxy), "--master", f"udpin:127.0.0.1:{port}",
                       "--load-module", "tools.mavproxy_pitchloop", "--state-basedir", str(tmp_path)], tmp_path)
    try:
        console.expect("Received 38 parameters", 20.0)
        console.expect("ARMED", 20.0)  # the demo's scenario engages at t = 2 s
        console.send("mode MANUAL")  # ArduPlane's custom mode 0: no mode of this vehicle
        console.expect("DO_SET_MODE: DENIED")
        console.send("mode STANDBY")
        console.expect("DO_SET_MODE: ACCEPTED")
        console.expect("DISARMED")
        console.send("arm throttle")
        console.expect("COMPONENT_ARM_DISARM: ACCEPTED")
        console.expect("ARMED")
        console.send("mode FAILSAFE")  # the vehicle's own verdict, never a request
        console.expect("DO_SET_MODE: DENIED")
        console.send("param set PTCH_LAMBDA 7.5")
        shown = []
        for _ in range(20):  # until the vehicle's echo has reached MAVProxy's table
            console.send("param show PTCH_LAMBDA")
            shown.append(float(console.expect("PTCH_LAMBDA ").split()[-1]))
            if shown[-1] == 7.5:
                break
            time.sleep(0.25)
        assert shown[-1] == 7.5, shown
        console.send("param show FS_TIMEOUT_MS")  # an INT32, bytewise: the module has MAVProxy decode it
        assert console.expect("FS_TIMEOUT_MS ").split()[-1] == "100"
        console.send("param set FS_TIMEOUT_MS 150")
        shown = []
        for _ in range(20):
            console.send("param show FS_TIMEOUT_MS")
            shown.append(console.expect("FS_TIMEOUT_MS ").split()[-1])
            if shown[-1] == "150":
                break
            time.sleep(0.25)
        assert shown[-1] == "150", shown
        saved = tmp_path / "saved.parm"
        console.send(f"param save {saved}")
        console.expect("Saved")
        from autopilot.params import PARAM_BY_NAME
        from autopilot.vehicle.param_file import read_param_file

        stored = read_param_file(saved, PARAM_BY_NAME)  # what `pitchloop autopilot --params` would read
        assert (stored["FS_TIMEOUT_MS"], stored["WD_ENABLE"], stored["PTCH_LAMBDA"]) == (150.0, 1.0, 7.5)
        console.send("disarm")
        console.expect("DISARMED")
    finally:
        console.proc.kill()  # a client: nothing of its own to save (its tlog is not asserted on)
        console.proc.wait(10)
        stop_child(demo)
    log = (tmp_path / "demo" / "autopilot.log").read_text()
    assert "mode STANDBY: ground station command" in log and "mode ENGAGED: ground station command" in log
    assert "FAILSAFE" not in log
