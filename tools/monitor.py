"""The live dashboard of one vehicle on a MAVLink link or tlog that ``pitchloop monitor LINK`` shows:
its state, its screen and the session that feeds it (``MonitorSession``); the command is
``tools/cli/monitor.py``'s.
Details: docs/user_guide.md, section "Module notes: tools/monitor.py".
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

from rich.console import Console, ConsoleOptions, Group, RenderableType, RenderResult
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from autopilot.loop.scheduler import ENVELOPE_MACH, ENVELOPE_P_PSF
from autopilot.vehicle.modes import Mode, mode_from_custom
from autopilot.wire.frames import SERVO_LIMIT_RAD
from autopilot.wire.link import GCS_COMPONENT_ID, GCS_SYSTEM_ID, MAVLINK, REOPEN_S, Link
from autopilot.wire.sim_link import CONTROL_U
from autopilot.wire.statustext import StatusTextJoiner
from tools.logs.reader import enum_name, is_log_path, is_vehicle_heartbeat, iter_records
from tools.logs.signals import (
    SignalDecoder,
    VehicleType,
    is_pitchloop_heartbeat,
    live_sources,
    mode_name,
    plural,
    servo_channel,
)

DEFAULT_LINK = "udpin:0.0.0.0:14550"

DASH = "—"
RATE_WINDOW_S = 5.0
TREND_WINDOW_S = 10.0
TREND_WIDTH = 60
STATUSTEXT_LINES = 8
STALE_S = 3.0
"""A value older than this is shown dim; a vehicle silent this long is flagged."""
NO_VEHICLE_S = 3.0
"""No vehicle HEARTBEAT this long after the start: the screen says no vehicle was heard."""
RADIO_SOURCE = (ord("3"), ord("D"))
"""A SiK telemetry radio's (sysid, compid), 51/68, whose RADIO_STATUS pymavlink leaves out of the loss."""
LOSS_ROWS = 6
"""Sources in the loss table (the busiest; the total counts them all)."""
MAX_HEARD = 16
"""Other HEARTBEAT senders kept to say what was heard instead of a vehicle."""
TARGET_MAX_AGE_S = 1.0
"""The tracking error pairs an ATTITUDE with the latest ATTITUDE_TARGET at most this old."""
MAX_PARAMS = 512
"""SERVOn_* / RCn_* parameters kept for the elevator's PWM map (a vehicle inventing names cannot grow it)."""
MAX_RATE_TIMES = 4096
"""Distinct arrival times a stream keeps for its rate (arrivals at one time share one): a stream
faster than this over the rate window, or a replayed log whose clock stalls, cannot grow the state."""
MAX_TREND = 4096
"""Tracking errors kept for the trend, the latest (the window holds fewer unless the clock stalls)."""
MAX_STREAMS = 1024
"""(sysid, compid, message type) streams counted; garbage inventing ids cannot grow the table."""
SPARK_BLOCKS = "▁▂▃▄▅▆▇█"

PITCHLOOP_NAMES = ("sigma", "u_func", "u_dyn", "K1", "K2", "p_psf", "mach")
"""NAMED_VALUE_FLOAT names shown in their own rows; any others are listed as extra values."""
SEVERITY_STYLE = {0: "bold white on red", 1: "bold red", 2: "bold red", 3: "red", 4: "yellow", 5: "cyan",
                  6: "green", 7: "dim"}


# --- small helpers: every field read goes through these, so nothing raises ----------------------
def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError, OverflowError):
        return None
    return v if math.isfinite(v) else None


def _int(x: Any) -> int | None:
    try:
        return int(x)
    except (TypeError, ValueError, OverflowError):
        return None


def _text(x: Any) -> str:
    """A MAVLink char[] as pymavlink gives it (str or bytes), up to the first NUL, printable only."""
    if isinstance(x, bytes | bytearray):
        x = bytes(x).split(b"\0", 1)[0].decode("utf-8", errors="replace")
    s = str(x if x is not None else "").split("\0", 1)[0]
    return "".join(c if c.isprintable() else "?" for c in s)


def _call(msg: Any, method: str) -> Any:
    try:
        return getattr(msg, method)()
    except Exception:  # noqa: BLE001 - a foreign or broken object simply lacks the header field
        return None


def _enum_name(enum: str, value: int | None, prefix: str) -> str:
    if value is None:
        return DASH
    entry = MAVLINK.enums.get(enum, {}).get(value)
    if entry is None:
        return str(value)
    name = entry.name
    return name[len(prefix):] if name.startswith(prefix) else name


# --- formatting: the renderer and the tests use the same functions ------------------------------
def fmt_deg(rad: float | None, digits: int = 2) -> str:
    """An angle [rad] shown in degrees, or "—"."""
    v = _finite(rad)
    return DASH if v is None else f"{math.degrees(v):.{digits}f}"


def fmt_num(x: float | None, digits: int = 4) -> str:
    """A plain value with ``digits`` decimals, or "—"."""
    v = _finite(x)
    return DASH if v is None else f"{v:.{digits}f}"


def fmt_age(age_s: float | None) -> str:
    if age_s is None:
        return DASH
    return f"{age_s:.1f} s" if age_s >= 0.1 else f"{1000 * age_s:.0f} ms"


# --- the state ----------------------------------------------------------------------------------
@dataclass
class Sample:
    """A value and the time it was received."""

    value: Any
    t_s: float


