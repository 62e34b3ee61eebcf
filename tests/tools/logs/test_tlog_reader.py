"""The streaming tlog reader (tools/logs/reader.py) on the demo's real tlogs and on damaged copies of them.

The damaged files are derived here from the real recordings: cut in the middle of a record,
records with unknown message ids spliced in, a second vehicle made by re-encoding every
message with other system ids (pymavlink), a flipped byte, an empty file. The helpers are
imported by test_refly.py and test_report.py too.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import pytest
from pymavlink import mavutil

from autopilot.wire.link import MAVLINK
from tools.logs.reader import (
    BootClock,
    TlogError,
    TlogReader,
    choose_system,
    is_vehicle_heartbeat,
    iter_records,
    require_records,
    scan,
)
from tools.logs.signals import VehicleType, vehicle_type

FRAMES = 641
UNKNOWN_ID = 61_000  # not in the all dialect
RECORDS = 5 * FRAMES + 41 + 2 * 101 + 11 + 1 + 2
"""Records of the demo's autopilot-sim.tlog besides the autopilot's heartbeats: five a frame
(SIM_STATE, ACTUATOR_OUTPUT_STATUS, SCALED_PRESSURE, ATTITUDE, HIL_ACTUATOR_CONTROLS), VFR_HUD at
4 Hz, SERVO_OUTPUT_RAW at 10 Hz each way and the simulator's HEARTBEAT at 1 Hz, all of sensor time
over t = 0..10 s, the simulator's HEARTBEAT after its last frame, and the STATUSTEXTs of the
engagement at 2 s and of the STANDBY when the simulation ended."""
CUT_RECORD = 2000


# --- deriving damaged files from a real recording ------------------------------------------
def record_offsets(data: bytes) -> list[int]:
    """Start of every record of a clean tlog (8-byte time, MAVLink 2 packet), walked by hand."""
    offsets, pos = [], 0
    while pos < len(data):
        offsets.append(pos)
        assert data[pos + 8] == 0xFD
        pos += 8 + 12 + data[pos + 9] + (13 if data[pos + 10] & 1 else 0)
    assert pos == len(data)
    return offsets


def records_and_messages(src: Path):
    """(record bytes, message as pymavlink's mavlogfile reads it) for each record of a clean tlog."""
    data = src.read_bytes()
    offsets = record_offsets(data) + [len(data)]
    log = mavutil.mavlogfile(str(src))
    i = 0
    while (msg := log.recv_msg()) is not None:
        yield data[offsets[i]:offsets[i + 1]], msg
        i += 1
    assert i == len(offsets) - 1


def cut_mid_record(src: Path, dst: Path, record: int = CUT_RECORD, into_bytes: int = 20) -> int:
    """Copy ``src`` cut ``into_bytes`` into record number ``record``; return where that record starts."""
    data = src.read_bytes()
    start = record_offsets(data)[record]
    dst.write_bytes(data[:start + into_bytes])
    return start


def unknown_record(t_us: int, seq: int) -> bytes:
    """A well-formed MAVLink 2 record whose message id the dialect does not know."""
    payload = bytes(range(12))
    header = bytes([0xFD, len(payload), 0, 0, seq & 0xFF, 7, 1]) + UNKNOWN_ID.to_bytes(3, "little")
    return struct.pack(">Q", t_us) + header + payload + b"\x12\x34"


def with_unknown_ids(src: Path, dst: Path, every: int = 500) -> int:
    """Copy ``src`` with an unknown-id record after every ``every`` records and one at the end."""
    data = src.read_bytes()
    offsets = record_offsets(data) + [len(data)]
    out, n = bytearray(), 0
    for i in range(len(offsets) - 1):
        rec = data[offsets[i]:offsets[i + 1]]
        out += rec
        if (i + 1) % every == 0 or i == len(offsets) - 2:
            out += unknown_record(struct.unpack(">Q", rec[:8])[0] + 1, n)
            n += 1
    dst.write_bytes(bytes(out))
    return n


def with_second_vehicle(src: Path, dst: Path, id_map: dict[int, int] | None = None) -> None:
    """Merge ``src`` with a copy of itself whose messages are re-encoded by pymavlink under other
    system ids (1 -> 3, 2 -> 4), each copy 1 us after its original: two vehicles in one log."""
    id_map = id_map or {1: 3, 2: 4}
    encoders = {new: MAVLINK.MAVLink(None, srcSystem=new, srcComponent=1) for new in id_map.values()}
    out = bytearray()
    for original, msg in records_and_messages(src):
        t_us = struct.unpack(">Q", original[:8])[0]
        out += original
        mav = encoders[id_map[msg.get_srcSystem()]]
        mav.srcComponent = msg.get_srcComponent()
        out += struct.pack(">Q", t_us + 1) + msg.pack(mav)
    dst.write_bytes(bytes(out))


def flip_byte(src: Path, dst: Path, record: int = 1000) -> None:
    """Copy ``src`` with one payload byte of record ``record`` inverted (a CRC error)."""
    data = bytearray(src.read_bytes())
    data[record_offsets(bytes(data))[record] + 8 + 12] ^= 0xFF
    dst.write_bytes(bytes(data))


def clean_records(path: Path) -> int:
    """Records in a clean tlog, as pymavlink counts them (7 a frame plus 1 Hz heartbeats)."""
    log = mavutil.mavlogfile(str(path))
    n = 0
    while log.recv_msg() is not None:
        n += 1
    return n


@pytest.fixture(scope="module")
def sim_tlog(demo_recording) -> Path:
    return demo_recording / "autopilot-sim.tlog"


@pytest.fixture(scope="module")
def n_records(sim_tlog) -> int:
    log = mavutil.mavlogfile(str(sim_tlog))
    n = wall = 0
    while (msg := log.recv_msg()) is not None:
        n += 1
        wall += msg.get_type() == "HEARTBEAT" and msg.get_srcSystem() == 1
    # The frames' records, plus the autopilot's heartbeats at 1 Hz of wall time: as many as the
    # flight took on this machine (a loaded one takes longer), so counted, not bounded. A frame the
    # bridge had to send again (a stall past the 20 ms resend; the fixture tries three flights for
    # one without) adds its records and the answer's: then only a lower bound holds.
    resends = int(re.search(r"(\d+) resends", (sim_tlog.parent / "sim.log").read_text()).group(1))
    assert wall >= 1 and (n - wall == RECORDS if not resends else n - wall > RECORDS)
    return n


# --- clean recordings ----------------------------------------------------------------------
def test_reader_yields_what_pymavlink_reads_in_order_with_time_and_source(sim_tlog, n_records):
    log = mavutil.mavlogfile(str(sim_tlog))
    expected = []
    while (m := log.recv_msg()) is not None:
        expected.append((m._timestamp, m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.to_dict()))
    got = [(t, m.get_type(), m.get_srcSystem(), m.get_srcComponent(), m.to_dict()) for t, m in iter_records(sim_tlog)]
    assert got == expected
    assert len(got) == n_records


MAVFILE_ATTRIBUTES = {"_posted", "_link", "_timestamp"}
"""What ``mavutil.mavlogfile`` adds to a message after the parser built it."""


def _same_message(ours, theirs) -> None:
    """Field for field, header and buffers included, the same pymavlink message (mavlogfile
    parses with pymavlink's "all" dialect, a superset of the common one used here)."""
    assert type(ours).__name__ == type(theirs).__name__
    skip = MAVFILE_ATTRIBUTES | {"_header"}
    assert {k: v for k, v in vars(ours).items() if k not in skip} == {
        k: v for k, v in vars(theirs).items() if k not in skip}
    assert vars(ours._header) == vars(theirs._header)


def _mavlogfile_messages(path: Path) -> list:
    log = mavutil.mavlogfile(str(path))
    out = []
    while (m := log.recv_msg()) is not None:
        out.append(m)
    return out


@pytest.mark.parametrize("name", ["autopilot-sim.tlog", "sim.tlog", "autopilot-gcs0.tlog"])
def test_messages_are_the_objects_pymavlinks_parser_builds(demo_recording, name):
    path = demo_recording / name
    ours = list(TlogReader(path))
    theirs = _mavlogfile_messages(path)
    assert len(ours) == len(theirs) > 0
    for (t, a), b in zip(ours, theirs, strict=True):
        assert t == a._timestamp == b._timestamp
        _same_message(a, b)


def test_signed_and_mavlink1_packets(tmp_path):
    key = bytes(range(32))
    signer = MAVLINK.MAVLink(None, srcSystem=1, srcComponent=1)
    signer.signing.secret_key = key
    signer.signing.sign_outgoing = True
    signer.signing.timestamp = 1
    plain = MAVLINK.MAVLink(None, srcSystem=9, srcComponent=3)
    msgs = [
        (signer, MAVLINK.MAVLink_statustext_message(6, b"signed text", 0, 0), False),
        (signer, MAVLINK.MAVLink_named_value_float_message(10, b"sigma", 0.25), False),
        (plain, MAVLINK.MAVLink_attitude_message(20, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6), True),
        (plain, MAVLINK.MAVLink_heartbeat_message(1, 8, 0, 0, 0, 3), True),
        (plain, MAVLINK.MAVLink_hil_actuator_controls_message(5, [0.5] * 16, 128, 1), False),
    ]
    path = tmp_path / "mixed.tlog"
    with open(path, "wb") as f:
        for i, (mav, msg, v1) in enumerate(msgs):
            f.write(struct.pack(">Q", 1_800_000_000_000_000 + i) + msg.pack(mav, force_mavlink1=v1))
    reader = TlogReader(path)
    ours = list(reader)
    assert [m.get_type() for _, m in ours] == ["STATUSTEXT", "NAMED_VALUE_FLOAT", "ATTITUDE", "HEARTBEAT",
                                               "HIL_ACTUATOR_CONTROLS"]
    for (_, a), b in zip(ours, _mavlogfile_messages(path), strict=True):
        _same_message(a, b)
    assert ours[0][1].text == "signed text" and ours[1][1].name == "sigma"
    signed = ours[0][1].get_msgbuf()
    assert signed[2] & 1 and len(signed) == 10 + 1 + len(b"signed text") + 2 + 13  # header, payload, CRC, signature
    assert ours[2][1].get_msgbuf()[0] == 0xFE  # MAVLink 1
    assert sorted(reader.summary.systems) == [1, 9] and not reader.summary.damaged


def test_summary_counts_systems_and_choice(sim_tlog, n_records):
    s = scan(sim_tlog)
    assert s.records == n_records and s.bytes_consumed == s.size_bytes == sim_tlog.stat().st_size
    for name in ("ATTITUDE", "SCALED_PRESSURE", "SIM_STATE", "ACTUATOR_OUTPUT_STATUS", "HIL_ACTUATOR_CONTROLS"):
        assert s.counts[name] == FRAMES
    assert s.counts["VFR_HUD"] == 41 and s.counts["SERVO_OUTPUT_RAW"] == 2 * 101  # 4 Hz, and 10 Hz each way, over 10 s
    assert sorted(s.systems) == [1, 2]
    assert s.systems[1].mav_type == MAVLINK.MAV_TYPE_FIXED_WING
    assert s.systems[2].mav_type == MAVLINK.MAV_TYPE_GENERIC and s.systems[2].autopilot == MAVLINK.MAV_AUTOPILOT_INVALID
    assert s.vehicles() == [1]
    assert choose_system(s) == (1, "system 1 (the default vehicle id: pitchloop's, ArduPilot's, PX4's)")
    assert not s.damaged and s.problems() == []
    assert s.duration_s > 0 and s.first_time_s > 1.7e9


def test_filters_choose_what_is_yielded(sim_tlog, n_records):
    reader = TlogReader(sim_tlog, types=["ATTITUDE", "HIL_ACTUATOR_CONTROLS"], sysids=[2])
    got = [m.get_type() for _, m in reader]
    assert got == ["ATTITUDE"] * FRAMES
    assert reader.summary.decoded == FRAMES
    assert reader.summary.records == n_records  # every record is still parsed and counted
    with pytest.raises(KeyError, match="NO_SUCH"):
        TlogReader(sim_tlog, types=["NO_SUCH"])


def test_small_chunks_give_the_same_records(sim_tlog):
    whole = [(t, bytes(m.get_msgbuf())) for t, m in TlogReader(sim_tlog)]
    chunked = [(t, bytes(m.get_msgbuf())) for t, m in TlogReader(sim_tlog, chunk_bytes=1)]  # 4 records' worth
    assert chunked == whole


# --- damaged copies ------------------------------------------------------------------------
def test_cut_in_the_middle_of_a_record_gives_the_data_before_and_says_where(sim_tlog, tmp_path):
    cut = tmp_path / "cut.tlog"
    start = cut_mid_record(sim_tlog, cut)
    reader = TlogReader(cut)
    got = [bytes(m.get_msgbuf()) for _, m in reader]
    clean = [bytes(m.get_msgbuf()) for _, m in TlogReader(sim_tlog)]
    assert got == clean[:CUT_RECORD]
    s = reader.summary
    assert s.records == CUT_RECORD and s.bytes_consumed == start and s.size_bytes == start + 20
    assert s.truncation is not None and s.truncation.offset_bytes == start and s.truncation.present_bytes == 20
    assert s.truncation.needed_bytes > 20
    text = " ".join(s.problems())
    assert "cut in the middle of a record" in text and f"starting at byte {start}" in text
    assert f"{CUT_RECORD} complete records before the cut" in text


def test_cut_inside_the_timestamp_is_truncation_too(sim_tlog, tmp_path):
    cut = tmp_path / "cut5.tlog"
    start = cut_mid_record(sim_tlog, cut, record=10, into_bytes=5)
    s = scan(cut)
    assert s.records == 10 and s.truncation.offset_bytes == start and s.truncation.needed_bytes == 0


def test_unknown_message_ids_are_counted_and_skipped(sim_tlog, n_records, tmp_path):
    path = tmp_path / "unknown.tlog"
    n = with_unknown_ids(sim_tlog, path)
    reader = TlogReader(path)
    kinds = [m.get_type() for _, m in reader]
    assert len(kinds) == n_records and "UNKNOWN" not in " ".join(kinds)
    s = reader.summary
    assert s.unknown_ids == {UNKNOWN_ID: n} and s.records == n_records + n
    assert s.bad_records == 0 and s.truncation is None
    assert s.problems() == [f"unknown message ids (all dialect): {UNKNOWN_ID} x{n}"]


def _heartbeat_from(mav_type: int, autopilot: int, compid: int):
    """A HEARTBEAT as pymavlink decodes it off the wire, sent by component ``compid`` of system 7."""
    mav = MAVLINK.MAVLink(None, srcSystem=7, srcComponent=compid)
    packet = MAVLINK.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, MAVLINK.MAV_STATE_ACTIVE, 3).pack(mav)
    return MAVLINK.MAVLink(None).decode(bytearray(packet))


