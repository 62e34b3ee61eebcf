"""Recorded flights flown again: ``refly`` re-runs the controller on a tlog (``ReflyOptions`` in,
``ReflyResult`` out, per mode segment); ``pitchloop replay refly`` parses and prints in
``tools/cli/replay.py``.
Details: docs/user_guide.md, section "Module notes: tools/replay.py".
"""

from __future__ import annotations

import math
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.core import atmosphere, units
from autopilot.core.air_data import impact_pressure_pa
from autopilot.core.timing import FRAME_RATE_HZ
from autopilot.loop.command_profiles import make_profile
from autopilot.loop.pitch_loop import CONTROLLERS, PitchLoop
from autopilot.loop.scheduler import PAPER_SCHEDULE, load_schedule
from autopilot.params import ParamTable, schedule_specs
from autopilot.vehicle.flight_computer import PEER_SILENCE_S
from autopilot.wire.frames import SERVO_LIMIT_RAD, SensorFrame, to_float32
from autopilot.wire.link import MAVLINK
from autopilot.wire.sim_link import (
    CONTROL_DTHETA_C,
    CONTROL_DU,
    CONTROL_THETA_C,
    CONTROL_U,
    FIELD_RANGES,
    SIM_SYSTEM_ID,
    Rejected,
    SensorFrameDecoder,
    SimulationEnded,
)
from tools.logs.reader import TlogReader, TlogSummary, choose_system, require_records, scan
from tools.logs.signals import (
    FlightMode,
    Segment,
    ServoFlags,
    SignalDecoder,
    Source,
    SourceChoice,
    VehicleType,
    choose_sources,
    is_pitchloop_log,
    log_params,
    not_judged_lines,
    vehicle_type,
)

PITCHLOOP_TYPES = ("SCALED_PRESSURE", "ATTITUDE", "HIL_ACTUATOR_CONTROLS", "HEARTBEAT")
"""What a pitchloop refly reads (HEARTBEAT: the names of the modes between engagements).
VFR_HUD (airspeed, alt, climb) is display data the pitch loop never reads (its air data comes
from SCALED_PRESSURE), so it is not used and the decoder's frames carry NaN there;
tests/tools/logs/test_refly.py checks that the loop's commands ignore those fields."""
PROBE_RECORDS = 20_000
"""Records read first to decide what the log is (pitchloop or foreign, which systems)."""
PENDING_MAX = 64
"""Frames waiting for their answer before the oldest counts as unanswered (1 s at 64 Hz)."""
TICK_US = 1_000_000 // FRAME_RATE_HZ
GAP_RESTART_S = 1.0
"""A sensor gap longer than this restarts the 64 Hz grid instead of holding stale values."""
LAG_MAX_TICKS = 5 * FRAME_RATE_HZ
"""Ticks held back waiting for a slow source before its last value is used anyway."""
PROGRESS_EVERY = 2048
_PACK4 = struct.Struct("<4f").pack
MAVLINK_HIL = MAVLINK.MAVLink_hil_actuator_controls_message
FROM_THE_START = FlightMode("(whole log)", True, True)


# --- options and results ----------------------------------------------------------------------
@dataclass
class ReflyOptions:
    """What to re-fly and how (the command line's options)."""

    controller: str = "hybrid"
    params: dict[str, float] = field(default_factory=dict)
    profile: str = "paper"
    rate_sensors: bool = True
    schedule: str = PAPER_SCHEDULE.name
    """The gain schedule the flight computer is re-flown with (a file or a shipped name)."""
    start_s: float | None = None
    end_s: float | None = None
    sysid: int | None = None
    sim_sysid: int = SIM_SYSTEM_ID
    foreign: bool = False
    servo: ServoFlags = field(default_factory=ServoFlags)
    """The recorded command's SERVO_OUTPUT_RAW channel and PWM map, as the flags give them."""
    engage_at_s: float | None = None
    target: str = "auto"
    """theta_c source: "auto", "profile" or "recorded"."""
    air_data: str = "auto"
    keep_traces: bool = False

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"--end ({self.end_s:g} s) must be after --start ({self.start_s:g} s)")


    def in_window(self, t_s: float) -> bool:
        return (self.start_s is None or t_s >= self.start_s - 1e-9) and (self.end_s is None or t_s <= self.end_s + 1e-9)

    def make_loop(self) -> PitchLoop:
        specs = schedule_specs(self.schedule)
        # The flight has happened: re-fly what it flew, validated or not.
        return PitchLoop(ParamTable(self.params, specs, check_region=False), self.controller,
                         make_profile(self.profile), self.rate_sensors, schedule=load_schedule(self.schedule))


