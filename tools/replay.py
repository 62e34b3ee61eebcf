"""``pitchloop replay``: recorded flights again. ``refly`` re-runs the controller on a tlog.

``refly`` feeds the recorded sensor messages through a ``PitchLoop`` offline, as fast as it
can, and compares its commands with the recorded ones.

- A **pitchloop tlog** (``autopilot-sim.tlog`` or ``sim.tlog``: sensor frames from the
  simulator, system 2, answered by HIL_ACTUATOR_CONTROLS from the autopilot): frames are
  built by the autopilot's own ``SensorFrameDecoder``; each frame is stepped engaged or not as
  the recorded answer's SAFETY_ARMED mode flag says (the answer is the HIL_ACTUATOR_CONTROLS
  with ``time_usec == time_boot_ms * 1000``); the re-flown controls[1..4] go through the same
  float32 encoding and must equal the recorded ones bit for bit.
- A **foreign tlog** (another autopilot, any rate): ATTITUDE and SCALED_PRESSURE (or VFR_HUD
  airspeed and altitude through the ISA) are resampled to 64 Hz by zero-order hold on the
  vehicle's boot clock, the controller engages at ``--engage-at`` (or when the vehicle arms),
  and what pitchloop would have commanded is set beside what was flown
  (HIL_ACTUATOR_CONTROLS, or SERVO_OUTPUT_RAW on ``--channel`` with its PWM range).

What the log is (pitchloop or foreign, which vehicle) is decided from its first 20,000
records; a foreign log is then scanned whole for its senders and arming time.

``pitchloop replay play`` lives in ``tools/replay_play.py`` and registers itself on the
same ``replay`` sub-command group (see ``register``).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from autopilot.command_profiles import PROFILES, make_profile
from autopilot.core import atmosphere, cli_args, units
from autopilot.core.air_data import impact_pressure_pa
from autopilot.core.geometry import pitch_from_quaternion
from autopilot.core.timing import FRAME_RATE_HZ
from autopilot.params import ParamTable, parse_overrides, schedule_specs
from autopilot.pitch_loop import CONTROLLERS, PitchLoop
from autopilot.scheduler import PAPER_SCHEDULE, load_schedule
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
)
from tools.tlog import BootClock, TlogReader, TlogSummary, choose_system, require_records, scan

SENSOR_TYPES = ("ATTITUDE", "SCALED_PRESSURE", "VFR_HUD")
PITCHLOOP_TYPES = ("SCALED_PRESSURE", "ATTITUDE", "HIL_ACTUATOR_CONTROLS")
"""What a pitchloop refly reads. VFR_HUD (airspeed, alt, climb) is display data the pitch loop
never reads (its air data comes from SCALED_PRESSURE), so it is not used and the decoder's
frames carry NaN there; tests/test_refly.py checks that the loop's commands ignore those fields."""
PROBE_RECORDS = 20_000
"""Records read first to decide what the log is (pitchloop or foreign, which systems)."""
ARMED = MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED
PENDING_MAX = 64
"""Frames waiting for their answer before the oldest counts as unanswered (1 s at 64 Hz)."""
TICK_US = 1_000_000 // FRAME_RATE_HZ
GAP_RESTART_S = 1.0
"""A sensor gap longer than this restarts the 64 Hz grid instead of holding stale values."""
LAG_MAX_TICKS = 5 * FRAME_RATE_HZ
"""Ticks held back waiting for a slow source before its last value is used anyway."""
PROGRESS_EVERY = 2048
PWM_UNUSED = (0, 65535)
_PACK4 = struct.Struct("<4f").pack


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
    channel: int | None = None
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    pwm_trim_us: float | None = None
    engage_at_s: float | None = None
    target: str = "auto"
    """theta_c source: "auto", "profile" or "recorded"."""
    air_data: str = "auto"
    keep_traces: bool = False

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        check_servo_channel(self.channel, self.pwm_min_us, self.trim_us, self.pwm_max_us)
        if self.start_s is not None and self.end_s is not None and self.end_s <= self.start_s:
            raise ValueError(f"--end ({self.end_s:g} s) must be after --start ({self.start_s:g} s)")

    @property
    def trim_us(self) -> float:
        return self.pwm_trim_us if self.pwm_trim_us is not None else 0.5 * (self.pwm_min_us + self.pwm_max_us)

    def in_window(self, t_s: float) -> bool:
        return (self.start_s is None or t_s >= self.start_s - 1e-9) and (self.end_s is None or t_s <= self.end_s + 1e-9)

    def make_loop(self) -> PitchLoop:
        specs = schedule_specs(self.schedule)
        return PitchLoop(ParamTable(self.params, specs), self.controller, make_profile(self.profile),
                         self.rate_sensors, schedule=load_schedule(self.schedule))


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

    @classmethod
    def from_moments(cls, n: int, sum_d2: float, max_abs: float, mx: float, my: float, cxx: float, cyy: float,
                     cxy: float) -> DiffStats:
        """The statistics of ``add`` calls made inline (hot loops)."""
        st = cls()
        st.n, st.sum_d2, st.max_abs = n, sum_d2, max_abs
        st._mx, st._my, st._cxx, st._cyy, st._cxy = mx, my, cxx, cyy, cxy
        return st

    @property
    def rms(self) -> float | None:
        return math.sqrt(self.sum_d2 / self.n) if self.n else None

    @property
    def correlation(self) -> float | None:
        """Pearson r; None with fewer than 2 pairs or a constant series."""
        if self.n < 2 or self._cxx <= 0.0 or self._cyy <= 0.0:
            return None
        return self._cxy / math.sqrt(self._cxx * self._cyy)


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

    @property
    def records_per_s(self) -> float:
        return self.records / self.wall_s if self.wall_s > 0 else 0.0

    @property
    def exact(self) -> bool | None:
        """pitchloop tlogs: every compared frame matched bit for bit (None for foreign logs)."""
        if self.kind != "pitchloop":
            return None
        return self.compared > 0 and self.mismatches == 0

    def to_dict(self) -> dict:
        return {
            "path": self.path, "kind": self.kind, "vehicle_sysid": self.vehicle_sysid,
            "vehicle": self.vehicle_reason, "used": self.used, "notes": self.notes,
            "frames": self.frames, "engaged_frames": self.engaged_frames, "compared": self.compared,
            "mismatches": self.mismatches, "exact": self.exact, "first_mismatch": self.first_mismatch,
            "unanswered": self.unanswered, "unmatched_answers": self.unmatched_answers,
            "rejected_frames": self.rejected_frames, "diff_rms_deg": self.diff_rms_deg,
            "diff_max_deg": self.diff_max_deg, "correlation": self.correlation, "records": self.records,
            "wall_s": self.wall_s, "records_per_s": self.records_per_s,
            "log": self.summary.to_dict() if self.summary is not None else None,
        }


