"""What a client that follows the MAVLink standard reads: the standard modes protocol, PING, message
intervals and SYS_STATUS's health and pre-arm state (the fields MAVSDK's Health is made of)."""

from __future__ import annotations

import pytest
from test_gcs_link import Rig, flying_vehicle

from autopilot.vehicle.modes import Mode, custom_mode
from autopilot.wire.link import MAVLINK as M

PREARM = M.MAV_SYS_STATUS_PREARM_CHECK
GYRO = M.MAV_SYS_STATUS_SENSOR_3D_GYRO


@pytest.fixture
def rig():
    r = Rig(vehicle=flying_vehicle())
    yield r
    r.close()


def request_message(rig: Rig, msg_id: int, param2: float = 0.0) -> None:
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, msg_id, param2, 0, 0, 0, 0, 0))


def test_available_modes_name_every_mode_and_mark_the_vehicles_own_verdicts(rig):
    request_message(rig, M.MAVLINK_MSG_ID_AVAILABLE_MODES)  # 0: every mode
    modes = rig.wait_for("AVAILABLE_MODES", 4)
    assert rig.wait_for("COMMAND_ACK")[0].result == M.MAV_RESULT_ACCEPTED
    assert [(m.mode_index, m.number_modes, m.custom_mode, m.mode_name) for m in modes] == [
        (1, 4, 100, "STANDBY"), (2, 4, 101, "ENGAGED"), (3, 4, 102, "FAILSAFE"), (4, 4, 103, "LOST_CONTROL")]
    assert {m.standard_mode for m in modes} == {M.MAV_STANDARD_MODE_NON_STANDARD}
    assert [bool(m.properties & M.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE) for m in modes] == [False, False, True, True]
    rig.received.clear()
    request_message(rig, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 2)
    request_message(rig, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 5)  # no fifth mode
    acks = rig.wait_for("COMMAND_ACK", 2)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED]
    assert [m.mode_name for m in rig.of("AVAILABLE_MODES")] == ["ENGAGED"]


def test_current_mode_and_the_monitor_beat_with_the_heartbeat(rig):
    rig.vehicle.mode = Mode.FAILSAFE
    rig.vehicle.intended_mode = Mode.ENGAGED  # engaged by a ground station, then the sensors failed
    rig.gs.publish(rig.now_s)
    current = rig.wait_for("CURRENT_MODE")[0]
    assert (current.custom_mode, current.intended_custom_mode, current.standard_mode) == (
        custom_mode(Mode.FAILSAFE), custom_mode(Mode.ENGAGED), M.MAV_STANDARD_MODE_NON_STANDARD)
    assert rig.wait_for("AVAILABLE_MODES_MONITOR")[0].seq == 0


def test_a_ping_to_everyone_is_answered_to_its_sender_and_an_answer_is_not(rig):
    rig.send(rig.client.mav.ping_encode(123_456, 7, 0, 0))
    rig.send(rig.client.mav.ping_encode(999, 8, 1, 1))  # addressed to us: an answer to a ping of ours
    pong = rig.wait_for("PING")[0]
    rig.sentinel()
    assert len(rig.of("PING")) == 1
    assert (pong.time_usec, pong.seq, pong.target_system, pong.target_component) == (
        123_456, 7, rig.client.mav.srcSystem, rig.client.mav.srcComponent)


def test_extended_sys_state_is_sent_at_the_interval_asked_for(rig):
    """MAVSDK asks for EXTENDED_SYS_STATE: honoured, with both states UNDEFINED (not a VTOL, no
    landing detector). A message the vehicle never sends is refused, and the beat stays 1 Hz."""
    send = rig.client.mav.command_long_encode
    rig.send(send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 200_000, 0, 0, 0, 0, 0))
    rig.send(send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_GPS_RAW_INT, 200_000, 0, 0, 0, 0, 0))
    rig.send(send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_SYS_STATUS, 1_000_000, 0, 0, 0, 0, 0))
    rig.send(send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_SYS_STATUS, 100_000, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 4)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED,
                                        M.MAV_RESULT_DENIED]
    assert rig.gs.telemetry.rates_hz["EXTENDED_SYS_STATE"] == 5.0
    rig.gs.publish(rig.now_s)
    state = rig.wait_for("EXTENDED_SYS_STATE")[0]
    assert (state.vtol_state, state.landed_state) == (M.MAV_VTOL_STATE_UNDEFINED, M.MAV_LANDED_STATE_UNDEFINED)


def sys_status(rig: Rig):
    rig.received.clear()
    rig.gs.publish(rig.now_s + 10.0 * (1 + len(rig.vehicle.counters)))  # past the 1 Hz timer
    rig.vehicle.count("published")
    return rig.wait_for("SYS_STATUS")[0]


@pytest.mark.parametrize("mode, healthy, refusal, armable", [
    (Mode.STANDBY, True, "", True), (Mode.ENGAGED, True, "", True),
    (Mode.STANDBY, False, "", False),  # stale or bad sensors
    (Mode.STANDBY, True, "0.6 of 2 s with the loop off", False),  # a loss of control not cleared
    (Mode.FAILSAFE, True, "", False), (Mode.LOST_CONTROL, True, "", False)])
