"""A pymavlink ground station against the real autopilot process flying the real bridge."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import pytest
from loop_harness import free_udp_port
from pymavlink import mavutil

from autopilot.params import PARAM_SPECS
from autopilot.vehicle.modes import Mode, custom_mode
from autopilot.wire.link import MAVLINK, Link
from tools.demo import stop_child

GCS_SYSID = 255


def _wait(link: Link, kind: str, timeout_s: float = 10.0, where=lambda m: True):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.wait(0.05)
        for m in link.recv_all():
            if m.get_type() == kind and where(m):
                return m
    raise AssertionError(f"no {kind} within {timeout_s} s")


@pytest.fixture
def flying(tmp_path):
    """sim (lockstep paced at 1x) + autopilot as OS processes, and a GCS link listening for the autopilot."""
    sim_port, gcs_port = free_udp_port(), free_udp_port()
    gcs = Link(f"udpin:127.0.0.1:{gcs_port}", GCS_SYSID, 190)
    exe = [sys.executable, "-m", "tools.cli"]
    sim = subprocess.Popen([*exe, "sim", "--listen", f"udpin:127.0.0.1:{sim_port}", "--point", "a", "--speed", "1",
                            "--duration", "10"], stderr=subprocess.DEVNULL)
    ap = subprocess.Popen([*exe, "autopilot", "--sim", f"udpout:127.0.0.1:{sim_port}",
                           "--gcs", f"udpout:127.0.0.1:{gcs_port}", "--tlog-dir", str(tmp_path)],
                          stderr=subprocess.DEVNULL)
    try:
        yield gcs, tmp_path
    finally:
        for p in (sim, ap):
            stop_child(p)
        gcs.close()


@pytest.mark.system
def test_ground_station_sees_one_fixed_wing_lists_sets_params_and_reads_the_tlog(flying):
    gcs, tlog_dir = flying
    # the first one waits on the processes' start-up (imports), which a loaded machine stretches: a wide bound
    hb = _wait(gcs, "HEARTBEAT", timeout_s=60.0, where=lambda m: m.get_srcSystem() == 1)
    assert hb.get_srcComponent() == 1
    assert hb.type == MAVLINK.MAV_TYPE_FIXED_WING and hb.autopilot == MAVLINK.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode & MAVLINK.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & MAVLINK.MAV_MODE_FLAG_HIL_ENABLED

    gcs.send(gcs.mav.param_request_list_encode(1, 1))
    seen: dict[int, str] = {}
    deadline = time.monotonic() + 10
    while len(seen) < len(PARAM_SPECS) and time.monotonic() < deadline:
        gcs.wait(0.05)
        for m in gcs.recv_all():
            if m.get_type() == "PARAM_VALUE":
                assert m.param_count == len(PARAM_SPECS)
                seen[m.param_index] = m.param_id
    assert sorted(seen) == list(range(len(PARAM_SPECS)))
    assert sorted(seen.values()) == sorted(p.name for p in PARAM_SPECS)

    # Wait until engaged (the scenario engages at 2 s), then bound the pitch command to 1 deg,
    # below the ramp's 2 deg target: the bound closes to it at PTCH_CMD_RATE (a ramp, not a step)
    # and ATTITUDE_TARGET must then show the new bound.
    _wait(gcs, "HEARTBEAT", 10, lambda m: m.get_srcSystem() == 1 and m.custom_mode == custom_mode(Mode.ENGAGED))
    cmd_max = math.radians(1.0)
    gcs.send(gcs.mav.param_set_encode(1, 1, b"PTCH_CMD_MAX", cmd_max, MAVLINK.MAV_PARAM_TYPE_REAL32))
    echo = _wait(gcs, "PARAM_VALUE", where=lambda m: m.param_id == "PTCH_CMD_MAX")
    assert echo.param_value == pytest.approx(cmd_max, rel=1e-6)

    def pitch_of(m) -> float:
        w, x, y, z = m.q
        return math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))

    target = _wait(gcs, "ATTITUDE_TARGET", where=lambda m: abs(pitch_of(m) - cmd_max) < 1e-4)
    assert pitch_of(target) == pytest.approx(cmd_max, abs=1e-4)

    gcs.send(gcs.mav.param_set_encode(1, 1, b"PTCH_CMD_MAX", 5.0, MAVLINK.MAV_PARAM_TYPE_REAL32))
    echo = _wait(gcs, "PARAM_VALUE", where=lambda m: m.param_id == "PTCH_CMD_MAX")
    assert echo.param_value == pytest.approx(cmd_max, rel=1e-6)  # rejected: the old value echoed

    gcs.send(gcs.mav.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = _wait(gcs, "COMMAND_ACK", where=lambda m: m.command == 31337)
    assert ack.result == MAVLINK.MAV_RESULT_UNSUPPORTED

    # The autopilot's tlog of this link, read back with pymavlink (flushed within a second).
    time.sleep(1.2)
    log = mavutil.mavlink_connection(str(tlog_dir / "autopilot-gcs0.tlog"))
    kinds: dict[str, int] = {}
    while (m := log.recv_match()) is not None:
        kinds[m.get_type()] = kinds.get(m.get_type(), 0) + 1
    assert kinds.get("HEARTBEAT", 0) >= 2
    assert kinds.get("PARAM_VALUE", 0) >= len(PARAM_SPECS) + 2
    assert kinds.get("PARAM_SET", 0) == 2 and kinds.get("COMMAND_LONG", 0) == 1
