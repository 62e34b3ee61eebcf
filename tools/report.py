"""A recorded flight cut into mode segments, each engaged one with its metrics (``build_report``:
``ReportOptions`` in, ``FlightReport`` out; ``pitchloop report TLOG`` parses and prints in
``tools/cli/report.py``).
Details: docs/user_guide.md, section "Module notes: tools/report.py".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.core import units
from autopilot.core.air_data import compute_air_data
from autopilot.loop.scheduler import (
    PAPER_SCHEDULE,
    REPORT_MARGIN_MACH,
    REPORT_MARGIN_P_PSF,
    GainSchedule,
    load_schedule,
)
from autopilot.params import ParamTable, schedule_specs
from autopilot.wire.sim_link import SIM_SYSTEM_ID
from tools.logs.hold import HeldBlock, HoldAligner
from tools.logs.reader import TlogError, TlogReader, TlogSummary, choose_system, require_records
from tools.logs.signals import (
    NAMED,
    UNKNOWN_MODE,
    FlightMode,
    ParamLog,
    Segment,
    ServoChannel,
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
from tools.metrics import METRIC_NAMES, SEGMENT_WINDOW_S, ExactSum, Metrics, RunningMetrics
from tools.plot_timeline import PLOT_COLUMNS, MinMaxTimeline

COMPONENTS = {"attitude": ("theta", "q"), "truth": ("true_theta", "true_q"),
              "pressure": ("p_abs", "p_diff", "temp"), "hud": ("airspeed", "alt", "climb"),
              "target": ("theta_c", "dtheta_c")}
"""Tuple-valued signals, split into one series per component."""
NOT_READ = ("command u", "servo v", "p", "Mach", "K1", "K2", "sigma")
"""What a report does not read of a vehicle that is not a fixed wing (``SourceChoice.airframe``)."""
HELD = ("true_theta", "true_q", "theta", "q", "command", "servo", "theta_c", "dtheta_c", "p_abs", "p_diff", "temp",
        *NAMED)
"""The series a report holds on its timeline (and ``mode``); the others the decoder gives it does not use."""
PLOT_SERIES = ("theta_rad", "q_rad_s", "theta_meas_rad", "q_meas_rad_s", "theta_c_rad", "dtheta_c_rad_s", "u_rad",
               "v_rad", "sigma", "p_psf", "mach", "K1", "K2")
PLOT_FLAGS = ("engaged", "clamped")
CLAMPS = (("clamp_p_low", "p below"), ("clamp_p_high", "p above"), ("clamp_m_low", "Mach below"),
          ("clamp_m_high", "Mach above"))
PROBE_RECORDS = 20_000
"""Records read first to choose the vehicle and the sources; the full pass checks the choice
against the whole file's summary and reads again only if it differs."""
MAX_PASSES = 4


@dataclass
class ReportOptions:
    sysid: int | None = None
    sim_sysid: int = SIM_SYSTEM_ID
    params: dict[str, float] = field(default_factory=dict)
    servo: ServoFlags = field(default_factory=ServoFlags)
    """The recorded command's SERVO_OUTPUT_RAW channel and PWM map, as the flags give them."""
    engage_at_s: float | None = None
    window_s: tuple[float, float] = SEGMENT_WINDOW_S
    """The metric window, s from each engaged segment's start."""
    schedule: str = PAPER_SCHEDULE.name
    """Where the log has no K1, K2: the schedule they are recomputed with (and whose envelope
    tells when the gains were clamped)."""
    max_rms_deg: float | None = None
    max_error_deg: float | None = None
    plot_columns: int = PLOT_COLUMNS
    """Columns of the plot timeline (``FlightReport.timeline``): a log of at most this many
    samples keeps each of them, a longer one the minimum and maximum of each column."""

    def __post_init__(self) -> None:
        t0, t1 = self.window_s
        if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
            raise ValueError(f"--window T0 T1 must satisfy 0 <= T0 < T1 (finite, s), got {t0:g} {t1:g}")