@dataclass
class SourceLoss:
    """One (sysid, compid) sequence: packets received, lost in its gaps, and received twice."""

    received: int = 0
    lost: int = 0
    duplicates: int = 0
    last_seq: int | None = None

    def add(self, seq: int) -> None:
        """A packet with sequence number ``seq``: mavloss's arithmetic, a duplicate apart."""
        seq &= 0xFF
        last, self.last_seq = self.last_seq, seq
        self.received += 1
        if last is None:
            return
        gap = (seq - last - 1) & 0xFF
        if gap == 0xFF:
            self.duplicates += 1
        else:
            self.lost += gap

    @property
    def percent(self) -> float:
        return 100.0 * self.lost / (self.received + self.lost) if self.received + self.lost else 0.0


@dataclass
class StreamStats:
    """Per (sysid, compid, message type): count and arrival times in the rate window, as [time,
    arrivals] (the latest ``MAX_RATE_TIMES`` of them: a window cut shorter by that bound gives the
    rate over what it holds)."""

    count: int = 0
    first_s: float | None = None
    times: deque = field(default_factory=deque)
    in_window: int = 0
    """Arrivals held in ``times``."""
    cut_s: float | None = None
    """The latest arrival time dropped for the bound, not for age."""

    def add(self, now_s: float) -> None:
        """One arrival at ``now_s`` (the clock ``feed`` is given: it never runs backwards)."""
        self.count += 1
        self.in_window += 1
        times = self.times
        if times and times[-1][0] == now_s:
            times[-1][1] += 1
            return
        times.append([now_s, 1])
        if len(times) > MAX_RATE_TIMES:
            self.cut_s, dropped = times.popleft()
            self.in_window -= dropped

    def rate_hz(self, now_s: float, window_s: float) -> float | None:
        while self.times and self.times[0][0] < now_s - window_s:
            self.in_window -= self.times.popleft()[1]
        if self.first_s is None:
            return None
        if self.cut_s is not None and now_s - window_s < self.cut_s < now_s:
            return self.in_window / (now_s - self.cut_s)  # the arrivals after the cut, over their span
        span = now_s - self.first_s
        if span >= window_s:
            return self.in_window / window_s
        if self.in_window < 2 or span <= 0.0:
            return None
        return (self.in_window - 1) / span


@dataclass
class StatusLine:
    t_s: float
    severity: int
    text: str


