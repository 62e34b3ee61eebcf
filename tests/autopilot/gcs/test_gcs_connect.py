"""The rest of a ground station's connect sequence: arming, home, time, time sync, telemetry rates."""

from __future__ import annotations

import argparse

import pytest
from test_gcs_link import Rig, flying_vehicle

from autopilot.vehicle.modes import Mode
from autopilot.vehicle.state import SetMode
from autopilot.wire.link import MAVLINK as M
from tools.cli.options import telemetry_rate


@pytest.fixture
def rig():
    r = Rig(vehicle=flying_vehicle())
    yield r
    r.close()


def test_arm_and_disarm_are_engage_and_standby_requests(rig):
    """MAVProxy's `arm throttle` and `disarm` (COMPONENT_ARM_DISARM 1 and 0; 21196 is `disarm force`)."""
    for arm, force in ((1, 0), (0, 0), (0, 21196), (2, 0)):
        rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, arm, force,
                                                    0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 4)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 3 + [M.MAV_RESULT_DENIED]
    assert rig.requests == [SetMode(Mode.ENGAGED), SetMode(Mode.STANDBY), SetMode(Mode.STANDBY)]


def test_home_position_is_refused_since_the_vehicle_has_no_position(rig):
    """A home of 0, 0 would read as a position the vehicle does not have (MAVSDK's is_home_position_ok):
    GET_HOME_POSITION is unsupported, and a request for HOME_POSITION denied."""
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_GET_HOME_POSITION, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 2)
    assert [a.result for a in acks] == [M.MAV_RESULT_UNSUPPORTED, M.MAV_RESULT_DENIED]
    rig.sentinel()
    assert not rig.of("HOME_POSITION")


def test_timesync_requests_are_answered_and_answers_are_not():
    rig = Rig(vehicle=flying_vehicle(), wall_clock_s=lambda: 1.9e9)
    try:
        rig.send(rig.client.mav.timesync_encode(0, 123_456_789))
        rig.send(rig.client.mav.timesync_encode(5, 42))  # an answer to someone: not to be answered
        rig.wait_for("TIMESYNC")
        rig.sentinel()
        assert [(t.tc1, t.ts1) for t in rig.of("TIMESYNC")] == [(int(1.9e18), 123_456_789)]
    finally:
        rig.close()


@pytest.mark.parametrize("wall_s, expected_us", [(1.9e9, int(1.9e15)), (1000.0, 0), (float("nan"), 0)])
def test_system_time_goes_out_with_the_heartbeat(wall_s, expected_us):
    rig = Rig(vehicle=flying_vehicle(), wall_clock_s=lambda: wall_s)
    try:
        rig.gs.publish(rig.now_s)
        st = rig.wait_for("SYSTEM_TIME")[0]
        assert st.time_unix_usec == expected_us  # a clock before 2020 was never set: 0, as without GPS
        assert st.time_boot_ms == 16  # the loop's sensor time (flying_vehicle's second frame)
    finally:
        rig.close()


def test_rate_option_names_a_telemetry_message_and_a_rate():
    assert telemetry_rate("attitude=25") == ("ATTITUDE", 25.0)
    assert telemetry_rate("VFR_HUD=0") == ("VFR_HUD", 0.0)
    for bad in ("ATTITUDE", "GPS_RAW_INT=5", "ATTITUDE=fast", "ATTITUDE=-1", "ATTITUDE=1000", "ATTITUDE=nan"):
        with pytest.raises(argparse.ArgumentTypeError):
            telemetry_rate(bad)


def test_only_the_requestable_modes_numbers_are_taken(rig):
    """100 STANDBY and 101 ENGAGED are taken. 102 FAILSAFE and 103 LOST_CONTROL are the vehicle's own
    verdicts; 0-3 (the numbers of before, ArduPlane's MANUAL, CIRCLE, STABILIZE, TRAINING, which MAVProxy
    sends by those names) and 5 (FBWA) are no mode of this vehicle: all DENIED."""
    flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    for custom in (100, 101, 102, 103, 0, 1, 2, 3, 5):
        rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, custom, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 9)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 2 + [M.MAV_RESULT_DENIED] * 7
    assert rig.requests == [SetMode(Mode.STANDBY), SetMode(Mode.ENGAGED)]