@dataclass
class SegmentReport:
    """One segment, and for an engaged one its metrics and clamped-schedule time."""

    segment: Segment
    metrics: Metrics | None = None
    note: str = ""
    clamped_s: float = 0.0
    clamped_why: str = ""

    def metrics_dict(self) -> dict | None:
        if self.metrics is None:
            return None
        m = self.metrics.summary()
        out = {name: m[name]["mean"] for name in METRIC_NAMES}
        out["diverged"] = bool(m["diverged_runs"])
        return out

    def to_dict(self) -> dict:
        return {**self.segment.to_dict(), "metrics": self.metrics_dict(), "note": self.note,
                "clamped_s": self.clamped_s, "clamped": self.clamped_why}


@dataclass
class FlightReport:
    """The flight on one timeline, where each series came from, and its segments; the series
    themselves as the plot's bounded timeline (``timeline``)."""

    path: str
    vehicle_sysid: int
    vehicle_reason: str
    kind: str
    sources: dict[str, str]
    samples: int
    """Samples of the timeline (true-state frames, else ATTITUDE samples)."""
    duration_s: float
    """From the first sample to the last."""
    timeline: MinMaxTimeline
    segments: list[SegmentReport]
    notes: list[str]
    summary: TlogSummary
    window_s: tuple[float, float] = SEGMENT_WINDOW_S
    vehicle_type: VehicleType = field(default_factory=VehicleType)

    @property
    def engaged(self) -> list[SegmentReport]:
        return [s for s in self.segments if s.segment.engaged]

    @property
    def not_judged(self) -> list[str]:
        """What was not judged and why, one line each."""
        return not_judged_lines(s.segment for s in self.segments)

    @property
    def engage_s(self) -> float | None:
        """The first engagement (s from the first sample), None if never engaged."""
        return self.engaged[0].segment.start_s if self.engaged else None

    def check(self, max_rms_deg: float | None = None, max_error_deg: float | None = None) -> list[str]:
        """The bounds the flight misses, one line each (empty: it passes)."""
        failures = []
        with_metrics = [s for s in self.engaged if s.metrics is not None]
        if not with_metrics and not (self.not_judged and not self.engaged):
            failures.append("no engaged segment has metrics")  # unless nothing engaged and something set aside
        for s in with_metrics:
            m, label = s.metrics_dict(), f"segment {s.segment.index} ({s.segment.mode}, t = {s.segment.start_s:.2f} s)"
            if m["diverged"]:
                failures.append(f"{label}: lost control (the watchdog rule)")
            rms, worst = m["rms_error_deg"], m["max_error_deg"]  # None: not finite (a NaN pitch in the window)
            if max_rms_deg is not None and (rms is None or not rms <= max_rms_deg):
                failures.append(f"{label}: RMS e {_fmt(rms)} deg > {max_rms_deg:g}")
            if max_error_deg is not None and (worst is None or not worst <= max_error_deg):
                failures.append(f"{label}: max e {_fmt(worst)} deg > {max_error_deg:g}")
        return failures

    def to_dict(self) -> dict:
        return {"path": self.path, "vehicle_sysid": self.vehicle_sysid, "vehicle": self.vehicle_reason,
                "vehicle_type": self.vehicle_type.describe(), "fixed_wing": self.vehicle_type.fixed_wing,
                "not_judged": self.not_judged, "kind": self.kind, "sources": self.sources,
                "samples": self.samples, "duration_s": self.duration_s,
                "engage_s": self.engage_s, "window_s": list(self.window_s),
                "segments": [s.to_dict() for s in self.segments],
                "engaged_segments": len(self.engaged), "notes": self.notes, "log": self.summary.to_dict()}


# --- what to read: the vehicle and the sources --------------------------------------------------
@dataclass
class _Plan:
    """The vehicle and each series' source, chosen from a log summary and the vehicle's parameters."""

    vehicle: int
    reason: str
    vtype: VehicleType
    pitchloop: bool
    params: dict[str, float]
    channel: ServoChannel
    chosen: dict[str, Source]

    @property
    def why(self) -> str:
        return self.vtype.not_fixed_wing()

    def reads(self) -> tuple:
        """What a pass depends on: two plans equal here read the same samples."""
        return self.vehicle, self.vtype.autopilot, self.why, self.pitchloop, self.channel, self.chosen