class MonitorState:
    """What the dashboard shows, built only from the messages fed to it."""

    def __init__(self, sysid: int | None = None, rate_window_s: float = RATE_WINDOW_S,
                 trend_window_s: float = TREND_WINDOW_S, statustext_lines: int = STATUSTEXT_LINES,
                 link: str = "", started_s: float | None = None) -> None:
        """``link``: the connection string, for the words when no vehicle is heard; ``started_s``:
        when watching began, on the clock ``feed`` is given (None: the first message's time)."""
        self.wanted_sysid = sysid
        self.link = link
        self.started_s = started_s
        self.rate_window_s = rate_window_s
        self.trend_window_s = trend_window_s
        self.vehicle_sysid: int | None = sysid
        self.vehicle_compid: int | None = None
        self.heartbeat: Sample | None = None  # dict of the HEARTBEAT fields
        self.sys_status: Sample | None = None
        self.pitch: Sample | None = None
        self.q: Sample | None = None
        self.pitch_cmd: Sample | None = None
        self.rate_cmd: Sample | None = None
        self.servo_pwm: Sample | None = None
        self.servo_cmd: Sample | None = None
        self.airspeed: Sample | None = None
        self.alt: Sample | None = None
        self.named: dict[str, Sample] = {}
        self.statustext: deque[StatusLine] = deque(maxlen=statustext_lines)
        self.failsafe_reason = ""
        self.trend: deque[tuple[float, float]] = deque(maxlen=MAX_TREND)
        self.streams: dict[tuple[int, int, str], StreamStats] = {}
        self.untracked = 0
        """Messages of streams beyond ``MAX_STREAMS``, not counted per stream."""
        self.loss: dict[tuple[int, int], SourceLoss] = {}
        self.non_vehicles: dict[tuple[int, int], int | None] = {}
        """HEARTBEATs heard that are not the vehicle's: (sysid, compid) -> their MAV_TYPE (``MAX_HEARD`` kept)."""
        self.last_vehicle_s: float | None = None
        self.last_any_s: float | None = None
        self.other_systems: dict[int, int] = {}
        self.total = 0
        self.bad_data = 0
        self.errors = 0
        self.notes: list[str] = []
        """Remarks of the shell (e.g. a damaged tlog), shown under the title."""
        self._texts = StatusTextJoiner()
        self._signals: SignalDecoder | None = None
        self._signals_key: tuple[int | None, bool] | None = None
        self._params: dict[str, float] = {}

    # --- input -------------------------------------------------------------------------------
    def feed(self, msg: Any, now_s: float) -> None:
        """One received message; never raises (a failure to read one is counted in ``errors``)."""
        try:
            t = _finite(now_s)
            self._feed(msg, t if t is not None else (self.last_any_s or 0.0))  # a broken clock holds
        except Exception:  # noqa: BLE001 - a monitor must survive any input
            self.errors += 1

    def _feed(self, msg: Any, now_s: float) -> None:
        self.total += 1
        self.last_any_s = now_s
        if self.started_s is None:
            self.started_s = now_s
        kind = _call(msg, "get_type")
        if not isinstance(kind, str) or kind == "BAD_DATA":
            self.bad_data += 1
            return
        sysid, compid, seq = _int(_call(msg, "get_srcSystem")), _int(_call(msg, "get_srcComponent")), \
            _int(_call(msg, "get_seq"))
        if sysid is None or compid is None:
            self.bad_data += 1
            return
        if seq is not None and (sysid, compid) != RADIO_SOURCE:
            self.loss.setdefault((sysid, compid), SourceLoss()).add(seq)
        stats = self.streams.get((sysid, compid, kind))
        if stats is None and len(self.streams) < MAX_STREAMS:
            stats = self.streams[(sysid, compid, kind)] = StreamStats(first_s=now_s)
        if stats is not None:
            stats.add(now_s)
            stats.rate_hz(now_s, self.rate_window_s)  # prunes the window
        else:
            self.untracked += 1

        if kind == "HEARTBEAT" and self.vehicle_compid is None:
            self._maybe_choose_vehicle(msg, sysid, compid)
        if (kind == "HEARTBEAT" and (sysid, compid) != (self.vehicle_sysid, self.vehicle_compid)
                and len(self.non_vehicles) < MAX_HEARD):
            self.non_vehicles[(sysid, compid)] = _int(getattr(msg, "type", None))
        if sysid != self.vehicle_sysid:
            self.other_systems[sysid] = self.other_systems.get(sysid, 0) + 1
            return
        self.last_vehicle_s = now_s
        self._on_signals(msg, now_s)
        handler = getattr(self, f"_on_{kind.lower()}", None)
        if handler is not None:
            handler(msg, compid, now_s)

    def _maybe_choose_vehicle(self, msg: Any, sysid: int, compid: int) -> None:
        """The first vehicle HEARTBEAT (of ``--sysid`` if given) fixes the vehicle's sysid and compid."""
        if self.wanted_sysid is not None and sysid != self.wanted_sysid:
            return
        kind, autopilot = _int(getattr(msg, "type", None)), _int(getattr(msg, "autopilot", None))
        if is_vehicle_heartbeat(kind, autopilot, compid, accept_invalid_autopilot=self.wanted_sysid is not None):
            self.vehicle_sysid, self.vehicle_compid = sysid, compid
            self.non_vehicles.pop((sysid, compid), None)

    # --- handlers: one per message type the dashboard uses --------------------------------------
    def _on_heartbeat(self, msg: Any, compid: int, now_s: float) -> None:
        if compid != self.vehicle_compid:
            return
        fields = {name: _int(getattr(msg, name, None))
                  for name in ("type", "autopilot", "base_mode", "custom_mode", "system_status")}
        self.heartbeat = Sample(fields, now_s)

    def _on_sys_status(self, msg: Any, compid: int, now_s: float) -> None:
        fields = {name: _int(getattr(msg, name, None))
                  for name in ("onboard_control_sensors_present", "onboard_control_sensors_enabled",
                               "onboard_control_sensors_health", "drop_rate_comm", "errors_comm")}
        self.sys_status = Sample(fields, now_s)

    def _on_signals(self, msg: Any, now_s: float) -> None:
        """The named signals of the log layer (``tools.logs.signals``), as a ground station shows them;
        the elevator only of a vehicle that may be a fixed wing."""
        decoder = self._signals
        key = (self.vehicle_sysid, self.vehicle_type().fixed_wing)
        if decoder is None or self._signals_key != key:
            self._params = {}
            if not key[1]:
                self.servo_pwm = self.servo_cmd = None  # a thruster or rotor read before its type was known
            decoder = self._signals = SignalDecoder(live_sources(self.vehicle_sysid, airframe=key[1]), live=True)
            self._signals_key = key
        for _, name, value in decoder.decode(msg):
            if name == "param":
                self._param(decoder, *value)
            elif name == "attitude":
                self._attitude(*value, now_s)
            elif name == "target":
                self.pitch_cmd, self.rate_cmd = Sample(value[0], now_s), Sample(_finite(value[1]), now_s)
            elif name == "pwm":
                self.servo_pwm = Sample(value, now_s)
            elif name == "command":
                self.servo_cmd = Sample(value, now_s)
            elif name == "hud":
                self.airspeed, self.alt = Sample(_finite(value[0]), now_s), Sample(_finite(value[1]), now_s)

    def _param(self, decoder: SignalDecoder, name: str, value: float) -> None:
        """A vehicle parameter (a ground station's parameter download, or a played log's): the
        elevator's channel, PWM range and reversal follow the vehicle's SERVOn_* / RCn_* ones."""
        if not (name.startswith(("SERVO", "RC")) and len(self._params) < MAX_PARAMS):
            return
        self._params[name] = value
        with contextlib.suppress(ValueError):  # a range the vehicle has wrong keeps the last good map
            decoder.channel = servo_channel(self._params)

    def _attitude(self, pitch: float, q: float, now_s: float) -> None:
        pitch, q = _finite(pitch), _finite(q)
        self.pitch, self.q = Sample(pitch, now_s), Sample(q, now_s)
        target = self.pitch_cmd
        if (pitch is not None and target is not None and target.value is not None
                and now_s - target.t_s <= TARGET_MAX_AGE_S):
            self.trend.append((now_s, pitch - target.value))
        while self.trend and (self.trend[0][0] < now_s - self.trend_window_s or self.trend[0][0] > now_s):
            self.trend.popleft()

    def _on_hil_actuator_controls(self, msg: Any, compid: int, now_s: float) -> None:
        # The sim link's actuator frame (a tlog of the sim link): controls[1] * SERVO_LIMIT_RAD.
        if not self.vehicle_type().fixed_wing:
            return
        controls = getattr(msg, "controls", None)
        try:
            u = _finite(controls[CONTROL_U])
        except (TypeError, IndexError, KeyError):
            u = None
        if self.servo_pwm is None or self.servo_pwm.value is None:
            self.servo_cmd = Sample(None if u is None else u * SERVO_LIMIT_RAD, now_s)

    def _on_named_value_float(self, msg: Any, compid: int, now_s: float) -> None:
        name = _text(getattr(msg, "name", "")).strip()
        if not name:
            return
        if name not in self.named and len(self.named) >= 64:
            return  # bounded: a vehicle inventing names cannot grow the state forever
        self.named[name] = Sample(_finite(getattr(msg, "value", None)), now_s)

    def _on_statustext(self, msg: Any, compid: int, now_s: float) -> None:
        severity = _int(getattr(msg, "severity", None))
        severity = 6 if severity is None else max(0, min(7, severity))
        chunk = _text(getattr(msg, "text", ""))
        text = self._texts.feed((self.vehicle_sysid or 0, compid), _int(getattr(msg, "id", 0)) or 0,
                                _int(getattr(msg, "chunk_seq", 0)) or 0, chunk)
        if text is not None:
            self._add_status(now_s, severity, text)

    def _add_status(self, now_s: float, severity: int, text: str) -> None:
        self.statustext.append(StatusLine(now_s, severity, text))
        if text.startswith("mode FAILSAFE:"):
            self.failsafe_reason = text.split(":", 1)[1].strip()

    # --- derived values ----------------------------------------------------------------------
    @property
    def is_pitchloop(self) -> bool:
        """A pitchloop vehicle: its custom_mode is a pitchloop Mode (``tools.logs.signals``)."""
        hb = self.heartbeat
        return hb is not None and is_pitchloop_heartbeat(hb.value.get("autopilot"), hb.value.get("custom_mode"))

    def vehicle_type(self) -> VehicleType:
        """What the vehicle's HEARTBEAT says it is (unknown before one)."""
        hb = self.heartbeat
        return VehicleType() if hb is None else VehicleType(hb.value.get("type"), hb.value.get("autopilot"))

    def pitch_loop_text(self) -> tuple[str, str]:
        """(text, style): whether its current mode is fixed-wing flight a pitch loop may be judged in."""
        hb = self.heartbeat
        if hb is None:
            return DASH, "dim"
        why = self.vehicle_type().not_judged(hb.value.get("custom_mode"))
        return (why, "yellow") if why else ("fixed-wing flight", "green")

    def no_vehicle_text(self, now_s: float) -> str:
        """"no vehicle heard on LINK ..." once ``NO_VEHICLE_S`` have passed with no vehicle HEARTBEAT
        (empty before, and once one is heard), with what was heard instead."""
        if self.heartbeat is not None or self.started_s is None or now_s - self.started_s < NO_VEHICLE_S:
            return ""
        who = "vehicle" if self.wanted_sysid is None else f"HEARTBEAT of system {self.wanted_sysid}"
        text = f"no {who} heard on {self.link or 'the link'} in {now_s - self.started_s:.0f} s"
        if self.non_vehicles:
            heard = ", ".join(f"{s}/{c} {enum_name('MAV_TYPE', t)}" for (s, c), t in sorted(self.non_vehicles.items()))
            return f"{text}: heard HEARTBEATs of {heard}"
        if self.total:
            return f"{text}: {self.total} messages, none a vehicle HEARTBEAT"
        return f"{text}: nothing received (is the vehicle sending to this address?)"

    def mode_text(self) -> str:
        hb = self.heartbeat
        if hb is None or hb.value.get("custom_mode") is None:
            return DASH
        f = hb.value
        name = mode_name(f.get("type") or 0, f.get("autopilot") or 0, f.get("base_mode") or 0, f["custom_mode"])
        return name if self.is_pitchloop or name.startswith("custom ") else f"{f['custom_mode']} ({name})"

    def armed(self) -> bool | None:
        hb = self.heartbeat
        base = None if hb is None else hb.value.get("base_mode")
        return None if base is None else bool(base & MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED)

    def failsafe_text(self, now_s: float) -> tuple[str, str]:
        """(text, style) of the failsafe state."""
        hb = self.heartbeat
        if hb is None:
            return DASH, ""
        if now_s - hb.t_s > STALE_S:
            return f"no HEARTBEAT for {now_s - hb.t_s:.1f} s", "bold red"
        status = hb.value.get("system_status")
        if self.is_pitchloop and mode_from_custom(hb.value.get("custom_mode", -1)) == Mode.FAILSAFE:
            return "FAILSAFE" + (f": {self.failsafe_reason}" if self.failsafe_reason else ""), "bold red"
        if status in (MAVLINK.MAV_STATE_CRITICAL, MAVLINK.MAV_STATE_EMERGENCY):
            return f"system {_enum_name('MAV_STATE', status, 'MAV_STATE_')}", "bold red"
        return "none", "green"

    def value(self, name: str) -> Sample | None:
        return self.named.get(name)

    def clamping(self) -> tuple[str, str]:
        """Whether K1/K2 are scheduled from (p, M) clamped to the design envelope, from p_psf and mach."""
        p, mach = self.named.get("p_psf"), self.named.get("mach")
        if (p is None or p.value is None) and (mach is None or mach.value is None):
            return DASH, ""
        reasons = []
        for sample, (lo, hi), label, unit in ((p, ENVELOPE_P_PSF, "p", " psf"), (mach, ENVELOPE_MACH, "M", "")):
            v = None if sample is None else sample.value
            if v is None:
                continue
            if v < lo:
                reasons.append(f"{label} < {lo:g}{unit}")
            elif v > hi:
                reasons.append(f"{label} > {hi:g}{unit}")
        if reasons:
            return "clamped: " + ", ".join(reasons), "bold yellow"
        return "no (inside envelope)", "green"

    def loss_by_source(self) -> dict[tuple[int, int], tuple[int, int]]:
        """(packets received, packets lost) per (sysid, compid), as mavloss tables them."""
        return {src: (s.received, s.lost) for src, s in self.loss.items()}

    def total_loss(self) -> SourceLoss:
        """Every source's together: mavloss's "Total" line."""
        total = SourceLoss()
        for s in self.loss.values():
            total.received += s.received
            total.lost += s.lost
            total.duplicates += s.duplicates
        return total

    def vehicle_streams(self) -> list[tuple[tuple[int, int, str], StreamStats]]:
        return sorted(((k, s) for k, s in self.streams.items() if k[0] == self.vehicle_sysid),
                      key=lambda item: (item[0][1], item[0][2]))