@pytest.mark.parametrize(("what", "mav_type", "autopilot", "compid", "vehicle"), [
    ("ground station", MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_AUTOPILOT_INVALID, MAVLINK.MAV_COMP_ID_MISSIONPLANNER, False),
    ("gimbal", MAVLINK.MAV_TYPE_GIMBAL, MAVLINK.MAV_AUTOPILOT_INVALID, MAVLINK.MAV_COMP_ID_GIMBAL, False),
    ("gimbal with an autopilot id", MAVLINK.MAV_TYPE_GIMBAL, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA,
     MAVLINK.MAV_COMP_ID_GIMBAL, False),
    ("ADS-B receiver", MAVLINK.MAV_TYPE_ADSB, MAVLINK.MAV_AUTOPILOT_INVALID, MAVLINK.MAV_COMP_ID_ADSB, False),
    ("fixed wing ArduPilot", MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA,
     MAVLINK.MAV_COMP_ID_AUTOPILOT1, True),
])
def test_is_vehicle_heartbeat_is_pymavlinks_answer(what, mav_type, autopilot, compid, vehicle):
    assert is_vehicle_heartbeat(mav_type, autopilot, compid) is vehicle, what
    # pymavlink's own heuristic (it reads only the message) agrees on these.
    msg = _heartbeat_from(mav_type, autopilot, compid)
    assert mavutil.mavfile.probably_vehicle_heartbeat(None, msg) is vehicle, what
    # Naming the system (the monitor's --sysid) accepts any autopilot, never a peripheral.
    assert is_vehicle_heartbeat(mav_type, MAVLINK.MAV_AUTOPILOT_INVALID, compid,
                                accept_invalid_autopilot=True) is vehicle, what