def check_servo_channel(channel: int | None, pwm_min_us: float, trim_us: float, pwm_max_us: float) -> None:
    """A SERVO_OUTPUT_RAW channel (1..16, or None) and a PWM range with min < trim < max, or ValueError."""
    if channel is not None and not 1 <= channel <= 16:
        raise ValueError(f"--channel must be in 1..16, got {channel}")
    if not pwm_min_us < trim_us < pwm_max_us:
        raise ValueError(f"PWM range must satisfy min < trim < max, got {pwm_min_us:g} / {trim_us:g} / "
                         f"{pwm_max_us:g} us")


# --- deciding what the log is ----------------------------------------------------------------
def is_pitchloop_log(summary: TlogSummary, vehicle: int, sim_sysid: int) -> bool:
    """Sensor frames from the simulator and HIL_ACTUATOR_CONTROLS from the vehicle."""
    return (vehicle != sim_sysid and summary.count("HIL_ACTUATOR_CONTROLS", vehicle) > 0
            and summary.count("ATTITUDE", sim_sysid) > 0 and summary.count("SCALED_PRESSURE", sim_sysid) > 0)


def pwm_to_rad(pwm_us: float, min_us: float, trim_us: float, max_us: float) -> float:
    """A PWM value as a stabiliser command: trim = 0, max = +SERVO_LIMIT_RAD, min = -SERVO_LIMIT_RAD."""
    if pwm_us >= trim_us:
        return (pwm_us - trim_us) / (max_us - trim_us) * SERVO_LIMIT_RAD
    return (pwm_us - trim_us) / (trim_us - min_us) * SERVO_LIMIT_RAD


def _deg(x: float | None) -> float | None:
    return None if x is None else math.degrees(x)


