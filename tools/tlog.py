"""A streaming tlog reader: records in file order with their time and source, and a diagnosis.

A tlog record is an 8-byte big-endian uint64 (microseconds since the Unix epoch) then one
raw MAVLink 1 or 2 packet, signature included (``docs/`` and ``autopilot/tlog.py``). The
reader walks the file in fixed-size chunks, so memory does not grow with the file. It frames
every record itself, checks its CRC with pymavlink's CRC-16/MCRF4XX and CRC_EXTRA table, and
hands only the message types asked for to pymavlink's ``MAVLink.decode``, which is where the
time goes (about 20 us a message here; framing and CRC about 1.5 us). Nothing in a damaged
file raises: bad bytes are skipped and counted, unknown message ids are counted, a record
cut off at the end of the file is reported with its byte offset, and the summary says so.

Why not ``mavutil.mavlink_connection(path)``: for a ``.tlog`` it returns ``mavmmaplog``,
which indexes the whole file on open (offset lists that grow with the file), decodes every
message, and stops silently at a truncated record. The messages yielded here are the same
pymavlink message objects (``get_type()``, ``get_srcSystem()``, ``_timestamp``).
"""

from __future__ import annotations

import operator
import os
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.link import MAVLINK

try:  # pymavlink's own fast CRC when installed (it is a pymavlink dependency)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except ImportError:  # pragma: no cover - pure-Python fallback, same checksum
    def _mcrf4xx(data: bytes, initial: int = 0xFFFF) -> int:
        crc = MAVLINK.x25crc()
        crc.crc = initial
        crc.accumulate(bytes(data))
        return crc.crc

MARKER_V1 = 0xFE
MARKER_V2 = 0xFD
HEADER_V1_BYTES = 6
HEADER_V2_BYTES = 10
SIGNATURE_BYTES = 13
TIMESTAMP_BYTES = 8
MAX_RECORD_BYTES = TIMESTAMP_BYTES + HEADER_V2_BYTES + 255 + 2 + SIGNATURE_BYTES
CHUNK_BYTES = 1 << 20
# A record's timestamp must fall in [2000, 2100) and within a day of the previous good one;
# that is what tells a real record start from a marker byte inside garbage.
TIME_MIN_US = 946_684_800 * 1_000_000
TIME_MAX_US = 4_102_444_800 * 1_000_000
TIME_JUMP_MAX_US = 86_400 * 1_000_000
HEARTBEAT_ID = MAVLINK.MAVLINK_MSG_ID_HEARTBEAT
KEEP_BAD_OFFSETS = 10

_MSG_CLASSES = MAVLINK.mavlink_map
_NAME_TO_ID = {cls.msgname: msg_id for msg_id, cls in _MSG_CLASSES.items()}
_CRC_EXTRA = {msg_id: bytes((cls.crc_extra,)) for msg_id, cls in _MSG_CLASSES.items()}
_TS = struct.Struct(">Q")
_U16 = struct.Struct("<H")
DECODERS = ("fast", "pymavlink")


def _decode_plan(cls) -> tuple:
    """How to turn a payload into ``cls(*fields)``: what ``MAVLink.decode`` works out on every call."""
    lengths, orders = cls.lengths, cls.orders
    if all(length == 1 for length in lengths):
        if len(orders) > 1:
            pick = operator.itemgetter(*orders)
        else:
            def pick(t, o=orders[0]):
                return (t[o],)
    else:
        spec = [(sum(lengths[:o]), lengths[o]) for o in orders]

        def pick(t, spec=spec):
            return [t[a] if n == 1 else list(t[a:a + n]) for a, n in spec]
    return cls, cls.unpacker.size, cls.unpacker.unpack, pick, "char" in cls.fieldtypes


_PLANS = {msg_id: _decode_plan(cls) for msg_id, cls in _MSG_CLASSES.items()}


class TlogError(ValueError):
    """A tlog that gives nothing to work on (missing, empty, no MAVLink records, no such system)."""


def message_id(name: str) -> int:
    """The MAVLink id of a message name of the common dialect (``KeyError`` if unknown)."""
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
    """Its full length (0 when even the header is missing)."""
    present_bytes: int

    def describe(self) -> str:
        need = f"a {self.needed_bytes}-byte record" if self.needed_bytes else "a record"
        return (f"cut in the middle of a record: {need} starting at byte {self.offset_bytes} "
                f"has only {self.present_bytes} bytes")


