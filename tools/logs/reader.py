"""A streaming tlog reader: records in file order with their time and source, and a diagnosis
of what in the file is damaged or implausible.
Details: docs/user_guide.md, section "Module notes: tools/logs/reader.py".
"""

from __future__ import annotations

import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.wire.dialect import DIALECT, MAVLINK

TIMESTAMP_BYTES = 8
MARKERS = (MAVLINK.PROTOCOL_MARKER_V1, MAVLINK.PROTOCOL_MARKER_V2)
"""The MAVLink start markers, where pymavlink's parser resynchronises after bad data."""
MAX_RECORD_BYTES = TIMESTAMP_BYTES + MAVLINK.HEADER_LEN_V2 + 255 + 2 + MAVLINK.MAVLINK_SIGNATURE_BLOCK_LEN
"""The longest record."""
READ_AHEAD_BYTES = MAX_RECORD_BYTES + TIMESTAMP_BYTES + 1
"""The buffer always holds this much ahead unless the file ends sooner: a whole record and the
start of the next."""
CHUNK_BYTES = 1 << 20
# A record's timestamp must fall in [2000, 2100) and within a day of the previous good one;
# that is what tells a real record start from a marker byte inside garbage.
TIME_MIN_US = 946_684_800 * 1_000_000
TIME_MAX_US = 4_102_444_800 * 1_000_000
TIME_JUMP_MAX_US = 86_400 * 1_000_000
HEARTBEAT_ID = MAVLINK.MAVLINK_MSG_ID_HEARTBEAT
KEEP_BAD_OFFSETS = 10
SIZED_AFTER_BYTES = 3
"""pymavlink sizes a packet from its first three bytes (marker, length, incompat flags)."""

_MSG_CLASSES = MAVLINK.mavlink_map
_NAME_TO_ID = {cls.msgname: msg_id for msg_id, cls in _MSG_CLASSES.items()}
_KNOWN_IDS = frozenset(_MSG_CLASSES)
_ALL_SYSIDS = frozenset(range(256))
"""Every MAVLink system id (one byte): the loop's sysid filter when there is none."""
_TS = struct.Struct(">Q")
_BAD_DATA = MAVLINK.MAVLink_bad_data
_UNKNOWN = MAVLINK.MAVLink_unknown
_MARKER_BYTES = tuple(bytes((m,)) for m in MARKERS)
_RAISED = _BAD_DATA(b"", "pymavlink's parser raised")


def _parser():
    """A fresh pymavlink parser that returns bad data instead of raising."""
    mav = MAVLINK.MAVLink(None)
    mav.robust_parsing = True
    return mav


class TlogError(ValueError):
    """A tlog that gives nothing to work on (missing, empty, no MAVLink records, no such system)."""


def message_id(name: str) -> int:
    """The MAVLink id of a message name of the project's dialect (``KeyError`` if unknown)."""
    try:
        return _NAME_TO_ID[name.upper()]
    except KeyError:
        raise KeyError(f"unknown MAVLink message {name!r}") from None


@dataclass
class Truncation:
    """The last record stops before its end: the file was cut at ``size_bytes``."""

    offset_bytes: int
    """Where the cut record starts."""
    needed_bytes: int
    """Its full length (0 when the cut leaves pymavlink too little of the packet to size it)."""
    present_bytes: int

    def describe(self) -> str:
        need = f"a {self.needed_bytes}-byte record" if self.needed_bytes else "a record"
        return (f"cut in the middle of a record: {need} starting at byte {self.offset_bytes} "
                f"has only {self.present_bytes} bytes")


NOT_VEHICLE_TYPES = frozenset({
    MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_TYPE_GIMBAL, MAVLINK.MAV_TYPE_ADSB, MAVLINK.MAV_TYPE_ONBOARD_CONTROLLER,
    MAVLINK.MAV_TYPE_CAMERA, MAVLINK.MAV_TYPE_SERVO, MAVLINK.MAV_TYPE_FLARM, MAVLINK.MAV_TYPE_ODID})
"""HEARTBEAT types that are not a vehicle: pymavlink's four (ground station, gimbal, ADS-B receiver,
onboard controller) and the other peripherals a vehicle's link carries."""