def test_is_vehicle_heartbeat_beyond_pymavlinks_list():
    fixed_wing, ardupilot = MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert is_vehicle_heartbeat(fixed_wing, ardupilot)  # no component known (a stored HEARTBEAT)
    assert not is_vehicle_heartbeat(fixed_wing, MAVLINK.MAV_AUTOPILOT_INVALID, 1)
    assert not is_vehicle_heartbeat(fixed_wing, None, 1)
    assert is_vehicle_heartbeat(fixed_wing, None, 1, accept_invalid_autopilot=True)
    assert not is_vehicle_heartbeat(fixed_wing, ardupilot, MAVLINK.MAV_COMP_ID_GIMBAL)
    assert not is_vehicle_heartbeat(None, ardupilot, 1, accept_invalid_autopilot=True)
    for peripheral in (MAVLINK.MAV_TYPE_ONBOARD_CONTROLLER, MAVLINK.MAV_TYPE_CAMERA, MAVLINK.MAV_TYPE_SERVO,
                       MAVLINK.MAV_TYPE_FLARM, MAVLINK.MAV_TYPE_ODID):
        assert not is_vehicle_heartbeat(peripheral, ardupilot, 1)


def write_heartbeats(path: Path, beats: list[tuple[int, int, int, int]]) -> None:
    """A tlog of HEARTBEATs, one per (sysid, compid, type, autopilot), a microsecond apart."""
    with open(path, "wb") as f:
        for i, (sysid, compid, mav_type, autopilot) in enumerate(beats):
            mav = MAVLINK.MAVLink(None, srcSystem=sysid, srcComponent=compid)
            msg = MAVLINK.MAVLink_heartbeat_message(mav_type, autopilot, 0, 0, MAVLINK.MAV_STATE_ACTIVE, 3)
            f.write(struct.pack(">Q", 1_800_000_000_000_000 + i) + msg.pack(mav))