class DiffStats:
    """Running RMS, max and Pearson correlation of (recorded, re-flown) pairs (Welford co-moments)."""

    def __init__(self) -> None:
        self.n = 0
        self.sum_d2 = 0.0
        self.max_abs = 0.0
        self._mx = self._my = self._cxx = self._cyy = self._cxy = 0.0

    def add(self, recorded: float, reflown: float) -> None:
        d = reflown - recorded
        self.n += 1
        self.sum_d2 += d * d
        if abs(d) > self.max_abs:
            self.max_abs = abs(d)
        dx = recorded - self._mx
        self._mx += dx / self.n
        dy = reflown - self._my
        self._my += dy / self.n
        self._cxx += dx * (recorded - self._mx)
        self._cyy += dy * (reflown - self._my)
        self._cxy += dx * (reflown - self._my)

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_d2 / self.n) if self.n else None

    @property
    def correlation(self) -> float | None:
        """Pearson r; None with fewer than 2 pairs or a constant series."""
        if self.n < 2 or self._cxx <= 0.0 or self._cyy <= 0.0:
            return None
        return self._cxy / math.sqrt(self._cxx * self._cyy)

    def summary(self) -> dict:
        return {"compared": self.n, "diff_rms_deg": _deg(self.rms),
                "diff_max_deg": _deg(self.max_abs) if self.n else None, "correlation": self.correlation}


@dataclass
class ReflyTraces:
    """Per-frame series for the plot (kept only when asked: refly itself streams)."""

    time_s: list[float] = field(default_factory=list)
    recorded_u_rad: list[float] = field(default_factory=list)
    reflown_u_rad: list[float] = field(default_factory=list)
    theta_rad: list[float] = field(default_factory=list)
    theta_c_rad: list[float] = field(default_factory=list)
    engaged: list[bool] = field(default_factory=list)

    def add(self, t_s: float, recorded: float, reflown: float, theta: float, theta_c: float, engaged: bool) -> None:
        self.time_s.append(t_s)
        self.recorded_u_rad.append(recorded)
        self.reflown_u_rad.append(reflown)
        self.theta_rad.append(theta)
        self.theta_c_rad.append(theta_c)
        self.engaged.append(engaged)


@dataclass
class ReflySegment:
    """One mode segment of the re-flown frames and how the commands compare in it."""

    segment: Segment
    frames: int = 0
    mismatches: int = 0
    stats: DiffStats = field(default_factory=DiffStats)

    def to_dict(self) -> dict:
        return {**self.segment.to_dict(), "frames": self.frames, "mismatches": self.mismatches,
                **self.stats.summary()}


class _SegmentLog:
    """Frames in time order with their mode: the segments, opened and closed as the mode changes."""

    def __init__(self) -> None:
        self.done: list[ReflySegment] = []
        self.current: ReflySegment | None = None
        self.whole = DiffStats()
        self._last_s = 0.0

    def at(self, t_s: float, mode: FlightMode) -> ReflySegment:
        """The segment a frame at ``t_s`` in ``mode`` belongs to (a new one when the mode changed)."""
        cur = self.current
        seg = None if cur is None else cur.segment
        if seg is None or (seg.mode, seg.engaged, seg.not_judged) != (mode.name, mode.engaged, mode.not_judged):
            self.close(t_s)
            first = sum(s.frames for s in self.done)
            cur = self.current = ReflySegment(Segment(len(self.done), mode.name, mode.engaged, t_s, t_s, first, first,
                                                      mode.not_judged))
        cur.frames += 1
        self._last_s = t_s
        return cur

    def close(self, end_s: float | None = None) -> None:
        cur = self.current
        if cur is not None:
            seg = cur.segment
            end = self._last_s if end_s is None else end_s
            cur.segment = Segment(seg.index, seg.mode, seg.engaged, seg.start_s, end, seg.first,
                                  seg.first + cur.frames, seg.not_judged)
            self.done.append(cur)
            self.current = None