def is_vehicle_heartbeat(mav_type: int | None, autopilot: int | None, compid: int | None = None, *,
                         accept_invalid_autopilot: bool = False) -> bool:
    """Whether a HEARTBEAT (its ``type`` and ``autopilot`` fields, from component ``compid``)
    comes from a vehicle: the one answer of the tools (the tlog reader's ``SystemInfo.is_vehicle``,
    the monitor's choice of vehicle).

    pymavlink's ``mavutil.mavfile.probably_vehicle_heartbeat``: not from the gimbal component, not
    a ground station, gimbal, ADS-B receiver or onboard controller, and an autopilot other than
    ``MAV_AUTOPILOT_INVALID``; and, as the monitor already had it, not a camera, servo, FLARM or
    Open Drone ID unit either (``NOT_VEHICLE_TYPES``). ``accept_invalid_autopilot`` drops the
    autopilot test (``MAV_AUTOPILOT_INVALID``, or None for a missing field, is accepted): for when
    the user has named the system (the monitor's ``--sysid``). A type of None (no HEARTBEAT, or a
    malformed one) is not a vehicle.

    Until this function the tlog reader only rejected a ground station and an invalid autopilot,
    so a system id whose HEARTBEAT said onboard controller, gimbal, camera, servo, FLARM or ODID
    with a valid autopilot, or came from the gimbal component, counted as a vehicle there; it no
    longer does, as in the monitor and in pymavlink.
    """
    if mav_type is None or mav_type in NOT_VEHICLE_TYPES or compid == MAVLINK.MAV_COMP_ID_GIMBAL:
        return False
    return accept_invalid_autopilot or autopilot not in (None, MAVLINK.MAV_AUTOPILOT_INVALID)


@dataclass
class SystemInfo:
    """What one MAVLink system id sent."""

    sysid: int
    messages: int = 0
    components: set[int] = field(default_factory=set)
    mav_type: int | None = None
    """HEARTBEAT ``type``: of its latest vehicle HEARTBEAT once it has sent one (a companion computer
    or gimbal sharing the system id does not hide the vehicle), else of its latest HEARTBEAT."""
    autopilot: int | None = None
    """HEARTBEAT ``autopilot``, of the same HEARTBEAT as ``mav_type``."""
    heartbeat_compid: int | None = None
    """The component that sent that HEARTBEAT."""
    armed_first_time_s: float | None = None
    """Tlog time of its first HEARTBEAT with MAV_MODE_FLAG_SAFETY_ARMED."""

    @property
    def is_vehicle(self) -> bool:
        """It sent a vehicle HEARTBEAT (``is_vehicle_heartbeat``)."""
        return is_vehicle_heartbeat(self.mav_type, self.autopilot, self.heartbeat_compid)

    def label(self) -> str:
        if self.mav_type is None:
            kind = "no HEARTBEAT"
        else:
            kind = enum_name("MAV_TYPE", self.mav_type) + "/" + enum_name("MAV_AUTOPILOT", self.autopilot)
        return f"{self.sysid} ({kind}, {self.messages} msgs)"


def enum_name(enum: str, value: int | None) -> str:
    """A MAVLink enum value's name without the enum's prefix (``MAV_TYPE``, 12: ``SUBMARINE``), or the number."""
    entry = MAVLINK.enums.get(enum, {}).get(value)
    name = entry.name if entry is not None else str(value)
    return name.removeprefix(enum + "_")