def _plan(summary: TlogSummary, params_of: Callable[[int, int | None], dict[str, float]],
          opts: ReportOptions) -> _Plan:
    require_records(summary)
    vehicle, reason = choose_system(summary, opts.sysid)
    vtype = vehicle_type(summary, vehicle)
    params = params_of(vehicle, vtype.autopilot) if summary.count("PARAM_VALUE", vehicle) else {}
    channel = opts.servo.channel_for(params)
    explicit_servo = opts.servo.explicit or not summary.count("HIL_ACTUATOR_CONTROLS", vehicle)
    chosen = choose_sources(summary, vehicle, opts.sim_sysid,
                            SourceChoice(servo=channel if explicit_servo else None,
                                         airframe=not vtype.not_fixed_wing()))
    return _Plan(vehicle, reason, vtype, is_pitchloop_log(summary, vehicle, opts.sim_sysid), params, channel, chosen)


@dataclass
class _Head:
    """A pass over the start of the log (or all of it, ``complete``): its summary, the PARAM_VALUE
    messages and the NAMED_VALUE_FLOAT names each system sent."""

    summary: TlogSummary
    complete: bool
    param_msgs: list | None
    named: dict[int, set[str]]

    def params_of(self, path: Path) -> Callable[[int, int | None], dict[str, float]]:
        if self.param_msgs is None:
            return lambda sysid, autopilot: log_params(path, sysid, autopilot)

        def collected(sysid: int, autopilot: int | None) -> dict[str, float]:
            params = ParamLog(sysid, autopilot)
            for msg in self.param_msgs:
                params.add(msg)
            return params.values
        return collected


def _named_value_name(msg) -> str:
    name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
    return name.rstrip("\x00")


def _head(path: Path, max_records: int | None) -> _Head:
    """The probe (``max_records``), or the whole file (its parameters read again when needed)."""
    reader = TlogReader(path, types=("PARAM_VALUE", "NAMED_VALUE_FLOAT"), max_records=max_records)
    param_msgs: list | None = [] if max_records is not None else None
    named: dict[int, set[str]] = {}
    for _, msg in reader:
        if msg.get_type() == "NAMED_VALUE_FLOAT":
            named.setdefault(msg.get_srcSystem(), set()).add(_named_value_name(msg))
        elif param_msgs is not None:
            param_msgs.append(msg)
    complete = max_records is None or reader.summary.records < max_records
    return _Head(reader.summary, complete, param_msgs, named)


PRESENCE = ("true_theta", "theta", "servo", "p_abs", "mode", *NAMED)
"""The series whose presence anywhere in the log changes what every sample is (the timeline's
base, v, air data, gains, sigma and the modes): a pass assumes them and checks at its end."""


def _expected(plan: _Plan, named: set[str] | None) -> frozenset[str]:
    """The series of ``PRESENCE`` a pass expects samples of: those whose source the plan has, of
    the NAMED_VALUE_FLOAT names those the vehicle sent (``named``; None: all)."""
    c = plan.chosen
    out = {"true_theta": "truth" in c, "theta": "attitude" in c, "servo": "servo" in c, "p_abs": "pressure" in c,
           "mode": "mode" in c or "engagement" in c}
    out.update({n: n in c and (named is None or n in named) for n in NAMED})
    return frozenset(n for n, yes in out.items() if yes)


# --- one pass: the timeline, the segments and their metrics, streamed ---------------------------
def _mode_key(mode: FlightMode | None) -> tuple | None:
    return None if mode is None else (mode.name, mode.engaged, mode.not_judged)  # arming alone is no change


