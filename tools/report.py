"""A recorded flight cut into mode segments, each engaged one with its metrics (``build_report``:
``ReportOptions`` in, ``FlightReport`` out; ``pitchloop report TLOG`` parses and prints in
``tools/cli/report.py``).
Details: docs/user_guide.md, section "Module notes: tools/report.py".
"""

from __future__ import annotations

import math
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
from tools.logs.reader import TlogReader, TlogSummary, choose_system, require_records, scan
from tools.logs.signals import (
    FlightMode,
    Segment,
    ServoFlags,
    SignalDecoder,
    SourceChoice,
    VehicleType,
    choose_sources,
    is_pitchloop_log,
    log_params,
    not_judged_lines,
    segments,
    vehicle_type,
)
from tools.metrics import METRIC_NAMES, SEGMENT_WINDOW_S, Metrics, compute_metrics

COMPONENTS = {"attitude": ("theta", "q"), "truth": ("true_theta", "true_q"),
              "pressure": ("p_abs", "p_diff", "temp"), "hud": ("airspeed", "alt", "climb"),
              "target": ("theta_c", "dtheta_c")}
"""Tuple-valued signals, split into one series per component."""
NOT_READ = ("command u", "servo v", "p", "Mach", "K1", "K2", "sigma")
"""What a report does not read of a vehicle that is not a fixed wing (``SourceChoice.airframe``)."""


class _Series:
    """Samples (t_us, value) of one quantity, appended in log order."""

    def __init__(self) -> None:
        self.t_us: list[int] = []
        self.values: list = []

    def add(self, t_us: int, value) -> None:
        """A sample at the time of the last one replaces it: a resent frame is one sample."""
        if self.t_us and self.t_us[-1] == t_us:
            self.values[-1] = value
            return
        self.t_us.append(t_us)
        self.values.append(value)

    def __len__(self) -> int:
        return len(self.t_us)

    def _index(self, t_us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ts = np.asarray(self.t_us, dtype=np.int64)
        order = np.argsort(ts, kind="stable")  # a clock that went back: keep the order of arrival stable
        idx = np.searchsorted(ts[order], t_us, side="right") - 1
        return order[np.clip(idx, 0, None)], idx >= 0

    def hold_at(self, t_us: np.ndarray) -> np.ndarray:
        """Zero-order hold at ``t_us``: the latest sample at or before each time (NaN before the first)."""
        if not self.t_us:
            return np.full(t_us.shape, np.nan)
        pick, ok = self._index(t_us)
        values = np.array([math.nan if v is None else v for v in self.values], dtype=float)
        return np.where(ok, values[pick], np.nan)

    def hold_objects(self, t_us: np.ndarray) -> list:
        """The same for values that are not numbers (None before the first)."""
        if not self.t_us:
            return [None] * t_us.size
        pick, ok = self._index(t_us)
        return [self.values[i] if good else None for i, good in zip(pick.tolist(), ok.tolist(), strict=True)]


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
    """The flight on one timeline, where each series came from, and its segments."""

    path: str
    vehicle_sysid: int
    vehicle_reason: str
    kind: str
    sources: dict[str, str]
    time_s: np.ndarray
    series: dict[str, np.ndarray]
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
                "samples": int(self.time_s.size),
                "duration_s": float(self.time_s[-1] - self.time_s[0]) if self.time_s.size else 0.0,
                "engage_s": self.engage_s, "window_s": list(self.window_s),
                "segments": [s.to_dict() for s in self.segments],
                "engaged_segments": len(self.engaged), "notes": self.notes, "log": self.summary.to_dict()}


# --- reading --------------------------------------------------------------------------------
def _read(path: Path, decoder: SignalDecoder) -> tuple[dict[str, _Series], TlogSummary]:
    series: dict[str, _Series] = {}
    reader = TlogReader(path, types=decoder.types, sysids=decoder.sysids)
    for _, msg in reader:
        for t_us, name, value in decoder.decode(msg):
            if name in COMPONENTS:
                for part, v in zip(COMPONENTS[name], value, strict=True):
                    series.setdefault(part, _Series()).add(t_us, v)
            else:
                series.setdefault(name, _Series()).add(t_us, value)
    return series, reader.summary


def _timeline(path: Path, s: dict[str, _Series]) -> tuple[np.ndarray, bool]:
    if len(s.get("true_theta", ())):
        return np.asarray(s["true_theta"].t_us, dtype=np.int64), True
    if len(s.get("theta", ())):
        return np.asarray(s["theta"].t_us, dtype=np.int64), False
    raise ValueError(f"{path}: neither SIM_STATE nor ATTITUDE: no pitch to report on")


def _held(s: dict[str, _Series], name: str, base: np.ndarray) -> np.ndarray:
    return s[name].hold_at(base) if name in s else np.full(base.shape, np.nan)