@dataclass
class TlogSummary:
    """What a pass over a tlog found: counts, systems, time span and every kind of damage."""

    path: str
    size_bytes: int = 0
    bytes_consumed: int = 0
    """File offset just after the last complete record (or skipped garbage)."""
    records: int = 0
    """Complete records pymavlink parsed (known or unknown message id)."""
    decoded: int = 0
    """Messages yielded (pymavlink decodes every record; the filters choose what is yielded)."""
    counts: dict[str, int] = field(default_factory=dict)
    """Records per message type, all systems."""
    counts_by_system: dict[int, dict[str, int]] = field(default_factory=dict)
    systems: dict[int, SystemInfo] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    """Records whose message id the dialect does not know (CRC not checkable; yielded only raw,
    with ``unknown=True``)."""
    bad_records: int = 0
    """Stretches of bad data skipped: pymavlink's bad data (CRC, marker, flags, payload) and
    implausible timestamps."""
    bad_bytes: int = 0
    bad_offsets: list[int] = field(default_factory=list)
    """Byte offsets of the first few bad stretches."""
    truncation: Truncation | None = None
    first_time_s: float | None = None
    last_time_s: float | None = None
    time_backwards: int = 0
    """Records stamped earlier than the record before them."""
    clock_steps: int = 0
    """Host-clock steps of more than a day (or a first timestamp outside [2000, 2100)) that the reader followed."""
    time_implausible: int = 0
    """Records kept with a damaged timestamp, stamped with the previous record's time."""

    @property
    def empty(self) -> bool:
        return self.size_bytes == 0

    @property
    def duration_s(self) -> float:
        if self.first_time_s is None or self.last_time_s is None:
            return 0.0
        return self.last_time_s - self.first_time_s

    @property
    def damaged(self) -> bool:
        return bool(self.bad_records or self.truncation is not None)

    def count(self, name: str, sysid: int | None = None) -> int:
        """Records of message type ``name`` (from ``sysid``, or from all systems)."""
        if sysid is None:
            return self.counts.get(name, 0)
        return self.counts_by_system.get(sysid, {}).get(name, 0)

    def senders(self, name: str) -> list[int]:
        """System ids that sent ``name``, most records first."""
        ids = [s for s, c in self.counts_by_system.items() if c.get(name, 0)]
        return sorted(ids, key=lambda s: (-self.counts_by_system[s][name], s))

    def vehicles(self) -> list[int]:
        """System ids sending a vehicle HEARTBEAT; without any, every system but 255 (a GCS)."""
        ids = [s for s, info in self.systems.items() if info.is_vehicle]
        if not ids:
            ids = [s for s in self.systems if s != 255 and self.systems[s].mav_type is None] or list(self.systems)
        return sorted(ids, key=lambda s: (-self.systems[s].messages, s))

    def describe(self) -> list[str]:
        """Human-readable lines: what is in the file and what is wrong with it."""
        name = Path(self.path).name
        if self.empty:
            return [f"{name}: empty file (0 bytes)"]
        lines = [f"{name}: {self.records} records, {self.size_bytes} bytes, {self.duration_s:.2f} s of log time"]
        if self.counts:
            lines.append("types: " + ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())))
        if len(self.systems) > 1:
            lines.append(f"{len(self.systems)} systems: " + ", ".join(
                self.systems[s].label() for s in sorted(self.systems)))
        elif self.systems:
            lines.append("system " + next(iter(self.systems.values())).label())
        lines.extend(self.problems())
        return lines

    def problems(self) -> list[str]:
        """One line per kind of damage (nothing for a clean file)."""
        out = []
        if self.unknown_ids:
            ids = ", ".join(f"{i} x{n}" for i, n in sorted(self.unknown_ids.items()))
            out.append(f"unknown message ids ({DIALECT} dialect): {ids}")
        if self.bad_records:
            where = ", ".join(str(o) for o in self.bad_offsets)
            out.append(f"bad data skipped: {self.bad_records} stretch(es), {self.bad_bytes} bytes "
                       f"(at byte {where}{', ...' if self.bad_records > len(self.bad_offsets) else ''})")
        if self.truncation is not None:
            out.append(f"truncated: {self.truncation.describe()}; the file ends at byte {self.size_bytes}, "
                       f"{self.records} complete records before the cut were read")
        if self.time_backwards:
            out.append(f"{self.time_backwards} records stamped earlier than the one before")
        if self.clock_steps:
            out.append(f"the host clock stepped by more than a day (or read before 2000) {self.clock_steps} "
                       "time(s): followed, the records kept")
        if self.time_implausible:
            out.append(f"{self.time_implausible} records with a damaged timestamp: kept, stamped with the time "
                       "of the record before")
        if self.size_bytes and not self.records:
            out.append("no MAVLink records found")
        return out

    def to_dict(self) -> dict:
        """JSON-ready."""
        return {
            "path": self.path, "size_bytes": self.size_bytes, "bytes_consumed": self.bytes_consumed,
            "records": self.records, "counts": dict(sorted(self.counts.items())),
            "systems": {str(s): {"messages": i.messages, "components": sorted(i.components),
                                 "mav_type": i.mav_type, "autopilot": i.autopilot}
                        for s, i in sorted(self.systems.items())},
            "unknown_ids": {str(k): v for k, v in sorted(self.unknown_ids.items())},
            "bad_records": self.bad_records, "bad_bytes": self.bad_bytes, "bad_offsets": self.bad_offsets,
            "truncation": None if self.truncation is None else {
                "offset_bytes": self.truncation.offset_bytes, "needed_bytes": self.truncation.needed_bytes,
                "present_bytes": self.truncation.present_bytes},
            "first_time_s": self.first_time_s, "duration_s": self.duration_s,
            "time_backwards": self.time_backwards, "clock_steps": self.clock_steps,
            "time_implausible": self.time_implausible,
        }