def test_prearm_check_is_whether_an_arm_would_engage_the_loop(rig, mode, healthy, refusal, armable):
    rig.vehicle.mode, rig.vehicle.sensors_healthy, rig.vehicle.engage_refusal = mode, healthy, refusal
    st = sys_status(rig)
    assert st.onboard_control_sensors_present & PREARM and st.onboard_control_sensors_enabled & PREARM
    assert bool(st.onboard_control_sensors_health & PREARM) == armable


def test_sys_status_claims_only_what_the_vehicle_has(rig):
    st = sys_status(rig)
    for absent in (M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, M.MAV_SYS_STATUS_SENSOR_3D_MAG, M.MAV_SYS_STATUS_SENSOR_GPS,
                   M.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW, M.MAV_SYS_STATUS_SENSOR_RC_RECEIVER):
        assert not st.onboard_control_sensors_present & absent
    assert st.onboard_control_sensors_present & GYRO
    rig.vehicle.rate_sensors = False  # q from the differentiators: no gyro on board
    st = sys_status(rig)
    assert not (st.onboard_control_sensors_present | st.onboard_control_sensors_health) & GYRO


@pytest.mark.parametrize("mode, healthy, result", [
    (Mode.STANDBY, False, M.MAV_RESULT_TEMPORARILY_REJECTED),  # no sensor frame: nothing to fly on
    (Mode.FAILSAFE, True, M.MAV_RESULT_TEMPORARILY_REJECTED),  # its own recovery must not be skipped
    (Mode.STANDBY, True, M.MAV_RESULT_ACCEPTED)])
def test_an_arm_is_refused_whenever_the_vehicle_says_it_is_not_armable(rig, mode, healthy, result):
    rig.vehicle.mode, rig.vehicle.sensors_healthy = mode, healthy
    assert rig.vehicle.armable == (result == M.MAV_RESULT_ACCEPTED)
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
    assert rig.wait_for("COMMAND_ACK")[0].result == result
    assert [bool(r.refused) for r in rig.requests] == [result != M.MAV_RESULT_ACCEPTED]


def test_an_interval_beyond_int32_is_refused_and_never_reported(rig):
    """MESSAGE_INTERVAL's interval_us is an int32: 3e9 us was accepted, and a GET then stopped the process."""
    send = rig.client.mav.command_long_encode
    rig.send(send(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 3e9, 0, 0, 0, 0, 0))
    rig.send(send(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 2)
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED, M.MAV_RESULT_ACCEPTED]
    assert rig.wait_for("MESSAGE_INTERVAL")[0].interval_us == 100_000
    with pytest.raises(ValueError, match="0 \\(off\\) or in"):
        rig.gs.telemetry.set_rate("ATTITUDE", 0.0004)  # `--rate ATTITUDE=0.0004`: 2.5e9 us


def test_a_handlers_error_is_counted_and_said_not_raised(rig, monkeypatch):
    def broken(msg):
        raise RuntimeError("boom")

    monkeypatch.setitem(rig.gs._handlers, "PARAM_REQUEST_READ", broken)
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"PTCH_LAMBDA", -1))
    text = "".join(t.text for t in rig.wait_for("STATUSTEXT", 2))  # 50-character chunks
    assert text == "PARAM_REQUEST_READ not answered: RuntimeError: boom"
    assert rig.vehicle.counters["gcs_handler_errors"] == 1


def test_a_mode_request_needs_base_mode_to_be_a_uint8_of_flags(rig):
    for base in (-1.0, 257.0, 1.0):
        rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, base, custom_mode(Mode.STANDBY),
                                                    0, 0, 0, 0, 0))
    assert [a.result for a in rig.wait_for("COMMAND_ACK", 3)] == [M.MAV_RESULT_DENIED] * 2 + [M.MAV_RESULT_ACCEPTED]


def test_a_param_set_of_a_type_a_float_field_cannot_carry_or_with_junk_bytes_is_refused(rig):
    import struct
    junk = struct.unpack("<f", bytes([1, 0, 0, 0x40]))[0]  # UINT8 1 with a stray high byte
    rig.send(rig.client.mav.param_set_encode(1, 1, b"FS_TIMEOUT_MS", 130.0, M.MAV_PARAM_TYPE_INT64))
    rig.send(rig.client.mav.param_set_encode(1, 1, b"WD_ENABLE", junk, M.MAV_PARAM_TYPE_UINT8))
    rig.send(rig.client.mav.param_set_encode(1, 1, b"FS_TIMEOUT_MS", 130.0, 0))
    texts = [t.text for t in rig.wait_for("STATUSTEXT", 3)]
    assert rig.params["FS_TIMEOUT_MS"] == 100.0 and rig.params["WD_ENABLE"] == 1.0
    assert rig.vehicle.counters["gcs_param_rejected"] == 3, texts