def test_the_mode_map_is_merged_into_a_users_own_and_never_overwrites_it(tmp_path):
    import json

    from tools.modes import write_custom_mode_map

    path = tmp_path / "custom_mode_map.json"
    path.write_text(json.dumps({"2": {"0": "MYMODE"}, "1": {"50": "CUSTOM50"}}))
    written = json.loads(write_custom_mode_map(path).read_text())
    assert written["2"] == {"0": "MYMODE"}
    assert written["1"]["50"] == "CUSTOM50" and written["1"]["101"] == "ENGAGED" and written["1"]["5"] == "FBWA"
    path.write_text(json.dumps({"1": {"101": "CRUISE"}}))
    with pytest.raises(ValueError, match="101"):
        write_custom_mode_map(path)
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not overwritten"):
        write_custom_mode_map(path)
    assert path.read_text() == "{not json"


@pytest.mark.system
def test_the_pymavlink_mode_map_names_pitchloop_and_keeps_arduplane(tmp_path):
    """pymavlink reads ~/.pymavlink/custom_mode_map.json at import: a fresh interpreter with HOME
    pointing at the written map names custom mode 101 ENGAGED and 5 still FBWA."""
    import os
    import subprocess
    import sys

    from tools.cli import main

    assert main(["modes", "--pymavlink-map", str(tmp_path / ".pymavlink" / "custom_mode_map.json")]) == 0
    probe = ("from pymavlink import mavutil\n"
             "from pymavlink.dialects.v20 import common as M\n"
             "def hb(c): return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_GENERIC, "
             "M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, c, 4, 3)\n"
             "names = mavutil.mode_mapping_byname(M.MAV_TYPE_FIXED_WING)\n"
             "print(mavutil.mode_string_v10(hb(101)), mavutil.mode_string_v10(hb(5)), names['STANDBY'])\n")
    out = subprocess.run([sys.executable, "-c", probe], env={**os.environ, "HOME": str(tmp_path)},
                         capture_output=True, text=True, check=True).stdout.split()
    assert out == ["ENGAGED", "FBWA", "100"]


def test_a_mode_change_is_announced_at_once_not_at_the_next_beat(rig):
    rig.gs.publish(rig.now_s)
    rig.wait_for("HEARTBEAT")
    rig.now_s += 0.1  # well before the next 1 Hz beat
    rig.gs.publish(rig.now_s)
    rig.vehicle.mode = Mode.STANDBY
    rig.now_s += 0.1
    rig.gs.publish(rig.now_s)
    beats = rig.wait_for("HEARTBEAT", 2)
    assert [hb.custom_mode for hb in beats] == [101, 100]


@pytest.mark.parametrize("mode, status, armed", [(Mode.STANDBY, M.MAV_STATE_STANDBY, False),
                                                 (Mode.ENGAGED, M.MAV_STATE_ACTIVE, True),
                                                 (Mode.FAILSAFE, M.MAV_STATE_CRITICAL, False),
                                                 (Mode.LOST_CONTROL, M.MAV_STATE_CRITICAL, False)])
def test_one_heartbeat_for_every_link_says_the_mode_its_status_and_armed(mode, status, armed):
    """The sim link's heartbeat is the ground station's (it said ACTIVE and the old numbers before)."""
    from autopilot.gcs.telemetry import vehicle_heartbeat
    from autopilot.vehicle.state import VehicleState

    hb = vehicle_heartbeat(VehicleState(mode=mode))
    assert hb.custom_mode == 100 + int(mode) and hb.system_status == status
    assert bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed and hb.base_mode & M.MAV_MODE_FLAG_HIL_ENABLED
