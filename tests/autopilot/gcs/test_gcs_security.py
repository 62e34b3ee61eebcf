"""A ground-station link no stranger can steer: the control allowlist, signing that verifies
before it records, and the start-up warning for unauthenticated control.

Over real loopback UDP with the ``Rig`` of ``test_gcs_link`` (a ``GroundStation`` on
``udpin:127.0.0.1:0`` and a ``Link`` client); a stranger is that client claiming another
system id, or a second ``Link`` on its own socket. The only wall-clock waits are polling
loops bounded by a deadline.
"""

from __future__ import annotations

import hashlib
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common
from test_gcs_link import GCS_COMP, GCS_SYS, KEY, Rig, attitude_target, ftp_request

from autopilot.gcs.signing import SIGNED_ONLY_IDS, unsigned_control_warning
from autopilot.gcs.station import CONTROL_TYPES, DEFAULT_GCS_SYSIDS, GroundStation
from autopilot.gcs.telemetry import DEFAULT_RATES_HZ
from autopilot.params import PARAM_SPECS, ParamTable
from autopilot.vehicle.modes import Mode, custom_mode
from autopilot.vehicle.state import SetAttitudeTarget, SetMode, VehicleState
from autopilot.wire import signing
from autopilot.wire.link import MAVLINK as M
from autopilot.wire.link import Link
from autopilot.wire.signing import VerifyingMAVLink
from tools.cli import build_parser
from tools.demo import free_udp_port, stop_child

STRANGER = 77
WRONG_KEY = hashlib.sha256(b"not the key").digest()
TEN_YEARS = 10 * 365 * 86400 * 100_000  # in signing units of 10 us
CUSTOM = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def control_requests(rig: Rig) -> None:
    """Every flight-changing request the station handles, sent by the rig's client."""
    mav = rig.client.mav
    rig.send(mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
    rig.send(mav.set_mode_encode(1, CUSTOM, custom_mode(Mode.STANDBY)))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, CUSTOM, custom_mode(Mode.STANDBY), 0, 0, 0, 0, 0))
    rig.send(mav.command_int_encode(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, CUSTOM, custom_mode(Mode.ENGAGED),
                                    0, 0, 0, 0, 0))
    rig.send(attitude_target(rig, 0.05, 0.0))


@pytest.fixture
def rig():
    r = Rig(vehicle=VehicleState(mode=Mode.ENGAGED))
    yield r
    r.close()


# --- the allowlist -------------------------------------------------------------------------------

def test_stranger_changes_nothing_and_is_told_so(rig):
    version = rig.params.version
    rig.client.mav.srcSystem = STRANGER
    control_requests(rig)
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                M.MAVLINK_MSG_ID_ATTITUDE, -1, 0, 0, 0, 0, 0))
    rig.send(rig.client.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    rig.send(rig.client.mav.mission_count_encode(1, 1, 3, M.MAV_MISSION_TYPE_MISSION))
    rig.send(rig.client.mav.mission_clear_all_encode(1, 1, M.MAV_MISSION_TYPE_MISSION))
    acks = rig.wait_for("COMMAND_ACK", 5)
    rig.wait_for("MISSION_ACK", 2)
    rig.sentinel()  # a read, answered for anyone: everything before it has been handled

    assert rig.params["PTCH_LAMBDA"] == 7.0 and rig.params.version == version
    assert rig.requests == [] and rig.vehicle.mode == Mode.ENGAGED
    assert rig.gs.telemetry.rates_hz["ATTITUDE"] == DEFAULT_RATES_HZ["ATTITUDE"]
    # PARAM_SET: the parameter protocol's rejection, PARAM_VALUE with the unchanged value.
    echo = rig.of("PARAM_VALUE")[0]
    assert (echo.param_id, echo.param_value) == ("PTCH_LAMBDA", 7.0)
    assert [(a.command, a.result) for a in acks] == [
        (M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_DENIED), (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED),
        (M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_DENIED), (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_RESULT_DENIED),
        (M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_DENIED)]
    assert all((a.target_system, a.target_component) == (STRANGER, GCS_COMP) for a in acks)
    assert [a.type for a in rig.of("MISSION_ACK")] == [M.MAV_MISSION_DENIED] * 2
    assert rig.of("STATUSTEXT") == []  # a stranger cannot make the vehicle talk to the others
    c = rig.vehicle.counters
    assert c["gcs_denied_sysid"] == 9
    assert not {"gcs_param_set", "gcs_cmd_accepted", "gcs_cmd_denied", "gcs_attitude_target_rejected"} & set(c)


def test_stranger_on_its_own_socket_is_refused_too(rig):
    stranger = Link(f"udpout:127.0.0.1:{rig.port}", STRANGER, GCS_COMP)
    try:
        stranger.send(stranger.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, CUSTOM,
                                                          custom_mode(Mode.STANDBY), 0, 0, 0, 0, 0))
        got: list = []
        deadline = time.monotonic() + 2.0
        while not got and time.monotonic() < deadline:
            rig.gs.handle(rig.now_s)
            stranger.wait(0.005)
            got += [m for m in stranger.recv_all() if m.get_type() == "COMMAND_ACK"]
        assert got and got[0].result == M.MAV_RESULT_DENIED
        assert rig.gs.handle(rig.now_s) == [] and rig.vehicle.counters["gcs_denied_sysid"] == 1
    finally:
        stranger.close()