def feed_all(state: MonitorState, messages: Iterable[tuple[Any, float]]) -> MonitorState:
    """Feed (message, time) pairs; handy for tests and offline use."""
    for msg, t in messages:
        state.feed(msg, t)
    return state


# --- rendering ----------------------------------------------------------------------------------
def _cell(sample: Sample | None, fmt, now_s: float) -> Text:
    if sample is None:
        return Text(DASH, style="dim")
    s = fmt(sample.value)
    return Text(s, style="dim" if s == DASH or now_s - sample.t_s > STALE_S else "bold")


def _diff(a: Sample | None, b: Sample | None) -> float | None:
    if a is None or b is None or a.value is None or b.value is None:
        return None
    return a.value - b.value


def sparkline(values: list[float | None]) -> str:
    """Unicode blocks from the minimum to the maximum of the values; " " where there is none."""
    finite = [v for v in values if v is not None]
    if not finite:
        return ""
    lo, hi = min(finite), max(finite)
    span = hi - lo
    out = []
    for v in values:
        if v is None:
            out.append(" ")
        elif span <= 1e-12:
            out.append(SPARK_BLOCKS[len(SPARK_BLOCKS) // 2])
        else:
            out.append(SPARK_BLOCKS[min(len(SPARK_BLOCKS) - 1, int((v - lo) / span * len(SPARK_BLOCKS)))])
    return "".join(out)


def trend_bins(state: MonitorState, now_s: float, width: int = TREND_WIDTH) -> list[float | None]:
    """Mean tracking error per bin over the last ``trend_window_s``, oldest first."""
    sums, counts = [0.0] * width, [0] * width
    t0 = now_s - state.trend_window_s
    for t, err in state.trend:
        k = int((t - t0) / state.trend_window_s * width)
        if 0 <= k < width:
            sums[k] += err
            counts[k] += 1
        elif k == width:
            sums[-1] += err
            counts[-1] += 1
    return [s / c if c else None for s, c in zip(sums, counts, strict=True)]


def _mode_panel(state: MonitorState, now_s: float) -> Panel:
    hb = state.heartbeat
    t = Table.grid(padding=(0, 1))
    t.add_column(style="cyan", no_wrap=True)
    t.add_column()
    mode = state.mode_text()
    mode_style = {"ENGAGED": "bold green", "STANDBY": "bold", "FAILSAFE": "bold white on red",
                  "LOST_CONTROL": "bold white on red"}.get(mode, "bold")
    t.add_row("mode", Text(mode, style=mode_style if mode != DASH else "dim"))
    armed = state.armed()
    t.add_row("armed", Text(DASH if armed is None else ("ARMED" if armed else "disarmed"),
                            style="bold green" if armed else "dim"))
    t.add_row("failsafe", Text(*state.failsafe_text(now_s)))
    status = None if hb is None else hb.value.get("system_status")
    t.add_row("system_status", Text(_enum_name("MAV_STATE", status, "MAV_STATE_")))
    t.add_row("sensors", _sensors_text(state, now_s))
    if hb is not None:
        kind = _enum_name("MAV_TYPE", hb.value.get("type"), "MAV_TYPE_")
        ap = _enum_name("MAV_AUTOPILOT", hb.value.get("autopilot"), "MAV_AUTOPILOT_")
        who = f"{state.vehicle_sysid}/{state.vehicle_compid} {kind}, {ap}" + (" (pitchloop)" if state.is_pitchloop
                                                                             else "")
    else:
        who = DASH if state.wanted_sysid is None else f"{state.wanted_sysid} (waiting for its HEARTBEAT)"
    t.add_row("vehicle", Text(who))
    t.add_row("pitch loop", Text(*state.pitch_loop_text()))
    age = None if state.last_vehicle_s is None else now_s - state.last_vehicle_s
    hb_age = None if hb is None else now_s - hb.t_s
    t.add_row("last message", Text(fmt_age(age), style="bold red" if age is not None and age > STALE_S else ""))
    t.add_row("last HEARTBEAT", Text(fmt_age(hb_age), style="bold red" if hb_age is not None and hb_age > STALE_S
                                     else ""))
    return Panel(t, title="vehicle", border_style="blue")


def _sensors_text(state: MonitorState, now_s: float) -> Text:
    s = state.sys_status
    if s is None:
        return Text(DASH, style="dim")
    f = s.value
    present, enabled, health = (f.get("onboard_control_sensors_present"), f.get("onboard_control_sensors_enabled"),
                                f.get("onboard_control_sensors_health"))
    if present is None or health is None:
        return Text(DASH, style="dim")
    bad = present & (enabled if enabled is not None else present) & ~health
    if not bad:
        text = Text("all healthy", style="green")
    else:
        names = [_enum_name("MAV_SYS_STATUS_SENSOR", 1 << i, "MAV_SYS_STATUS_SENSOR_") for i in range(32)
                 if bad & (1 << i)]
        text = Text("unhealthy: " + ", ".join(names), style="bold red")
    drop = f.get("drop_rate_comm")
    if drop:
        text.append(f"  comm drop {drop / 100:.2f} %", style="yellow")
    return text


def _air_panel(state: MonitorState, now_s: float) -> Panel:
    t = Table.grid(padding=(0, 1))
    t.add_column(style="cyan", no_wrap=True)
    t.add_column(justify="right", no_wrap=True)
    t.add_column(style="dim")
    t.add_row("p (dynamic)", _cell(state.value("p_psf"), lambda v: fmt_num(v, 1), now_s), "psf")
    t.add_row("Mach", _cell(state.value("mach"), lambda v: fmt_num(v, 3), now_s), "")
    t.add_row("K1", _cell(state.value("K1"), fmt_num, now_s), "")
    t.add_row("K2", _cell(state.value("K2"), fmt_num, now_s), "")
    t.add_row("airspeed", _cell(state.airspeed, lambda v: fmt_num(v, 1), now_s), "m/s")
    t.add_row("altitude", _cell(state.alt, lambda v: fmt_num(v, 0), now_s), "m")
    notes = Table.grid(padding=(0, 1))
    notes.add_column(style="cyan", no_wrap=True)
    notes.add_column()
    text, style = state.clamping()
    notes.add_row("gains clamped", Text(text, style=style or "dim"))
    notes.add_row("envelope", Text(f"p {ENVELOPE_P_PSF[0]:g}..{ENVELOPE_P_PSF[1]:g} psf, "
                                   f"M {ENVELOPE_MACH[0]:g}..{ENVELOPE_MACH[1]:g}", style="dim"))
    return Panel(Group(t, notes), title="air data and gains", border_style="blue")


def _loop_panel(state: MonitorState, now_s: float) -> Panel:
    t = Table(box=None, padding=(0, 1), show_edge=False)
    t.add_column("", style="cyan", no_wrap=True)
    t.add_column("measured", justify="right")
    t.add_column("command", justify="right")
    t.add_column("error", justify="right")
    pitch_err, q_err = _diff(state.pitch, state.pitch_cmd), _diff(state.q, state.rate_cmd)
    t.add_row(Text("pitch [deg]"), _cell(state.pitch, fmt_deg, now_s), _cell(state.pitch_cmd, fmt_deg, now_s),
              Text(fmt_deg(pitch_err), style="dim" if pitch_err is None else "bold"))
    t.add_row(Text("q [deg/s]"), _cell(state.q, fmt_deg, now_s), _cell(state.rate_cmd, fmt_deg, now_s),
              Text(fmt_deg(q_err), style="dim" if q_err is None else "bold"))
    t.add_row("")
    t.add_row(Text("sigma"), _cell(state.value("sigma"), fmt_num, now_s), "", "")
    t.add_row(Text("u_func [deg]"), _cell(state.value("u_func"), fmt_deg, now_s), "", "")
    t.add_row(Text("u_dyn [deg]"), _cell(state.value("u_dyn"), fmt_deg, now_s), "", "")
    t.add_row(Text("servo [deg]"), _cell(state.servo_cmd, fmt_deg, now_s),
              _cell(state.servo_pwm, lambda v: DASH if v is None else f"{v} us", now_s), "")
    extra = [(n, s) for n, s in sorted(state.named.items()) if n not in PITCHLOOP_NAMES]
    for name, sample in extra[:8]:
        t.add_row(Text(name), _cell(sample, fmt_num, now_s), "", "")
    return Panel(t, title="pitch loop", border_style="blue")


def _messages_panel(state: MonitorState, now_s: float) -> Panel:
    t = Table(box=None, padding=(0, 1), show_edge=False)
    streams = state.vehicle_streams()
    several = len({k[1] for k, _ in streams}) > 1
    t.add_column("message", no_wrap=True)
    t.add_column("count", justify="right")
    t.add_column("Hz", justify="right")
    for (_sys, comp, kind), s in streams[:20]:
        rate = s.rate_hz(now_s, state.rate_window_s)
        t.add_row(Text(f"{kind} ({comp})" if several else kind), str(s.count), DASH if rate is None else f"{rate:.1f}")
    if not streams:
        t.add_row(Text(DASH, style="dim"), "", "")
    notes = []
    if state.other_systems:
        notes.append("other systems: " + ", ".join(f"{sysid} ({n})" for sysid, n in sorted(state.other_systems.items())
                                                  [:6]))
    if state.bad_data:
        notes.append(f"undecodable: {state.bad_data}")
    if state.untracked:
        notes.append(f"{state.untracked} messages beyond {MAX_STREAMS} streams, not counted per stream")
    duplicates = state.total_loss().duplicates
    if duplicates:
        notes.append(f"{plural(duplicates, 'duplicate')} (a sequence number again): not lost")
    body = [t, _loss_table(state)]
    if notes:
        body.append(Text("; ".join(notes), style="dim"))
    return Panel(Group(*body), title=f"messages (rates over {state.rate_window_s:g} s)", border_style="blue")


def _loss_table(state: MonitorState) -> Table:
    """Loss per (sysid, compid) sequence and in all, as mavloss tables it (the busiest sources first)."""
    t = Table(box=None, padding=(0, 1), show_edge=False, title="loss per source (as mavloss)", title_style="dim")
    for name in ("source", "packets", "lost", "loss"):
        t.add_column(name, justify="left" if name == "source" else "right", no_wrap=True)
    ranked = sorted(state.loss.items(), key=lambda item: (-item[1].received, item[0]))
    for (sysid, compid), s in ranked[:LOSS_ROWS]:
        label = f"{sysid}/{compid}" + (" vehicle" if (sysid, compid) == (state.vehicle_sysid, state.vehicle_compid)
                                       else "")
        t.add_row(label, str(s.received), str(s.lost), Text(f"{s.percent:.1f}%", style="yellow" if s.lost else "dim"))
    total = state.total_loss()
    if not ranked:
        t.add_row(Text(DASH, style="dim"), "", "", "")
    else:
        t.add_row(Text("total", style="bold"), str(total.received), str(total.lost), f"{total.percent:.1f}%")
    return t


def _trend_panel(state: MonitorState, now_s: float) -> Panel:
    bins = trend_bins(state, now_s)
    finite = [v for v in bins if v is not None]
    if not finite:
        body = Text(DASH, style="dim")
    else:
        body = Text()
        body.append(f"{math.degrees(min(finite)):+6.2f} ", style="dim")
        body.append(sparkline(bins), style="magenta")
        body.append(f" {math.degrees(max(finite)):+6.2f} deg", style="dim")
        errs = [e for _, e in state.trend]
        rms = math.sqrt(sum(e * e for e in errs) / len(errs))
        body.append(f"   RMS {math.degrees(rms):.2f} deg", style="bold")
    return Panel(body, title=f"tracking error pitch - command, last {state.trend_window_s:g} s", border_style="blue")


def _status_panel(state: MonitorState, now_s: float) -> Panel:
    if not state.statustext:
        body: RenderableType = Text(DASH, style="dim")
    else:
        t = Table.grid(padding=(0, 1))
        t.add_column(justify="right", style="dim", no_wrap=True)
        t.add_column(no_wrap=True)
        t.add_column()
        for line in state.statustext:
            style = SEVERITY_STYLE.get(line.severity, "")
            t.add_row(f"-{max(0.0, now_s - line.t_s):.1f} s",
                      Text(_enum_name("MAV_SEVERITY", line.severity, "MAV_SEVERITY_"), style=style),
                      Text(line.text, style=style))
        body = t
    return Panel(body, title="STATUSTEXT", border_style="blue")


class _Pair:
    """Two panels side by side when there is room (>= 100 columns), else one above the other."""

    def __init__(self, left: RenderableType, right: RenderableType, min_width: int = 100) -> None:
        self.left, self.right, self.min_width = left, right, min_width

    def __rich_console__(self, console: Console, options: ConsoleOptions) -> RenderResult:
        if options.max_width < self.min_width:
            yield self.left
            yield self.right
            return
        grid = Table.grid(expand=True)
        grid.add_column(ratio=1)
        grid.add_column(ratio=1)
        grid.add_row(self.left, self.right)
        yield grid


def render(state: MonitorState, now_s: float, title: str = "") -> RenderableType:
    """The dashboard for ``state`` at time ``now_s`` (the clock ``feed`` was given)."""
    header = Text("pitchloop monitor", style="bold")
    if title:
        header.append(f"  {title}", style="dim")
    if state.errors:
        header.append(f"  ({state.errors} messages could not be read)", style="yellow")
    parts: list[RenderableType] = [header]
    parts += [Text(note, style="yellow") for note in [state.no_vehicle_text(now_s), *state.notes] if note]
    return Group(*parts,
                 _Pair(_mode_panel(state, now_s), _air_panel(state, now_s)),
                 _Pair(_loop_panel(state, now_s), _messages_panel(state, now_s)),
                 _trend_panel(state, now_s),
                 _status_panel(state, now_s))


# --- the shell: sources, the live loop, the command ---------------------------------------------
class LiveSource:
    """A UDP, TCP or serial link; the clock is ``clock`` (the monotonic wall clock unless a test gives one)."""

    finished = False

    def __init__(self, url: str, clock: Callable[[], float] = time.monotonic) -> None:
        self.link = Link(url, GCS_SYSTEM_ID, GCS_COMPONENT_ID, name="monitor")
        self.url = url
        self.clock = clock
        self._next_heartbeat = -math.inf

    def poll(self, timeout_s: float) -> list[tuple[Any, float]]:
        now = self.clock()
        if now >= self._next_heartbeat:
            # A ground station's heartbeat: a vehicle on ``udpin`` only answers peers it has heard.
            with contextlib.suppress(OSError):
                self.link.send(MAVLINK.MAVLink_heartbeat_message(MAVLINK.MAV_TYPE_GCS, MAVLINK.MAV_AUTOPILOT_INVALID,
                                                                 0, 0, 0, 3))
            self._next_heartbeat = now + 1.0
        self.link.wait(timeout_s)
        t = self.clock()
        return [(m, t) for m in self.link.recv_all()]

    def problems(self) -> list[str]:
        """What is wrong with the link itself now (a serial device unplugged)."""
        if self.link.device_lost:
            return [f"serial device {self.url} lost: opening it again every {REOPEN_S:g} s"]
        return []

    def close(self) -> None:
        self.link.close()


def _tlog_messages(path: str, summaries: list) -> Iterator[tuple[Any, float]]:
    """(message, recorded Unix time) from a tlog, in file order (``tools.logs.reader.iter_records``:
    streaming, CRC-checked, damage reported into ``summaries``; unknown ids yielded raw)."""
    for t, m in iter_records(path, summary_out=summaries, unknown=True):
        yield m, t


class TlogSource:
    """A tlog played at its recorded pace (times ``speed``); the clock is the recorded time."""

    def __init__(self, path: str, speed: float = 1.0) -> None:
        if not os.path.isfile(path):
            raise OSError(f"{path}: no such tlog")
        if os.path.getsize(path) == 0:
            raise ValueError(f"{path}: the tlog is empty")
        self.speed = max(float(speed), 1e-6)
        self._summaries: list = []
        self._it = iter(_tlog_messages(path, self._summaries))
        self._next: tuple[Any, float] | None = next(self._it, None)
        self.finished = self._next is None
        self._t0_rec = self._next[1] if self._next is not None else 0.0
        self._t0_wall = time.monotonic()
        self._t_rec = self._t0_rec

    def clock(self) -> float:
        """Recorded time now: it runs at ``speed`` x the wall clock and stops at the end of the log."""
        if self.finished:
            return self._t_rec
        return self._t0_rec + (time.monotonic() - self._t0_wall) * self.speed

    def elapsed_s(self) -> float:
        """Recorded time since the first record."""
        return self._t_rec - self._t0_rec

    def poll(self, timeout_s: float) -> list[tuple[Any, float]]:
        out: list[tuple[Any, float]] = []
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while self._next is not None:
            msg, t_rec = self._next
            now_rec = self.clock()
            if t_rec > now_rec:
                if out:
                    return out
                wait = (t_rec - now_rec) / self.speed
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return out
                time.sleep(min(wait, left))
                continue
            out.append((msg, max(t_rec, self._t_rec)))  # recorded time never runs backwards here
            self._t_rec = max(t_rec, self._t_rec)
            self._next = next(self._it, None)
            if len(out) >= 1000:
                return out
        self.finished = True
        return out

    def problems(self) -> list[str]:
        """What the tlog reader found wrong with the file (complete once the file has ended)."""
        out: list[str] = []
        for summary in self._summaries:
            out.extend(getattr(summary, "problems", list)())
        return out

    def close(self) -> None:
        close = getattr(self._it, "close", None)
        if close is not None:
            close()


class MonitorSession:
    """One watch of ``url`` (a link, or a tlog played at ``speed``): the source, the state it feeds, and
    the screen of it. ``pump_period()`` feeds what arrives for one refresh period (``1 / refresh_hz``);
    ``done()`` says whether ``duration_s`` has passed, the log has ended or ``stop()`` says so; ``screen()``
    renders it. ``clock``: the wall clock the refresh, ``duration_s`` and a live link's receive times are
    read from (a test gives a fast one); a tlog keeps its recorded time. ``pitchloop monitor`` draws the
    screens (``tools/cli/monitor.py``)."""

    def __init__(self, url: str, sysid: int | None = None, refresh_hz: float = 4.0, duration_s: float | None = None,
                 speed: float = 1.0, stop: Callable[[], bool] | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.url = url
        self.source: LiveSource | TlogSource = TlogSource(url, speed) if is_log_path(url) else LiveSource(url, clock)
        self.state = MonitorState(sysid, link=url, started_s=self.source.clock())
        self.period = 1.0 / max(refresh_hz, 0.1)
        self.duration_s, self.stop, self.clock = duration_s, stop, clock
        self.start = clock()
        self.title = f"{url}  (Ctrl-C to quit)"

    def done(self) -> bool:
        return (self.source.finished or (self.stop is not None and self.stop())
                or (self.duration_s is not None and self.clock() - self.start >= self.duration_s))

    def pump(self, until_wall: float) -> None:
        """Feed the state what arrives until ``until_wall`` (or the session is done)."""
        clock, duration_s = self.clock, self.duration_s
        while not self.done():
            left = until_wall - clock()
            if duration_s is not None:
                left = min(left, self.start + duration_s - clock())
            for msg, t in self.source.poll(max(0.0, min(left, self.period))):
                self.state.feed(msg, t)
            if clock() >= until_wall:
                return

    def pump_period(self) -> None:
        self.pump(self.clock() + self.period)

    def screen(self, final: bool = False) -> RenderableType:
        source = self.source
        if isinstance(source, TlogSource):
            if source.finished:
                self.state.notes = [f"end of tlog at {source.elapsed_s():.1f} s", *source.problems()]
        else:
            self.state.notes = source.problems()
        return render(self.state, source.clock(), self.url if final else self.title)

    def close(self) -> None:
        self.source.close()