# --- pitchloop tlogs: exact ------------------------------------------------------------------
def _refly_pitchloop(path: Path, opts: ReflyOptions, result: ReflyResult, vehicle: int,  # noqa: C901 - hot loop
                     on_progress: Callable[[int], None] | None) -> None:
    sim = opts.sim_sysid
    reader = TlogReader(path, types=PITCHLOOP_TYPES, sysids=(vehicle, sim))
    result.summary = reader.summary
    loop = opts.make_loop()
    decoder = SensorFrameDecoder(sim, rate_required=loop.rate_sensors)
    recorded_target = opts.target == "recorded"
    traces = ReflyTraces() if opts.keep_traces else None
    pending: deque = deque()
    engaged = False
    frames = engaged_frames = compared = mismatches = unanswered = unmatched = 0
    first_mismatch = None
    feed, step, popleft = decoder.feed, loop.step, pending.popleft
    answer_cls = MAVLINK.MAVLink_hil_actuator_controls_message
    limit = SERVO_LIMIT_RAD
    end_s = opts.end_s
    windowed = opts.start_s is not None or end_s is not None
    # running statistics of (recorded, re-flown) u [rad], Welford co-moments
    n_stats, sum_d2, max_abs, mx, my, cxx, cyy, cxy = 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    last_us = -1
    held: deque = deque(maxlen=PENDING_MAX)
    """Refused frames: the autopilot answered them with a held command without stepping its loop."""
    for _, msg in reader:
        if msg.__class__ is not answer_cls:
            frame = feed(msg)
            if frame.__class__ is not SensorFrame:  # nothing, a resend, or a refused frame: not stepped
                if frame.__class__ is Rejected:
                    held.append(frame.time_boot_ms * 1000)
                continue
            if windowed:
                if end_s is not None and frame.time_s > end_s + 1e-9:
                    break
                if not opts.in_window(frame.time_s):
                    continue
            pending.append(frame)
            if len(pending) > PENDING_MAX:
                step(popleft(), engaged)
                frames += 1
                unanswered += 1
            if on_progress is not None and not frames % 256:
                on_progress(reader.bytes_consumed)
            continue
        t_us = msg.time_usec
        if t_us <= last_us or t_us in held:  # the answer again (to a resend), or the answer to a refused frame
            continue
        if msg._header.srcSystem != vehicle or not pending:
            unmatched += msg._header.srcSystem == vehicle
            continue
        last_us = t_us
        if pending[0].time_boot_ms * 1000 == t_us:
            frame = popleft()
        else:
            index = next((i for i, f in enumerate(pending) if f.time_boot_ms * 1000 == t_us), -1)
            if index < 0:
                unmatched += 1
                continue
            for _ in range(index):  # frames the autopilot stepped but whose answers are not in the log
                step(popleft(), engaged)
                frames += 1
                unanswered += 1
            frame = popleft()
        c = msg.controls
        recorded = (c[CONTROL_U], c[CONTROL_DU], c[CONTROL_THETA_C], c[CONTROL_DTHETA_C])
        engaged = (msg.mode & ARMED) != 0
        command = step(frame, engaged, recorded[2:] if recorded_target and engaged else None)
        frames += 1
        engaged_frames += engaged
        s = loop.status
        c_u, c_rate = command.to_controls()
        theta_c, dtheta_c = s.theta_c_rad, s.dtheta_c_rad_s
        compared += 1
        if _PACK4(c_u, c_rate, theta_c, dtheta_c) != _PACK4(*recorded):
            mismatches += 1
            if first_mismatch is None:
                first_mismatch = {"time_boot_ms": frame.time_boot_ms, "recorded": list(recorded),
                                  "reflown": [c_u, c_rate, to_float32(theta_c), to_float32(dtheta_c)]}
        x, y = recorded[0] * limit, c_u * limit
        d = y - x
        n_stats += 1
        sum_d2 += d * d
        if abs(d) > max_abs:
            max_abs = abs(d)
        dx = x - mx
        mx += dx / n_stats
        dy = y - my
        my += dy / n_stats
        cxx += dx * (x - mx)
        cyy += dy * (y - my)
        cxy += dx * (y - my)
        if traces is not None:
            traces.add(frame.time_s, x, y, float(frame.pitch_rad), float(theta_c), engaged)
    for frame in pending:  # answers cut off (a truncated log, or the end of the window)
        unanswered += 1
        frames += 1
        step(frame, engaged)
    result.frames, result.engaged_frames, result.compared = frames, engaged_frames, compared
    result.mismatches, result.first_mismatch = mismatches, first_mismatch
    result.unanswered, result.unmatched_answers = unanswered, unmatched
    result.rejected_frames = decoder.stats.rejected
    stats = DiffStats.from_moments(n_stats, sum_d2, max_abs, mx, my, cxx, cyy, cxy)
    _finish_stats(result, stats, traces)
    if decoder.stats.rejected:
        reasons = ", ".join(f"{k} x{v}" for k, v in sorted(decoder.reject_reasons.items()))
        result.notes.append(f"{decoder.stats.rejected} sensor frames rejected by the decoder ({reasons}), "
                            "as the autopilot would")
    if unanswered:
        result.notes.append(f"{unanswered} frames had no recorded answer: stepped with the previous "
                            "engagement, not compared")
    if unmatched:
        result.notes.append(f"{unmatched} recorded answers matched no sensor frame in the log or window")


def _finish_stats(result: ReflyResult, stats: DiffStats, traces: ReflyTraces | None) -> None:
    result.diff_rms_deg = _deg(stats.rms)
    result.diff_max_deg = _deg(stats.max_abs) if stats.n else None
    result.correlation = stats.correlation
    result.traces = traces