def test_stranger_may_still_read(rig):
    rig.client.mav.srcSystem = STRANGER
    mav = rig.client.mav
    rig.send(mav.param_request_list_encode(1, 1))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                     0, 0, 0, 0, 0, 0))
    rig.send(mav.command_long_encode(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, M.MAVLINK_MSG_ID_ATTITUDE,
                                     0, 0, 0, 0, 0, 0))
    rig.send(mav.mission_request_list_encode(1, 1, M.MAV_MISSION_TYPE_MISSION))
    rig.send(mav.file_transfer_protocol_encode(0, 1, 1, ftp_request(1, 0, 4, b"@PARAM/param.pck")))
    assert len(rig.wait_for("PARAM_VALUE", len(PARAM_SPECS))) == len(PARAM_SPECS)
    assert [a.result for a in rig.wait_for("COMMAND_ACK", 2)] == [M.MAV_RESULT_ACCEPTED] * 2
    assert rig.wait_for("AUTOPILOT_VERSION") and rig.wait_for("MESSAGE_INTERVAL")
    assert rig.wait_for("MISSION_COUNT")[0].count == 0 and rig.wait_for("FILE_TRANSFER_PROTOCOL")
    assert "gcs_denied_sysid" not in rig.vehicle.counters


def test_allowed_station_controls(rig):
    control_requests(rig)
    assert rig.pump(lambda: len(rig.requests) == 4)
    assert rig.wait_for("PARAM_VALUE")[0].param_value == 9.0 and rig.params["PTCH_LAMBDA"] == 9.0
    assert rig.requests[:3] == [SetMode(Mode.STANDBY), SetMode(Mode.STANDBY), SetMode(Mode.ENGAGED)]
    assert isinstance(rig.requests[3], SetAttitudeTarget)
    assert [a.result for a in rig.wait_for("COMMAND_ACK", 3)] == [M.MAV_RESULT_ACCEPTED] * 3
    assert "gcs_denied_sysid" not in rig.vehicle.counters


def test_allowlist_is_the_constructor_argument(rig):
    assert rig.gs.gcs_sysids == DEFAULT_GCS_SYSIDS == {245, 255}
    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        assert GroundStation(link, ParamTable(), VehicleState(), gcs_sysids=[254, 255]).gcs_sysids == {254, 255}
        for bad in ([], [0], [256], [255, -1]):
            with pytest.raises(ValueError, match="1..255"):
                GroundStation(link, ParamTable(), VehicleState(), gcs_sysids=bad)
    finally:
        link.close()
    rig.gs = GroundStation(rig.vlink, rig.params, rig.vehicle, gcs_sysids=[254])
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
    assert rig.wait_for("PARAM_VALUE")[0].param_value == 7.0  # 255 is no longer allowed
    rig.client.mav.srcSystem = 254
    rig.send(rig.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 9.0, M.MAV_PARAM_TYPE_REAL32))
    assert rig.wait_for("PARAM_VALUE", 2)[1].param_value == 9.0 and rig.params["PTCH_LAMBDA"] == 9.0