@dataclass
class ReflyResult:
    """What a refly found. Differences are re-flown minus recorded stabiliser command."""

    path: str
    kind: str
    """"pitchloop" (exact comparison) or "foreign" (resampled, side by side)."""
    vehicle_sysid: int
    vehicle_reason: str
    used: list[str]
    notes: list[str]
    frames: int = 0
    """Frames (pitchloop) or 64 Hz ticks (foreign) stepped through the controller."""
    engaged_frames: int = 0
    compared: int = 0
    mismatches: int = 0
    """pitchloop: frames whose re-flown controls[1..4] differ in any bit from the recorded ones."""
    first_mismatch: dict | None = None
    unanswered: int = 0
    unmatched_answers: int = 0
    rejected_frames: int = 0
    diff_rms_deg: float | None = None
    diff_max_deg: float | None = None
    correlation: float | None = None
    records: int = 0
    wall_s: float = 0.0
    summary: TlogSummary | None = None
    traces: ReflyTraces | None = None
    segments: list[ReflySegment] = field(default_factory=list)
    vehicle_type: VehicleType = field(default_factory=VehicleType)
    not_judged: list[str] = field(default_factory=list)
    """What was not re-flown or compared and why, one line each (the vehicle's, then the segments')."""

    @property
    def records_per_s(self) -> float:
        return self.records / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def exact(self) -> bool | None:
        """pitchloop tlogs: every compared frame matched bit for bit (None for foreign logs)."""
        if self.kind != "pitchloop":
            return None
        return self.compared > 0 and self.mismatches == 0

    @property
    def engaged_segments(self) -> list[ReflySegment]:
        return [s for s in self.segments if s.segment.engaged]

    def check(self, max_rms_diff_deg: float | None = None) -> list[str]:
        """The bounds the re-flight misses, one line each (empty: it passes)."""
        failures = []
        if self.kind == "pitchloop" and not self.exact:
            failures.append(f"{self.mismatches} of {self.compared} frames differ from the recorded ones")
        if self.kind == "foreign" and not self.compared and not (self.not_judged and not self.engaged_segments):
            failures.append("no recorded command compared")  # unless nothing engaged and something set aside
        for s in self.engaged_segments:
            rms = _deg(s.stats.rms)
            if max_rms_diff_deg is not None and rms is not None and rms > max_rms_diff_deg:
                failures.append(f"segment {s.segment.index} ({s.segment.mode}): RMS difference {rms:.4g} deg "
                                f"> {max_rms_diff_deg:g}")
        return failures

    def _finish(self, log: _SegmentLog, traces: ReflyTraces | None) -> None:
        log.close()
        self.segments = log.done
        self.not_judged += not_judged_lines(s.segment for s in self.segments)
        whole = log.whole
        self.compared = whole.n
        self.diff_rms_deg = _deg(whole.rms)
        self.diff_max_deg = _deg(whole.max_abs) if whole.n else None
        self.correlation = whole.correlation
        self.traces = traces

    def to_dict(self) -> dict:
        return {
            "path": self.path, "kind": self.kind, "vehicle_sysid": self.vehicle_sysid,
            "vehicle": self.vehicle_reason, "vehicle_type": self.vehicle_type.describe(),
            "fixed_wing": self.vehicle_type.fixed_wing, "not_judged": self.not_judged,
            "used": self.used, "notes": self.notes,
            "frames": self.frames, "engaged_frames": self.engaged_frames, "compared": self.compared,
            "mismatches": self.mismatches, "exact": self.exact, "first_mismatch": self.first_mismatch,
            "unanswered": self.unanswered, "unmatched_answers": self.unmatched_answers,
            "rejected_frames": self.rejected_frames, "diff_rms_deg": self.diff_rms_deg,
            "diff_max_deg": self.diff_max_deg, "correlation": self.correlation, "records": self.records,
            "wall_s": self.wall_s, "records_per_s": self.records_per_s,
            "segments": [s.to_dict() for s in self.segments],
            "engaged_segments": len(self.engaged_segments),
            "log": self.summary.to_dict() if self.summary is not None else None,
        }


def _deg(x: float | None) -> float | None:
    return None if x is None else math.degrees(x)