# --- foreign tlogs: resampled ----------------------------------------------------------------
class _Held:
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


def _pick_sender(summary: TlogSummary, names: tuple[str, ...], vehicle: int, sim_sysid: int) -> int | None:
    """Who sends ``names``: the vehicle if it does, else the simulator id, else the busiest sender."""
    for sysid in (vehicle, sim_sysid):
        if any(summary.count(n, sysid) for n in names):
            return sysid
    senders = [s for n in names for s in summary.senders(n)]
    return senders[0] if senders else None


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


def _refly_foreign(path: Path, opts: ReflyOptions, result: ReflyResult, vehicle: int, summary: TlogSummary,
                   on_progress: Callable[[int], None] | None) -> None:  # noqa: C901 - one pass, many sources
    used = result.used
    sensor = _pick_sender(summary, ("ATTITUDE",), vehicle, opts.sim_sysid)
    if sensor is None:
        raise ValueError(f"{path}: no ATTITUDE messages: nothing to fly the controller on")
    used.append(f"attitude: ATTITUDE pitch, pitchspeed from system {sensor}")
    # air data
    has_press = summary.count("SCALED_PRESSURE", sensor) > 0
    has_hud = summary.count("VFR_HUD", sensor) > 0 or summary.count("VFR_HUD", vehicle) > 0
    if opts.air_data == "pressure" and not has_press:
        raise ValueError(f"{path}: --air-data pressure, but system {sensor} sends no SCALED_PRESSURE")
    if opts.air_data == "vfr" and not has_hud:
        raise ValueError(f"{path}: --air-data vfr, but the log has no VFR_HUD")
    use_press = has_press and opts.air_data != "vfr"
    if use_press:
        used.append(f"air data: SCALED_PRESSURE press_abs, press_diff, temperature from system {sensor}")
    elif has_hud:
        used.append("air data: VFR_HUD airspeed (taken as true airspeed) and alt, with the ISA "
                    "for static pressure, temperature and impact pressure")
    else:
        raise ValueError(f"{path}: neither SCALED_PRESSURE nor VFR_HUD: no air data for the gain schedule")
    hud_sender = sensor if summary.count("VFR_HUD", sensor) else vehicle
    # recorded command
    rec_kind = None
    if opts.channel is None and summary.count("HIL_ACTUATOR_CONTROLS", vehicle):
        rec_kind = "hil"
        used.append(f"recorded command: HIL_ACTUATOR_CONTROLS controls[1] x {SERVO_LIMIT_RAD} rad "
                    f"from system {vehicle}")
    elif summary.count("SERVO_OUTPUT_RAW", vehicle):
        rec_kind = "servo"
        channel = opts.channel or 2
        field_name = f"servo{channel}_raw"
        how = "--channel" if opts.channel else "default channel"
        used.append(f"recorded command: SERVO_OUTPUT_RAW {field_name} ({how}), PWM {opts.pwm_min_us:g} / "
                    f"{opts.trim_us:g} / {opts.pwm_max_us:g} us = -{SERVO_LIMIT_RAD} / 0 / +{SERVO_LIMIT_RAD} rad, "
                    f"from system {vehicle}")
    else:
        used.append("recorded command: none in the log (only pitchloop's commands are reported)")
    # pitch command
    target_kind = None
    if opts.target in ("auto", "recorded"):
        if summary.count("ATTITUDE_TARGET", vehicle):
            target_kind = "attitude_target"
        elif summary.count("NAV_CONTROLLER_OUTPUT", vehicle):
            target_kind = "nav"
        elif opts.target == "recorded":
            raise ValueError(f"{path}: --target recorded, but system {vehicle} sends no ATTITUDE_TARGET "
                             "or NAV_CONTROLLER_OUTPUT")
    if target_kind == "attitude_target":
        used.append("pitch command: ATTITUDE_TARGET (quaternion pitch, body_pitch_rate)")
    elif target_kind == "nav":
        used.append("pitch command: NAV_CONTROLLER_OUTPUT nav_pitch (rate 0)")
    else:
        used.append(f"pitch command: the {opts.profile} profile from engagement")
    # engagement
    armed_info = summary.systems.get(vehicle)
    use_armed = opts.engage_at_s is None and armed_info is not None and armed_info.armed_first_time_s is not None
    if opts.engage_at_s is not None:
        used.append(f"engaged from t = {opts.engage_at_s:g} s (--engage-at)")
    elif use_armed:
        used.append(f"engaged while system {vehicle} is armed (HEARTBEAT base_mode SAFETY_ARMED)")
    else:
        used.append("engaged from the start (no --engage-at, and the vehicle never reports SAFETY_ARMED)")
    used.append(f"resampled to {FRAME_RATE_HZ} Hz: zero-order hold of the latest sample at each 1/{FRAME_RATE_HZ} s "
                f"tick of system {sensor}'s ATTITUDE time_boot_ms clock; times are s from its first ATTITUDE")

    types = ["ATTITUDE", "SCALED_PRESSURE", "VFR_HUD", "HEARTBEAT"]
    if rec_kind == "hil":
        types.append("HIL_ACTUATOR_CONTROLS")
    elif rec_kind == "servo":
        types.append("SERVO_OUTPUT_RAW")
    if target_kind == "attitude_target":
        types.append("ATTITUDE_TARGET")
    elif target_kind == "nav":
        types.append("NAV_CONTROLLER_OUTPUT")
    reader = TlogReader(path, types=types, sysids={sensor, vehicle})
    result.summary = reader.summary
    clock = BootClock()
    att, air, rec, target, armed = _Held(), _Held(), _Held(), _Held(), _Held()
    required = [att, air]
    if rec_kind:
        required.append(rec)
    if target_kind:
        required.append(target)
    if use_armed:
        required.append(armed)
    loop = opts.make_loop()
    stats = DiffStats()
    traces = ReflyTraces() if opts.keep_traces else None
    ticks: deque = deque()
    grid = {"t0_us": None, "origin_us": None, "k": 0, "last_att_us": None}
    counters = {"frames": 0, "engaged": 0, "rejected": 0, "no_air": 0, "gaps": 0}
    reject_reasons: dict[str, int] = {}
    pwm_lo, pwm_trim, pwm_hi = opts.pwm_min_us, opts.trim_us, opts.pwm_max_us
    servo_field = f"servo{opts.channel or 2}_raw"

    def add_ticks(upto_us: int, inclusive: bool) -> None:
        """Ticks of the grid up to the attitude sample at ``upto_us`` (exclusive unless at the end)."""
        g = grid
        while True:
            t = g["t0_us"] + g["k"] * TICK_US
            if t > upto_us or (t == upto_us and not inclusive):
                return
            ticks.append(t)
            g["k"] += 1

    def run_ticks(final: bool) -> None:
        while ticks:
            t = ticks[0]
            if not final and len(ticks) <= LAG_MAX_TICKS and not all(h.passed(t) for h in required):
                return
            ticks.popleft()
            step_tick(t)

    def step_tick(t_us: int) -> None:
        a = att.at(t_us)
        p = air.at(t_us)
        if a is None:
            return
        if p is None:
            counters["no_air"] += 1
            return
        rel_ms = (t_us - grid["origin_us"]) // 1000
        t_rel_s = rel_ms / 1000.0
        if not opts.in_window(t_rel_s):
            return
        pitch, pitchspeed = a
        press_abs, press_diff, temp_c, airspeed, alt, climb = p
        why = _frame_ok({"pitch_rad": pitch, "pitchspeed_rad_s": pitchspeed, "press_abs_hpa": press_abs,
                         "press_diff_hpa": press_diff, "temperature_cdegc": temp_c})
        if why is not None:
            counters["rejected"] += 1
            reject_reasons[why] = reject_reasons.get(why, 0) + 1
            return
        frame = SensorFrame(rel_ms, pitch, pitchspeed, press_abs, press_diff, temp_c, airspeed, alt, climb)
        if opts.engage_at_s is not None:
            engaged = t_rel_s >= opts.engage_at_s - 1e-9
        elif use_armed:
            engaged = bool(armed.at(t_us))
        else:
            engaged = True
        command = target.at(t_us) if target_kind and engaged else None
        out = loop.step(frame, engaged, command)
        counters["frames"] += 1
        counters["engaged"] += engaged
        u = float(out.u_rad)
        recorded = rec.at(t_us) if rec_kind else None
        if recorded is not None and engaged:
            stats.add(recorded, u)
        if traces is not None:
            traces.add(t_rel_s, math.nan if recorded is None else recorded, u, pitch,
                       float(loop.status.theta_c_rad), engaged)

    count = 0
    end_s = opts.end_s
    stop = False
    for _, msg in reader:
        count += 1
        if on_progress is not None and count % PROGRESS_EVERY == 0:
            on_progress(reader.bytes_consumed)
        kind = msg.get_type()
        src = msg.get_srcSystem()
        t_us = clock.stamp(msg)
        if t_us is None:
            continue
        if src == sensor and kind == "ATTITUDE":
            g = grid
            last = g["last_att_us"]
            if g["t0_us"] is None:
                g["t0_us"] = g["origin_us"] = t_us
                g["k"] = 0
            elif t_us < last or t_us - last > GAP_RESTART_S * 1e6:
                add_ticks(last + TICK_US - 1, inclusive=True)  # the last sample holds to its tick
                run_ticks(final=True)
                counters["gaps"] += 1
                if t_us < last:
                    g["origin_us"] = t_us - (last - g["origin_us"]) - TICK_US
                g["t0_us"], g["k"] = t_us, 0
            else:
                add_ticks(t_us, inclusive=False)
            g["last_att_us"] = t_us
            if end_s is not None and (t_us - g["origin_us"]) / 1e6 > end_s + 1.0:
                stop = True
            att.add(t_us, (msg.pitch, msg.pitchspeed))
        elif kind == "SCALED_PRESSURE" and src == sensor and use_press:
            air.add(t_us, (msg.press_abs, msg.press_diff, float(msg.temperature), math.nan, math.nan, math.nan))
        elif kind == "VFR_HUD" and src == hud_sender and not use_press:
            if math.isfinite(msg.airspeed) and math.isfinite(msg.alt):
                pa, pd, tc = _isa_pressures(msg.airspeed, min(max(msg.alt, -1000.0), 20000.0))
                air.add(t_us, (pa, pd, tc, msg.airspeed, msg.alt, msg.climb))
        elif src != vehicle:
            pass
        elif kind == "HIL_ACTUATOR_CONTROLS":
            rec.add(t_us, msg.controls[CONTROL_U] * SERVO_LIMIT_RAD)
        elif kind == "SERVO_OUTPUT_RAW":
            pwm = getattr(msg, servo_field)
            rec.add(t_us, None if pwm in PWM_UNUSED else pwm_to_rad(pwm, pwm_lo, pwm_trim, pwm_hi))
        elif kind == "ATTITUDE_TARGET":
            pitch_c = pitch_from_quaternion(msg.q)
            rate = 0.0 if msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE \
                else msg.body_pitch_rate
            if pitch_c is not None and math.isfinite(rate):
                target.add(t_us, (pitch_c, rate))
        elif kind == "NAV_CONTROLLER_OUTPUT":
            target.add(t_us, (math.radians(msg.nav_pitch), 0.0))
        elif kind == "HEARTBEAT":
            armed.add(t_us, bool(msg.base_mode & ARMED))
        run_ticks(final=False)
        if stop:
            break
    if grid["last_att_us"] is not None:
        add_ticks(grid["last_att_us"] + TICK_US - 1, inclusive=True)
    for h in (att, air, rec, target, armed):
        h.ended = True
    run_ticks(final=True)
    result.frames, result.engaged_frames = counters["frames"], counters["engaged"]
    result.compared = stats.n
    result.rejected_frames = counters["rejected"]
    _finish_stats(result, stats, traces)
    span_s = None if grid["last_att_us"] is None else (grid["last_att_us"] - grid["origin_us"]) / 1e6
    if att.seen and span_s:
        result.notes.append(f"ATTITUDE at {(att.seen - 1) / span_s:.1f} Hz over {span_s:.1f} s, "
                            f"{air.seen} air-data samples, {rec.seen} recorded commands")
    if counters["gaps"]:
        result.notes.append(f"{counters['gaps']} gaps over {GAP_RESTART_S:g} s or clock jumps: the 64 Hz grid "
                            "restarted there")
    if counters["no_air"]:
        result.notes.append(f"{counters['no_air']} ticks before the first air-data sample were skipped")
    if counters["rejected"]:
        reasons = ", ".join(f"{k} x{v}" for k, v in sorted(reject_reasons.items()))
        result.notes.append(f"{counters['rejected']} ticks rejected as invalid sensor data ({reasons})")