def test_a_peripheral_is_not_a_vehicle_even_on_the_vehicles_system_id(tmp_path):
    """A companion computer on the vehicle's system id does not hide the vehicle (pymavlink keeps
    its vehicle type from vehicle heartbeats only), and one on its own system id is no vehicle."""
    fixed_wing, ardupilot = MAVLINK.MAV_TYPE_FIXED_WING, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA
    companion, invalid = MAVLINK.MAV_TYPE_ONBOARD_CONTROLLER, MAVLINK.MAV_AUTOPILOT_INVALID
    beats = [(1, 1, fixed_wing, ardupilot), (1, 191, companion, invalid), (3, 1, companion, ardupilot),
             (4, MAVLINK.MAV_COMP_ID_GIMBAL, MAVLINK.MAV_TYPE_GENERIC, ardupilot)]
    path = tmp_path / "peripherals.tlog"
    write_heartbeats(path, beats)
    s = scan(path)
    assert sorted(s.systems) == [1, 3, 4] and s.vehicles() == [1]
    assert (s.systems[1].mav_type, s.systems[1].autopilot, s.systems[1].heartbeat_compid) == (fixed_wing, ardupilot, 1)
    assert s.systems[3].mav_type == companion and not s.systems[3].is_vehicle


def test_the_vehicle_and_its_type_come_from_vehicle_heartbeats_not_a_ground_stations(tmp_path):
    """A ground station's HEARTBEATs, more of them than the vehicle's and first in the file, neither
    make it the vehicle nor give the vehicle's type; an ArduSub on system 7 is chosen, and is a submarine."""
    beats = [(255, 190, MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_AUTOPILOT_INVALID)] * 5 + \
        [(9, 191, MAVLINK.MAV_TYPE_ONBOARD_CONTROLLER, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA)] * 4 + \
        [(7, 1, MAVLINK.MAV_TYPE_SUBMARINE, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA)] * 2
    path = tmp_path / "gcs-first.tlog"
    write_heartbeats(path, beats)
    s = scan(path)
    assert choose_system(s) == (7, "system 7 (the only vehicle)")
    vtype = vehicle_type(s, 7)
    assert (vtype.mav_type, vtype.autopilot) == (MAVLINK.MAV_TYPE_SUBMARINE, MAVLINK.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert vtype.not_fixed_wing() == "not a fixed-wing pitch loop: MAV_TYPE_SUBMARINE, a submarine"
    assert vehicle_type(s, 255).not_fixed_wing().endswith("not a vehicle (a ground station or a peripheral)")
    assert vehicle_type(s, 42) == VehicleType()  # no such system: nothing said


def test_two_vehicles_are_listed_and_chosen(sim_tlog, tmp_path):
    path = tmp_path / "two.tlog"
    with_second_vehicle(sim_tlog, path)
    s = scan(path)
    assert sorted(s.systems) == [1, 2, 3, 4]
    assert s.vehicles() == [1, 3]
    sysid, why = choose_system(s)
    assert sysid == 1 and "2 vehicles in the log" in why and "choose with --sysid" in why
    assert choose_system(s, 3)[0] == 3
    with pytest.raises(TlogError, match="no messages from system id 7; the log has 1 .*, 2 .*, 3 .*, 4 "):
        choose_system(s, 7)
    # Without system 1, the busiest vehicle is chosen, and the reason says so.
    other = tmp_path / "two-no-1.tlog"
    with_second_vehicle(sim_tlog, other, {1: 5, 2: 6})
    only = tmp_path / "renumbered.tlog"
    data = other.read_bytes()
    offs = record_offsets(data) + [len(data)]
    only.write_bytes(b"".join(data[a:b] for a, b in zip(offs, offs[1:], strict=False) if data[a + 13] in (5, 6)))
    assert choose_system(scan(only)) == (5, "system 5 (the only vehicle)")


def test_a_flipped_byte_is_one_bad_stretch_and_the_rest_is_read(sim_tlog, n_records, tmp_path):
    path = tmp_path / "flip.tlog"
    flip_byte(sim_tlog, path)
    s = scan(path)
    assert s.bad_records == 1 and s.records == n_records - 1 and s.truncation is None
    assert "bad data skipped: 1 stretch(es)" in s.problems()[0]


def test_the_crc_verdict_is_pymavlinks(sim_tlog, n_records, tmp_path, monkeypatch):
    """With pymavlink told to ignore CRCs (its MAV_IGNORE_CRC switch) the flipped record is read:
    the reader has no CRC check of its own."""
    path = tmp_path / "flip.tlog"
    flip_byte(sim_tlog, path)
    monkeypatch.setattr(MAVLINK, "MAVLINK_IGNORE_CRC", 1)
    s = scan(path)
    assert s.records == n_records and s.bad_records == 0


def test_bad_incompat_flags_are_bad_data(sim_tlog, n_records, tmp_path):
    data = bytearray(sim_tlog.read_bytes())
    at = record_offsets(bytes(data))[300]
    data[at + 8 + 2] |= 0x02  # an incompatibility flag pymavlink does not know
    path = tmp_path / "flags.tlog"
    path.write_bytes(bytes(data))
    s = scan(path)
    assert s.records == n_records - 1 and s.bad_records == 1 and s.bad_offsets == [at]


@pytest.mark.parametrize("into_bytes", [8 + 2, 8 + 3, 8 + 11])
def test_a_cut_record_has_its_length_once_pymavlink_could_size_it(sim_tlog, tmp_path, into_bytes):
    cut = tmp_path / "cut.tlog"
    start = cut_mid_record(sim_tlog, cut, record=40, into_bytes=into_bytes)
    s = scan(cut)
    data = sim_tlog.read_bytes()
    full = record_offsets(data)[41] - start
    assert s.records == 40 and s.truncation.offset_bytes == start and s.truncation.present_bytes == into_bytes
    assert s.truncation.needed_bytes == (0 if into_bytes < 8 + 3 else full)
    assert not s.bad_records


def test_garbage_between_records_is_skipped(sim_tlog, n_records, tmp_path):
    data = sim_tlog.read_bytes()
    at = record_offsets(data)[500]
    path = tmp_path / "garbage.tlog"
    path.write_bytes(data[:at] + bytes([0xFD, 0xFE, 0x00] * 40) + data[at:])
    s = scan(path)
    assert s.records == n_records and s.bad_records == 1 and s.bad_bytes == 120 and s.bad_offsets == [at]


def test_empty_and_missing_files_are_clear_errors(tmp_path):
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    s = scan(empty)
    assert s.empty and s.records == 0 and s.describe() == ["empty.tlog: empty file (0 bytes)"]
    with pytest.raises(TlogError, match="empty file"):
        require_records(s)
    junk = tmp_path / "junk.tlog"
    junk.write_bytes(b"not a tlog at all\n" * 10)
    with pytest.raises(TlogError, match="no MAVLink records in 180 bytes"):
        require_records(scan(junk))
    with pytest.raises(TlogError, match="no such file"):
        TlogReader(tmp_path / "missing.tlog")


def test_a_32_bit_servo_time_is_continued_across_its_wrap_but_a_reboot_still_goes_back():
    """ArduPilot's SERVO_OUTPUT_RAW.time_usec is micros() in a uint32: it wraps after 71.6 min of
    uptime while ATTITUDE's time_boot_ms goes on; a 70 s flight was reported as 12 days."""
    mav = MAVLINK.MAVLink(None, srcSystem=1, srcComponent=1)

    def msg(m):
        return mav.decode(bytearray(m.pack(mav)))

    clock = BootClock()
    wrap_ms = 2**32 // 1000
    assert clock.stamp(msg(MAVLINK.MAVLink_attitude_message(wrap_ms - 10, 0, 0, 0, 0, 0, 0))) == (wrap_ms - 10) * 1000
    servo = MAVLINK.MAVLink_servo_output_raw_message(5_000, 0, *[1500] * 8)  # 5 ms after the wrap
    assert clock.stamp(msg(servo)) == 2**32 + 5_000
    assert clock.stamp(msg(MAVLINK.MAVLink_attitude_message(wrap_ms + 10, 0, 0, 0, 0, 0, 0))) == (wrap_ms + 10) * 1000
    # a reboot after an hour: the servo time far from the latest one, unwrapped or not, is as it is
    assert clock.stamp(msg(MAVLINK.MAVLink_attitude_message(3_500_000, 0, 0, 0, 0, 0, 0))) == 3_500_000_000
    assert clock.stamp(msg(MAVLINK.MAVLink_servo_output_raw_message(3_000_000, 0, *[1500] * 8))) == 3_000_000


# --- a host clock that lies ----------------------------------------------------------------------
def shift_times(src: Path, dst: Path, first: int, last: int | None, by_s: float) -> None:
    """Copy ``src`` with the timestamps of records ``first`` .. ``last`` (None: to the end) moved by ``by_s``."""
    data = bytearray(src.read_bytes())
    offsets = record_offsets(bytes(data))
    for at in offsets[first:None if last is None else last + 1]:
        t_us = struct.unpack_from(">Q", data, at)[0]
        struct.pack_into(">Q", data, at, t_us + int(by_s * 1e6))
    dst.write_bytes(bytes(data))


def _times(path: Path) -> list[float]:
    return [t for t, _ in iter_records(path)]


def test_one_damaged_timestamp_keeps_its_record_in_place_with_the_time_before(sim_tlog, tmp_path):
    dst = tmp_path / "moved.tlog"
    shift_times(sim_tlog, dst, 1000, 1000, 1e6)
    clean, moved = _times(sim_tlog), _times(dst)
    assert len(moved) == len(clean)
    assert moved[1000] == moved[999] == clean[999] and moved[1001:] == clean[1001:]
    s = scan(dst)
    assert (s.time_implausible, s.clock_steps, s.bad_records) == (1, 0, 0)
    assert any("damaged timestamp" in line for line in s.problems())


def test_a_host_clock_step_of_two_days_mid_flight_keeps_the_second_half(sim_tlog, tmp_path):
    dst = tmp_path / "step.tlog"
    shift_times(sim_tlog, dst, 2000, None, 2 * 86400.0)
    clean, stepped = _times(sim_tlog), _times(dst)
    assert len(stepped) == len(clean)
    assert stepped[2000] - clean[2000] == pytest.approx(2 * 86400.0)
    s = scan(dst)
    assert (s.clock_steps, s.time_implausible, s.bad_records) == (1, 0, 0)


def test_a_host_clock_before_2000_is_read_whole(sim_tlog, tmp_path):
    dst = tmp_path / "1990.tlog"
    shift_times(sim_tlog, dst, 0, None, -(_times(sim_tlog)[0] - 631_152_000.0))  # 1990-01-01
    s = scan(dst)
    assert s.records == scan(sim_tlog).records and s.clock_steps == 1 and s.bad_records == 0
    assert s.first_time_s == pytest.approx(631_152_000.0)