class TlogReader:
    """Iterate ``(time_s, msg)`` over a tlog in file order, streaming; ``summary`` fills as it goes.

    ``types``: message names to yield (None: every known type). ``sysids``: only yield
    messages from these systems. The filters only choose what is yielded: pymavlink frames,
    CRC-checks and decodes every record, and every record is counted, so ``summary`` always
    describes the whole file once the iteration ends. ``time_s`` is the record's Unix time in
    seconds (also set as ``msg._timestamp``, as pymavlink's log readers do). ``unknown``: also
    yield the records of message ids the dialect does not know (``MAVLink_unknown``, with the
    header read from the packet, so ``get_srcSystem()``, ``get_seq()`` and ``get_msgbuf()``
    work), when ``types`` is None: what a forwarder needs to pass every record on.
    ``bytes_consumed`` can be read during iteration for a progress bar. ``chunk_bytes``: how
    much is read from the file at a time (at least four of the longest records).
    ``max_records``: stop after that many records (a probe of the file's start; the last is
    counted, not yielded, as in ``scan``).
    """

    def __init__(self, path: str | Path, types: Iterable[str] | None = None,
                 sysids: Iterable[int] | None = None, chunk_bytes: int = CHUNK_BYTES,
                 unknown: bool = False, max_records: int | None = None) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise TlogError(f"{self.path}: no such file")
        self.want_ids: frozenset[int] | None = (
            None if types is None else frozenset(message_id(t) for t in types))
        self.sysids: frozenset[int] | None = None if sysids is None else frozenset(sysids)
        self.unknown = bool(unknown) and types is None
        self.chunk_bytes = max(int(chunk_bytes), 4 * MAX_RECORD_BYTES)
        self.summary = TlogSummary(str(self.path), size_bytes=os.path.getsize(self.path))
        self._info: dict[int, SystemInfo] = {}
        self._max_records = max_records

    @property
    def bytes_consumed(self) -> int:
        return self.summary.bytes_consumed

    def __iter__(self) -> Iterator[tuple[float, object]]:
        return self._records()

    def scan(self, max_records: int | None = None) -> TlogSummary:
        """Read the file (or its first ``max_records`` records) without yielding; return the summary."""
        given = self._max_records
        self._max_records = max_records if max_records is not None else given
        try:
            for _ in self._records(yield_msgs=False):
                pass
        finally:
            self._max_records = given
        return self.summary

    # --- the record loop ---------------------------------------------------------------------
    def _bad(self, offset: int, nbytes: int) -> None:
        s = self.summary
        s.bad_records += 1
        s.bad_bytes += nbytes
        if len(s.bad_offsets) < KEEP_BAD_OFFSETS:
            s.bad_offsets.append(offset)

    def _records(self, yield_msgs: bool = True) -> Iterator[tuple[float, object]]:
        """The record loop: the container (timestamps, resynchronisation, the end of the file)
        here, each packet through pymavlink's parser (``_frame_packet``). The steps off the
        path of a good record are the helpers below it: reading on (``_read_on``), bad data
        (``_skip_bad``), an unknown id (``_unknown_header``, ``_looks_like_record``), the cut
        at the end (``_truncation``), the stop (``_stopped``) and the summary (``_finish``)."""
        s = self.summary
        want, want_unknown, sysids = self._yield_filter(yield_msgs)
        frame, ts_unpack = self._frame_packet, _TS.unpack_from
        bad_data, unknown = _BAD_DATA, _UNKNOWN
        counts: dict[int, int] = {}  # (sysid << 32 | compid << 24 | msg_id) -> records
        heartbeat = HEARTBEAT_ID
        records = 0
        max_records = self._max_records if self._max_records is not None else -1
        first_us = last_us = -1
        bad_start = -1  # file offset where the current stretch of bad bytes began
        cut: Truncation | None = None
        mav = _parser()
        bytes_needed, parse_char = mav.bytes_needed, mav.parse_char
        ts_bytes, jump_us = TIMESTAMP_BYTES, TIME_JUMP_MAX_US
        t_lo, t_hi = TIME_MIN_US, TIME_MAX_US - 1  # within a day of the previous good record (once there is one)
        with open(self.path, "rb") as f:
            pos = 0  # the record being read starts at buf[pos], file offset base + pos
            buf, base, n, eof, refill_at = self._read_on(f, b"", 0, pos)
            try:
                while True:
                    if pos > refill_at:
                        buf, base, n, eof, refill_at = self._read_on(f, buf, base, pos)
                        pos = 0
                        s.bytes_consumed = base
                    if n - pos < ts_bytes:  # the file ends (inside a timestamp, if anything is left)
                        cut = self._truncation(base + pos, n - pos)
                        break
                    t_us = ts_unpack(buf, pos)[0]
                    if not t_lo <= t_us <= t_hi:
                        t_us = self._judge_clock(buf, pos, n, t_us, last_us)
                        if t_us is None:
                            bad_start, pos = self._skip_bad(buf, base, pos, eof, bad_start)
                            continue
                    msg, p = frame(bytes_needed, parse_char, buf, pos + ts_bytes, n)
                    if msg is None:  # the file ends inside the packet
                        cut = self._truncation(base + pos, n - pos, bytes_needed)
                        break
                    if msg.__class__ is bad_data or (msg.__class__ is unknown and not (
                            p == n and eof or self._looks_like_record(buf, p, t_us))):
                        # pymavlink's verdict (bad CRC, marker, flags or payload), or an unknown
                        # id (pymavlink cannot check its CRC) not followed by a record
                        mav = _parser()  # drop what the parser holds of the bad bytes
                        bytes_needed, parse_char = mav.bytes_needed, mav.parse_char
                        bad_start, pos = self._skip_bad(buf, base, pos, eof, bad_start)
                        continue
                    # -- a good record
                    if bad_start >= 0:
                        self._bad(bad_start, base + pos - bad_start)
                        bad_start = -1
                    records += 1
                    if t_us < last_us:
                        s.time_backwards += 1
                    elif first_us < 0:
                        first_us = t_us
                    last_us = t_us
                    t_lo, t_hi = t_us - jump_us, t_us + jump_us
                    pos = p
                    h = msg._header
                    if msg.__class__ is unknown:  # pymavlink leaves its header empty
                        h = msg._header = self._unknown_header(mav, msg)
                    msg_id, sysid = h.msgId, h.srcSystem
                    key = sysid << 32 | h.srcComponent << 24 | msg_id
                    counts[key] = counts.get(key, 0) + 1
                    if records == max_records:
                        break
                    time_s = t_us * 1e-6
                    if msg_id == heartbeat:
                        self._heartbeat(sysid, h.srcComponent, msg, time_s)
                    if (msg_id in want or want_unknown and msg.__class__ is unknown) and sysid in sysids:
                        msg._timestamp = time_s
                        s.decoded += 1
                        s.bytes_consumed = base + pos
                        yield time_s, msg
                self._stopped(bad_start, base + pos, cut)
            finally:
                self._finish(records, first_us, last_us, counts)

    def _yield_filter(self, yield_msgs: bool) -> tuple[frozenset[int], bool, frozenset[int]]:
        """What the loop yields, as sets it can test every record against: the known message ids,
        whether unknown ids too, and the system ids (nothing at all without ``yield_msgs``)."""
        if not yield_msgs:
            return frozenset(), False, _ALL_SYSIDS
        want = _KNOWN_IDS if self.want_ids is None else self.want_ids
        return want, self.unknown, _ALL_SYSIDS if self.sysids is None else self.sysids

    def _read_on(self, f, buf: bytes, base: int, pos: int) -> tuple[bytes, int, int, bool, int]:
        """Drop ``buf`` before ``pos`` and append the file's next chunk: the new buffer, the file
        offset of its first byte, its length, whether the file has ended, and the ``pos`` past
        which to read on (the buffer always holds ``READ_AHEAD_BYTES`` ahead unless the file ends)."""
        more = f.read(self.chunk_bytes)
        eof = len(more) < self.chunk_bytes
        buf = buf[pos:] + more
        base += pos
        n = len(buf)
        return buf, base, n, eof, n if eof else n - READ_AHEAD_BYTES

    @staticmethod
    def _frame_packet(bytes_needed, parse_char, buf: bytes, p: int, n: int):
        """The packet at ``buf[p:]`` through pymavlink's parser, given exactly the bytes it asks
        for: ``(message, end)``, where the message is pymavlink's (a decoded message, bad data or
        unknown), or None if the buffer ends inside the packet (the parser then holds what it was
        given)."""
        msg = None
        try:
            while msg is None:
                need = bytes_needed()
                if p + need > n:
                    break
                msg = parse_char(buf[p:p + need])
                p += need
            if msg is None and p < n:
                # Out of bytes inside the record. The buffer always holds a whole record ahead
                # unless the file ends, so this is the end of the file: give the parser what is
                # left (bad data, or still a packet short).
                msg = parse_char(buf[p:n])
                p = n
        except Exception:  # noqa: BLE001 - robust parsing should not raise; if it does, bad data
            msg = _RAISED
        return msg, p

    def _skip_bad(self, buf: bytes, base: int, pos: int, eof: bool, bad_start: int) -> tuple[int, int]:
        """The record at ``pos`` is bad: the start of the stretch of bad bytes it is in (this one,
        unless one is already open), and the next candidate record start (``_resync``)."""
        return (base + pos if bad_start < 0 else bad_start), self._resync(buf, pos + 1, eof)

    @staticmethod
    def _truncation(offset: int, present: int, bytes_needed=None) -> Truncation | None:
        """The record at file offset ``offset`` that the file's end cuts after ``present`` bytes
        (None if nothing is left: the file ends between records). ``bytes_needed`` is the parser's,
        holding the packet's bytes, when the cut is inside the packet; without it the cut is in the
        timestamp. pymavlink sizes a packet once it has ``SIZED_AFTER_BYTES`` of it."""
        if not present:
            return None
        fed = present - TIMESTAMP_BYTES
        if bytes_needed is None or fed < SIZED_AFTER_BYTES:
            return Truncation(offset, 0, present)
        return Truncation(offset, present + bytes_needed(), present)

    def _stopped(self, bad_start: int, offset: int, cut: Truncation | None) -> None:
        """The loop stopped at file offset ``offset`` (the end of the file, a cut record or
        ``max_records``): close a stretch of bad data still open, record the cut and the offset."""
        if bad_start >= 0:
            self._bad(bad_start, offset - bad_start)
        self.summary.truncation = cut
        self.summary.bytes_consumed = offset

    def _finish(self, records: int, first_us: int, last_us: int, counts: dict[int, int]) -> None:
        """Fill the summary from the loop's tallies (also when the iteration stops early)."""
        s = self.summary
        s.records = records
        if first_us >= 0:
            s.first_time_s, s.last_time_s = first_us * 1e-6, last_us * 1e-6
        self._finish_counts(counts)

    @staticmethod
    def _unknown_header(mav, msg):
        """The header of a record pymavlink returned as ``MAVLink_unknown``, which it leaves
        empty: read from the packet with the parser's own header layouts, as ``MAVLink.decode``
        reads it."""
        data = msg.get_msgbuf()
        if data[0] == MAVLINK.PROTOCOL_MARKER_V1:
            _, mlen, seq, sysid, compid, msg_id = mav.mav10_unpacker.unpack_from(data)
            return MAVLINK.MAVLink_header(msg_id, 0, 0, mlen, seq, sysid, compid)
        _, mlen, incompat, compat, seq, sysid, compid, low, high = mav.mav20_unpacker.unpack_from(data)
        return MAVLINK.MAVLink_header(low | high << 16, incompat, compat, mlen, seq, sysid, compid)

    def _heartbeat(self, sysid: int, compid: int, msg, time_s: float) -> None:
        info = self._info.get(sysid)
        if info is None:
            info = self._info[sysid] = SystemInfo(sysid)
        if not info.is_vehicle or is_vehicle_heartbeat(msg.type, msg.autopilot, compid):
            info.mav_type, info.autopilot, info.heartbeat_compid = msg.type, msg.autopilot, compid
        if msg.base_mode & MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED and info.armed_first_time_s is None:
            info.armed_first_time_s = time_s

    def _finish_counts(self, counts: dict[int, int]) -> None:
        s = self.summary
        s.counts, s.counts_by_system, s.unknown_ids, s.systems = {}, {}, {}, {}
        for key, c in sorted(counts.items()):
            sysid, compid, msg_id = key >> 32, key >> 24 & 0xFF, key & 0xFFFFFF
            cls = _MSG_CLASSES.get(msg_id)
            if cls is None:
                s.unknown_ids[msg_id] = s.unknown_ids.get(msg_id, 0) + c
                name = f"UNKNOWN_{msg_id}"
            else:
                name = cls.msgname
            s.counts[name] = s.counts.get(name, 0) + c
            per = s.counts_by_system.setdefault(sysid, {})
            per[name] = per.get(name, 0) + c
            info = s.systems.get(sysid)
            if info is None:
                info = s.systems[sysid] = self._info.pop(sysid, None) or SystemInfo(sysid)
            info.messages += c
            info.components.add(compid)

    def _judge_clock(self, buf: bytes, pos: int, n: int, t_us: int, last_us: int) -> int | None:
        """The time to give a record whose timestamp ``t_us`` is out of the window, judged by its packet
        and the next record: ``t_us`` (the host clock stepped: this record and the next agree; counted
        in ``clock_steps``), ``last_us`` (the next agrees with the previous good time: this one timestamp
        is damaged; ``time_implausible``), or None: bad data.
        Only a packet pymavlink verifies (a known id: its CRC checked) is kept."""
        mav = _parser()
        msg, p = self._frame_packet(mav.bytes_needed, mav.parse_char, buf, pos + TIMESTAMP_BYTES, n)
        if msg is None or msg.__class__ is _BAD_DATA or msg.__class__ is _UNKNOWN:
            return None
        if p + TIMESTAMP_BYTES + 1 > n:
            verdict = "damaged" if last_us >= 0 else "step"  # the last record: nothing to tell by
        elif buf[p + TIMESTAMP_BYTES] not in MARKERS:
            return None
        else:
            nxt = _TS.unpack_from(buf, p)[0]
            if abs(nxt - t_us) <= TIME_JUMP_MAX_US:
                verdict = "step"
            elif last_us >= 0 and abs(nxt - last_us) <= TIME_JUMP_MAX_US:
                verdict = "damaged"
            else:
                return None
        if verdict == "step":
            self.summary.clock_steps += 1
            return t_us
        self.summary.time_implausible += 1
        return last_us

    @staticmethod
    def _looks_like_record(buf: bytes, pos: int, t_us: int) -> bool:
        """A plausible record at ``pos``: a timestamp near ``t_us``, then a MAVLink start marker."""
        if pos + TIMESTAMP_BYTES + 1 > len(buf):
            return True  # the file ends there (the buffer holds a record's reach ahead otherwise)
        if buf[pos + TIMESTAMP_BYTES] not in MARKERS:
            return False
        return abs(_TS.unpack_from(buf, pos)[0] - t_us) <= TIME_JUMP_MAX_US

    @staticmethod
    def _resync(buf: bytes, start: int, eof: bool) -> int:
        """The next candidate record start >= ``start``: 8 bytes before a MAVLink start marker,
        where pymavlink's parser picks up after bad data. Without one in the buffer, keep the
        last 8 bytes (a timestamp whose marker is in the next chunk)."""
        n = len(buf)
        at = start + TIMESTAMP_BYTES
        found = [i for i in (buf.find(m, at) for m in _MARKER_BYTES) if i != -1]
        if found:
            return min(found) - TIMESTAMP_BYTES
        return n if eof else max(start, n - TIMESTAMP_BYTES)