# --- pitchloop tlogs: exact ------------------------------------------------------------------
class _PitchloopRefly:
    """Sensor frames through the autopilot's own decoder and loop, each compared with its answer."""

    def __init__(self, opts: ReflyOptions, result: ReflyResult, vehicle: int) -> None:
        self.opts, self.result, self.vehicle = opts, result, vehicle
        self.loop = opts.make_loop()
        self.decoder = SensorFrameDecoder(opts.sim_sysid, rate_required=self.loop.rate_sensors)
        self.modes = SignalDecoder({"mode": Source("HEARTBEAT", vehicle, ""),
                                    "engagement": Source("HIL_ACTUATOR_CONTROLS", vehicle, "")})
        self.mode = FlightMode("STANDBY", False, False)
        self.recorded_target = opts.target == "recorded"
        self.traces = ReflyTraces() if opts.keep_traces else None
        self.log = _SegmentLog()
        self.pending: deque = deque()
        self.held: deque = deque(maxlen=PENDING_MAX)
        """Refused frames: the autopilot answered them with a held command without stepping its loop."""
        self.last_us = -1
        self.windowed = opts.start_s is not None or opts.end_s is not None
        self.offset_s = 0.0
        """Added to a frame's flight time: 0 in the first flight, then where each new simulator's
        flight starts on the log's timeline (the flights follow each other, as ``report`` has them)."""
        self.last_sim_s: float | None = None
        """Log time of the simulator's latest message (the autopilot's silence clock)."""
        self.last_flight_s: float | None = None
        """The latest sensor frame's flight time on that timeline."""
        self.new_flights = 0

    def run(self, reader: TlogReader, on_progress: Callable[[int], None] | None) -> None:
        answer_cls = MAVLINK_HIL
        sim = self.opts.sim_sysid
        for log_s, msg in reader:
            if msg.__class__ is answer_cls:
                self._answer(msg)
                continue
            if msg.get_srcSystem() == sim:
                self._sim_alive(log_s)
            if msg.get_type() == "HEARTBEAT":
                self._mode_from(msg)
                if msg.get_srcSystem() == sim and self.decoder.feed(msg).__class__ is SimulationEnded:
                    self.decoder.expect_new_peer()  # as the autopilot does: the next frame may be a new flight
            elif self._sensor(msg, log_s):
                break
            elif on_progress is not None and not self.result.frames % 256:
                on_progress(reader.bytes_consumed)
        for frame in self.pending:  # answers cut off (a truncated log, or the end of the window)
            self._unanswered(frame)
        self.pending.clear()
        self._finish()

    def _mode_from(self, msg) -> None:
        for _, _, mode in self.modes.decode(msg):
            self.mode = mode

    def _sim_alive(self, log_s: float) -> None:
        """A message of the simulator at log time ``log_s``: after a silence longer than the
        autopilot's ``PEER_SILENCE_S`` it, too, took the next frame as a possible new simulator."""
        last, self.last_sim_s = self.last_sim_s, log_s
        if last is not None and log_s - last > PEER_SILENCE_S:
            self.decoder.expect_new_peer()

    def _new_flight(self, frame: SensorFrame) -> None:
        """A new simulator, its clock from 0 (``SensorFrameDecoder.restarted``): as the autopilot
        (``FlightComputer._new_flight``), the loop starts over in STANDBY; the old flight's frames
        still waiting for an answer get none, and the new flight's times run on one frame after the
        last of the flight before."""
        self.decoder.restarted = False
        for old in self.pending:
            self._unanswered(old)
        self.pending.clear()
        self.held.clear()
        self.last_us = -1
        self.loop.reset()
        self.mode = FlightMode("STANDBY", False, False)
        self.new_flights += 1
        if self.last_flight_s is not None:
            self.offset_s = self.last_flight_s + 1.0 / FRAME_RATE_HZ - frame.time_s

    def _sensor(self, msg, log_s: float) -> bool:
        """A sensor message; True when the window has ended."""
        frame = self.decoder.feed(msg)
        if frame.__class__ is not SensorFrame:  # nothing, a resend, or a refused frame: not stepped
            if frame.__class__ is Rejected:
                self.held.append(frame.time_boot_ms * 1000)
            return False
        if self.decoder.restarted:
            self._new_flight(frame)
        t_s = frame.time_s + self.offset_s
        self.last_flight_s = t_s
        if self.windowed:
            end_s = self.opts.end_s
            if end_s is not None and t_s > end_s + 1e-9:
                return True
            if not self.opts.in_window(t_s):
                return False
        self.pending.append(frame)
        if len(self.pending) > PENDING_MAX:
            self._unanswered(self.pending.popleft())
        return False

    def _unanswered(self, frame: SensorFrame) -> None:
        """A frame the autopilot stepped whose answer is not in the log: stepped, not compared."""
        self.loop.step(frame, self.mode.engaged)
        self.log.at(frame.time_s + self.offset_s, self.mode)
        self.result.frames += 1
        self.result.unanswered += 1

    def _answer(self, msg) -> None:
        t_us = msg.time_usec
        if t_us <= self.last_us or t_us in self.held:  # the answer to a resend, or to a refused frame
            return
        if msg._header.srcSystem != self.vehicle or not self.pending:
            self.result.unmatched_answers += msg._header.srcSystem == self.vehicle
            return
        pending = self.pending
        index = next((i for i, f in enumerate(pending) if f.time_boot_ms * 1000 == t_us), -1)
        if index < 0:
            self.result.unmatched_answers += 1
            return
        self.last_us = t_us
        for _ in range(index):  # frames the autopilot stepped but whose answers are not in the log
            self._unanswered(pending.popleft())
        self._mode_from(msg)
        self._compare(pending.popleft(), msg)

    def _compare(self, frame: SensorFrame, msg) -> None:
        c = msg.controls
        recorded = (c[CONTROL_U], c[CONTROL_DU], c[CONTROL_THETA_C], c[CONTROL_DTHETA_C])
        engaged = self.mode.engaged
        command = self.loop.step(frame, engaged, recorded[2:] if self.recorded_target and engaged else None)
        r = self.result
        r.frames += 1
        r.engaged_frames += engaged
        s = self.loop.status
        c_u, c_rate = command.to_controls()
        theta_c, dtheta_c = s.theta_c_rad, s.dtheta_c_rad_s
        t_s = frame.time_s + self.offset_s
        segment = self.log.at(t_s, self.mode)
        if _PACK4(c_u, c_rate, theta_c, dtheta_c) != _PACK4(*recorded):
            r.mismatches += 1
            segment.mismatches += 1
            if r.first_mismatch is None:
                r.first_mismatch = {"time_boot_ms": frame.time_boot_ms, "recorded": list(recorded),
                                    "reflown": [c_u, c_rate, to_float32(theta_c), to_float32(dtheta_c)]}
        x, y = recorded[0] * SERVO_LIMIT_RAD, c_u * SERVO_LIMIT_RAD
        segment.stats.add(x, y)
        self.log.whole.add(x, y)
        if self.traces is not None:
            self.traces.add(t_s, x, y, float(frame.pitch_rad), float(theta_c), engaged)

    def _finish(self) -> None:
        r = self.result
        r.rejected_frames = self.decoder.stats.rejected
        r._finish(self.log, self.traces)
        if self.decoder.stats.rejected:
            reasons = ", ".join(f"{k} x{v}" for k, v in sorted(self.decoder.reject_reasons.items()))
            r.notes.append(f"{self.decoder.stats.rejected} sensor frames rejected by the decoder ({reasons}), "
                           "as the autopilot would")
        if self.new_flights:
            r.notes.append(f"{self.new_flights} new simulator(s) (its clock from 0, after the simulation ended or "
                           f"a silence over {PEER_SILENCE_S:g} s): the loop started over, as the autopilot's; "
                           "flight times run on from the flight before")
        if r.unanswered:
            r.notes.append(f"{r.unanswered} frames had no recorded answer: stepped with the previous "
                           "engagement, not compared")
        if r.unmatched_answers:
            r.notes.append(f"{r.unmatched_answers} recorded answers matched no sensor frame in the log or window")