# --- the command -----------------------------------------------------------------------------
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
    result = ReflyResult(str(path), "pitchloop" if pitchloop else "foreign", vehicle, reason, [], [])
    params = ", ".join(f"{k}={v:g}" for k, v in sorted(opts.params.items())) or "defaults"
    result.used.append(f"controller {opts.controller}, parameters: {params}"
                       + ("" if opts.rate_sensors else ", no rate sensors (differentiators)"))
    if pitchloop:
        result.used.append(f"pitchloop tlog: sensor frames SCALED_PRESSURE + ATTITUDE from the simulator "
                           f"(system {opts.sim_sysid}) through the autopilot's SensorFrameDecoder (VFR_HUD, "
                           "display data the loop does not read, is not used)")
        result.used.append(f"engagement per frame: SAFETY_ARMED in the mode of the recorded HIL_ACTUATOR_CONTROLS "
                           f"answering it (system {vehicle}, time_usec = time_boot_ms x 1000)")
        result.used.append("pitch command: " + ("recorded controls[3], controls[4] while engaged"
                                                if opts.target == "recorded" else
                                                f"the {opts.profile} profile from engagement"))
        result.used.append("compared: controls[1..4] (u, du/dt, theta_c, dtheta_c) after float32 encoding, bit for bit")
        if opts.channel is not None or opts.engage_at_s is not None:
            result.notes.append("--channel and --engage-at apply to foreign tlogs only (use --foreign to force)")
        _refly_pitchloop(path, opts, result, vehicle, on_progress)
        if opts.start_s:
            result.notes.append("the window starts mid-flight: the controller starts fresh there, so bit-exact "
                                "agreement is only expected from the next engagement on")
    else:
        if opts.foreign:
            result.used.append("treated as a foreign tlog (--foreign)")
        _refly_foreign(path, opts, result, vehicle, head, on_progress)
    result.records = result.summary.records if result.summary is not None else 0
    result.wall_s = time.perf_counter() - t0
    return result