def _air_data(s: dict[str, _Series], base: np.ndarray, out: dict, sources: dict, how: dict,
              schedule: GainSchedule) -> None:
    """p, Mach and K1, K2: logged (NAMED_VALUE_FLOAT) or recomputed."""
    recomputed = None
    if "p_abs" in s:
        p_abs, p_diff = s["p_abs"].hold_at(base), s["p_diff"].hold_at(base)
        temp_k = units.cdegc_to_k(s["temp"].hold_at(base))
        ok = np.isfinite(p_abs) & np.isfinite(p_diff) & np.isfinite(temp_k) & (p_abs > 0) & (p_diff >= 0)
        recomputed = (np.full(base.shape, np.nan), np.full(base.shape, np.nan))
        if ok.any():
            air = compute_air_data(p_abs[ok], p_diff[ok], temp_k[ok])
            recomputed[0][ok], recomputed[1][ok] = air.p_psf, air.mach
    for name, label, k in (("p_psf", "p", 0), ("mach", "Mach", 1)):
        if name in s:
            out[name], sources[label] = s[name].hold_at(base), how[name]
        elif recomputed is not None:
            out[name], sources[label] = recomputed[k], "recomputed from SCALED_PRESSURE (autopilot.core.air_data)"
        else:
            out[name], sources[label] = np.full(base.shape, np.nan), "none in the log"
    ok = np.isfinite(out["p_psf"]) & np.isfinite(out["mach"])
    g = schedule.gains(out["p_psf"][ok], out["mach"][ok])
    for name in ("K1", "K2"):
        if name in s:
            out[name], sources[name] = s[name].hold_at(base), how[name]
        else:
            out[name] = np.full(base.shape, np.nan)
            out[name][ok] = g.K1 if name == "K1" else g.K2
            sources[name] = (f"recomputed: schedule {schedule.name} at (p, Mach), the basis of eqs. (19)-(20)"
                             if ok.any() else "none in the log")
    (p_lo, p_hi), (m_lo, m_hi) = schedule.p_range_psf, schedule.mach_range
    p, m = out["p_psf"], out["mach"]
    with np.errstate(invalid="ignore"):
        out["clamp_p_low"] = p < p_lo - REPORT_MARGIN_P_PSF
        out["clamp_p_high"] = p > p_hi + REPORT_MARGIN_P_PSF
        out["clamp_m_low"] = m < m_lo - REPORT_MARGIN_MACH
        out["clamp_m_high"] = m > m_hi + REPORT_MARGIN_MACH
    out["clamped"] = out["clamp_p_low"] | out["clamp_p_high"] | out["clamp_m_low"] | out["clamp_m_high"]


def _modes(s: dict[str, _Series], base: np.ndarray, t_s: np.ndarray, opts: ReportOptions,
           sources: dict, how: dict, why: str) -> list[FlightMode | None]:
    """The mode at each sample; ``why``: the vehicle is no fixed wing (``--engage-at`` engages nothing)."""
    if opts.engage_at_s is not None:
        if opts.engage_at_s > t_s[-1]:
            raise ValueError(f"--engage-at {opts.engage_at_s:g} s is after the log's last sample, at "
                             f"{t_s[-1]:.2f} s from the first")
        sources["segments"] = f"--engage-at {opts.engage_at_s:g} s: before it not engaged, engaged from it on"
        before = FlightMode("before --engage-at", False, False, why)
        after = FlightMode("--engage-at", True, not why, why)
        return [after if t >= opts.engage_at_s - 1e-9 else before for t in t_s.tolist()]
    if "mode" in s:
        sources["segments"] = "mode and engagement: " + (how["engagement"] + ", and " if "engagement" in how else "") \
            + how["mode"]
        return s["mode"].hold_objects(base)
    sources["segments"] = ("one segment" + ("" if why else ", taken as engaged") + ": " + (
        f"{how['mode']} (a HEARTBEAT has no time) cannot be placed: that system sends no timed message"
        if "mode" in how else "the log has no HEARTBEAT of the vehicle"))
    return [FlightMode("(no mode in the log)", True, not why, why)] * base.size


def _segment_report(seg: Segment, t_s: np.ndarray, out: dict, window_s: tuple[float, float],
                    truth: bool) -> SegmentReport:
    rep = SegmentReport(seg)
    if not seg.engaged:
        return rep
    sl = slice(seg.first, seg.stop)
    t = t_s[sl] - seg.start_s
    clamped = out["clamped"][sl]
    if clamped.any():
        rep.clamped_s = float(out["dt_s"][sl][clamped].sum())
        parts = [label for key, label in (("clamp_p_low", "p below"), ("clamp_p_high", "p above"),
                                          ("clamp_m_low", "Mach below"), ("clamp_m_high", "Mach above"))
                 if out[key][sl].any()]
        rep.clamped_why = ", ".join(parts) + " the schedule's envelope"
    theta_c = out["theta_c_rad"][sl]
    v = out["v_rad"][sl]
    if not np.isfinite(theta_c).any():
        rep.note = "no pitch command in the log: tracking metrics need theta_c"
        return rep
    if not np.isfinite(v).any():
        rep.note = "no servo output or command in the log: metrics need one"
        return rep
    theta = out["theta_rad"][sl]
    if not np.isfinite(theta).any():
        rep.note = "no finite pitch in the segment (NaN or inf throughout): no metrics"
        return rep
    theta_c = np.where(np.isfinite(theta_c), theta_c, theta)
    dtheta_c = out["dtheta_c_rad_s"][sl]
    dtheta_c = np.where(np.isfinite(dtheta_c), dtheta_c, 0.0)
    try:
        rep.metrics = compute_metrics(t, theta, theta_c, out["q_rad_s"][sl], dtheta_c,
                                      np.where(np.isfinite(v), v, 0.0), 0.0, window_s)
    except ValueError as exc:
        rep.note = f"no metrics: {exc} (the segment lasts {seg.duration_s:.2f} s; see --window)"
        return rep
    what = "the true state" if truth else "the measured attitude and the command (not the true state)"
    rep.note = f"tracking metrics from {what}, t in [{window_s[0]:g}, {window_s[1]:g}] s of the segment"
    if t[-1] < window_s[1]:
        rep.note += (f", cut short: the segment's last sample is at {t[-1]:.2f} s, so they cover "
                     f"[{window_s[0]:g}, {t[-1]:.2f}] s only")
    return rep