TIME_FIELDS: dict[str, tuple[str, int]] = {
    "ATTITUDE": ("time_boot_ms", 1000),
    "ATTITUDE_QUATERNION": ("time_boot_ms", 1000),
    "ATTITUDE_TARGET": ("time_boot_ms", 1000),
    "SCALED_PRESSURE": ("time_boot_ms", 1000),
    "NAMED_VALUE_FLOAT": ("time_boot_ms", 1000),
    "GLOBAL_POSITION_INT": ("time_boot_ms", 1000),
    "SERVO_OUTPUT_RAW": ("time_usec", 1),
    "HIL_ACTUATOR_CONTROLS": ("time_usec", 1),
    "ACTUATOR_OUTPUT_STATUS": ("time_usec", 1),
}
"""Messages that carry the sender's boot time, and its field and unit (microseconds per count)."""
WRAPS_32_BIT = frozenset({"SERVO_OUTPUT_RAW"})
"""Boot times in a uint32 of microseconds, which wrap every 2**32 us (71.6 min of the sender's uptime)."""
WRAP_US = 2**32
WRAP_TOLERANCE_US = 60_000_000
"""How near the sender's latest time an unwrapped uint32 time must be; farther, it is a reboot."""


class BootClock:
    """Each sender's boot clock in microseconds, from the messages that carry one.

    ``stamp(msg)`` is the message's own time when it has one, else the latest time seen from
    the same system (VFR_HUD, HEARTBEAT and SIM_STATE carry none). A time of 0 after the
    sender's clock has started means "not filled in" (some autopilots leave
    SERVO_OUTPUT_RAW.time_usec at 0) and is treated as having none. A uint32 microsecond time
    (``WRAPS_32_BIT``: ArduPilot's SERVO_OUTPUT_RAW is ``micros()``) is continued across its
    wrap, the one nearest the sender's latest time from its other messages.
    """

    def __init__(self) -> None:
        self.latest_us: dict[int, int] = {}

    def stamp(self, msg) -> int | None:
        sysid = msg.get_srcSystem()
        spec = TIME_FIELDS.get(msg.get_type())
        latest = self.latest_us.get(sysid)
        if spec is not None:
            value = getattr(msg, spec[0])
            if value or not latest:
                t_us = int(value) * spec[1]
                if latest and msg.get_type() in WRAPS_32_BIT:
                    unwrapped = t_us + round((latest - t_us) / WRAP_US) * WRAP_US
                    t_us = unwrapped if abs(unwrapped - latest) < WRAP_TOLERANCE_US else t_us
                self.latest_us[sysid] = t_us
                return t_us
        return latest