def plot_refly(result: ReflyResult, path: str | Path) -> Path:
    """Recorded vs re-flown stabiliser command, their difference, and pitch with its command."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tr = result.traces
    if tr is None or not tr.time_s:
        raise ValueError("nothing to plot: no frames were re-flown")
    t = np.asarray(tr.time_s)
    rec, new = np.degrees(np.asarray(tr.recorded_u_rad)), np.degrees(np.asarray(tr.reflown_u_rad))
    fig, ax = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    ax[0].plot(t, rec, label="recorded command", lw=1.6)
    ax[0].plot(t, new, "--", label="re-flown command", lw=1.0)
    ax[0].set_ylabel("stabiliser u [deg]")
    ax[1].plot(t, new - rec, color="C3", lw=0.8)
    ax[1].set_ylabel("re-flown - recorded [deg]")
    ax[2].plot(t, np.degrees(np.asarray(tr.theta_rad)), label="pitch (measured)")
    ax[2].plot(t, np.degrees(np.asarray(tr.theta_c_rad)), "--", label="theta_c (re-flown)")
    ax[2].set_ylabel("pitch [deg]")
    ax[2].set_xlabel("time [s]")
    engaged = np.asarray(tr.engaged)
    if engaged.any():
        for a in ax:
            a.axvline(t[np.argmax(engaged)], color="0.6", lw=0.8, ls=":")
    for a in ax:
        a.grid(True, alpha=0.3)
    ax[0].legend(fontsize=8)
    ax[2].legend(fontsize=8)
    verdict = (f"{result.mismatches} mismatches in {result.compared} frames" if result.kind == "pitchloop"
               else f"RMS diff {_fmt(result.diff_rms_deg)} deg, r = {_fmt(result.correlation, '.3f')}")
    fig.suptitle(f"refly {Path(result.path).name} ({result.kind}): {verdict}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


def print_refly(result: ReflyResult) -> None:
    """What was used, then the summary table (stdout)."""
    from rich import box
    from rich.table import Table

    from tools.progress import console

    print(f"refly {result.path}: {result.kind} tlog, vehicle {result.vehicle_reason}")
    for line in result.used:
        print(f"  used: {line}")
    for line in result.notes:
        print(f"  note: {line}")
    table = Table(box=box.SIMPLE_HEAD)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [("frames stepped" if result.kind == "pitchloop" else "64 Hz ticks stepped", str(result.frames)),
            ("engaged", str(result.engaged_frames)),
            ("compared", str(result.compared))]
    if result.kind == "pitchloop":
        rows.append(("mismatches (bit for bit)", str(result.mismatches)))
    rows += [("RMS difference (deg)", _fmt(result.diff_rms_deg)),
             ("max difference (deg)", _fmt(result.diff_max_deg)),
             ("correlation", _fmt(result.correlation, ".6f")),
             ("records read", str(result.records)),
             ("wall time (s)", f"{result.wall_s:.3f}"),
             ("records/s", f"{result.records_per_s:,.0f}")]
    for name, value in rows:
        table.add_row(name, value)
    console().print(table)


def warn_log(summary: TlogSummary | None, command: str) -> None:
    """Damage and ambiguity of the log, on stderr: one line each."""
    if summary is None:
        return
    name = Path(summary.path).name
    for line in summary.problems():
        print(f"pitchloop {command}: warning: {name}: {line}", file=sys.stderr)
    vehicles = summary.vehicles()
    if len(vehicles) > 1:
        listing = ", ".join(summary.systems[v].label() for v in vehicles)
        print(f"pitchloop {command}: note: {name}: {len(vehicles)} vehicles: {listing}; "
              "choose one with --sysid", file=sys.stderr)


def cmd_refly(args: argparse.Namespace) -> int:
    from tools.progress import progress

    opts = ReflyOptions(
        controller=args.controller, params=parse_overrides(args.param, schedule_specs(args.schedule)),
        profile=args.profile, rate_sensors=not args.no_rate_sensors, schedule=args.schedule, start_s=args.start,
        end_s=args.end, sysid=args.sysid,
        sim_sysid=args.sim_sysid, foreign=args.foreign, channel=args.channel, pwm_min_us=args.pwm_min,
        pwm_max_us=args.pwm_max, pwm_trim_us=args.pwm_trim, engage_at_s=args.engage_at, target=args.target,
        air_data=args.air_data, keep_traces=args.plot is not None)
    path = Path(args.tlog)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    total_kb = max(1, path.stat().st_size // 1024)
    with progress(f"refly {path.name}", total_kb, "kB") as advance:
        done = [0]

        def on_progress(nbytes: int) -> None:
            kb = nbytes // 1024
            if kb > done[0]:
                advance(kb - done[0])
                done[0] = kb

        result = refly(path, opts, on_progress)
        on_progress(path.stat().st_size)
    warn_log(result.summary, "replay refly")
    print_refly(result)
    if args.json:
        Path(args.json).write_text(json.dumps(result.to_dict(), indent=2) + "\n")
        print(f"JSON written to {args.json}")
    if args.plot:
        plot_refly(result, args.plot)
        print(f"plot written to {args.plot}")
    if result.kind == "pitchloop" and result.mismatches:
        return 1
    return 0


def _add_refly(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("refly", help="re-fly the controller on a recorded tlog and compare its commands",
                       description="Feed a tlog's sensor messages through the pitch loop offline and compare "
                                   "its commands with the recorded ones (bit for bit for a pitchloop tlog).")
    p.add_argument("tlog", help="a .tlog file (autopilot-sim.tlog, sim.tlog, or another autopilot's log)")
    p.add_argument("--controller", choices=CONTROLLERS, default="hybrid")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--profile", choices=PROFILES, default="paper", help="pitch command profile from engagement")
    p.add_argument("--target", choices=("auto", "profile", "recorded"), default="auto",
                   help="pitch command theta_c: the profile, or the recorded target (auto: the recorded one for "
                        "foreign logs that have one, the profile for pitchloop logs)")
    p.add_argument("--no-rate-sensors", action="store_true", help="q from the differentiator, as the autopilot can")
    p.add_argument("--schedule", default=PAPER_SCHEDULE.name, metavar="FILE|NAME",
                   help="K1, K2 schedule to re-fly with, as `pitchloop autopilot --schedule` (default levant2000)")
    p.add_argument("--start", type=cli_args.non_negative_float, metavar="S",
                   help="window start, s of flight time from the log start")
    p.add_argument("--end", type=cli_args.non_negative_float, metavar="S",
                   help="window end, s of flight time from the log start")
    p.add_argument("--sysid", type=cli_args.sysid,
                   help="the vehicle (default: 1 if present, else the only/busiest vehicle)")
    p.add_argument("--sim-sysid", type=cli_args.sysid, default=SIM_SYSTEM_ID,
                   help="the simulator's system id in pitchloop logs")
    p.add_argument("--foreign", action="store_true", help="treat the log as a foreign one even if it is pitchloop's")
    p.add_argument("--channel", type=cli_args.int_in(1, 16), metavar="N",
                   help="foreign: recorded command from SERVO_OUTPUT_RAW servoN_raw")
    p.add_argument("--pwm-min", type=cli_args.finite_float, default=1000.0, metavar="US",
                   help="PWM at -25 deg (default 1000)")
    p.add_argument("--pwm-max", type=cli_args.finite_float, default=2000.0, metavar="US",
                   help="PWM at +25 deg (default 2000)")
    p.add_argument("--pwm-trim", type=cli_args.finite_float, metavar="US", help="PWM at 0 (default: midway)")
    p.add_argument("--engage-at", type=cli_args.non_negative_float, metavar="S",
                   help="foreign: engage at this flight time (default: while armed per HEARTBEAT, else from the start)")
    p.add_argument("--air-data", choices=("auto", "pressure", "vfr"), default="auto",
                   help="foreign: SCALED_PRESSURE, or VFR_HUD airspeed and alt with the ISA "
                        "(auto: pressure if present)")
    p.add_argument("--json", metavar="FILE", help="write the result as JSON")
    p.add_argument("--plot", metavar="FILE", help="plot recorded vs re-flown command and pitch")
    p.set_defaults(func=cmd_refly)


def register(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add ``replay`` and its sub-commands; return the sub-parsers so others can add theirs."""
    p = sub.add_parser("replay", help="recorded flights: refly the controller on a tlog (and play it back)")
    replay_sub = p.add_subparsers(dest="replay_command", required=True, metavar="SUBCOMMAND")
    _add_refly(replay_sub)
    from tools import replay_play  # here: replay_play imports this module's neighbours, not at import time

    replay_play.register(replay_sub)
    return replay_sub
