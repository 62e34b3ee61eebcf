"""End-to-end tests of the ground-station side over real loopback UDP.

A pymavlink client (a ``Link`` with sysid 255, as a ground station) talks to a
``GroundStation`` on ``Link('udpin:127.0.0.1:0', 1, 1)`` (an ephemeral port). Time
for ``handle``/``publish`` is passed explicitly; the only wall-clock waits are
short polling loops bounded by a deadline.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import select
import socket
import struct
import threading
import time

import numpy as np
import pytest
from pymavlink import mavftp

from autopilot.core.air_data import impact_pressure_pa
from autopilot.core.atmosphere import isa, pressure_altitude_m
from autopilot.core.geometry import pitch_from_quaternion, quaternion_from_pitch
from autopilot.core.units import pa_to_hpa
from autopilot.gcs.commands_modes import flight_sw_version
from autopilot.gcs.ftp import FTP_HEADER, ftp_nak_payload
from autopilot.gcs.params import decode_param_id, wire_to_value, wire_value
from autopilot.gcs.station import GroundStation
from autopilot.gcs.telemetry import NAME_MAX, PRESENT_BITS, SENSOR_BITS, Telemetry
from autopilot.loop.pitch_loop import PitchLoop
from autopilot.params import PARAM_SPECS, ParamTable
from autopilot.vehicle.modes import Mode, custom_mode
from autopilot.vehicle.state import SetAttitudeTarget, SetMode, VehicleState
from autopilot.wire.frames import SensorFrame, command_to_pwm_us
from autopilot.wire.link import MAVLINK as M
from autopilot.wire.link import Link

KEY = hashlib.sha256(b"pitchloop test key").digest()
GCS_SYS, GCS_COMP = 255, 190
DEADLINE_S = 2.0


class Rig:
    """A GroundStation on a udpin link and a ground-station client on udpout, with a pump."""

    def __init__(self, require_signed: bool = False, key: bytes | None = None,
                 rates_hz: dict[str, float] | None = None, vehicle: VehicleState | None = None,
                 wall_clock_s=time.time, params: ParamTable | None = None) -> None:
        self.params = params if params is not None else ParamTable()
        # the default vehicle stands by with good sensor frames: an ENGAGED request would fly
        self.vehicle = vehicle if vehicle is not None else VehicleState(sensors_healthy=True)
        self.vlink = Link("udpin:127.0.0.1:0", 1, 1)
        self.port = self.vlink.conn.port.getsockname()[1]
        self.gs = GroundStation(self.vlink, self.params, self.vehicle, rates_hz, require_signed,
                                wall_clock_s=wall_clock_s)
        if key is not None:
            self.vlink.setup_signing(key, allow_unsigned=self.gs.signing.allow_unsigned)
        self.client = Link(f"udpout:127.0.0.1:{self.port}", GCS_SYS, GCS_COMP)
        self.requests: list = []
        self.received: list = []
        self.now_s = 100.0
        # udpin answers only peers it has heard from: say hello first.
        self.send(self.client.mav.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        self.pump(lambda: self.gs.last_heard_s is not None)
        assert self.gs.last_heard_s is not None

    def send(self, msg) -> None:
        self.client.send(msg)

    def pump(self, until, timeout_s: float = DEADLINE_S, publish: bool = False) -> bool:
        """Run the station and collect client input until ``until()`` or the deadline."""
        deadline = time.monotonic() + timeout_s
        fds = [self.vlink.fileno(), self.client.fileno()]
        while True:
            self.requests += self.gs.handle(self.now_s)
            if publish:
                self.gs.publish(self.now_s)
            self.received += self.client.recv_all()
            if until():
                return True
            if time.monotonic() > deadline:
                return False
            select.select(fds, [], [], 0.005)

    def of(self, kind: str) -> list:
        return [m for m in self.received if m.get_type() == kind]

    def wait_for(self, kind: str, n: int = 1, timeout_s: float = DEADLINE_S) -> list:
        self.pump(lambda: len(self.of(kind)) >= n, timeout_s)
        return self.of(kind)

    def sentinel(self) -> None:
        """Round-trip a PARAM_REQUEST_READ of index 0: everything sent before it has been handled."""
        before = len(self.of("PARAM_VALUE"))
        self.send(self.client.mav.param_request_read_encode(1, 1, b"", 0))
        assert self.pump(lambda: len(self.of("PARAM_VALUE")) > before)

    def close(self) -> None:
        self.client.close()
        self.vlink.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def flying_vehicle(controller: str = "hybrid") -> VehicleState:
    """A VehicleState after two engaged frames of the real pitch loop at 5000 m, Mach 0.6."""
    atm = isa(5000.0)
    static_pa = atm.pressure_pa
    frame0 = SensorFrame(0, 0.02, 0.001, pa_to_hpa(static_pa), pa_to_hpa(impact_pressure_pa(static_pa, 0.6)),
                         (atm.temperature_k - 273.15) * 100.0, 190.0, 5000.0, 0.0)
    loop = PitchLoop(ParamTable(), controller)
    loop.step(frame0, engaged=True)
    frame1 = SensorFrame(16, 0.021, 0.001, frame0.press_abs_hpa, frame0.press_diff_hpa,
                         frame0.temperature_cdegc, 190.0, 5000.0, 0.0)
    command = loop.step(frame1, engaged=True)
    return VehicleState(mode=Mode.ENGAGED, hil=True, controller=controller, loop=loop.status,
                        u_rad=float(command.u_rad), sensors_healthy=True)


# --- HEARTBEAT, SYS_STATUS, telemetry -------------------------------------------------------

def test_heartbeat_and_sys_status_fields(rig):
    rig.vehicle.sensors_healthy = False  # no sensor frame yet
    rig.gs.publish(rig.now_s)
    hb = rig.wait_for("HEARTBEAT")[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert hb.type == M.MAV_TYPE_FIXED_WING and hb.autopilot == M.MAV_AUTOPILOT_GENERIC
    assert hb.base_mode == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_HIL_ENABLED
    assert hb.custom_mode == 100 and hb.system_status == M.MAV_STATE_STANDBY
    st = rig.wait_for("SYS_STATUS")[0]
    assert st.onboard_control_sensors_present == st.onboard_control_sensors_enabled
    assert st.onboard_control_sensors_present & M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    # sensors_healthy is False: gyro and pressure health cleared, the rest healthy.
    assert not st.onboard_control_sensors_health & SENSOR_BITS
    assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert st.voltage_battery == 0xFFFF and st.current_battery == -1 and st.battery_remaining == -1


@pytest.mark.parametrize("mode, status, armed", [(Mode.ENGAGED, M.MAV_STATE_ACTIVE, True),
                                                 (Mode.FAILSAFE, M.MAV_STATE_CRITICAL, False)])
def test_heartbeat_follows_mode(rig, mode, status, armed):
    rig.vehicle.mode = mode
    rig.vehicle.hil = False
    rig.vehicle.sensors_healthy = True
    rig.gs.publish(rig.now_s)
    hb = rig.wait_for("HEARTBEAT")[0]
    assert hb.custom_mode == 100 + int(mode) and hb.system_status == status
    assert bool(hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED) == armed
    assert not hb.base_mode & M.MAV_MODE_FLAG_HIL_ENABLED
    st = rig.wait_for("SYS_STATUS")[0]
    # GEOFENCE is reported healthy though absent: MAVProxy calls a clear bit a fence breach.
    expected = PRESENT_BITS | M.MAV_SYS_STATUS_GEOFENCE
    assert not st.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE
    if mode == Mode.FAILSAFE:  # no stabilisation, and an arm would not engage the loop
        expected &= ~(M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_PREARM_CHECK)
    assert st.onboard_control_sensors_health == expected


def test_publish_without_loop_sends_only_what_exists(rig):
    rig.vehicle.u_rad = 0.1
    rig.gs.publish(rig.now_s)
    rig.wait_for("SERVO_OUTPUT_RAW")
    rig.sentinel()
    kinds = {m.get_type() for m in rig.received}
    assert kinds == {"HEARTBEAT", "SYS_STATUS", "SYSTEM_TIME", "CURRENT_MODE", "AVAILABLE_MODES_MONITOR",
                     "SERVO_OUTPUT_RAW", "PARAM_VALUE"}
    servo = rig.of("SERVO_OUTPUT_RAW")[0]
    assert servo.servo2_raw == command_to_pwm_us(0.1) and servo.servo1_raw == 0 and servo.servo3_raw == 0


def test_telemetry_contents():
    vehicle = flying_vehicle()
    r = Rig(vehicle=vehicle)
    try:
        r.gs.publish(r.now_s)
        r.wait_for("NAMED_VALUE_FLOAT", 7)
        r.wait_for("ATTITUDE_TARGET")
        loop = vehicle.loop
        att = r.wait_for("ATTITUDE")[0]
        assert att.pitch == pytest.approx(float(loop.theta_rad), abs=1e-7)
        assert att.pitchspeed == pytest.approx(float(loop.q_rad_s), abs=1e-7)
        assert att.time_boot_ms == 16
        target = r.of("ATTITUDE_TARGET")[0]
        assert pitch_from_quaternion(target.q) == pytest.approx(float(loop.theta_c_rad), abs=1e-6)
        assert target.body_pitch_rate == pytest.approx(float(loop.dtheta_c_rad_s), abs=1e-7)
        hud = r.wait_for("VFR_HUD")[0]
        assert hud.airspeed == pytest.approx(float(loop.air.true_airspeed_m_s), rel=1e-6)
        assert hud.alt == pytest.approx(5000.0, abs=0.5)
        values = {m.name: m.value for m in r.of("NAMED_VALUE_FLOAT")}
        assert set(values) == {"sigma", "u_func", "u_dyn", "K1", "K2", "p_psf", "mach"}
        assert values["sigma"] == pytest.approx(float(loop.controller.sigma), rel=1e-6, abs=1e-9)
        assert values["K1"] == pytest.approx(float(loop.gains.K1), rel=1e-6)
        assert values["mach"] == pytest.approx(0.6, abs=1e-4)
        assert r.wait_for("SERVO_OUTPUT_RAW")[0].servo2_raw == command_to_pwm_us(vehicle.u_rad)
    finally:
        r.close()


def test_named_values_follow_the_controller():
    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        pid_vehicle = flying_vehicle("pid")
        pid = Telemetry(link, pid_vehicle).named_values()
        # The PID's own terms (ArduPilot's PID_TUNING: desired rate, error, P, I, D, FF, and the
        # airspeed scaler), then what the loop sends whatever law flies: the gain schedule and air data.
        assert list(pid) == ["rate_dem", "rate_err", "pid_p", "pid_i", "pid_d", "pid_ff", "scaler",
                             "K1", "K2", "p_psf", "mach"]
        assert pid["pid_i"] == pytest.approx(float(pid_vehicle.loop.controller.terms["pid_i"]), rel=1e-6)
        assert all(len(n) <= NAME_MAX for n in pid)
        standby = flying_vehicle()
        standby.loop = dataclasses.replace(standby.loop, controller=None)
        assert set(Telemetry(link, standby).named_values()) == {"K1", "K2", "p_psf", "mach"}
        pid_vehicle.loop = dataclasses.replace(pid_vehicle.loop, controller=None)  # the same for every law
        assert set(Telemetry(link, pid_vehicle).named_values()) == {"K1", "K2", "p_psf", "mach"}
        assert Telemetry(link, VehicleState()).named_values() == {}
    finally:
        link.close()


def test_telemetry_rates_with_explicit_time():
    """Rates follow now_s, not the wall clock: 2 s of 20 ms publishes."""
    vehicle = flying_vehicle()
    r = Rig(vehicle=vehicle, rates_hz={"ATTITUDE": 5.0, "VFR_HUD": 0.0})
    try:
        for k in range(100):
            r.gs.publish(200.0 + 0.02 * k)
        r.wait_for("SERVO_OUTPUT_RAW", 20)
        r.sentinel()
        assert len(r.of("HEARTBEAT")) == 2
        assert len(r.of("ATTITUDE")) == 10
        assert len(r.of("ATTITUDE_TARGET")) == 20
        assert len(r.of("SERVO_OUTPUT_RAW")) == 20
        assert r.of("VFR_HUD") == []
    finally:
        r.close()


def test_bad_rates_rejected():
    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        with pytest.raises(ValueError, match="unknown message"):
            GroundStation(link, ParamTable(), VehicleState(), {"GPS_RAW_INT": 1.0})
        with pytest.raises(ValueError, match="ATTITUDE"):
            GroundStation(link, ParamTable(), VehicleState(), {"ATTITUDE": -1.0})
    finally:
        link.close()


def test_set_message_interval(rig):
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                M.MAVLINK_MSG_ID_ATTITUDE, 500000, 0, 0, 0, 0, 0))
    ack = rig.wait_for("COMMAND_ACK")[0]
    assert ack.result == M.MAV_RESULT_ACCEPTED and rig.gs.telemetry.rates_hz["ATTITUDE"] == 2.0
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0,
                                                M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0))
    assert rig.wait_for("MESSAGE_INTERVAL")[0].interval_us == 500000
    # INT32_MAX, the largest interval (once an hour and more), reaches the vehicle as float32 2^31
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                M.MAVLINK_MSG_ID_ATTITUDE, 2**31 - 1, 0, 0, 0, 0, 0))
    assert rig.wait_for("COMMAND_ACK", 2)[1].result == M.MAV_RESULT_ACCEPTED


# --- STATUSTEXT ----------------------------------------------------------------------------

def test_statustext_chunks(rig):
    text = "A" * 50 + "B" * 50 + "C" * 20
    rig.gs.statustext(M.MAV_SEVERITY_WARNING, text)
    chunks = rig.wait_for("STATUSTEXT", 3)
    assert len(chunks) == 3
    assert len({c.id for c in chunks}) == 1 and chunks[0].id != 0
    assert [c.chunk_seq for c in chunks] == [0, 1, 2]
    assert "".join(c.text for c in chunks) == text
    assert all(c.severity == M.MAV_SEVERITY_WARNING for c in chunks)


def test_statustext_short_and_exact_multiple(rig):
    rig.gs.statustext(M.MAV_SEVERITY_INFO, "mode ENGAGED")
    rig.gs.statustext(M.MAV_SEVERITY_INFO, "x" * 100)
    texts = rig.wait_for("STATUSTEXT", 4)
    assert (texts[0].text, texts[0].id, texts[0].chunk_seq) == ("mode ENGAGED", 0, 0)
    # 100 chars: two full chunks and an empty one that terminates the sequence.
    assert [t.text for t in texts[1:]] == ["x" * 50, "x" * 50, ""]
    assert len({t.id for t in texts[1:]}) == 1 and texts[1].id != texts[0].id


# --- parameters ------------------------------------------------------------------------------

def test_param_request_list(rig):
    n = len(PARAM_SPECS)
    rig.send(rig.client.mav.param_request_list_encode(1, 1))
    values = rig.wait_for("PARAM_VALUE", n)
    assert len(values) == n
    assert sorted(v.param_index for v in values) == list(range(n))
    assert {v.param_count for v in values} == {n}
    for v in values:
        spec = PARAM_SPECS[v.param_index]
        assert v.param_id == spec.name
        assert v.param_type == (M.MAV_PARAM_TYPE_INT32 if spec.integer else M.MAV_PARAM_TYPE_REAL32)
        assert wire_value(v.param_value, v.param_type) == spec.default


def test_param_request_read_by_index_and_name(rig):
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"", 3))
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"ptch_lambda\0\0junk", -1))
    values = rig.wait_for("PARAM_VALUE", 2)
    assert (values[0].param_id, values[0].param_index) == (PARAM_SPECS[3].name, 3)
    assert (values[1].param_id, values[1].param_value) == ("PTCH_LAMBDA", 7.0)


def test_param_request_read_unknown_is_silent_and_counted(rig):
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
    rig.send(rig.client.mav.param_request_read_encode(1, 1, b"", 999))
    rig.sentinel()
    assert len(rig.of("PARAM_VALUE")) == 1 and rig.of("PARAM_VALUE")[0].param_index == 0
    assert rig.vehicle.counters["gcs_param_unknown"] == 2


def test_param_set_valid(rig):
    version = rig.params.version
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 8.5, M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert (echo.param_id, echo.param_value) == ("PTCH_LAMBDA", 8.5)
    assert echo.param_index == rig.params.index("PTCH_LAMBDA") and echo.param_count == len(PARAM_SPECS)
    assert rig.params["PTCH_LAMBDA"] == 8.5 and rig.params.version == version + 1


def test_param_set_float32_decimal_and_upper_bound(rig):
    """float32(0.446) > 0.446: the wire value stands for its shortest decimal, so the bound is reachable."""
    assert float(np.float32(0.446)) > 0.446
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_U_MAX", 0.446, M.MAV_PARAM_TYPE_REAL32))
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_ST_LAMBDA", 0.03, M.MAV_PARAM_TYPE_REAL32))
    rig.wait_for("PARAM_VALUE", 2)
    assert rig.params["PTCH_U_MAX"] == 0.446 and rig.params["PTCH_ST_LAMBDA"] == 0.03
    assert rig.of("STATUSTEXT") == []


def test_param_set_out_of_range_echoes_old_value(rig):
    version = rig.params.version
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 1000.0, M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert (echo.param_id, echo.param_value) == ("PTCH_LAMBDA", 7.0)
    assert rig.params["PTCH_LAMBDA"] == 7.0 and rig.params.version == version
    rig.pump(lambda: any(t.text == "" or len(t.text) < 50 for t in rig.of("STATUSTEXT")))
    warning = "".join(t.text for t in rig.of("STATUSTEXT"))
    assert "PTCH_LAMBDA" in warning and "1000" in warning
    assert rig.of("STATUSTEXT")[0].severity == M.MAV_SEVERITY_WARNING
    assert rig.vehicle.counters["gcs_param_rejected"] == 1


def test_param_set_nan_and_unknown(rig):
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_MU", float("nan"), M.MAV_PARAM_TYPE_REAL32))
    echo = rig.wait_for("PARAM_VALUE")[0]
    assert echo.param_value == pytest.approx(0.05) and rig.params["PTCH_MU"] == 0.05
    rig.send(rig.client.mav.param_set_encode(1, 1, b"NOPE", 1.0, M.MAV_PARAM_TYPE_REAL32))
    rig.pump(lambda: any("NOPE" in t.text for t in rig.of("STATUSTEXT")))
    assert any("unknown parameter" in t.text for t in rig.of("STATUSTEXT"))
    assert rig.vehicle.counters["gcs_param_unknown"] == 1


def test_decode_param_id_tolerates_bytes_str_and_nuls():
    assert decode_param_id(b"PTCH_MU\0\0\0") == "PTCH_MU"
    assert decode_param_id(bytearray(b"ptch_mu")) == "PTCH_MU"
    assert decode_param_id("PTCH_MU\x00garbage") == "PTCH_MU"
    assert decode_param_id(b"\xffX\0") == "\ufffdX"


# --- commands ------------------------------------------------------------------------------------

def test_request_autopilot_version(rig):
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))
    version = rig.wait_for("AUTOPILOT_VERSION")[0]
    ack = rig.wait_for("COMMAND_ACK")[0]
    assert ack.command == M.MAV_CMD_REQUEST_MESSAGE and ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYS, GCS_COMP)
    need = M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.capabilities & need == need
    assert not version.capabilities & (M.MAV_PROTOCOL_CAPABILITY_FTP | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
    assert version.flight_sw_version == flight_sw_version() and version.flight_sw_version >> 8 != 0


def test_request_autopilot_capabilities_and_other_messages(rig):
    mav = rig.client.mav
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 0, 1, 0, 0, 0, 0, 0, 0))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_ATTITUDE, 0, 0, 0, 0, 0, 0))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                     0, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 4)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_ACCEPTED,
                                        M.MAV_RESULT_TEMPORARILY_REJECTED,  # no loop status yet
                                        M.MAV_RESULT_DENIED]
    assert len(rig.wait_for("AUTOPILOT_VERSION")) == 1 and len(rig.wait_for("HEARTBEAT")) == 1


def test_unknown_command_unsupported(rig):
    rig.send(rig.client.mav.command_long_encode(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    ack = rig.wait_for("COMMAND_ACK")[0]
    assert (ack.command, ack.result) == (31337, M.MAV_RESULT_UNSUPPORTED)
    assert rig.vehicle.counters["gcs_cmd_unsupported"] == 1


def test_command_int_answered_too(rig):
    rig.send(rig.client.mav.command_int_encode(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0,
                                               M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode(Mode.STANDBY),
                                               0, 0, 0, 0, 0))
    ack = rig.wait_for("COMMAND_ACK")[0]
    assert ack.result == M.MAV_RESULT_ACCEPTED and rig.requests == [SetMode(Mode.STANDBY)]


def test_do_set_mode(rig):
    flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, custom_mode(Mode.ENGAGED),
                                                0, 0, 0, 0, 0))
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, 107, 0, 0, 0, 0, 0))
    # An arm-style DO_SET_MODE without CUSTOM_MODE_ENABLED must not be read as custom mode 0.
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                M.MAV_MODE_FLAG_SAFETY_ARMED, 0, 0, 0, 0, 0, 0))
    acks = rig.wait_for("COMMAND_ACK", 3)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_DENIED, M.MAV_RESULT_DENIED]
    assert rig.requests == [SetMode(Mode.ENGAGED)]


def test_set_mode_message(rig):
    rig.send(rig.client.mav.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode(Mode.STANDBY)))
    rig.send(rig.client.mav.set_mode_encode(2, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,  # another vehicle's
                                            custom_mode(Mode.ENGAGED)))
    rig.wait_for("COMMAND_ACK")
    rig.sentinel()
    assert rig.requests == [SetMode(Mode.STANDBY)]
    assert rig.vehicle.counters["gcs_not_for_us"] == 1


def test_messages_for_other_targets_ignored(rig):
    rig.send(rig.client.mav.command_long_encode(2, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.send(rig.client.mav.command_long_encode(1, 154, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.send(rig.client.mav.param_request_list_encode(7, 1))
    rig.send(rig.client.mav.command_long_encode(0, 0, 31337, 0, 0, 0, 0, 0, 0, 0, 0))  # broadcast: ours
    assert len(rig.wait_for("COMMAND_ACK")) == 1
    rig.sentinel()
    assert len(rig.of("COMMAND_ACK")) == 1 and len(rig.of("PARAM_VALUE")) == 1
    assert rig.vehicle.counters["gcs_not_for_us"] == 3


# --- mission, FTP ------------------------------------------------------------------------------------

def test_mission_request_list(rig):
    rig.send(rig.client.mav.mission_request_list_encode(1, 1, M.MAV_MISSION_TYPE_FENCE))
    count = rig.wait_for("MISSION_COUNT")[0]
    assert count.count == 0 and count.mission_type == M.MAV_MISSION_TYPE_FENCE
    assert (count.target_system, count.target_component) == (GCS_SYS, GCS_COMP)


def ftp_request(seq: int, session: int, opcode: int, data: bytes = b"") -> bytes:
    return (FTP_HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data).ljust(251, b"\0")


def test_ftp_nak(rig):
    """A file asked for is NAKed FILE_NOT_FOUND, anything else FAIL; ending sessions (TerminateSession,
    ResetSessions, which MAVProxy sends first) is ACKed, as ArduPilot and PX4 do: there is none to end."""
    rig.send(rig.client.mav.file_transfer_protocol_encode(0, 1, 1, ftp_request(41, 3, 4, b"@PARAM/param.pck")))
    rig.send(rig.client.mav.file_transfer_protocol_encode(0, 1, 1, ftp_request(50, 0, 9, b"/x")))  # CreateDirectory
    rig.send(rig.client.mav.file_transfer_protocol_encode(0, 1, 1, ftp_request(42, 0, 2)))  # ResetSessions
    rig.send(rig.client.mav.file_transfer_protocol_encode(0, 1, 1, ftp_request(44, 3, 1)))  # TerminateSession
    replies = rig.wait_for("FILE_TRANSFER_PROTOCOL", 4)
    heads = [FTP_HEADER.unpack(bytes(r.payload[:12]))[:5] for r in replies]
    assert all((r.target_system, r.target_component) == (GCS_SYS, GCS_COMP) for r in replies)
    assert heads == [(42, 3, 129, 1, 4), (51, 0, 129, 1, 9), (43, 0, 128, 0, 2), (45, 3, 128, 0, 1)]
    assert [replies[0].payload[12], replies[1].payload[12]] == [10, 1]


def test_mission_requests_are_each_answered_so_no_ground_station_waits_for_a_time_out(rig):
    mav = rig.client.mav
    rig.send(mav.mission_count_encode(1, 1, 0, M.MAV_MISSION_TYPE_MISSION))  # an empty upload: ArduPilot's clear
    rig.send(mav.mission_count_encode(1, 1, 3, M.MAV_MISSION_TYPE_MISSION))
    rig.send(mav.mission_request_int_encode(1, 1, 0, M.MAV_MISSION_TYPE_MISSION))
    rig.send(mav.mission_item_int_encode(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0, M.MAV_MISSION_TYPE_MISSION))
    acks = rig.wait_for("MISSION_ACK", 4)
    assert [a.type for a in acks] == [M.MAV_MISSION_ACCEPTED, M.MAV_MISSION_UNSUPPORTED,
                                      M.MAV_MISSION_INVALID_SEQUENCE, M.MAV_MISSION_UNSUPPORTED]
    rig.send(mav.mission_set_current_encode(1, 1, 2))
    current = rig.wait_for("MISSION_CURRENT")[0]
    assert (current.seq, current.total, current.mission_state) == (0, 0, M.MISSION_STATE_NO_MISSION)


def test_ftp_with_pymavlink_client_fails_at_once():
    """pymavlink's own MAVFTP client (what MAVProxy's param fetch uses) gets FileNotFound at once."""
    r = Rig()
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            r.vlink.wait(0.005)
            r.gs.handle(time.monotonic())

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    try:
        settings = mavftp.MAVFTPSettings([("debug", int, 0), ("pkt_loss_tx", int, 0), ("pkt_loss_rx", int, 0),
                                          ("max_backlog", int, 5), ("burst_read_size", int, 80),
                                          ("write_size", int, 80), ("write_qsize", int, 5),
                                          ("idle_detection_time", float, 0.3), ("read_retry_time", float, 0.2),
                                          ("retry_time", float, 0.15)])
        start = time.monotonic()
        ftp = mavftp.MAVFTP(r.client.conn, 1, 1, settings)
        got: list = []
        ftp.cmd_get(["@PARAM/param.pck?withdefaults=1"], callback=lambda fh: got.append((fh, time.monotonic())))
        ret = ftp.process_ftp_reply("OpenFileRO", timeout=2.0)
        assert ret.error_code == mavftp.FtpError.FileNotFound
        assert got and got[0][0] is None and got[0][1] - start < 1.0
    finally:
        stop.set()
        server.join(timeout=2.0)
        r.close()


# --- SET_ATTITUDE_TARGET -------------------------------------------------------------------------------

def attitude_target(rig: Rig, theta_rad: float, rate: float, mask: int = 0, q=None):
    q = q if q is not None else quaternion_from_pitch(theta_rad)
    return rig.client.mav.set_attitude_target_encode(0, 1, 1, mask, q, 0.0, rate, 0.0, 0.0)


def test_set_attitude_target_pitch(rig):
    rig.send(attitude_target(rig, math.radians(3.0), 0.01))
    assert rig.pump(lambda: rig.requests)
    (req,) = rig.requests
    assert isinstance(req, SetAttitudeTarget)
    assert req.theta_c_rad == pytest.approx(0.05236, abs=1e-5)
    assert req.dtheta_c_rad_s == pytest.approx(0.01, abs=1e-7)


def test_set_attitude_target_rate_ignored_and_not_clipped(rig):
    # ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE is 2 in common.xml (4 is the yaw rate).
    assert M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE == 2
    rig.send(attitude_target(rig, math.radians(30.0), float("nan"), M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE))
    rig.send(attitude_target(rig, -0.1, 0.5, M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE))
    # A roll and yaw in the quaternion do not leak into the ZYX pitch.
    roll, pitch, yaw = 0.3, 0.05, 1.2
    cr, sr, cp, sp, cy, sy = (math.cos(roll / 2), math.sin(roll / 2), math.cos(pitch / 2), math.sin(pitch / 2),
                              math.cos(yaw / 2), math.sin(yaw / 2))
    q = [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy]
    rig.send(attitude_target(rig, 0.0, 0.0, M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE, q))
    assert rig.pump(lambda: len(rig.requests) == 3)
    a, b, c = rig.requests
    assert a.theta_c_rad == pytest.approx(math.radians(30.0), abs=1e-6) and a.dtheta_c_rad_s is None
    assert b.theta_c_rad == pytest.approx(-0.1, abs=1e-6) and b.dtheta_c_rad_s == pytest.approx(0.5)
    assert c.theta_c_rad == pytest.approx(pitch, abs=1e-6)


def test_set_attitude_target_non_finite_rejected(rig):
    rig.send(attitude_target(rig, 0.0, 0.0, q=[float("nan"), 0.0, 0.0, 0.0]))
    rig.send(attitude_target(rig, 0.05, float("inf")))
    rig.send(attitude_target(rig, 0.0, 0.0, q=[0.0, 0.0, 0.0, 0.0]))
    rig.send(attitude_target(rig, 0.05, 0.0, M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE))
    rig.sentinel()
    assert rig.requests == []
    assert rig.vehicle.counters["gcs_attitude_target_rejected"] == 4


# --- signing ---------------------------------------------------------------------------------------

def test_signing_unsigned_param_set_rejected_signed_accepted():
    r = Rig(require_signed=True, key=KEY)
    try:
        # Unsigned HEARTBEAT (the hello) and PARAM_REQUEST_READ are allowed; PARAM_SET is not.
        r.send(r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
        r.sentinel()
        assert r.params["PTCH_LAMBDA"] == 7.0
        assert len(r.of("PARAM_VALUE")) == 1  # only the sentinel's answer
        assert r.vehicle.counters["unsigned_rejected"] == 1
        assert r.vlink.counters.rx_rejected == 1 and r.vlink.counters.rx_bad == 1
        assert r.vehicle.counters.get("gcs_rx_PARAM_SET", 0) == 0  # never reached the station
        # The vehicle signs its replies; a client without the key decodes them unchecked.
        reply = r.of("PARAM_VALUE")[0]
        assert reply.get_header().incompat_flags & M.MAVLINK_IFLAG_SIGNED and not reply.get_signed()
        r.client.setup_signing(KEY)
        r.send(r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
        r.pump(lambda: len(r.of("PARAM_VALUE")) == 2)
        echo = r.of("PARAM_VALUE")[1]
        assert echo.param_value == 9.0 and echo.get_signed()
        assert r.params["PTCH_LAMBDA"] == 9.0
        assert r.vehicle.counters["unsigned_rejected"] == 1
    finally:
        r.close()


def test_signing_replay_and_wrong_key_rejected():
    r = Rig(require_signed=True, key=KEY)
    try:
        r.client.setup_signing(KEY)
        first = r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 8.0, M.MAV_PARAM_TYPE_REAL32)
        r.send(first)
        recorded = bytes(first.get_msgbuf())
        r.send(r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
        r.wait_for("PARAM_VALUE", 2)
        assert r.params["PTCH_LAMBDA"] == 9.0
        # The recorded signed 8.0 packet, replayed from another socket: timestamp not newer -> rejected.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(recorded, ("127.0.0.1", r.port))
        # A client with the wrong key.
        intruder = Link(f"udpout:127.0.0.1:{r.port}", GCS_SYS, 191)
        try:
            intruder.setup_signing(hashlib.sha256(b"wrong").digest())
            intruder.send(intruder.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 1.0, M.MAV_PARAM_TYPE_REAL32))
            intruder.send(intruder.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                           M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                           custom_mode(Mode.ENGAGED), 0, 0, 0, 0, 0))
            r.pump(lambda: r.vehicle.counters.get("unsigned_rejected", 0) >= 3)
        finally:
            intruder.close()
        r.sentinel()
        assert r.params["PTCH_LAMBDA"] == 9.0 and r.requests == []
        assert r.vehicle.counters["unsigned_rejected"] == 3
        assert r.vehicle.counters["gcs_bad_signatures"] >= 3
    finally:
        r.close()


def test_require_signed_without_link_signing_still_refuses(rig):
    """Defence in depth: require_signed on a link nobody set up for signing acts on no command."""
    rig.gs.signing.require_signed = True
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
    rig.send(rig.client.mav.set_mode_encode(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 1))
    rig.send(attitude_target(rig, 0.05, 0.0))
    rig.sentinel()
    assert rig.params["PTCH_LAMBDA"] == 7.0 and rig.requests == []
    assert rig.vehicle.counters["unsigned_rejected"] == 3
    assert rig.of("COMMAND_ACK") == []


def test_allow_unsigned_policy():
    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        vehicle = VehicleState()
        gs = GroundStation(link, ParamTable(), vehicle, require_signed=True)
        assert gs.signing.allow_unsigned(None, M.MAVLINK_MSG_ID_HEARTBEAT)
        assert gs.signing.allow_unsigned(None, M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST)
        for msg_id in (M.MAVLINK_MSG_ID_PARAM_SET, M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT,
                       M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, M.MAVLINK_MSG_ID_SET_MODE):
            assert not gs.signing.allow_unsigned(None, msg_id)
        assert vehicle.counters["unsigned_rejected"] == 5
        gs.signing.require_signed = False
        assert gs.signing.allow_unsigned(None, M.MAVLINK_MSG_ID_PARAM_SET)
    finally:
        link.close()


# --- pure helpers ------------------------------------------------------------------------------------

def test_pure_helpers():
    assert pitch_from_quaternion(quaternion_from_pitch(0.2)) == pytest.approx(0.2)
    assert pitch_from_quaternion([2.0, 0.0, 0.0, 0.0]) == 0.0
    assert wire_to_value(float(np.float32(0.446))) == 0.446
    assert math.isnan(wire_to_value(float("nan")))
    for h in (0.0, 5000.0, 11000.0, 15000.0):
        assert pressure_altitude_m(isa(h).pressure_pa) == pytest.approx(h, abs=0.01)
    nak = ftp_nak_payload(list(ftp_request(0xFFFF, 1, 3)), 10)
    assert struct.unpack("<HBBBBBBI", nak[:12])[:5] == (0, 1, 129, 1, 3) and nak[12] == 10 and len(nak) == 251


def test_mode_acks_out_of_lost_control_say_what_the_flight_computer_will_do():
    """ENGAGED before a loss of control has cleared: TEMPORARILY_REJECTED (a later try may pass);
    FAILSAFE: DENIED (never a request); STANDBY: ACCEPTED. Each valid request still reaches the
    flight computer, which refuses it with the reason in a STATUSTEXT."""
    vehicle = VehicleState(mode=Mode.LOST_CONTROL, engage_refusal="0.6 of 2 s with the loop off",
                           sensors_healthy=True)
    r = Rig(vehicle=vehicle)
    try:
        flag = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        for mode in (Mode.ENGAGED, Mode.FAILSAFE, Mode.STANDBY):
            r.send(r.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, custom_mode(mode),
                                                    0, 0, 0, 0, 0))
        r.send(r.client.mav.set_mode_encode(1, flag, custom_mode(Mode.ENGAGED)))
        acks = r.wait_for("COMMAND_ACK", 4)
        assert [a.result for a in acks] == [M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_DENIED,
                                            M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_TEMPORARILY_REJECTED]
        # The refusal travels with the request: applied after STANDBY, ENGAGED is still refused (as ACKed).
        assert [(q.mode, bool(q.refused)) for q in r.requests] == [
            (Mode.ENGAGED, True), (Mode.STANDBY, False), (Mode.ENGAGED, True)]
        vehicle.engage_refusal = ""  # cleared: ENGAGED is accepted
        r.send(r.client.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, flag, custom_mode(Mode.ENGAGED),
                                                0, 0, 0, 0, 0))
        assert r.wait_for("COMMAND_ACK", 5)[-1].result == M.MAV_RESULT_ACCEPTED
    finally:
        r.close()