@dataclass
class SystemInfo:
    """What one MAVLink system id sent."""

    sysid: int
    messages: int = 0
    components: set[int] = field(default_factory=set)
    mav_type: int | None = None
    autopilot: int | None = None
    armed_first_time_s: float | None = None
    """Tlog time of its first HEARTBEAT with MAV_MODE_FLAG_SAFETY_ARMED."""

    @property
    def is_vehicle(self) -> bool:
        """Sends HEARTBEAT as something other than a ground station."""
        return (self.mav_type is not None and self.mav_type != MAVLINK.MAV_TYPE_GCS
                and self.autopilot != MAVLINK.MAV_AUTOPILOT_INVALID)

    def label(self) -> str:
        if self.mav_type is None:
            kind = "no HEARTBEAT"
        else:
            kind = _enum_name("MAV_TYPE", self.mav_type) + "/" + _enum_name("MAV_AUTOPILOT", self.autopilot)
        return f"{self.sysid} ({kind}, {self.messages} msgs)"


def _enum_name(enum: str, value: int | None) -> str:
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
    """Complete records with a valid frame (known or unknown message id)."""
    decoded: int = 0
    counts: dict[str, int] = field(default_factory=dict)
    """Records per message type, all systems."""
    counts_by_system: dict[int, dict[str, int]] = field(default_factory=dict)
    systems: dict[int, SystemInfo] = field(default_factory=dict)
    unknown_ids: dict[int, int] = field(default_factory=dict)
    """Records whose message id the dialect does not know (skipped, CRC not checkable)."""
    bad_records: int = 0
    """Stretches of bad data skipped: CRC errors, bad markers, implausible timestamps, decode errors."""
    bad_bytes: int = 0
    bad_offsets: list[int] = field(default_factory=list)
    """Byte offsets of the first few bad stretches."""
    truncation: Truncation | None = None
    first_time_s: float | None = None
    last_time_s: float | None = None
    time_backwards: int = 0
    """Records stamped earlier than the record before them."""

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
            out.append(f"unknown message ids skipped: {ids}")
        if self.bad_records:
            where = ", ".join(str(o) for o in self.bad_offsets)
            out.append(f"bad data skipped: {self.bad_records} stretch(es), {self.bad_bytes} bytes "
                       f"(at byte {where}{', ...' if self.bad_records > len(self.bad_offsets) else ''})")
        if self.truncation is not None:
            out.append(f"truncated: {self.truncation.describe()}; the file ends at byte {self.size_bytes}, "
                       f"{self.records} complete records before the cut were read")
        if self.time_backwards:
            out.append(f"{self.time_backwards} records stamped earlier than the one before")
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
            "time_backwards": self.time_backwards,
        }