def iter_records(path: str | Path, types: Iterable[str] | None = None, sysids: Iterable[int] | None = None,
                 summary_out: list[TlogSummary] | None = None,
                 unknown: bool = False) -> Iterator[tuple[float, object]]:
    """``(time_s, msg)`` for each record of ``path`` (see ``TlogReader``).

    Pass a list as ``summary_out`` to receive the reader's ``TlogSummary`` (appended at once,
    complete when the iteration ends).
    """
    reader = TlogReader(path, types, sysids, unknown=unknown)
    if summary_out is not None:
        summary_out.append(reader.summary)
    yield from reader


def is_log_path(url: str) -> bool:
    """Whether a connection string names a log file to read (an existing file, or a log's suffix) rather
    than a link."""
    return url.lower().endswith((".tlog", ".mavlink", ".raw")) or os.path.isfile(url)


def scan(path: str | Path, max_records: int | None = None) -> TlogSummary:
    """Counts, systems, span and damage of a tlog (or of its first ``max_records`` records).

    Every record goes through pymavlink's parser as in iteration (pymavlink has no header-only
    parse that also checks the CRC); nothing is yielded."""
    return TlogReader(path, types=()).scan(max_records)


MAX_BACKWARDS_SHARE = 0.25
"""Records stamped earlier than the one before, as a share of a log's, past which the log is refused: a
reversed or shuffled file (a half or all of them) gave segments of negative length, and a 10 s flight
"over 3134 s", with exit 0. A clock stepped back, or every ninth frame logged late, is a few per cent."""