# --- foreign tlogs: resampled ----------------------------------------------------------------
class _HeldSamples:
    """One source's samples (t_us, value), for zero-order hold at tick times, streaming."""

    __slots__ = ("samples", "ended", "seen")

    def __init__(self) -> None:
        self.samples: deque = deque()
        self.ended = False
        self.seen = 0

    def add(self, t_us: int, value) -> None:
        s = self.samples
        if s and t_us < s[-1][0]:
            s.clear()  # the clock went back (a reboot): only the new sample counts
        s.append((t_us, value))
        self.seen += 1

    def passed(self, t_us: int) -> bool:
        """No sample at or before ``t_us`` can still arrive."""
        return self.ended or (bool(self.samples) and self.samples[-1][0] > t_us)

    def at(self, t_us: int):
        """The latest value with time <= ``t_us`` (None before the first); drops what is no longer needed."""
        s = self.samples
        while len(s) >= 2 and s[1][0] <= t_us:
            s.popleft()
        return s[0][1] if s and s[0][0] <= t_us else None


VFR_ALT_M = (-1000.0, 20000.0)
"""The altitudes a VFR_HUD sample's air data is taken at (the ISA's troposphere and lower stratosphere)."""


def _isa_pressures(airspeed_m_s: float, alt_m: float) -> tuple[float, float, float]:
    """(press_abs hPa, press_diff hPa, temperature cdegC) at ``alt_m`` in the ISA, airspeed taken as TAS."""
    static_pa = atmosphere.static_pressure_pa(alt_m)
    temp_k = atmosphere.temperature_k(alt_m)
    mach = max(airspeed_m_s, 0.0) / atmosphere.speed_of_sound_m_s(temp_k)
    return static_pa / 100.0, impact_pressure_pa(static_pa, mach) / 100.0, units.k_to_cdegc(temp_k)


def _frame_ok(values: dict[str, float]) -> str | None:
    """The first reason the frame is not valid (as the autopilot's decoder checks), else None."""
    for name, value in values.items():
        lo, hi = FIELD_RANGES[name]
        if not math.isfinite(value):
            return f"{name} not finite"
        if not lo <= value <= hi:
            return f"{name} out of range"
    return None