class _SegmentRun:
    """A segment as its samples come: for an engaged one its running metrics, clamped time and
    which of theta, theta_c and v it had finite."""

    def __init__(self, index: int, mode: FlightMode | None, first: int, start_s: float,
                 window_s: tuple[float, float]) -> None:
        self.index, self.first, self.stop, self.start_s = index, first, first, start_s
        self.name = UNKNOWN_MODE if mode is None else mode.name
        self.engaged = mode is not None and mode.engaged
        self.not_judged = "" if mode is None else mode.not_judged
        self.key = _mode_key(mode)
        self.window_s = window_s
        self.metrics = RunningMetrics(0.0, window_s)
        self.clamped = ExactSum()
        self.clamped_any = False
        self.clamps: set[str] = set()
        self.finite = {"theta_c": False, "v": False, "theta": False}

    def add(self, sl: slice, t_s: np.ndarray, out: dict[str, np.ndarray]) -> None:
        self.stop += sl.stop - sl.start
        if not self.engaged:
            return
        clamped = out["clamped"][sl]
        if clamped.any():
            self.clamped.add(out["dt_s"][sl][clamped].tolist())
            self.clamped_any = True
            self.clamps.update(key for key, _ in CLAMPS if out[key][sl].any())
        theta_c, v, theta = out["theta_c_rad"][sl], out["v_rad"][sl], out["theta_rad"][sl]
        ok_c, ok_v = np.isfinite(theta_c), np.isfinite(v)
        for name, ok in (("theta_c", ok_c), ("v", ok_v), ("theta", np.isfinite(theta))):
            self.finite[name] = self.finite[name] or bool(ok.any())
        dtheta_c = out["dtheta_c_rad_s"][sl]
        self.metrics.add(t_s[sl] - self.start_s, theta, np.where(ok_c, theta_c, theta), out["q_rad_s"][sl],
                         np.where(np.isfinite(dtheta_c), dtheta_c, 0.0), np.where(ok_v, v, 0.0))

    def report(self, end_s: float, truth: bool) -> SegmentReport:
        seg = Segment(self.index, self.name, self.engaged, self.start_s, end_s, self.first, self.stop, self.not_judged)
        rep = SegmentReport(seg)
        if not self.engaged:
            return rep
        if self.clamped_any:
            rep.clamped_s = float(self.clamped.value())
            parts = [label for key, label in CLAMPS if key in self.clamps]
            rep.clamped_why = ", ".join(parts) + " the schedule's envelope"
        if not self.finite["theta_c"]:
            rep.note = "no pitch command in the log: tracking metrics need theta_c"
        elif not self.finite["v"]:
            rep.note = "no servo output or command in the log: metrics need one"
        elif not self.finite["theta"]:
            rep.note = "no finite pitch in the segment (NaN or inf throughout): no metrics"
        else:
            self._metrics(rep, truth)
        return rep

    def _metrics(self, rep: SegmentReport, truth: bool) -> None:
        w0, w1 = self.window_s
        try:
            rep.metrics = self.metrics.result()
        except ValueError as exc:
            rep.note = f"no metrics: {exc} (the segment lasts {rep.segment.duration_s:.2f} s; see --window)"
            return
        what = "the true state" if truth else "the measured attitude and the command (not the true state)"
        rep.note = f"tracking metrics from {what}, t in [{w0:g}, {w1:g}] s of the segment"
        last_s = self.metrics.last_t_s
        if last_s < w1:
            rep.note += (f", cut short: the segment's last sample is at {last_s:.2f} s, so they cover "
                         f"[{w0:g}, {last_s:.2f}] s only")


