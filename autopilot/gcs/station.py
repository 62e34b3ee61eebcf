"""One ground-station link: the dispatch of what it receives to the protocol handlers, and who may control.

No sockets, threads or clock of its own: the flight computer calls ``handle(now_s)`` and
``publish(now_s)``; requests that change the vehicle are returned to it.
Details: docs/gcs.md, section "Module notes: autopilot/gcs/station.py".
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping

from autopilot.gcs.commands_modes import CommandProtocol, Request
from autopilot.gcs.ftp import FtpProtocol
from autopilot.gcs.limits import BYTES_PER_POLL, MESSAGES_PER_POLL, RequestLimiter
from autopilot.gcs.missions import MissionProtocol
from autopilot.gcs.params import ParamProtocol
from autopilot.gcs.signing import SIGNED_ONLY_IDS, SigningPolicy
from autopilot.gcs.telemetry import Telemetry
from autopilot.gcs.timesync import TimesyncProtocol
from autopilot.params import ParamTable
from autopilot.vehicle.state import VehicleState
from autopilot.wire.link import AUTOPILOT_COMPONENT_ID, AUTOPILOT_SYSTEM_ID, MAVLINK, Link
from autopilot.wire.statustext import StatusTexts

DEFAULT_GCS_SYSIDS = frozenset({245, 255})
"""Ground-station system ids allowed to control by default: MAVSDK's (245), MAVProxy's and
QGroundControl's (255), so that each works with its defaults."""

CONTROL_TYPES = frozenset({"PARAM_SET", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "SET_ATTITUDE_TARGET",
                           "MISSION_COUNT", "MISSION_CLEAR_ALL"})
"""Messages that can change the flight: taken only from ``gcs_sysids`` (commands: see ``READ_ONLY_COMMANDS``)."""

READ_ONLY_COMMANDS = frozenset({MAVLINK.MAV_CMD_REQUEST_MESSAGE, MAVLINK.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                                MAVLINK.MAV_CMD_GET_MESSAGE_INTERVAL})
"""Commands answered for any system id: they only read. Every other command needs control
(SET_MESSAGE_INTERVAL too: it could silence the controlling station's telemetry)."""


def _sysids(ids: Iterable[int] | None) -> frozenset[int]:
    """The control allowlist: system ids 1..255, at least one."""
    if ids is None:
        return DEFAULT_GCS_SYSIDS
    out = frozenset(int(i) for i in ids)
    bad = sorted(i for i in out if not 1 <= i <= 255)
    if not out or bad:
        raise ValueError(f"ground-station system ids must be 1..255 (at least one), got {sorted(out) or 'none'}")
    return out


def addressed_to_us(msg) -> bool:
    """True unless the message names another target system or component (0 and no field: everyone)."""
    system = getattr(msg, "target_system", None)
    component = getattr(msg, "target_component", None)
    return system in (None, 0, AUTOPILOT_SYSTEM_ID) and component in (None, 0, AUTOPILOT_COMPONENT_ID)