class _ForeignRefly:
    """A foreign log's signals, resampled to the 64 Hz frame grid and flown through the loop."""

    def __init__(self, path: Path, opts: ReflyOptions, result: ReflyResult, vehicle: int,
                 summary: TlogSummary) -> None:
        self.opts, self.result = opts, result
        params = (log_params(path, vehicle, vehicle_type(summary, vehicle).autopilot)
                  if summary.count("PARAM_VALUE", vehicle) else {})
        self.channel = opts.servo.channel_for(params)
        explicit_servo = opts.servo.explicit or not summary.count("HIL_ACTUATOR_CONTROLS", vehicle)
        choice = SourceChoice(truth=False, servo=self.channel if explicit_servo else None,
                              target="none" if opts.target == "profile" else opts.target,
                              air_data=opts.air_data, actuator_frames=False)
        self.sources = choose_sources(summary, vehicle, opts.sim_sysid, choice)
        if "attitude" not in self.sources:
            raise ValueError(f"{path}: no ATTITUDE messages: nothing to fly the controller on")
        if "pressure" not in self.sources and "hud" not in self.sources:
            raise ValueError(f"{path}: neither SCALED_PRESSURE nor VFR_HUD: no air data for the gain schedule")
        self.use_press = "pressure" in self.sources
        self.by_mode = opts.engage_at_s is None and "mode" in self.sources
        self._describe(vehicle)
        wanted = {"attitude", "pressure" if self.use_press else "hud", "command", "target",
                  *(["mode"] if self.by_mode else [])}
        self.decoder = SignalDecoder({k: v for k, v in self.sources.items() if k in wanted}, self.channel)
        self.held = {name: _HeldSamples() for name in ("attitude", "air", "command", "target", "mode")}
        self.required = [self.held["attitude"], self.held["air"]]
        self.required += [self.held[k] for k in ("command", "target", "mode") if k in self.decoder.sources]
        self.loop = opts.make_loop()
        self.traces = ReflyTraces() if opts.keep_traces else None
        self.log = _SegmentLog()
        self.ticks: deque = deque()
        self.t0_us: int | None = None
        self.origin_us: int | None = None
        self.k = 0
        self.last_att_us: int | None = None
        self.counters = {"no_air": 0, "gaps": 0, "bad_command": 0, "vfr_clamped": 0}
        self.reject_reasons: dict[str, int] = {}

    def _describe(self, vehicle: int) -> None:
        used, src, opts = self.result.used, self.sources, self.opts
        used.append("attitude: " + src["attitude"].how)
        if self.use_press:
            used.append("air data: " + src["pressure"].how)
        else:
            used.append("air data: VFR_HUD airspeed (taken as true airspeed) and alt, with the ISA "
                        "for static pressure, temperature and impact pressure")
        used.append("recorded command: " + (src["command"].how if "command" in src else
                                            "none in the log (only pitchloop's commands are reported)"))
        used.append("pitch command: " + (src["target"].how if "target" in src else
                                         f"the {opts.profile} profile from engagement"))
        if opts.engage_at_s is not None:
            used.append(f"engaged from t = {opts.engage_at_s:g} s (--engage-at)")
        elif self.by_mode:
            used.append(f"engaged while system {vehicle}'s HEARTBEAT says its pitch loop flies (pitchloop's "
                        "ENGAGED; another autopilot armed in a mode that holds the attitude); segments by mode")
        else:
            used.append("engaged from the start (no --engage-at, and no HEARTBEAT of the vehicle says when)")
        sensor = src["attitude"].sysid
        used.append(f"resampled to {FRAME_RATE_HZ} Hz: zero-order hold of the latest sample at each "
                    f"1/{FRAME_RATE_HZ} s tick of system {sensor}'s ATTITUDE time_boot_ms clock; "
                    "times are s from its first ATTITUDE")

    @property
    def types(self) -> tuple[str, ...]:
        return self.decoder.types

    def run(self, reader: TlogReader, on_progress: Callable[[int], None] | None) -> None:
        for count, (_, msg) in enumerate(reader, 1):
            if on_progress is not None and count % PROGRESS_EVERY == 0:
                on_progress(reader.bytes_consumed)
            stop = False
            for t_us, name, value in self.decoder.decode(msg):
                stop = self._sample(t_us, name, value) or stop
            self._run_ticks(final=False)
            if stop:
                break
        if self.last_att_us is not None:
            self._add_ticks(self.last_att_us + TICK_US - 1, inclusive=True)
        for h in self.held.values():
            h.ended = True
        self._run_ticks(final=True)
        self._finish()

    def _sample(self, t_us: int, name: str, value) -> bool:
        """One decoded sample; True when the window has ended."""
        if name == "attitude":
            return self._attitude(t_us, value)
        if name == "pressure":
            self.held["air"].add(t_us, (*value, math.nan, math.nan, math.nan))
        elif name == "hud":
            airspeed, alt, climb = value
            if math.isfinite(airspeed) and math.isfinite(alt):
                kept = min(max(alt, VFR_ALT_M[0]), VFR_ALT_M[1])
                if kept != alt or airspeed < 0.0:
                    self.counters["vfr_clamped"] += 1
                self.held["air"].add(t_us, (*_isa_pressures(airspeed, kept), airspeed, alt, climb))
        elif name == "command":
            if value is not None and not math.isfinite(value):
                self.counters["bad_command"] += 1
                value = None  # no recorded command there: its ticks are not compared
            self.held["command"].add(t_us, value)
        elif name == "mode":
            self.held["mode"].add(t_us, value)
        elif name == "target" and all(math.isfinite(v) for v in value):
            self.held["target"].add(t_us, value)
        return False

    def _attitude(self, t_us: int, value: tuple[float, float]) -> bool:
        last = self.last_att_us
        if self.t0_us is None:
            self.t0_us = self.origin_us = t_us
            self.k = 0
        elif t_us < last or t_us - last > GAP_RESTART_S * 1e6:
            self._add_ticks(last + TICK_US - 1, inclusive=True)  # the last sample holds to its tick
            self._run_ticks(final=True)
            self.counters["gaps"] += 1
            if t_us < last:
                self.origin_us = t_us - (last - self.origin_us) - TICK_US
            self.t0_us, self.k = t_us, 0
        else:
            self._add_ticks(t_us, inclusive=False)
        self.last_att_us = t_us
        self.held["attitude"].add(t_us, value)
        end_s = self.opts.end_s
        return end_s is not None and (t_us - self.origin_us) / 1e6 > end_s + 1.0

    def _add_ticks(self, upto_us: int, inclusive: bool) -> None:
        """Ticks of the grid up to the attitude sample at ``upto_us`` (exclusive unless at the end)."""
        while True:
            t = self.t0_us + self.k * TICK_US
            if t > upto_us or (t == upto_us and not inclusive):
                return
            self.ticks.append(t)
            self.k += 1

    def _run_ticks(self, final: bool) -> None:
        ticks = self.ticks
        while ticks:
            t = ticks[0]
            if not final and len(ticks) <= LAG_MAX_TICKS and not all(h.passed(t) for h in self.required):
                return
            ticks.popleft()
            self._step_tick(t)

    def _frame(self, t_us: int) -> SensorFrame | None:
        """The sensor frame at a tick (None: no attitude yet, no air data yet, or invalid)."""
        a, p = self.held["attitude"].at(t_us), self.held["air"].at(t_us)
        if a is None:
            return None
        if p is None:
            self.counters["no_air"] += 1
            return None
        rel_ms = (t_us - self.origin_us) // 1000
        if not self.opts.in_window(rel_ms / 1000.0):
            return None
        pitch, pitchspeed = a
        press_abs, press_diff, temp_c, airspeed, alt, climb = p
        why = _frame_ok({"pitch_rad": pitch, "pitchspeed_rad_s": pitchspeed, "press_abs_hpa": press_abs,
                         "press_diff_hpa": press_diff, "temperature_cdegc": temp_c})
        if why is not None:
            self.result.rejected_frames += 1
            self.reject_reasons[why] = self.reject_reasons.get(why, 0) + 1
            return None
        return SensorFrame(rel_ms, pitch, pitchspeed, press_abs, press_diff, temp_c, airspeed, alt, climb)

    def _mode_at(self, t_us: int, t_s: float) -> FlightMode:
        opts = self.opts
        if opts.engage_at_s is not None:
            return FlightMode("--engage-at", True, True) if t_s >= opts.engage_at_s - 1e-9 else \
                FlightMode("before --engage-at", False, False)
        if self.by_mode:
            return self.held["mode"].at(t_us) or FlightMode("(no HEARTBEAT yet)", False, False)
        return FROM_THE_START

    def _step_tick(self, t_us: int) -> None:
        frame = self._frame(t_us)
        if frame is None:
            return
        t_s = frame.time_boot_ms / 1000.0
        mode = self._mode_at(t_us, t_s)
        engaged = mode.engaged
        target = self.held["target"].at(t_us) if engaged else None
        u = float(self.loop.step(frame, engaged, target).u_rad)
        r = self.result
        r.frames += 1
        r.engaged_frames += engaged
        segment = self.log.at(t_s, mode)
        recorded = self.held["command"].at(t_us)
        if recorded is not None and engaged:
            segment.stats.add(recorded, u)
            self.log.whole.add(recorded, u)
        if self.traces is not None:
            self.traces.add(t_s, math.nan if recorded is None else recorded, u, frame.pitch_rad,
                            float(self.loop.status.theta_c_rad), engaged)

    def _finish(self) -> None:
        r, held, c = self.result, self.held, self.counters
        r._finish(self.log, self.traces)
        span_s = None if self.last_att_us is None else (self.last_att_us - self.origin_us) / 1e6
        if self.opts.engage_at_s is not None and span_s is not None and self.opts.engage_at_s > span_s:
            raise ValueError(f"--engage-at {self.opts.engage_at_s:g} s is after the log's last ATTITUDE, at "
                             f"{span_s:.2f} s from the first")
        if held["attitude"].seen and span_s:
            r.notes.append(f"ATTITUDE at {(held['attitude'].seen - 1) / span_s:.1f} Hz over {span_s:.1f} s, "
                           f"{held['air'].seen} air-data samples, {held['command'].seen} recorded commands")
        if c["gaps"]:
            r.notes.append(f"{c['gaps']} gaps over {GAP_RESTART_S:g} s or clock jumps: the 64 Hz grid "
                           "restarted there")
        if c["bad_command"]:
            r.notes.append(f"{c['bad_command']} recorded commands not finite (NaN or inf): the ticks that hold "
                           "them are not compared")
        if c["vfr_clamped"]:
            lo, hi = VFR_ALT_M
            r.notes.append(f"{c['vfr_clamped']} VFR_HUD samples outside the ISA's {lo:g} to {hi:g} m or with a "
                           "negative airspeed: their air data is that of the nearest altitude, or of no airspeed")
        if c["no_air"]:
            r.notes.append(f"{c['no_air']} ticks before the first air-data sample were skipped")
        if r.rejected_frames:
            reasons = ", ".join(f"{k} x{v}" for k, v in sorted(self.reject_reasons.items()))
            r.notes.append(f"{r.rejected_frames} ticks rejected as invalid sensor data ({reasons})")
        if r.frames and not r.engaged_frames:
            r.notes.append("the vehicle's HEARTBEAT never says a pitch loop flies (disarmed, or a pilot's mode): "
                           "nothing was compared; --engage-at S re-flies from S")


