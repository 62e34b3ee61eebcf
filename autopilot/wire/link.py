"""A MAVLink 2 link (UDP, serial or tlog) with explicit dialect, ids, tlog and counters.

pymavlink frames and checks every packet; this module decides where its parser starts again,
so that bad input is counted, not raised, and costs no good frame.
Details: docs/sim_link.md, section "Module notes: autopilot/wire/link.py".
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import select
import socket
import struct
import time
from collections.abc import Callable, Collection, Iterator
from dataclasses import dataclass

from pymavlink import mavutil

from autopilot.wire.dialect import MAVLINK
from autopilot.wire.signing import VerifyingMAVLink
from autopilot.wire.tlog import TlogWriter

AUTOPILOT_SYSTEM_ID = 1
AUTOPILOT_COMPONENT_ID = 1  # MAV_COMP_ID_AUTOPILOT1 (mavutil's default 255/0 reads as a ground station)
GCS_SYSTEM_ID = 255
GCS_COMPONENT_ID = 190  # MAV_COMP_ID_MISSIONPLANNER: what ground stations use
LOCKSTEP_SPIN_S = 0.003
"""How long a lockstep peer polls before sleeping: longer than the other end's work on a frame
(0.3-1 ms with the JSBSim plant on a slow machine), whose wake-up from sleep can cost a
millisecond on a VM (docs/benchmarks.md, JSBSim plant)."""
RECV_BYTES = 4096
"""Largest serial read per call."""
DATAGRAM_BYTES = 65535
"""Largest UDP datagram: read whole, so a datagram is never split across reads."""
DATAGRAM_PARSE_BYTES = 4096
"""Of one datagram, the bytes given to the parser; the rest is dropped (``rx_oversize``). A datagram
is a few MAVLink frames (at most 280 bytes each; a lockstep frame with ``--truth`` about 500 bytes),
and pymavlink's parser walks garbage a byte at a time in Python: 65,000 bytes of it cost 0.4 s, a
stall of the control loop that any sender could cause with one datagram."""
RESYNCS_PER_READ = 16
"""Rejected candidate frames rescanned per read (a datagram, or the serial bytes waiting); past it
the rest of the read is dropped: each costs a candidate's decode, and a read of 0xFD bytes is all
candidates. A corrupted byte on a serial line costs one or two."""
UDP_CLIENTS_MAX = 8
"""Addresses a UDP server (``udpin:``) sends to; every message goes to each, so more would let any
host that sends one valid message multiply what the loop sends (1000 of them failed it safe). A new
sender takes the place of the client heard longest ago."""
UDP_CLIENT_TIMEOUT_S = 10.0
"""A UDP client silent this long is no longer sent to (mavutil's ``timeout``; it keeps the last one)."""
CONNECT_TIMEOUT_S = 5.0
"""How long a TCP connect started again may take before it is started anew."""
REOPEN_S = 0.5
"""How often a serial device that failed (unplugged, hung up) is opened again."""
_MAGIC = (MAVLINK.PROTOCOL_MARKER_V1, MAVLINK.PROTOCOL_MARKER_V2)
_FRESH_EXPECTED_LENGTH = MAVLINK.HEADER_LEN_V1 + 2
_UNKNOWN = MAVLINK.MAVLink_unknown
"""pymavlink's parser state when it waits for a new frame."""


@dataclass
class LinkCounters:
    rx_messages: int = 0
    rx_bad: int = 0
    """BAD_DATA verdicts of pymavlink's parser (bad prefix, CRC, signature, length)."""
    tx_messages: int = 0
    tx_unpackable: int = 0
    """Messages not sent: a field held a value its type cannot (a float beyond float32, an int out of
    range); dropped and counted rather than raised into the loop that sent them."""
    tx_errors: int = 0
    """Datagrams the socket refused on the direct ``sendto`` path (a settled UDP peer); writes through
    mavutil (a first ``udpout`` write, a server with several clients) drop an error silently, as before."""
    rx_rejected: int = 0
    rx_bytes: int = 0
    """Bytes read (of a datagram, at most ``DATAGRAM_PARSE_BYTES`` count)."""
    rx_datagrams: int = 0
    rx_partial: int = 0
    """Datagrams that ended inside a frame: the partial frame was dropped, not carried over."""
    rx_resync: int = 0
    """Rejected candidate frames rescanned from their second byte."""
    rx_oversize: int = 0
    """Datagrams longer than ``DATAGRAM_PARSE_BYTES``: the rest was dropped unparsed."""
    rx_dropped_reads: int = 0
    """Reads whose rest was dropped after ``RESYNCS_PER_READ`` rejected candidates."""
    rx_stray_datagrams: int = 0
    """Datagrams with no valid message from an accepted peer (their sender is not replied to)."""
    rx_clients_refused: int = 0
    """New clients not taken: on a signed UDP link an unsigned sender when the table is full of signed
    ones; on ``tcpin:`` a second connection while a client is served (closed at once)."""
    rx_clients_replaced: int = 0
    """UDP clients dropped from a full table for a new sender (the one heard longest ago)."""
    device_lost: int = 0
    """Times the serial device failed (a read or write error: unplugged, hung up) and was closed."""
    device_reopened: int = 0


def serial_device(url: str) -> tuple[str, int] | None:
    """``DEV,BAUD`` (``/dev/ttyUSB0,921600``, any path to a serial device; also ``/dev/...:BAUD``) as
    (device, baud); None for the pymavlink connection strings (``udpin:``, ``tcp:``, a log file)."""
    sep = "," if "," in url else ":" if url.startswith("/dev/") and url.rpartition(":")[2].isdigit() else None
    if sep is None or url.startswith(("udp", "tcp")):
        return None
    dev, baud = url.rsplit(sep, 1)
    try:
        return dev, int(baud)
    except ValueError:
        raise ValueError(f"serial link {url!r}: its baud must be an integer") from None


def load_signing_key(path: str) -> bytes:
    """The 32-byte signing key from a file.

    A file of exactly 32 bytes that is not plain text is the raw key. Anything else is a
    passphrase: surrounding white space is stripped and the key is its SHA-256, as MAVProxy's
    ``signing setup`` does. A 31-character passphrase and its newline therefore stays a passphrase.
    """
    with open(path, "rb") as f:
        data = f.read()
    if len(data) == 32 and not all(32 <= b < 127 or b in b"\t\r\n" for b in data):
        return data
    passphrase = data.strip()
    if not passphrase:
        raise ValueError(f"signing key file {path} is empty")
    return hashlib.sha256(passphrase).digest()


def wait_readable(fds: list[int], timeout_s: float, spin_s: float = 0.0) -> bool:
    """select() on ``fds`` for up to ``timeout_s``, polling without sleeping for the first ``spin_s``."""
    if spin_s > 0.0:
        end = time.perf_counter() + min(spin_s, timeout_s)
        while True:
            if select.select(fds, [], [], 0.0)[0]:
                return True
            if time.perf_counter() >= end:
                break
    return bool(select.select(fds, [], [], max(timeout_s, 0.0))[0])


def _next_magic(buf: bytes | bytearray, start: int) -> int:
    """Where the next MAVLink start byte (v2 0xFD, v1 0xFE) is in ``buf`` from ``start``; -1 if none."""
    v2, v1 = buf.find(b"\xfd", start), buf.find(b"\xfe", start)
    return v1 if v2 < 0 else v2 if v1 < 0 else min(v1, v2)


def _settled_peer(udp: mavutil.mavudp):
    """The one address mavutil's ``write`` would send to without changing anything (a ``udpin`` server
    with one client; ``udpout`` once its destination is resolved), else None."""
    if udp.udp_server:
        clients = udp.clients
        if len(clients) == 1:
            for address in clients:
                return address
        return None
    if not udp.broadcast and udp.destination_addr[0] == udp.resolved_destination_addr:
        return udp.destination_addr
    return None


class _Collect:
    """Stands in for the connection while a batch is packed; one per link, its list reused."""

    __slots__ = ("parts",)

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.parts.append(buf)


class Link:
    """One MAVLink connection with logging and counters."""

    def __init__(self, url: str, source_system: int, source_component: int,
                 tlog: TlogWriter | None = None, name: str = "", peers: Collection[int] | None = None) -> None:
        """``peers``: the system ids whose messages make a UDP server (``udpin:``) reply to their
        sender's address (None: any valid message does)."""
        self.url = url
        self.name = name or url
        device, baud = serial_device(url) or (url, 115200)
        self.conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                               source_component=source_component, autoreconnect=False)
        # MAVLink 2, chosen here: replace the encoder/decoder pymavlink picked from its globals.
        self.conn.mav = VerifyingMAVLink(self.conn, srcSystem=source_system, srcComponent=source_component)
        self.conn.mav.robust_parsing = True
        self.conn.WIRE_PROTOCOL_VERSION = "2.0"
        self.conn.first_byte = False
        self.mav = self.conn.mav
        self.tlog = tlog
        self.counters = LinkCounters()
        self._signing_key: bytes | None = None
        self._wait_fds: list[int] | None = None
        self.peers = frozenset(peers) if peers is not None else None
        self._udp = self.conn if isinstance(self.conn, mavutil.mavudp) else None
        if self._udp is not None and self._udp.udp_server:
            self._udp.timeout = UDP_CLIENT_TIMEOUT_S
        self._signed_clients: set = set()
        """UDP clients heard with a validly signed message (kept when the client table is full)."""
        self._collect = _Collect()
        self._pending: tuple[bytes, object] | None = None
        """A datagram ``wait`` read while spinning, not parsed yet."""
        self._serial = self.conn.port if isinstance(self.conn, mavutil.mavserial) else None
        """The pyserial port of a serial link (None otherwise)."""
        self._tcp_addr = self.conn.destination_addr if isinstance(self.conn, mavutil.mavtcp) else None
        """The (host, port) a ``tcp:`` link connects to (None otherwise)."""
        self._tcpin = self.conn if isinstance(self.conn, mavutil.mavtcpin) else None
        """A ``tcpin:`` server (one client at a time, as pymavlink's)."""
        self._connecting: socket.socket | None = None
        """A TCP connection started again (non-blocking), not yet established."""
        self._device = (f"serial device {self._serial.port}" if self._serial is not None else
                        f"TCP connection to {self._tcp_addr[0]}:{self._tcp_addr[1]}" if self._tcp_addr else "")
        """What a lost serial device or TCP connection is called in what the link says ("": neither)."""
        self._reopen_at: float | None = None
        """While the device (or TCP connection) is lost: when it is next opened again (monotonic s)."""
        self._episode = ""
        """"lost" or "open again" once said and no byte read since: a device that keeps failing
        right after it opens says each only once (else a broken line would say so twice a second)."""
        self.on_device_event: Callable[[str, str], None] | None = None
        """Told (severity, text) when the serial device is lost and when it is open again."""
        self.on_fd_change: Callable[[], None] | None = None
        """Called whenever ``fileno()`` changes (a device lost or opened again, said or not; a tcpin client
        come or gone): an owner that polls the descriptor must take the new one."""
        self._connect_deadline = 0.0
        self._said_refused = False

    # --- signing -------------------------------------------------------------
    def setup_signing(self, key: bytes, allow_unsigned=None) -> None:
        """Sign outgoing packets and check incoming ones (MAVLink 2 signing)."""
        self._signing_key = key
        self.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_unsigned,
                                initial_timestamp=self._now_signing_timestamp())

    @staticmethod
    def _now_signing_timestamp() -> int:
        """Signing timestamp: 10 us units since 2015-01-01 (MAVLink spec)."""
        return int((time.time() - 1420070400) * 100000)

    def _keep_signing_time(self) -> None:
        # pymavlink never re-syncs its outgoing timestamp to the clock; a peer started later
        # would reject us as replaying, so keep it at least at the current time.
        signing = self.mav.signing
        if self._signing_key is not None and signing.sign_outgoing:
            signing.timestamp = max(signing.timestamp, self._now_signing_timestamp())

    @property
    def signed(self) -> bool:
        return self._signing_key is not None

    # --- I/O -------------------------------------------------------------------
    def send(self, msg) -> None:
        self.send_many((msg,))

    def send_many(self, msgs) -> None:
        """Send messages as one write (one UDP datagram): a frame's messages cost one system call
        and one wake-up of the peer instead of one each. pymavlink packs every message (sequence
        numbers, signing) into a reused list; only the writes are joined."""
        self._keep_signing_time()
        mav = self.mav
        parts = self._collect.parts
        parts.clear()
        real, mav.file = mav.file, self._collect
        try:
            for msg in msgs:
                try:
                    mav.send(msg)
                except (struct.error, OverflowError):  # a field its type cannot hold (1e41 in a float32)
                    self.counters.tx_unpackable += 1
        finally:
            mav.file = real
        if not parts:
            return
        self._write(parts[0] if len(parts) == 1 else b"".join(parts))
        self.counters.tx_messages += len(parts)
        if self.tlog is not None:
            for part in parts:
                self.tlog.write(part)

    def _write(self, data: bytes) -> None:
        """One write to the connection. UDP with its peer settled goes straight to ``sendto``, where
        mavutil's ``write`` would send it; a send error is counted (mavutil drops it silently)."""
        udp = self._udp
        if udp is None and self._device:
            self._write_device(data)
            return
        address = _settled_peer(udp) if udp is not None else None
        if address is None:
            self.conn.write(data)
            return
        try:
            udp.port.sendto(data, address)
        except OSError:
            self.counters.tx_errors += 1

    def _write_device(self, data: bytes) -> None:
        """A write to the serial device or TCP socket; while it is lost the bytes are dropped and counted."""
        if self._reopen_at is not None:
            self.counters.tx_errors += 1
            return
        try:
            if self._serial is not None:
                self._serial.write(data)
            elif self.conn.port.send(data) < len(data):  # a full socket buffer: the peer's parser resyncs
                self.counters.tx_errors += 1
        except BlockingIOError:
            self.counters.tx_errors += 1
        except OSError as e:  # pyserial's SerialException is an OSError
            self.counters.tx_errors += 1
            self._lose(f"write failed: {e}")

    @property
    def device_lost(self) -> bool:
        """The serial device (or TCP connection) failed and is closed; it is opened again every ``REOPEN_S``."""
        return self._reopen_at is not None

    def _lose(self, why: str) -> None:
        """Close a device that failed: reading it again would fail at once, forever (and pymavlink's TCP
        reader would print a line each time)."""
        self.counters.device_lost += 1
        self._reopen_at = time.monotonic() + REOPEN_S
        self._reset_parser()
        with contextlib.suppress(OSError):
            (self._serial if self._serial is not None else self.conn.port).close()
        self._fd_changed()
        if not self._episode:
            self._episode = "lost"
            again = "opening it" if self._serial is not None else "connecting"
            self._tell("critical", f"{self.name} link: {self._device} lost ({why}); {again} again every {REOPEN_S:g} s")

    def _reopen(self) -> bool:
        """Open the lost device again (pyserial keeps its settings; TCP connects anew without blocking the
        loop: the connection started is taken up by a later call); True if it is open."""
        self._reopen_at = time.monotonic() + REOPEN_S
        if self._serial is not None:
            try:
                self._serial.open()
            except (OSError, ValueError):
                return False
            fd = self._serial.fileno()
        else:
            sock = self._tcp_connected()
            if sock is None:
                return False
            self.conn.port = sock
            fd = sock.fileno()
        self._reopen_at = None
        self.conn.fd = fd
        self.counters.device_reopened += 1
        self._fd_changed()
        if self._episode == "lost":
            self._episode = "open again"
            self._tell("info", f"{self.name} link: {self._device} "
                               f"{'open' if self._serial is not None else 'connected'} again")
        return self._reopen_at is None  # the text said on this link may have found it gone again

    def _fd_changed(self) -> None:
        self._wait_fds = None
        if self.on_fd_change is not None:
            self.on_fd_change()

    def _tcp_connected(self) -> socket.socket | None:
        """The TCP connection started by an earlier call once it is established; else start one (None)."""
        sock = self._connecting
        if sock is not None and not select.select([], [sock], [], 0.0)[1]:
            if time.monotonic() < self._connect_deadline:
                return None  # still connecting
            sock.close()  # a host that never answers: start again rather than wait out the kernel's retries
            self._connecting = sock = None
        if sock is not None:
            self._connecting = None
            if sock.getsockopt(socket.SOL_SOCKET, socket.SO_ERROR) == 0:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                return sock
            sock.close()
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setblocking(False)
        if sock.connect_ex(self._tcp_addr) not in (0, errno.EINPROGRESS):
            sock.close()
            return None
        self._connecting = sock
        self._connect_deadline = time.monotonic() + CONNECT_TIMEOUT_S
        return None

    def _tell(self, severity: str, text: str) -> None:
        if self.on_device_event is not None:
            self.on_device_event(severity, text)

    def fileno(self) -> int | None:
        if self._reopen_at is not None:
            return None
        port = getattr(self.conn, "port", None)
        if port is not None and hasattr(port, "fileno"):
            try:
                return port.fileno()
            except (OSError, ValueError):
                return None
        return getattr(self.conn, "fd", None)

    def wait(self, timeout_s: float, spin_s: float = 0.0) -> bool:
        """Block until input is readable or ``timeout_s`` passes; True if readable.

        With ``spin_s``, poll without sleeping for up to that long first: when the peer answers
        within microseconds (an unpaced lockstep loop), this saves the cost of going to sleep
        and being woken: 35 us a frame for the two ends together (40 x -> 44 x real time). A UDP
        link spins by reading: the datagram that ends the spin is kept for the next read, so it
        costs one system call, not a select and then a read."""
        if self._pending is not None:
            return True
        if self._reopen_at is not None:
            time.sleep(max(0.0, min(timeout_s, self._reopen_at - time.monotonic())))
            return time.monotonic() >= self._reopen_at and self._reopen()
        fds = self._wait_fds
        if fds is None:
            fd = self.fileno()
            fds = self._wait_fds = [fd] if fd is not None else []
        if not fds:
            time.sleep(timeout_s)
            return True
        if spin_s > 0.0 and self._udp is not None:
            end = time.perf_counter() + min(spin_s, timeout_s)
            while True:
                if self._read_ahead():
                    return True
                if time.perf_counter() >= end:
                    break
            spin_s = 0.0
        return wait_readable(fds, timeout_s, spin_s)

    def _read_ahead(self) -> bool:
        """One non-blocking read kept for ``read_once``; True if it found something, or failed (counted
        as ``read_once`` counts a failed read: the caller then reads and finds what is there)."""
        try:
            data, sender = self._read()
        except OSError:
            self.counters.rx_bad += 1
            return True
        if not data:
            return False
        self._pending = (data, sender)
        return True

    def recv_all(self, limit: int = 1000) -> list:
        """Every complete message available now (non-blocking); see ``recv_reads``."""
        return [msg for msgs in self.recv_reads(limit) for msg in msgs]

    def recv_reads(self, limit: int = 1000) -> Iterator[list]:
        """The complete messages available now (non-blocking), a list per read; bad data is
        counted and dropped.

        Each read (a datagram, or the serial bytes waiting) goes to pymavlink's parser, which
        frames, checks and decodes it. A read's messages are yielded before the next read, so
        a caller can answer a frame before the read that finds the socket empty, or stop
        after it without losing a message. mavfile's ``recv_msg`` bookkeeping (a copy of
        every message for ``conn.messages``) is skipped: nothing here reads it, and it was
        a third of the bridge's time per frame.
        """
        for _ in range(limit):
            good = self.read_once()
            if good is None:
                return
            if good:
                yield good

    def read_once(self) -> list | None:
        """One read's complete messages ([] when it held none), or None when nothing waits."""
        pending = self._pending
        if pending is not None:
            self._pending = None
            data, sender = pending
        else:
            if self._reopen_at is not None and (time.monotonic() < self._reopen_at or not self._reopen()):
                return None
            try:
                data, sender = self._read()
            except OSError as e:
                if self._device:
                    self._lose(f"read failed: {e}" if self._serial is not None else str(e) or type(e).__name__)
                    return None
                self.counters.rx_bad += 1
                return []
        if not data:
            return None
        self._episode = ""
        if len(data) > DATAGRAM_PARSE_BYTES and self._udp is not None:
            self.counters.rx_oversize += 1
            data = data[:DATAGRAM_PARSE_BYTES]
        self.counters.rx_bytes += len(data)
        good = self._parse(data)
        if self._udp is not None:
            self._end_datagram(good, sender)
        if self.tlog is not None:
            for msg in good:
                self.tlog.write(msg.get_msgbuf())
        self.counters.rx_messages += len(good)
        return good

    def _read(self) -> tuple[bytes, object]:
        udp = self._udp
        if udp is None:
            if self._tcp_addr is not None:
                return self._read_tcp(), None
            if self._tcpin is not None:
                return self._read_tcpin(), None
            return self.conn.recv(RECV_BYTES), None
        try:
            return udp.port.recvfrom(DATAGRAM_BYTES)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            # Refused: an ICMP answer to an earlier send (the peer is not up yet); nothing to read.
            return b"", None

    def _read_tcp(self) -> bytes:
        """The bytes waiting on the TCP socket (not through mavtcp's ``recv``, which prints on a closed
        connection and, not reconnecting, leaves it readable for ever); OSError when it is closed."""
        try:
            data = self.conn.port.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        if not data:
            raise ConnectionResetError("closed by the peer")
        return data

    def _read_tcpin(self) -> bytes:
        """The bytes of a ``tcpin:`` server's client, accepting one if there is none. A client that closes
        is let go, so the next can connect (mavtcpin kept reading the closed socket, for ever)."""
        server = self._tcpin
        if server.port is None:
            try:
                port, address = server.listen.accept()
            except (BlockingIOError, InterruptedError):
                return b""
            port.setblocking(False)
            port.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            server.port, server.fd = port, port.fileno()
            self._fd_changed()
            self._said_refused = False
            self._tell("info", f"{self.name} link: TCP client {address[0]}:{address[1]} connected")
        else:
            self._refuse_waiting(server)
        try:
            data = server.port.recv(RECV_BYTES)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            data = b""
        if not data:
            server.port.close()
            server.port, server.fd = None, server.listen.fileno()
            self._fd_changed()
            self._reset_parser()
            self._tell("warning", f"{self.name} link: TCP client gone; listening for the next")
        return data

    def _refuse_waiting(self, server: mavutil.mavtcpin) -> None:
        """A second client while one is served is closed at once: its requests would otherwise wait in the
        kernel's backlog and be acted on whenever the first client leaves, minutes or hours later. Said
        once while the first client stays (a client may retry every second)."""
        try:
            extra, address = server.listen.accept()
        except (BlockingIOError, InterruptedError):
            return
        extra.close()
        self.counters.rx_clients_refused += 1
        if not self._said_refused:
            self._said_refused = True
            self._tell("warning", f"{self.name} link: TCP client {address[0]}:{address[1]} refused: "
                                  "one client at a time")

    def _parse(self, data: bytes) -> list:
        """pymavlink's verdicts on one read; a rejected candidate frame is rescanned from its second byte,
        at most ``RESYNCS_PER_READ`` times a read."""
        mav = self.mav
        good = []
        resyncs = 0
        if data[0] not in _MAGIC and mav.buf_len() == 0:
            # garbage before the first frame, skipped at C speed (pymavlink walks it in Python)
            self.counters.rx_bad += 1
            start = _next_magic(data, 0)
            if start < 0:
                return good
            data = data[start:]
        try:
            msg = mav.parse_char(data)
            while msg is not None:
                if msg.get_type() != "BAD_DATA":
                    good.append(msg)
                else:
                    self.counters.rx_bad += 1
                    raw = msg.data
                    # A frame refused for its signature was intact (its CRC held): nothing to rescan.
                    if len(raw) > 1 and raw[0] in _MAGIC and msg.reason != "Invalid signature":
                        resyncs += 1
                        if resyncs > RESYNCS_PER_READ:
                            self.counters.rx_dropped_reads += 1
                            self._reset_parser()
                            break
                        if mav.buf_index == 0:  # the parser emptied its buffer with the candidate
                            mav.buf = bytearray(raw[1:])
                        else:  # the candidate's bytes are still there, just behind the index
                            mav.buf_index -= len(raw) - 1
                        mav.expected_length = _FRESH_EXPECTED_LENGTH
                        self.counters.rx_resync += 1
                        nxt = _next_magic(mav.buf, mav.buf_index)
                        if nxt != mav.buf_index:  # the bytes up to the next magic byte: as pymavlink's "Bad prefix"
                            self.counters.rx_bad += 1
                            if nxt < 0:
                                self._reset_parser()
                                break
                            mav.buf_index = nxt
                msg = mav.parse_char(b"")
        except Exception:  # noqa: BLE001 - a malformed packet must never stop the process
            self.counters.rx_bad += 1
            self._reset_parser()
        return good

    def _reset_parser(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = _FRESH_EXPECTED_LENGTH

    def _end_datagram(self, good: list, sender) -> None:
        """A datagram is parsed on its own: drop a partial frame at its end; learn its sender only
        if it held a valid message from an accepted peer."""
        c = self.counters
        c.rx_datagrams += 1
        if self.mav.buf_len():
            c.rx_partial += 1
            self._reset_parser()
        peers = self.peers
        udp = self._udp
        for m in good:
            # A message of an id the dialect does not know had no CRC check (pymavlink has no
            # CRC_EXTRA for it): it may be a corrupted packet, so it does not pair its sender.
            if m.__class__ is not _UNKNOWN and (peers is None or m._header.srcSystem in peers):
                break
        else:
            c.rx_stray_datagrams += 1
            return
        if udp.udp_server:
            if sender not in udp.clients and not self._room_for(udp, m._signed):
                c.rx_clients_refused += 1
                return
            udp.clients.add(sender)
            udp.clients_last_alive[sender] = time.time()  # mavutil's write forgets one silent for ``timeout``
            if m._signed:
                self._signed_clients.add(sender)
        elif udp.broadcast:
            udp.last_address = sender

    def _room_for(self, udp: mavutil.mavudp, signed: bool) -> bool:
        """Whether a new UDP client may join: at most ``UDP_CLIENTS_MAX`` (every message goes to each), so a
        new sender takes the place of the client heard longest ago (a station whose NAT moved it to a new
        port, one whose address table was filled by others); on a signed link an unsigned client's place
        first, and an unsigned sender takes no signed client's place (refused)."""
        clients = udp.clients
        if len(clients) < UDP_CLIENTS_MAX:
            return True
        pool = clients
        if self._signing_key is not None:
            self._signed_clients &= clients
            pool = [a for a in clients if a not in self._signed_clients]
            if not pool:
                if not signed:
                    return False
                pool = clients
        alive = udp.clients_last_alive
        oldest = min(pool, key=lambda a: alive.get(a, 0.0))
        clients.discard(oldest)
        alive.pop(oldest, None)
        self._signed_clients.discard(oldest)
        self.counters.rx_clients_replaced += 1
        return True

    def flush_log(self) -> None:
        if self.tlog is not None:
            self.tlog.flush_if_due()

    def close(self) -> None:
        self._pending = None
        if self._connecting is not None:
            self._connecting.close()
            self._connecting = None
        try:
            self.conn.close()
        finally:
            if self.tlog is not None:
                self.tlog.close()