def test_gcs_sysid_flag():
    args = build_parser().parse_args(["autopilot", "--gcs-sysid", "255", "--gcs-sysid", "254"])
    assert args.gcs_sysid == [255, 254]
    assert build_parser().parse_args(["autopilot"]).gcs_sysid is None  # GroundStation's default {245, 255}


def _heartbeat_and_ack(gcs: Link, command: int, deadline_s: float = 10.0):
    """The autopilot's COMMAND_ACK for ``command``, then its next HEARTBEAT after it."""
    ack = None
    deadline = time.monotonic() + deadline_s
    while time.monotonic() < deadline:
        gcs.wait(0.05)
        for m in gcs.recv_all():
            if m.get_type() == "COMMAND_ACK" and m.command == command:
                ack = m
            elif ack is not None and m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                return ack, m
    raise AssertionError("no COMMAND_ACK and HEARTBEAT from the autopilot")


@pytest.mark.system
def test_autopilot_process_takes_control_only_from_gcs_sysid():
    """``pitchloop autopilot --gcs-sysid 254`` as an OS process: 255 is refused, 254 is obeyed (a request for
    STANDBY: with no simulator there is nothing to engage on)."""
    gcs_port = free_udp_port()
    gcs = Link(f"udpin:127.0.0.1:{gcs_port}", GCS_SYS, GCS_COMP)
    ap = subprocess.Popen([sys.executable, "-m", "tools.cli", "autopilot", "--sim",
                           f"udpout:127.0.0.1:{free_udp_port()}", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
                           "--gcs-sysid", "254", "--engage", "command"], stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 10.0
        while not any(m.get_type() == "HEARTBEAT" for m in gcs.recv_all()) and time.monotonic() < deadline:
            gcs.wait(0.05)
        standby = gcs.mav.command_long_encode(1, 1, M.MAV_CMD_DO_SET_MODE, 0, CUSTOM, custom_mode(Mode.STANDBY),
                                             0, 0, 0, 0, 0)
        gcs.send(standby)
        ack, hb = _heartbeat_and_ack(gcs, M.MAV_CMD_DO_SET_MODE)
        assert ack.result == M.MAV_RESULT_DENIED and hb.custom_mode == custom_mode(Mode.STANDBY)
        gcs.mav.srcSystem = 254
        gcs.send(standby)
        ack, hb = _heartbeat_and_ack(gcs, M.MAV_CMD_DO_SET_MODE)
        assert ack.result == M.MAV_RESULT_ACCEPTED and hb.custom_mode == custom_mode(Mode.STANDBY)
        # an arm with no sensor frame ever: not armable, so refused (a later try may pass), still STANDBY
        gcs.send(gcs.mav.command_long_encode(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        ack, hb = _heartbeat_and_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM)
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and hb.custom_mode == custom_mode(Mode.STANDBY)
    finally:
        stop_child(ap)
        gcs.close()
    assert "WARNING" not in ap.stderr.read()  # loopback: no unauthenticated-control warning


# --- signing: verify, then record ------------------------------------------------------------------

def signed_param_set(key: bytes, timestamp: int, value: float = 9.0, link_id: int = 0,
                     src: tuple[int, int] = (GCS_SYS, GCS_COMP)) -> bytes:
    """A PARAM_SET packet signed with ``key`` at ``timestamp``, packed by pymavlink."""
    mav = common.MAVLink(None, srcSystem=src[0], srcComponent=src[1])
    mav.signing.secret_key, mav.signing.sign_outgoing = key, True
    mav.signing.link_id, mav.signing.timestamp = link_id, timestamp
    return bytes(mav.param_set_encode(1, 1, b"PTCH_LAMBDA", value, M.MAV_PARAM_TYPE_REAL32).pack(mav))


def receiver(cls, now: int):
    mav = cls(None, srcSystem=1, srcComponent=1)
    mav.robust_parsing = True
    mav.signing.secret_key, mav.signing.timestamp = KEY, now
    return mav


def accepted(mav, packet: bytes) -> bool:
    msgs = mav.parse_buffer(packet) or []
    return [m.get_type() for m in msgs] == ["PARAM_SET"]


def test_stock_pymavlink_is_locked_out_and_ours_is_not():
    """The quirk, shown on pymavlink's own class (if this fails, pymavlink fixed it: update docs/gcs.md)."""
    now = Link._now_signing_timestamp()
    forged = signed_param_set(WRONG_KEY, now + TEN_YEARS)
    genuine = signed_param_set(KEY, now + 10)
    stock, ours = receiver(common.MAVLink, now), receiver(VerifyingMAVLink, now)
    assert not accepted(stock, forged) and not accepted(stock, genuine)  # locked out by a packet without the key
    assert not accepted(ours, forged) and accepted(ours, genuine)
    assert ours.signing.stream_timestamps == {(0, GCS_SYS, GCS_COMP): now + 10}
    assert ours.signing.timestamp == now + 10


def test_replay_rules_after_verification():
    now = Link._now_signing_timestamp()
    mav = receiver(VerifyingMAVLink, now)
    first = signed_param_set(KEY, now + 100)
    assert accepted(mav, first)
    assert not accepted(mav, first)  # replayed
    assert not accepted(mav, signed_param_set(KEY, now + 50))  # older on a known stream
    assert accepted(mav, signed_param_set(KEY, now + 101))
    # A new stream (another link id) may lag our timestamp by one minute, not more.
    assert accepted(mav, signed_param_set(KEY, now - signing.NEW_STREAM_WINDOW + 200, link_id=1))
    assert not accepted(mav, signed_param_set(KEY, now - signing.NEW_STREAM_WINDOW - 1, link_id=2))
    # A correctly signed packet far ahead of our clock is accepted (the spec sets no bound) and
    # raises our own timestamp with it.
    assert accepted(mav, signed_param_set(KEY, now + TEN_YEARS, link_id=3))
    assert mav.signing.timestamp == now + TEN_YEARS
    assert not signing.check_signature(mav.signing, b"\xfd" * 5, GCS_SYS, GCS_COMP)  # too short to hold one


def forge(r: Rig, link_id: int) -> None:
    """One PARAM_SET from a second socket with the genuine ids and link id, the wrong key and a
    timestamp ten years ahead; pumped until the station has rejected it."""
    forger = Link(f"udpout:127.0.0.1:{r.port}", GCS_SYS, GCS_COMP)
    try:
        forger.setup_signing(WRONG_KEY)
        forger.mav.signing.link_id = link_id
        forger.mav.signing.timestamp = Link._now_signing_timestamp() + TEN_YEARS
        bad = r.vlink.mav.signing.badsig_count
        forger.send(forger.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 1.0, M.MAV_PARAM_TYPE_REAL32))
        assert r.pump(lambda: r.vlink.mav.signing.badsig_count > bad)
    finally:
        forger.close()


def genuine_param_set(r: Rig, value: float) -> None:
    before = len(r.of("PARAM_VALUE"))
    r.send(r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", value, M.MAV_PARAM_TYPE_REAL32))
    assert r.pump(lambda: len(r.of("PARAM_VALUE")) > before)


def test_forged_future_packet_does_not_lock_out_the_genuine_station():
    r = Rig(require_signed=True, key=KEY)
    try:
        r.client.setup_signing(KEY)
        first = r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 8.0, M.MAV_PARAM_TYPE_REAL32)
        r.send(first)
        recorded = bytes(first.get_msgbuf())
        r.wait_for("PARAM_VALUE")
        assert r.params["PTCH_LAMBDA"] == 8.0
        forge(r, r.client.mav.signing.link_id)
        assert r.params["PTCH_LAMBDA"] == 8.0 and r.vehicle.counters["unsigned_rejected"] == 1
        stream = (r.client.mav.signing.link_id, GCS_SYS, GCS_COMP)
        assert r.vlink.mav.signing.stream_timestamps[stream] < Link._now_signing_timestamp() + TEN_YEARS // 2
        genuine_param_set(r, 9.0)
        echo = r.of("PARAM_VALUE")[-1]
        assert echo.param_value == 9.0 and echo.get_signed() and r.params["PTCH_LAMBDA"] == 9.0
        # A replay of the genuine station's first packet is still refused, and so is an unsigned one.
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(recorded, ("127.0.0.1", r.port))
        assert r.pump(lambda: r.vehicle.counters["unsigned_rejected"] == 2)
        r.client.mav.signing.sign_outgoing = False
        r.send(r.client.mav.param_set_encode(1, 1, b"PTCH_LAMBDA", 1.0, M.MAV_PARAM_TYPE_REAL32))
        assert r.pump(lambda: r.vehicle.counters["unsigned_rejected"] == 3)
        r.sentinel()
        assert r.params["PTCH_LAMBDA"] == 9.0
    finally:
        r.close()


def test_forged_packet_first_on_a_new_stream_does_not_lock_it():
    r = Rig(require_signed=True, key=KEY)
    try:
        r.client.setup_signing(KEY)  # not used yet: the stream is new to the vehicle
        forge(r, r.client.mav.signing.link_id)
        assert r.vlink.mav.signing.stream_timestamps == {}
        genuine_param_set(r, 9.0)
        assert r.of("PARAM_VALUE")[-1].param_value == 9.0 and r.params["PTCH_LAMBDA"] == 9.0
    finally:
        r.close()


# --- the start-up warning ---------------------------------------------------------------------------

@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14550", "udpout:127.0.0.1:14550", "udpin:127.5.6.7:0",
                                 "udp:localhost:14550", "tcp:LOCALHOST:5760", "udpout:[::1]:14550"])