# --- the re-flight -----------------------------------------------------------------------------
def _describe_pitchloop(opts: ReflyOptions, result: ReflyResult, vehicle: int) -> None:
    result.used.append(f"pitchloop tlog: sensor frames SCALED_PRESSURE + ATTITUDE from the simulator "
                       f"(system {opts.sim_sysid}) through the autopilot's SensorFrameDecoder (VFR_HUD, "
                       "display data the loop does not read, is not used)")
    result.used.append(f"engagement per frame: SAFETY_ARMED in the mode of the recorded HIL_ACTUATOR_CONTROLS "
                       f"answering it (system {vehicle}, time_usec = time_boot_ms x 1000); the modes between "
                       "engagements named by its HEARTBEAT")
    result.used.append("pitch command: " + ("recorded controls[3], controls[4] while engaged"
                                            if opts.target == "recorded" else
                                            f"the {opts.profile} profile from engagement"))
    result.used.append("compared: controls[1..4] (u, du/dt, theta_c, dtheta_c) after float32 encoding, bit for bit")
    if opts.servo.explicit or opts.engage_at_s is not None:
        result.notes.append("--channel, the PWM flags and --engage-at apply to foreign tlogs only "
                            "(use --foreign to force)")


def refly(path: str | Path, opts: ReflyOptions | None = None,
          on_progress: Callable[[int], None] | None = None) -> ReflyResult:
    """Re-fly the controller on the tlog at ``path``; ``on_progress(bytes_read)`` is called now and then."""
    opts = opts or ReflyOptions()
    path = Path(path)
    t0 = time.perf_counter()
    head = scan(path, max_records=PROBE_RECORDS)
    require_records(head)
    vehicle, reason = choose_system(head, opts.sysid)
    pitchloop = not opts.foreign and is_pitchloop_log(head, vehicle, opts.sim_sysid)
    if not pitchloop and head.records >= PROBE_RECORDS:
        # A foreign log's sources, senders and arming time come from the whole file: a vehicle
        # may sit disarmed on the ground for longer than the probe.
        head = scan(path)
        vehicle, reason = choose_system(head, opts.sysid)
    result = ReflyResult(str(path), "pitchloop" if pitchloop else "foreign", vehicle, reason, [], [],
                         vehicle_type=vehicle_type(head, vehicle))
    why = result.vehicle_type.not_fixed_wing()
    if why and not pitchloop:
        result.not_judged.append(f"the whole log: {why}: the controller was not re-flown, nothing compared")
        result.summary, result.records = head, head.records
        result.wall_s = time.perf_counter() - t0
        return result
    params = ", ".join(f"{k}={v:g}" for k, v in sorted(opts.params.items())) or "defaults"
    result.used.append(f"controller {opts.controller}, parameters: {params}"
                       + ("" if opts.rate_sensors else ", no rate sensors (differentiators)"))
    if pitchloop:
        _describe_pitchloop(opts, result, vehicle)
        reader = TlogReader(path, types=PITCHLOOP_TYPES, sysids=(vehicle, opts.sim_sysid))
        result.summary = reader.summary
        _PitchloopRefly(opts, result, vehicle).run(reader, on_progress)
        if opts.start_s:
            result.notes.append("the window starts mid-flight: the controller starts fresh there, so bit-exact "
                                "agreement is only expected from the next engagement on")
    else:
        if opts.foreign:
            result.used.append("treated as a foreign tlog (--foreign)")
        job = _ForeignRefly(path, opts, result, vehicle, head)
        reader = TlogReader(path, types=job.types, sysids=job.decoder.sysids)
        result.summary = reader.summary
        job.run(reader, on_progress)
    result.records = result.summary.records if result.summary is not None else 0
    result.wall_s = time.perf_counter() - t0
    return result