def build_report(path: str | Path, opts: ReportOptions | None = None) -> FlightReport:
    """Read the tlog once and assemble the report, with metrics per engaged segment."""
    opts = opts or ReportOptions()
    path = Path(path)
    head = scan(path)
    require_records(head)
    vehicle, reason = choose_system(head, opts.sysid)
    vtype = vehicle_type(head, vehicle)
    why = vtype.not_fixed_wing()
    pitchloop = is_pitchloop_log(head, vehicle, opts.sim_sysid)
    params = log_params(path, vehicle, vtype.autopilot) if head.count("PARAM_VALUE", vehicle) else {}
    channel = opts.servo.channel_for(params)
    explicit_servo = opts.servo.explicit or not head.count("HIL_ACTUATOR_CONTROLS", vehicle)
    chosen = choose_sources(head, vehicle, opts.sim_sysid,
                            SourceChoice(servo=channel if explicit_servo else None, airframe=not why))
    how = {name: src.how for name, src in chosen.items()}
    series, summary = _read(path, SignalDecoder(chosen, channel))
    sources: dict[str, str] = {}
    base, truth = _timeline(path, series)
    t_s = (base - int(base[0])) / 1e6
    out: dict[str, np.ndarray] = {"dt_s": np.diff(t_s, append=t_s[-1])}
    if truth:
        out["theta_rad"], out["q_rad_s"] = series["true_theta"].hold_at(base), series["true_q"].hold_at(base)
        sources["theta, q"] = how["truth"]
    else:
        out["theta_rad"], out["q_rad_s"] = _held(series, "theta", base), _held(series, "q", base)
        sources["theta, q"] = "measured: " + how["attitude"] + " (no SIM_STATE)"
    out["theta_meas_rad"], out["q_meas_rad_s"] = _held(series, "theta", base), _held(series, "q", base)
    out["u_rad"] = _held(series, "command", base)
    sources["command u"] = how.get("command", "none in the log")
    if "servo" in series:
        out["v_rad"], sources["servo v"] = series["servo"].hold_at(base), "ACTUATOR_OUTPUT_STATUS actuator[0]"
    else:
        out["v_rad"], sources["servo v"] = out["u_rad"], "the command (no ACTUATOR_OUTPUT_STATUS)"
    out["theta_c_rad"], out["dtheta_c_rad_s"] = _held(series, "theta_c", base), _held(series, "dtheta_c", base)
    sources["theta_c, dtheta_c"] = how.get("target", "none in the log")
    schedule = load_schedule(opts.schedule)
    _air_data(series, base, out, sources, how, schedule)
    modes = _modes(series, base, t_s, opts, sources, how, why)
    out["engaged"] = np.array([m is not None and m.engaged for m in modes], dtype=bool)
    lam = ParamTable(opts.params, schedule_specs(opts.schedule), check_region=False)["PTCH_LAMBDA"]
    if "sigma" in series:
        out["sigma"], sources["sigma"] = series["sigma"].hold_at(base), how["sigma"]
    else:
        sigma = lam * (out["theta_meas_rad"] - out["theta_c_rad"]) + (out["q_meas_rad_s"] - out["dtheta_c_rad_s"])
        out["sigma"] = np.where(out["engaged"], sigma, np.nan)
        sources["sigma"] = (f"recomputed by eq. (12) with PTCH_LAMBDA = {lam:g} from the measured ATTITUDE "
                            "and theta_c, while engaged")
    segs = [_segment_report(seg, t_s, out, opts.window_s, truth) for seg in segments(t_s, modes)]
    notes = []
    if params:
        notes.append(f"{len(params)} parameters in the log (PARAM_VALUE)")
    if why:
        for name in NOT_READ:
            sources.pop(name, None)
        sources[", ".join(NOT_READ)] = f"not read: {why}: its outputs are no elevator, its pressure no air data"
    return FlightReport(str(path), vehicle, reason, "pitchloop" if pitchloop else "foreign", sources, t_s, out,
                        segs, notes, summary, tuple(opts.window_s), vtype)


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)