class TlogReader:
    """Iterate ``(time_s, msg)`` over a tlog in file order, streaming; ``summary`` fills as it goes.

    ``types``: message names to decode and yield (None: all known types). ``sysids``: only
    yield messages from these systems. ``time_s`` is the record's Unix time in seconds
    (also set as ``msg._timestamp``, as pymavlink does). Every record is framed, CRC-checked
    and counted whatever the filters, so ``summary`` always describes the whole file once the
    iteration ends. ``bytes_consumed`` can be read during iteration for a progress bar.

    ``decoder="fast"`` (the default) builds each message with its pymavlink class from the
    dialect's own unpacker and field order, which is what ``MAVLink.decode`` does minus the
    work it repeats per call (header re-parse, second CRC, layout arithmetic): the same
    message objects, field for field (``tests/test_tlog_reader.py`` checks every record of
    the demo's tlogs), in half the time. ``decoder="pymavlink"`` calls ``MAVLink.decode``.
    """

    def __init__(self, path: str | Path, types: Iterable[str] | None = None,
                 sysids: Iterable[int] | None = None, chunk_bytes: int = CHUNK_BYTES,
                 decoder: str = "fast") -> None:
        if decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {', '.join(DECODERS)}, got {decoder!r}")
        self.decoder = decoder
        self.path = Path(path)
        if not self.path.is_file():
            raise TlogError(f"{self.path}: no such file")
        self.want_ids: frozenset[int] | None = (
            None if types is None else frozenset(message_id(t) for t in types))
        self.sysids: frozenset[int] | None = None if sysids is None else frozenset(sysids)
        self.chunk_bytes = max(int(chunk_bytes), 4 * MAX_RECORD_BYTES)
        self.summary = TlogSummary(str(self.path), size_bytes=os.path.getsize(self.path))
        self._mav = MAVLINK.MAVLink(None)
        self._mav.robust_parsing = True
        self._info: dict[int, SystemInfo] = {}
        self._max_records: int | None = None

    @property
    def bytes_consumed(self) -> int:
        return self.summary.bytes_consumed

    def __iter__(self) -> Iterator[tuple[float, object]]:
        return self._records()

    def scan(self, max_records: int | None = None) -> TlogSummary:
        """Read the file (or its first ``max_records`` records) without yielding; return the summary."""
        self._max_records = max_records
        try:
            for _ in self._records(decode=False):
                pass
        finally:
            self._max_records = None
        return self.summary

    # --- the record loop ---------------------------------------------------------------------
    def _bad(self, offset: int, nbytes: int) -> None:
        s = self.summary
        s.bad_records += 1
        s.bad_bytes += nbytes
        if len(s.bad_offsets) < KEEP_BAD_OFFSETS:
            s.bad_offsets.append(offset)

    def _records(self, decode: bool = True) -> Iterator[tuple[float, object]]:  # noqa: C901 - one hot loop
        """The record loop. The common record (MAVLink 2, known id, good CRC, plausible time)
        takes the short path; everything else goes through ``_frame_slow``."""
        s = self.summary
        want, sysids = self.want_ids, self.sysids
        crc_extra, crc16 = _CRC_EXTRA, _mcrf4xx
        ts_unpack, u16_unpack = _TS.unpack_from, _U16.unpack_from
        counts: dict[int, int] = {}  # (sysid << 32 | compid << 24 | msg_id) -> records
        mav = self._mav
        fast = self.decoder == "fast"
        decode_fast = self._decode_fast
        heartbeat = HEARTBEAT_ID
        records = 0
        max_records = self._max_records if self._max_records is not None else -1
        first_us = last_us = -1
        bad_start = -1  # file offset where the current stretch of bad bytes began
        chunk = self.chunk_bytes
        with open(self.path, "rb") as f:
            buf = f.read(chunk)
            base = 0  # file offset of buf[0]
            pos = 0
            eof = len(buf) < chunk
            n = len(buf)
            try:
                while True:
                    if n - pos < MAX_RECORD_BYTES and not eof:
                        more = f.read(chunk)
                        eof = len(more) < chunk
                        buf = buf[pos:] + more
                        base += pos
                        pos = 0
                        n = len(buf)
                        s.bytes_consumed = base
                    if pos >= n:
                        break
                    # -- fast path: a whole MAVLink 2 record with a known id, good CRC and time
                    if pos + 18 <= n and buf[pos + 8] == MARKER_V2:
                        body_end = pos + 18 + buf[pos + 9]
                        end = body_end + (15 if buf[pos + 10] & 1 else 2)
                        msg_id = buf[pos + 15] | buf[pos + 16] << 8 | buf[pos + 17] << 16
                        t_us = ts_unpack(buf, pos)[0]
                        extra = crc_extra.get(msg_id)
                        if (end <= n and extra is not None and TIME_MIN_US <= t_us < TIME_MAX_US
                                and (last_us < 0 or -TIME_JUMP_MAX_US <= t_us - last_us <= TIME_JUMP_MAX_US)
                                and crc16(extra, crc16(buf[pos + 9:body_end])) == u16_unpack(buf, body_end)[0]):
                            key = buf[pos + 13] << 32 | buf[pos + 14] << 24 | msg_id
                            known = True
                        else:
                            known = None
                    else:
                        known = None
                    if known is None:
                        # -- slow path: MAVLink 1, unknown ids, damage, the end of the file
                        verdict, end, msg_id, key, t_us = self._frame_slow(buf, pos, n, eof, last_us)
                        if verdict == "truncated":
                            if bad_start >= 0:
                                self._bad(bad_start, base + pos - bad_start)
                                bad_start = -1
                            s.truncation = Truncation(base + pos, end, n - pos)
                            s.bytes_consumed = base + pos
                            break
                        if verdict == "bad":
                            if bad_start < 0:
                                bad_start = base + pos
                            pos = end
                            continue
                        known = verdict == "known"
                    # -- a good record
                    if bad_start >= 0:
                        self._bad(bad_start, base + pos - bad_start)
                        bad_start = -1
                    records += 1
                    if t_us < last_us:
                        s.time_backwards += 1
                    last_us = t_us
                    if first_us < 0:
                        first_us = t_us
                    counts[key] = counts.get(key, 0) + 1
                    pkt_start = pos + TIMESTAMP_BYTES
                    pos = end
                    if records == max_records:
                        s.bytes_consumed = base + pos
                        break
                    if not known:
                        continue
                    yield_it = decode and (want is None or msg_id in want) and (
                        sysids is None or key >> 32 in sysids)
                    if not yield_it and msg_id != heartbeat:
                        continue
                    try:
                        if fast:
                            msg = decode_fast(buf, pkt_start, end, msg_id)
                        else:
                            msg = mav.decode(bytearray(buf[pkt_start:end]))
                    except Exception:  # noqa: BLE001 - a packet pymavlink cannot decode is bad data
                        self._bad(base + pkt_start - TIMESTAMP_BYTES, end - pkt_start + TIMESTAMP_BYTES)
                        continue
                    time_s = t_us * 1e-6
                    if msg_id == heartbeat:
                        self._heartbeat(key >> 32, msg, time_s)
                    if yield_it:
                        msg._timestamp = time_s
                        s.decoded += 1
                        s.bytes_consumed = base + pos
                        yield time_s, msg
                if bad_start >= 0:
                    self._bad(bad_start, base + pos - bad_start)
                if s.truncation is None:
                    s.bytes_consumed = base + pos
            finally:
                s.records = records
                if first_us >= 0:
                    s.first_time_s, s.last_time_s = first_us * 1e-6, last_us * 1e-6
                self._finish_counts(counts)

    def _frame_slow(self, buf: bytes, pos: int, n: int, eof: bool,
                    last_us: int) -> tuple[str, int, int, int, int]:
        """Frame the record at ``pos`` the careful way.

        Returns (verdict, end, msg_id, key, t_us): verdict "known" or "unknown" (a good record
        ending at ``end``), "bad" (``end`` = where to look for the next record) or "truncated"
        (``end`` = the record's full length, 0 if its header is cut too).
        """
        total = -1
        if pos + TIMESTAMP_BYTES + 2 <= n:
            marker = buf[pos + 8]
            if marker == MARKER_V2:
                hdr = HEADER_V2_BYTES
                if pos + TIMESTAMP_BYTES + hdr <= n:
                    total = hdr + buf[pos + 9] + 2 + (SIGNATURE_BYTES if buf[pos + 10] & 1 else 0)
                    msg_id = buf[pos + 15] | buf[pos + 16] << 8 | buf[pos + 17] << 16
                    sysid, compid = buf[pos + 13], buf[pos + 14]
                else:
                    total = 0
            elif marker == MARKER_V1:
                hdr = HEADER_V1_BYTES
                if pos + TIMESTAMP_BYTES + hdr <= n:
                    total = hdr + buf[pos + 9] + 2
                    msg_id = buf[pos + 13]
                    sysid, compid = buf[pos + 11], buf[pos + 12]
                else:
                    total = 0
            else:
                return "bad", self._resync(buf, pos + 1, eof), 0, 0, 0
        else:
            total = 0
        end = pos + TIMESTAMP_BYTES + total
        if total == 0 or end > n:
            # After a refill a chunk always holds a whole record, so this is the end of the file.
            return "truncated", TIMESTAMP_BYTES + total if total else 0, 0, 0, 0
        t_us = _TS.unpack_from(buf, pos)[0]
        if not (TIME_MIN_US <= t_us < TIME_MAX_US and (last_us < 0 or abs(t_us - last_us) <= TIME_JUMP_MAX_US)):
            return "bad", self._resync(buf, pos + 1, eof), 0, 0, 0
        key = sysid << 32 | compid << 24 | msg_id
        extra = _CRC_EXTRA.get(msg_id)
        if extra is None:
            # An unknown id cannot be CRC-checked: it must at least be followed by a record.
            if end == n and eof or self._looks_like_record(buf, end, t_us):
                return "unknown", end, msg_id, key, t_us
            return "bad", self._resync(buf, pos + 1, eof), 0, 0, 0
        body_end = pos + TIMESTAMP_BYTES + hdr + buf[pos + 9]
        if _mcrf4xx(extra, _mcrf4xx(buf[pos + 9:body_end])) != _U16.unpack_from(buf, body_end)[0]:
            return "bad", self._resync(buf, pos + 1, eof), 0, 0, 0
        return "known", end, msg_id, key, t_us

    @staticmethod
    def _decode_fast(buf: bytes, start: int, end: int, msg_id: int):
        """The packet buf[start:end] (framed and CRC-checked) as its pymavlink message object."""
        cls, size, unpack, pick, has_str = _PLANS[msg_id]
        if buf[start] == MARKER_V2:
            hdr = HEADER_V2_BYTES
            incompat, compat, seq, sysid, compid = buf[start + 2], buf[start + 3], buf[start + 4], \
                buf[start + 5], buf[start + 6]
        else:
            hdr = HEADER_V1_BYTES
            incompat = compat = 0
            seq, sysid, compid = buf[start + 2], buf[start + 3], buf[start + 4]
        mlen = buf[start + 1]
        body_end = start + hdr + mlen
        payload = buf[start + hdr:body_end]
        if mlen != size:  # MAVLink 2 drops trailing zeros; newer dialects may append fields
            payload = payload[:size] if mlen > size else payload + bytes(size - mlen)
        fields = pick(unpack(payload))
        if has_str:
            fields = [v.rstrip(b"\x00") if type(v) is bytes else v for v in fields]
        msg = cls(*fields)
        packet = bytearray(buf[start:end])
        msg._msgbuf = packet
        msg._payload = packet[6:body_end - start]
        msg._crc = buf[body_end] | buf[body_end + 1] << 8
        h = msg._header  # the constructor's MAVLink_header(msg_id): fill in the rest
        h.incompat_flags, h.compat_flags, h.mlen, h.seq, h.srcSystem, h.srcComponent = (
            incompat, compat, mlen, seq, sysid, compid)
        return msg

    def _heartbeat(self, sysid: int, msg, time_s: float) -> None:
        info = self._info.get(sysid)
        if info is None:
            info = self._info[sysid] = SystemInfo(sysid)
        info.mav_type, info.autopilot = msg.type, msg.autopilot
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

    @staticmethod
    def _looks_like_record(buf: bytes, pos: int, t_us: int) -> bool:
        """A plausible record header at ``pos``: a marker after a timestamp near ``t_us``."""
        if pos + TIMESTAMP_BYTES + 1 > len(buf):
            return True  # cannot tell at the edge of the chunk: give it the benefit of the doubt
        if buf[pos + 8] not in (MARKER_V1, MARKER_V2):
            return False
        t = _TS.unpack_from(buf, pos)[0]
        return abs(t - t_us) <= TIME_JUMP_MAX_US

    @staticmethod
    def _resync(buf: bytes, start: int, eof: bool) -> int:
        """The next candidate record start >= ``start``: a MAVLink marker 8 bytes on. Without
        one in the chunk, keep the last 8 bytes (a timestamp whose marker is in the next chunk)."""
        n = len(buf)
        found = [i for i in (buf.find(b"\xfd", start + TIMESTAMP_BYTES), buf.find(b"\xfe", start + TIMESTAMP_BYTES))
                 if i != -1]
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