class _Pass:
    """One streaming pass over the log with a plan: messages -> named samples (``SignalDecoder``)
    -> one timeline (``HoldAligner``) -> per block the derived series, the plot's bounded
    timeline and the running segments. ``present``: the ``PRESENCE`` series it takes the log to have."""

    def __init__(self, path: Path, plan: _Plan, present: frozenset[str], opts: ReportOptions) -> None:
        self.path, self.plan, self.present, self.opts = path, plan, present, opts
        self.truth = "true_theta" in present
        self.aligner = HoldAligner("true_theta" if self.truth else "theta", HELD, ("mode",), self._on_block)
        self.timeline = MinMaxTimeline(PLOT_SERIES, PLOT_FLAGS, opts.plot_columns)
        self.schedule: GainSchedule = load_schedule(opts.schedule)
        self.lam = ParamTable(opts.params, schedule_specs(opts.schedule), check_region=False)["PTCH_LAMBDA"]
        self.params = ParamLog(plan.vehicle, plan.vtype.autopilot)
        self.summary: TlogSummary | None = None
        self.segments: list[SegmentReport] = []
        self.samples, self.last_s = 0, 0.0
        self.gains_recomputed = False
        self._run: _SegmentRun | None = None
        self._waiting: HeldBlock | None = None
        self._base_us: int | None = None
        why = plan.why
        self._constant_mode = FlightMode("(no mode in the log)", True, not why, why)
        self._before = FlightMode("before --engage-at", False, False, why)
        self._after = FlightMode("--engage-at", True, not why, why)

    def read(self) -> None:
        decoder = SignalDecoder(self.plan.chosen, self.plan.channel)
        types, sysids = frozenset(decoder.types), frozenset(decoder.sysids)
        reader = TlogReader(self.path, types=types | {"PARAM_VALUE"}, sysids=sysids | {self.plan.vehicle})
        self.summary = reader.summary
        add, components, decode, param = self.aligner.add, COMPONENTS, decoder.decode, self.params.add
        decode_params = "PARAM_VALUE" in types
        for _, msg in reader:
            if msg._header.srcSystem not in sysids:
                if msg.get_type() == "PARAM_VALUE":
                    param(msg)
                continue
            if msg.get_type() == "PARAM_VALUE":
                param(msg)
                if not decode_params:
                    continue
            for t_us, name, value in decode(msg):
                parts = components.get(name)
                if parts is None:
                    add(name, t_us, value)
                else:
                    for part, v in zip(parts, value, strict=True):
                        add(part, t_us, v)
        self.aligner.finish()
        if self._waiting is not None:
            self._process(self._waiting, None)
            self._waiting = None
        if self._run is not None:
            self.segments.append(self._run.report(self.last_s, self.truth))
            self._run = None

    def seen(self) -> frozenset[str]:
        return frozenset(n for n in PRESENCE if self.aligner.seen(n))

    # --- per block ---------------------------------------------------------------------------
    def _on_block(self, blk: HeldBlock) -> None:
        """Blocks wait for the next one: a sample's dt is the time to the next sample."""
        if self._waiting is not None:
            self._process(self._waiting, int(blk.t_us[0]))
        self._waiting = blk

    def _process(self, blk: HeldBlock, next_us: int | None) -> None:
        if self._base_us is None:
            self._base_us = int(blk.t_us[0])
        base = self._base_us
        t_s = (blk.t_us - base) / 1e6
        out = self._series(blk.values)
        out["dt_s"] = np.diff(t_s, append=t_s[-1] if next_us is None else (next_us - base) / 1e6)
        modes = self._modes(blk, t_s)
        out["engaged"] = engaged = np.array([m is not None and m.engaged for m in modes], dtype=bool)
        if "sigma" in self.present:
            out["sigma"] = blk.values["sigma"]
        else:
            sigma = (self.lam * (out["theta_meas_rad"] - out["theta_c_rad"])
                     + (out["q_meas_rad_s"] - out["dtheta_c_rad_s"]))
            out["sigma"] = np.where(engaged, sigma, np.nan)
        self.timeline.add(t_s, {k: out[k] for k in PLOT_SERIES + PLOT_FLAGS})
        self._cut(t_s, modes, out)
        self.samples += t_s.size
        self.last_s = float(t_s[-1])

    def _series(self, v: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out: dict[str, np.ndarray] = {}
        if self.truth:
            out["theta_rad"], out["q_rad_s"] = v["true_theta"], v["true_q"]
        else:
            out["theta_rad"], out["q_rad_s"] = v["theta"], v["q"]
        out["theta_meas_rad"], out["q_meas_rad_s"] = v["theta"], v["q"]
        out["u_rad"] = v["command"]
        out["v_rad"] = v["servo"] if "servo" in self.present else out["u_rad"]
        out["theta_c_rad"], out["dtheta_c_rad_s"] = v["theta_c"], v["dtheta_c"]
        self._air_data(v, out)
        return out

    def _air_data(self, v: dict[str, np.ndarray], out: dict[str, np.ndarray]) -> None:
        """p, Mach and K1, K2: logged (NAMED_VALUE_FLOAT) or recomputed."""
        present, n = self.present, v["theta"].size
        recomputed = None
        if "p_abs" in present:
            p_abs, p_diff = v["p_abs"], v["p_diff"]
            temp_k = units.cdegc_to_k(v["temp"])
            ok = np.isfinite(p_abs) & np.isfinite(p_diff) & np.isfinite(temp_k) & (p_abs > 0) & (p_diff >= 0)
            recomputed = (np.full(n, np.nan), np.full(n, np.nan))
            if ok.any():
                air = compute_air_data(p_abs[ok], p_diff[ok], temp_k[ok])
                recomputed[0][ok], recomputed[1][ok] = air.p_psf, air.mach
        for name, k in (("p_psf", 0), ("mach", 1)):
            if name in present:
                out[name] = v[name]
            else:
                out[name] = recomputed[k] if recomputed is not None else np.full(n, np.nan)
        ok = np.isfinite(out["p_psf"]) & np.isfinite(out["mach"])
        if ok.any():
            self.gains_recomputed = True
            g = self.schedule.gains(out["p_psf"][ok], out["mach"][ok])
        for name in ("K1", "K2"):
            if name in present:
                out[name] = v[name]
            else:
                out[name] = np.full(n, np.nan)
                if ok.any():
                    out[name][ok] = g.K1 if name == "K1" else g.K2
        (p_lo, p_hi), (m_lo, m_hi) = self.schedule.p_range_psf, self.schedule.mach_range
        p, m = out["p_psf"], out["mach"]
        with np.errstate(invalid="ignore"):
            out["clamp_p_low"] = p < p_lo - REPORT_MARGIN_P_PSF
            out["clamp_p_high"] = p > p_hi + REPORT_MARGIN_P_PSF
            out["clamp_m_low"] = m < m_lo - REPORT_MARGIN_MACH
            out["clamp_m_high"] = m > m_hi + REPORT_MARGIN_MACH
        out["clamped"] = out["clamp_p_low"] | out["clamp_p_high"] | out["clamp_m_low"] | out["clamp_m_high"]

    def _modes(self, blk: HeldBlock, t_s: np.ndarray) -> list[FlightMode | None]:
        """The mode at each sample: from ``--engage-at``, the log, or one for the whole flight."""
        engage_at_s = self.opts.engage_at_s
        if engage_at_s is not None:
            before, after = self._before, self._after
            return [after if t >= engage_at_s - 1e-9 else before for t in t_s.tolist()]
        if "mode" in self.present:
            return blk.objects["mode"]
        return [self._constant_mode] * t_s.size

    def _cut(self, t_s: np.ndarray, modes: list[FlightMode | None], out: dict[str, np.ndarray]) -> None:
        """Cut where the mode's name or engagement changes (``tools.logs.signals.segments``, streamed)."""
        n, i = len(modes), 0
        while i < n:
            mode = modes[i]
            key = _mode_key(mode)
            j = i + 1
            while j < n and (modes[j] is mode or _mode_key(modes[j]) == key):
                j += 1
            if self._run is None or key != self._run.key:
                if self._run is not None:
                    self.segments.append(self._run.report(float(t_s[i]), self.truth))
                self._run = _SegmentRun(len(self.segments), mode, self.samples + i, float(t_s[i]), self.opts.window_s)
            self._run.add(slice(i, j), t_s, out)
            i = j

    # --- the report ----------------------------------------------------------------------------
    def report(self, plan: _Plan) -> FlightReport:
        opts, present = self.opts, self.present
        if opts.engage_at_s is not None and opts.engage_at_s > self.last_s:
            raise ValueError(f"--engage-at {opts.engage_at_s:g} s is after the log's last sample, at "
                             f"{self.last_s:.2f} s from the first")
        how = {name: src.how for name, src in plan.chosen.items()}
        sources = {"theta, q": how["truth"] if self.truth else "measured: " + how["attitude"] + " (no SIM_STATE)",
                   "command u": how.get("command", "none in the log"),
                   "servo v": ("ACTUATOR_OUTPUT_STATUS actuator[0]" if "servo" in present
                               else "the command (no ACTUATOR_OUTPUT_STATUS)"),
                   "theta_c, dtheta_c": how.get("target", "none in the log")}
        air = "recomputed from SCALED_PRESSURE (autopilot.core.air_data)" if "p_abs" in present else "none in the log"
        for name, label in (("p_psf", "p"), ("mach", "Mach")):
            sources[label] = how[name] if name in present else air
        for name in ("K1", "K2"):
            sources[name] = how[name] if name in present else (
                f"recomputed: schedule {self.schedule.name} at (p, Mach), the basis of eqs. (19)-(20)"
                if self.gains_recomputed else "none in the log")
        sources["segments"] = self._segments_source(how)
        sources["sigma"] = how["sigma"] if "sigma" in present else (
            f"recomputed by eq. (12) with PTCH_LAMBDA = {self.lam:g} from the measured ATTITUDE and theta_c, "
            "while engaged")
        notes = [f"{len(plan.params)} parameters in the log (PARAM_VALUE)"] if plan.params else []
        if plan.why:
            for name in NOT_READ:
                sources.pop(name, None)
            sources[", ".join(NOT_READ)] = (f"not read: {plan.why}: its outputs are no elevator, its pressure "
                                            "no air data")
        return FlightReport(str(self.path), plan.vehicle, plan.reason, "pitchloop" if plan.pitchloop else "foreign",
                            sources, self.samples, self.last_s, self.timeline, self.segments, notes, self.summary,
                            tuple(opts.window_s), plan.vtype)

    def _segments_source(self, how: dict[str, str]) -> str:
        if self.opts.engage_at_s is not None:
            return f"--engage-at {self.opts.engage_at_s:g} s: before it not engaged, engaged from it on"
        if "mode" in self.present:
            return "mode and engagement: " + (how["engagement"] + ", and " if "engagement" in how else "") \
                + how["mode"]
        why = self.plan.why
        return ("one segment" + ("" if why else ", taken as engaged") + ": " + (
            f"{how['mode']} (a HEARTBEAT has no time) cannot be placed: that system sends no timed message"
            if "mode" in how else "the log has no HEARTBEAT of the vehicle"))


def build_report(path: str | Path, opts: ReportOptions | None = None) -> FlightReport:
    """The report of the tlog at ``path``, with metrics per engaged segment, read in one streaming
    pass after a probe of the file's start; memory bounded whatever the log's length.

    The probe's choice of vehicle and sources (and which series the log has) is checked at the
    end of the pass against the whole file's; where it differs the file is read again with the
    whole file's, so the report is the one a full scan first would give."""
    opts = opts or ReportOptions()
    path = Path(path)
    head = _head(path, PROBE_RECORDS)
    plan = None
    try:
        plan = _plan(head.summary, head.params_of(path), opts)
    except (TlogError, ValueError):
        if head.complete:
            raise
    if plan is None:  # the probe did not see what the options name: choose from the whole file
        head = _head(path, None)
        plan = _plan(head.summary, head.params_of(path), opts)
    present = _expected(plan, head.named.get(plan.vehicle, set()))
    complete = head.complete
    for _ in range(MAX_PASSES):
        run = _Pass(path, plan, present, opts)
        run.read()
        final = plan if complete else _plan(run.summary, _params_after(path, run), opts)
        seen = run.seen()
        if final.reads() == plan.reads():
            if not seen & {"true_theta", "theta"}:
                raise ValueError(f"{path}: neither SIM_STATE nor ATTITUDE: no pitch to report on")
            if seen == present:
                return run.report(final)
            present = seen
        else:
            present = _expected(final, None)
        plan, complete = final, True
    raise ValueError(f"{path}: the report's sources did not settle in {MAX_PASSES} passes")


def _params_after(path: Path, run: _Pass) -> Callable[[int, int | None], dict[str, float]]:
    """The vehicle's parameters as the pass collected them, or read again for another vehicle."""
    def params_of(sysid: int, autopilot: int | None) -> dict[str, float]:
        if (sysid, autopilot) == (run.plan.vehicle, run.plan.vtype.autopilot):
            return run.params.values
        return log_params(path, sysid, autopilot)
    return params_of


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)