def test_loopback_gets_no_warning(url):
    assert unsigned_control_warning(url, signed=False) is None


@pytest.mark.parametrize("url", ["udpin:0.0.0.0:14550", "udpout:192.168.1.5:14550", "udpin::14550",
                                 "udpout:gcs.example:14550", "tcpin:10.0.0.2:5760", "udpbcast:192.168.1.255:14550",
                                 "/dev/ttyUSB0,57600"])
def test_reachable_unsigned_control_is_warned_about(url):
    warning = unsigned_control_warning(url, signed=False)
    assert warning is not None and url in warning and "--gcs-key" in warning
    assert unsigned_control_warning(url, signed=True) is None


def test_warning_reaches_each_new_ground_station_once(rig):
    rig.gs.connect_warning = "unsigned control on udpin:0.0.0.0:14550: use --gcs-key"
    rig.sentinel()
    rig.sentinel()
    rig.client.mav.srcSystem = 254
    rig.sentinel()
    texts = rig.wait_for("STATUSTEXT", 4)
    assert [t.severity for t in texts] == [M.MAV_SEVERITY_WARNING] * 4  # two chunks, twice
    assert "".join(t.text for t in texts[:2]) == rig.gs.connect_warning
    rig.sentinel()
    assert len(rig.of("STATUSTEXT")) == 4


def test_signing_covers_every_flight_changing_type():
    link = Link("udpin:127.0.0.1:0", 1, 1)
    try:
        vehicle = VehicleState()
        gs = GroundStation(link, ParamTable(), vehicle, require_signed=True)
        for msg_id in (M.MAVLINK_MSG_ID_MISSION_COUNT, M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL):
            assert not gs.signing.allow_unsigned(None, msg_id)
        assert gs.signing.allow_unsigned(None, M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST)
        assert {M.mavlink_map[i].msgname for i in SIGNED_ONLY_IDS} == CONTROL_TYPES
    finally:
        link.close()