class BootClock:
    """Each sender's boot clock in microseconds, from the messages that carry one.

    ``stamp(msg)`` is the message's own time when it has one, else the latest time seen from
    the same system (VFR_HUD, HEARTBEAT and SIM_STATE carry none). A time of 0 after the
    sender's clock has started means "not filled in" (some autopilots leave
    SERVO_OUTPUT_RAW.time_usec at 0) and is treated as having none.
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
                self.latest_us[sysid] = t_us
                return t_us
        return latest


def iter_records(path: str | Path, types: Iterable[str] | None = None, sysids: Iterable[int] | None = None,
                 summary_out: list[TlogSummary] | None = None) -> Iterator[tuple[float, object]]:
    """``(time_s, msg)`` for each record of ``path`` (see ``TlogReader``).

    Pass a list as ``summary_out`` to receive the reader's ``TlogSummary`` (appended at once,
    complete when the iteration ends).
    """
    reader = TlogReader(path, types, sysids)
    if summary_out is not None:
        summary_out.append(reader.summary)
    yield from reader


def scan(path: str | Path, max_records: int | None = None) -> TlogSummary:
    """Counts, systems, span and damage of a tlog (or of its first ``max_records`` records),
    decoding only HEARTBEATs (fast)."""
    return TlogReader(path, types=()).scan(max_records)


def require_records(summary: TlogSummary) -> None:
    """Raise ``TlogError`` with a clear message when the file holds nothing usable."""
    name = summary.path
    if summary.empty:
        raise TlogError(f"{name}: empty file (0 bytes), nothing to read")
    if not summary.records:
        extra = "; " + "; ".join(summary.problems()) if summary.problems() else ""
        raise TlogError(f"{name}: no MAVLink records in {summary.size_bytes} bytes{extra}")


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
        return preferred, f"system {preferred} (the pitchloop autopilot id){tail}"
    if not several:
        return vehicles[0], f"system {vehicles[0]} (the only vehicle)"
    return vehicles[0], f"system {vehicles[0]} (the vehicle with the most messages){tail}"