class GroundStation:
    """One ground-station link: the protocol handlers it composes, the telemetry it sends and the
    requests it carries."""

    def __init__(self, link: Link, params: ParamTable, vehicle: VehicleState,
                 rates_hz: Mapping[str, float] | None = None, require_signed: bool = False,
                 gcs_sysids: Iterable[int] | None = None, connect_warning: str | None = None,
                 wall_clock_s: Callable[[], float] = time.time) -> None:
        """``gcs_sysids``: the system ids whose requests may change the flight (default 245 and 255).
        ``connect_warning``: a STATUSTEXT WARNING sent once to each new peer system id.
        ``wall_clock_s``: Unix time [s] for SYSTEM_TIME and TIMESYNC (the flight computer's clock; no GPS)."""
        self.link = link
        self.vehicle = vehicle
        self.gcs_sysids = _sysids(gcs_sysids)
        self.connect_warning = connect_warning
        self._warned: set[int] = set()
        self.last_heard_s: float | None = None
        """``now_s`` of the last message from a peer (for a link-loss monitor)."""
        self._texts = StatusTexts()
        self.signing = SigningPolicy(link, vehicle, require_signed)
        self.telemetry = Telemetry(link, vehicle, rates_hz, wall_clock_s)
        self.param_protocol = ParamProtocol(link, params, vehicle, self.statustext)
        self.commands = CommandProtocol(link, vehicle, self.telemetry)
        self.missions = MissionProtocol(link)
        self.ftp = FtpProtocol(link, vehicle)
        self.timesync = TimesyncProtocol(link, wall_clock_s)
        self.limiter = RequestLimiter()
        self._queued: deque = deque()
        """Messages of a read that the last poll's budget left: handled first at the next."""
        self._handlers: dict[str, Callable[[object], Request | None]] = {"HEARTBEAT": lambda msg: None}
        self._refusals: dict[str, Callable[[object], None]] = {}
        for protocol in (self.param_protocol, self.commands, self.missions, self.ftp, self.timesync):
            handlers, refusals = protocol.handlers(), protocol.refusals()
            assert not (handlers.keys() & self._handlers.keys()), "two protocols handle one message"
            self._handlers.update(handlers)
            self._refusals.update(refusals)
        assert set(self._refusals) == CONTROL_TYPES == {MAVLINK.mavlink_map[i].msgname for i in SIGNED_ONLY_IDS}

    # --- input -------------------------------------------------------------------
    def handle(self, now_s: float, budget: int = MESSAGES_PER_POLL,
               frame_waiting: Callable[[], bool] | None = None) -> list[Request]:
        """Handle up to ``budget`` messages of the link (the queued ones first), from at most ``budget``
        reads and about ``BYTES_PER_POLL`` bytes, answer the protocol requests among them, and return the
        vehicle requests. ``frame_waiting``: asked before each message; True stops here (the rest waits
        for the next poll), so that a sensor frame that came meanwhile is answered first: a real-time
        simulator takes the answer 2 ms after its frame, less than a budget's worth of requests takes."""
        requests: list[Request] = []
        queued = self._queued
        reads = 0
        counters = self.link.counters
        bytes_end = counters.rx_bytes + BYTES_PER_POLL
        start_budget = budget
        while budget > 0:
            if not queued:
                # datagrams of nothing valid cost a read each, garbage its parse: both bounded too
                if reads == budget or counters.rx_bytes >= bytes_end:
                    break
                read = self.link.read_once()
                if read is None:
                    break
                reads += 1
                queued.extend(read)
                continue
            if frame_waiting is not None and budget < start_budget and frame_waiting():
                break  # one message a poll at least: a busy sim link never starves the station
            budget -= 1
            request = self._dispatch(queued.popleft(), now_s)
            if request is not None:
                requests.append(request)
        self.signing.sync_counters()
        return requests

    @property
    def queued(self) -> bool:
        """Messages wait in the station's queue (a poll should not sleep)."""
        return bool(self._queued)

    def _dispatch(self, msg, now_s: float) -> Request | None:
        kind = msg.get_type()
        if (msg.get_srcSystem(), msg.get_srcComponent()) == (AUTOPILOT_SYSTEM_ID, AUTOPILOT_COMPONENT_ID):
            self.vehicle.count("gcs_own_echo")
            return None
        self.last_heard_s = now_s
        if kind.startswith("UNKNOWN_"):
            # An id the dialect does not know (its CRC unchecked): nothing answers it, and a counter or a
            # rate bucket per id would let a sender of made-up ids grow memory without bound.
            self.vehicle.count("gcs_rx_unknown")
            return None
        self.vehicle.count(f"gcs_rx_{kind}")
        self._warn_new_peer(msg.get_srcSystem())
        if not addressed_to_us(msg):
            self.vehicle.count("gcs_not_for_us")
            return None
        if self.signing.refuses(msg):
            return None
        handler = self._handlers.get(kind)
        if handler is None:  # nothing to answer, so nothing to meter (no bucket per kind heard)
            self.vehicle.count(f"gcs_ignored_{kind}")
            return None
        sender = msg.get_srcSystem()
        if not self.limiter.allow(kind, sender, sender in self.gcs_sysids, now_s):
            self.vehicle.count(f"gcs_shed_{kind}")
            self.vehicle.count("gcs_shed")
            return None
        if not self.may_control(msg):
            self.vehicle.count("gcs_denied_sysid")
            self._refusals[kind](msg)
            return None
        try:
            return handler(msg)
        except Exception as exc:  # noqa: BLE001 - one request's fault must never stop the flight computer
            self.vehicle.count("gcs_handler_errors")
            self.statustext(MAVLINK.MAV_SEVERITY_ERROR, f"{kind} not answered: {type(exc).__name__}: {exc}")
            return None

    def may_control(self, msg) -> bool:
        """False for a request that would change the flight from a system id not in ``gcs_sysids``."""
        kind = msg.get_type()
        if kind not in CONTROL_TYPES or msg.get_srcSystem() in self.gcs_sysids:
            return True
        return kind in ("COMMAND_LONG", "COMMAND_INT") and msg.command in READ_ONLY_COMMANDS

    def _warn_new_peer(self, system: int) -> None:
        if self.connect_warning and system not in self._warned:
            self._warned.add(system)
            self.statustext(MAVLINK.MAV_SEVERITY_WARNING, self.connect_warning)

    # --- output --------------------------------------------------------------------------
    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT in <= 50-char chunks; a multi-chunk text shares one nonzero id, chunk_seq 0, 1, ..."""
        for msg in self._texts.messages(severity, text):
            self.link.send(msg)

    def publish(self, now_s: float) -> None:
        """HEARTBEAT, SYS_STATUS and SYSTEM_TIME at 1 Hz and on each mode change, telemetry at its
        rates (``Telemetry``), and a parameter another link changed; call it often (e.g. each poll)."""
        self.param_protocol.announce_changes()
        self.telemetry.publish(now_s)