def require_records(summary: TlogSummary) -> None:
    """Raise ``TlogError`` with a clear message when the file holds nothing usable."""
    name = summary.path
    if summary.empty:
        raise TlogError(f"{name}: empty file (0 bytes), nothing to read")
    if not summary.records:
        extra = "; " + "; ".join(summary.problems()) if summary.problems() else ""
        raise TlogError(f"{name}: no MAVLink records in {summary.size_bytes} bytes{extra}")
    back, n = summary.time_backwards, summary.records
    if n >= 20 and back > MAX_BACKWARDS_SHARE * n:
        raise TlogError(f"{name}: {back} of {n} records are stamped earlier than the one before: the records' "
                        "order, and so the flight's timeline, cannot be told, and no figure is made of it (a log "
                        "whose clock steps back now and then is read, with a warning)")


def choose_system(summary: TlogSummary, sysid: int | None = None,
                  preferred: int = 1) -> tuple[int, str]:
    """The vehicle to work on and why: ``sysid`` if given, else ``preferred`` (the pitchloop
    autopilot, 1) if it is a vehicle in the log, else the only or most frequent vehicle."""
    require_records(summary)
    listing = ", ".join(summary.systems[s].label() for s in sorted(summary.systems))
    if sysid is not None:
        if sysid not in summary.systems:
            raise TlogError(f"{summary.path}: no messages from system id {sysid}; the log has {listing}")
        return sysid, f"system {sysid} (chosen with --sysid)"
    vehicles = summary.vehicles()
    several = len(vehicles) > 1
    tail = f"; {len(vehicles)} vehicles in the log: {listing}; choose with --sysid" if several else ""
    if preferred in vehicles:
        return preferred, f"system {preferred} (the default vehicle id: pitchloop's, ArduPilot's, PX4's){tail}"
    if not several:
        return vehicles[0], f"system {vehicles[0]} (the only vehicle)"
    return vehicles[0], f"system {vehicles[0]} (the vehicle with the most messages){tail}"


def log_warnings(summary: TlogSummary | None, command: str) -> list[str]:
    """Damage and ambiguity of the log, one line each, for the command to put on stderr."""
    if summary is None:
        return []
    name = Path(summary.path).name
    lines = [f"pitchloop {command}: warning: {name}: {line}" for line in summary.problems()]
    vehicles = summary.vehicles()
    if len(vehicles) > 1:
        listing = ", ".join(summary.systems[v].label() for v in vehicles)
        lines.append(f"pitchloop {command}: note: {name}: {len(vehicles)} vehicles: {listing}; "
                     "choose one with --sysid")
    return lines
