"""``pitchloop report TLOG``: tracking metrics, a multi-panel plot and a JSON summary of a flight.

The metrics are the issue-2 definitions (``tools.metrics.compute_metrics``), computed from
what the log holds, and the report says which source each quantity came from:

- theta, q: the true state (SIM_STATE pitch, ygyro) when the log has it, as a pitchloop
  sim-link tlog does; else the measured ATTITUDE pitch, pitchspeed.
- servo v: ACTUATOR_OUTPUT_STATUS actuator[0] when present, else the command.
- theta_c, dtheta_c/dt: HIL_ACTUATOR_CONTROLS controls[3], [4] of a pitchloop tlog, else
  ATTITUDE_TARGET (quaternion pitch, body_pitch_rate), else NAV_CONTROLLER_OUTPUT nav_pitch.
- command u: HIL_ACTUATOR_CONTROLS controls[1] x 0.446 rad, else SERVO_OUTPUT_RAW.
- sigma, K1, K2, p, Mach: NAMED_VALUE_FLOAT when the log has them (a ground-station tlog);
  else recomputed: air data from SCALED_PRESSURE (``autopilot.core.air_data``), K1, K2 by the
  fits (19)-(20) (``autopilot.scheduler``, or ``--schedule``), sigma by eq. (12) with PTCH_LAMBDA
  from the measured pitch and rate the controller saw.

Every series is put on one timeline (the true-state frames, else the ATTITUDE samples) by
zero-order hold on the sender's boot clock; times are seconds from the first sample.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.core import cli_args, units
from autopilot.core.air_data import compute_air_data
from autopilot.core.geometry import pitch_from_quaternion
from autopilot.params import ParamTable, parse_overrides, schedule_specs
from autopilot.scheduler import PAPER_SCHEDULE, load_schedule
from autopilot.wire.frames import SERVO_LIMIT_RAD
from autopilot.wire.link import MAVLINK
from autopilot.wire.sim_link import CONTROL_DTHETA_C, CONTROL_THETA_C, CONTROL_U, SIM_SYSTEM_ID
from tools.metrics import METRIC_NAMES, WINDOW_S, Metrics, compute_metrics
from tools.replay import PWM_UNUSED, check_servo_channel, is_pitchloop_log, pwm_to_rad, warn_log
from tools.tlog import BootClock, TlogReader, TlogSummary, choose_system, require_records, scan

REPORT_TYPES = ("SIM_STATE", "ACTUATOR_OUTPUT_STATUS", "ATTITUDE", "SCALED_PRESSURE", "VFR_HUD",
                "HIL_ACTUATOR_CONTROLS", "SERVO_OUTPUT_RAW", "ATTITUDE_TARGET", "NAV_CONTROLLER_OUTPUT",
                "NAMED_VALUE_FLOAT", "HEARTBEAT")
NAMED = {"sigma": "sigma", "K1": "K1", "K2": "K2", "p_psf": "p_psf", "mach": "mach"}
"""Series name -> NAMED_VALUE_FLOAT name (what pitchloop's ground-station link sends)."""
ARMED = MAVLINK.MAV_MODE_FLAG_SAFETY_ARMED


class _Series:
    """Samples (t_us, value) of one quantity, appended in log order."""

    def __init__(self) -> None:
        self.t_us: list[int] = []
        self.values: list[float] = []

    def add(self, t_us: int, value: float) -> None:
        """A sample at the time of the last one replaces it: a resent frame is one sample."""
        if self.t_us and self.t_us[-1] == t_us:
            self.values[-1] = value
            return
        self.t_us.append(t_us)
        self.values.append(value)

    def __len__(self) -> int:
        return len(self.t_us)

    def hold_at(self, t_us: np.ndarray) -> np.ndarray:
        """Zero-order hold at ``t_us``: the latest sample at or before each time (NaN before the first)."""
        if not self.t_us:
            return np.full(t_us.shape, np.nan)
        ts = np.asarray(self.t_us, dtype=np.int64)
        vs = np.asarray(self.values, dtype=float)
        if np.any(np.diff(ts) < 0):  # a clock that went back: keep the order of arrival stable
            order = np.argsort(ts, kind="stable")
            ts, vs = ts[order], vs[order]
        idx = np.searchsorted(ts, t_us, side="right") - 1
        out = vs[np.clip(idx, 0, None)]
        return np.where(idx >= 0, out, np.nan)


@dataclass
class ReportOptions:
    sysid: int | None = None
    sim_sysid: int = SIM_SYSTEM_ID
    params: dict[str, float] = field(default_factory=dict)
    channel: int | None = None
    pwm_min_us: float = 1000.0
    pwm_max_us: float = 2000.0
    pwm_trim_us: float | None = None
    engage_at_s: float | None = None
    window_s: tuple[float, float] = WINDOW_S
    schedule: str = PAPER_SCHEDULE.name
    """Where the log has no K1, K2: the schedule they are recomputed with."""

    def __post_init__(self) -> None:
        check_servo_channel(self.channel, self.pwm_min_us, self.trim_us, self.pwm_max_us)
        t0, t1 = self.window_s
        if not (math.isfinite(t0) and math.isfinite(t1) and 0.0 <= t0 < t1):
            raise ValueError(f"--window T0 T1 must satisfy 0 <= T0 < T1 (finite, s), got {t0:g} {t1:g}")

    @property
    def trim_us(self) -> float:
        return self.pwm_trim_us if self.pwm_trim_us is not None else 0.5 * (self.pwm_min_us + self.pwm_max_us)


@dataclass
class FlightReport:
    """The flight on one timeline, where each series came from, and the metrics."""

    path: str
    vehicle_sysid: int
    vehicle_reason: str
    kind: str
    sources: dict[str, str]
    time_s: np.ndarray
    series: dict[str, np.ndarray]
    engage_s: float | None
    metrics: Metrics | None
    metrics_note: str
    notes: list[str]
    summary: TlogSummary

    def metrics_summary(self) -> dict | None:
        return None if self.metrics is None else self.metrics.summary()

    def to_dict(self) -> dict:
        m = self.metrics_summary()
        metrics = None
        if m is not None:
            metrics = {name: m[name]["mean"] for name in METRIC_NAMES}
            metrics["diverged"] = bool(m["diverged_runs"])
        return {"path": self.path, "vehicle_sysid": self.vehicle_sysid, "vehicle": self.vehicle_reason,
                "kind": self.kind, "sources": self.sources, "samples": int(self.time_s.size),
                "duration_s": float(self.time_s[-1] - self.time_s[0]) if self.time_s.size else 0.0,
                "engage_s": self.engage_s, "metrics": metrics, "metrics_note": self.metrics_note,
                "notes": self.notes, "log": self.summary.to_dict()}


def _pick(summary: TlogSummary, name: str, vehicle: int, sim_sysid: int) -> int | None:
    """Who sends ``name``: the vehicle, else the simulator id, else the busiest sender."""
    for sysid in (vehicle, sim_sysid):
        if summary.count(name, sysid):
            return sysid
    senders = summary.senders(name)
    return senders[0] if senders else None


def build_report(path: str | Path, opts: ReportOptions | None = None) -> FlightReport:  # noqa: C901 - one pass
    """Read the tlog once and assemble the report (metrics where the log allows them)."""
    opts = opts or ReportOptions()
    path = Path(path)
    head = scan(path)
    require_records(head)
    vehicle, reason = choose_system(head, opts.sysid)
    pitchloop = is_pitchloop_log(head, vehicle, opts.sim_sysid)
    src = {name: _pick(head, name, vehicle, opts.sim_sysid) for name in REPORT_TYPES}
    truth = src["SIM_STATE"] is not None
    att_sender = src["ATTITUDE"]
    if not truth and att_sender is None:
        raise ValueError(f"{path}: neither SIM_STATE nor ATTITUDE: no pitch to report on")
    sources: dict[str, str] = {}
    notes: list[str] = []
    reader = TlogReader(path, types=REPORT_TYPES, sysids={s for s in src.values() if s is not None})
    clock = BootClock()
    s = {name: _Series() for name in ("true_theta", "true_q", "v", "theta", "q", "p_abs", "p_diff", "temp",
                                      "hil_u", "hil_theta_c", "hil_dtheta_c", "hil_armed", "servo_u",
                                      "tgt_theta_c", "tgt_dtheta_c", "nav_theta_c", "armed", *NAMED)}
    pending_truth: dict[int, tuple[float, float]] = {}
    channel = opts.channel or 2
    servo_field = f"servo{channel}_raw"
    for _, msg in reader:
        kind = msg.get_type()
        sysid = msg.get_srcSystem()
        if kind == "SIM_STATE":
            if sysid == src["SIM_STATE"]:
                pending_truth[sysid] = (msg.pitch, msg.ygyro)
            continue
        truth_wait = pending_truth.pop(sysid, None)
        if truth_wait is not None and kind != "ACTUATOR_OUTPUT_STATUS":
            t_prev = clock.latest_us.get(sysid)  # no AOS follows: the SIM_STATE's time is the sender's latest
            if t_prev is not None:
                s["true_theta"].add(t_prev, truth_wait[0])
                s["true_q"].add(t_prev, truth_wait[1])
        t_us = clock.stamp(msg)
        if t_us is None or sysid != src.get(kind, sysid):
            continue
        if kind == "ACTUATOR_OUTPUT_STATUS":
            if truth_wait is not None:
                s["true_theta"].add(t_us, truth_wait[0])
                s["true_q"].add(t_us, truth_wait[1])
            s["v"].add(t_us, msg.actuator[0])
        elif kind == "ATTITUDE":
            s["theta"].add(t_us, msg.pitch)
            s["q"].add(t_us, msg.pitchspeed)
        elif kind == "SCALED_PRESSURE":
            s["p_abs"].add(t_us, msg.press_abs)
            s["p_diff"].add(t_us, msg.press_diff)
            s["temp"].add(t_us, msg.temperature)
        elif kind == "HIL_ACTUATOR_CONTROLS":
            c = msg.controls
            s["hil_u"].add(t_us, c[CONTROL_U] * SERVO_LIMIT_RAD)
            s["hil_theta_c"].add(t_us, c[CONTROL_THETA_C])
            s["hil_dtheta_c"].add(t_us, c[CONTROL_DTHETA_C])
            s["hil_armed"].add(t_us, 1.0 if msg.mode & ARMED else 0.0)
        elif kind == "SERVO_OUTPUT_RAW":
            pwm = getattr(msg, servo_field)
            if pwm not in PWM_UNUSED:
                s["servo_u"].add(t_us, pwm_to_rad(pwm, opts.pwm_min_us, opts.trim_us, opts.pwm_max_us))
        elif kind == "ATTITUDE_TARGET":
            pitch = pitch_from_quaternion(msg.q)
            if pitch is not None:
                s["tgt_theta_c"].add(t_us, pitch)
                ignore_rate = msg.type_mask & MAVLINK.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                s["tgt_dtheta_c"].add(t_us, 0.0 if ignore_rate else msg.body_pitch_rate)
        elif kind == "NAV_CONTROLLER_OUTPUT":
            s["nav_theta_c"].add(t_us, math.radians(msg.nav_pitch))
        elif kind == "NAMED_VALUE_FLOAT":
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
            if name in NAMED:
                s[name].add(t_us, msg.value)
        elif kind == "HEARTBEAT" and sysid == vehicle:
            s["armed"].add(t_us, 1.0 if msg.base_mode & ARMED else 0.0)
    summary = reader.summary

    # --- the timeline
    if truth and len(s["true_theta"]):
        base = np.asarray(s["true_theta"].t_us, dtype=np.int64)
        sources["theta, q"] = f"true state: SIM_STATE pitch, ygyro from system {src['SIM_STATE']}"
    elif len(s["theta"]):
        base = np.asarray(s["theta"].t_us, dtype=np.int64)
        truth = False
        sources["theta, q"] = f"measured: ATTITUDE pitch, pitchspeed from system {att_sender} (no SIM_STATE)"
    else:
        raise ValueError(f"{path}: no usable pitch samples")
    t0_us = int(base[0])
    t_s = (base - t0_us) / 1e6
    out: dict[str, np.ndarray] = {}
    if truth:
        out["theta_rad"], out["q_rad_s"] = s["true_theta"].hold_at(base), s["true_q"].hold_at(base)
    else:
        out["theta_rad"], out["q_rad_s"] = s["theta"].hold_at(base), s["q"].hold_at(base)
    meas_theta, meas_q = s["theta"].hold_at(base), s["q"].hold_at(base)
    out["theta_meas_rad"], out["q_meas_rad_s"] = meas_theta, meas_q

    # command
    if len(s["hil_u"]) and opts.channel is None:
        out["u_rad"] = s["hil_u"].hold_at(base)
        sources["command u"] = f"HIL_ACTUATOR_CONTROLS controls[1] x {SERVO_LIMIT_RAD} rad"
    elif len(s["servo_u"]):
        out["u_rad"] = s["servo_u"].hold_at(base)
        sources["command u"] = (f"SERVO_OUTPUT_RAW {servo_field}, PWM {opts.pwm_min_us:g} / {opts.trim_us:g} / "
                                f"{opts.pwm_max_us:g} us = -/0/+{SERVO_LIMIT_RAD} rad")
    else:
        out["u_rad"] = np.full(base.shape, np.nan)
        sources["command u"] = "none in the log"
    if len(s["v"]):
        out["v_rad"] = s["v"].hold_at(base)
        sources["servo v"] = "ACTUATOR_OUTPUT_STATUS actuator[0]"
    else:
        out["v_rad"] = out["u_rad"]
        sources["servo v"] = "the command (no ACTUATOR_OUTPUT_STATUS)"

    # pitch command
    if pitchloop and len(s["hil_theta_c"]):
        out["theta_c_rad"], out["dtheta_c_rad_s"] = s["hil_theta_c"].hold_at(base), s["hil_dtheta_c"].hold_at(base)
        sources["theta_c, dtheta_c"] = "HIL_ACTUATOR_CONTROLS controls[3], controls[4]"
    elif len(s["tgt_theta_c"]):
        out["theta_c_rad"], out["dtheta_c_rad_s"] = s["tgt_theta_c"].hold_at(base), s["tgt_dtheta_c"].hold_at(base)
        sources["theta_c, dtheta_c"] = "ATTITUDE_TARGET quaternion pitch, body_pitch_rate"
    elif len(s["nav_theta_c"]):
        out["theta_c_rad"] = s["nav_theta_c"].hold_at(base)
        out["dtheta_c_rad_s"] = np.zeros(base.shape)
        sources["theta_c, dtheta_c"] = "NAV_CONTROLLER_OUTPUT nav_pitch (rate 0)"
    else:
        out["theta_c_rad"] = out["dtheta_c_rad_s"] = np.full(base.shape, np.nan)
        sources["theta_c, dtheta_c"] = "none in the log"

    # engagement
    engage_s = None
    if opts.engage_at_s is not None:
        engage_s = float(opts.engage_at_s)
        sources["engagement"] = "--engage-at"
    else:
        for name, label in (("hil_armed", "first HIL_ACTUATOR_CONTROLS with SAFETY_ARMED"),
                            ("armed", "first HEARTBEAT with SAFETY_ARMED")):
            if len(s[name]):
                armed = s[name].hold_at(base) > 0.5
                if armed.any():
                    engage_s = float(t_s[np.argmax(armed)])
                    sources["engagement"] = label
                    break
        if engage_s is None:
            engage_s = float(t_s[0])
            sources["engagement"] = "the first sample (never armed in the log)"
    out["engaged"] = t_s >= engage_s - 1e-9

    # air data, gains, sigma
    lam = ParamTable(opts.params, schedule_specs(opts.schedule))["PTCH_LAMBDA"]
    recomputed_air = None
    if len(s["p_abs"]):
        p_abs, p_diff = s["p_abs"].hold_at(base), s["p_diff"].hold_at(base)
        temp_k = units.cdegc_to_k(s["temp"].hold_at(base))
        ok = np.isfinite(p_abs) & np.isfinite(p_diff) & (p_abs > 0) & (p_diff >= 0)
        recomputed_air = (np.full(base.shape, np.nan), np.full(base.shape, np.nan))
        if ok.any():
            air = compute_air_data(p_abs[ok], p_diff[ok], temp_k[ok])
            recomputed_air[0][ok], recomputed_air[1][ok] = air.p_psf, air.mach
    for name, label in (("p_psf", "p"), ("mach", "Mach")):
        if len(s[name]):
            out[name] = s[name].hold_at(base)
            sources[label] = f"NAMED_VALUE_FLOAT {NAMED[name]}"
        elif recomputed_air is not None:
            out[name] = recomputed_air[0 if name == "p_psf" else 1]
            sources[label] = "recomputed from SCALED_PRESSURE (autopilot.core.air_data)"
        else:
            out[name] = np.full(base.shape, np.nan)
            sources[label] = "none in the log"
    for name in ("K1", "K2"):
        if len(s[name]):
            out[name] = s[name].hold_at(base)
            sources[name] = f"NAMED_VALUE_FLOAT {name}"
        elif np.isfinite(out["p_psf"]).any():
            ok = np.isfinite(out["p_psf"]) & np.isfinite(out["mach"])
            values = np.full(base.shape, np.nan)
            schedule = load_schedule(opts.schedule)
            g = schedule.gains(out["p_psf"][ok], out["mach"][ok])
            values[ok] = g.K1 if name == "K1" else g.K2
            out[name] = values
            sources[name] = f"recomputed: schedule {schedule.name} at (p, Mach), the basis of eqs. (19)-(20)"
        else:
            out[name] = np.full(base.shape, np.nan)
            sources[name] = "none in the log"
    if len(s["sigma"]):
        out["sigma"] = s["sigma"].hold_at(base)
        sources["sigma"] = "NAMED_VALUE_FLOAT sigma"
    else:
        sigma = lam * (meas_theta - out["theta_c_rad"]) + (meas_q - out["dtheta_c_rad_s"])
        out["sigma"] = np.where(out["engaged"], sigma, np.nan)
        sources["sigma"] = (f"recomputed by eq. (12) with PTCH_LAMBDA = {lam:g} from the measured ATTITUDE "
                            "and theta_c, while engaged")

    # metrics, prepared as the demo prepares its true-state log (tools.demo.true_log_metrics)
    metrics, note = None, ""
    theta_c = np.where(np.isfinite(out["theta_c_rad"]), out["theta_c_rad"], out["theta_rad"])
    dtheta_c = np.where(np.isfinite(out["dtheta_c_rad_s"]), out["dtheta_c_rad_s"], 0.0)
    if not np.isfinite(out["theta_c_rad"]).any():
        note = "no pitch command in the log: tracking metrics need theta_c"
    elif not np.isfinite(out["v_rad"]).any():
        note = "no servo output or command in the log: metrics need one"
    else:
        try:
            metrics = compute_metrics(t_s, out["theta_rad"], theta_c, out["q_rad_s"], dtheta_c,
                                      np.where(np.isfinite(out["v_rad"]), out["v_rad"], 0.0), engage_s,
                                      tuple(opts.window_s))
        except ValueError as exc:
            note = f"metrics not computed: {exc} (the log covers t in [0, {t_s[-1]:.2f}] s; see --window)"
    if metrics is not None:
        what = "true state" if truth else "measured attitude and the command (not the true state)"
        note = f"issue-2 metrics from the {what}, window t in [{opts.window_s[0]:g}, {opts.window_s[1]:g}] s"
    return FlightReport(str(path), vehicle, reason, "pitchloop" if pitchloop else "foreign", sources, t_s, out,
                        engage_s, metrics, note, notes, summary)


def plot_report(rep: FlightReport, path: str | Path) -> Path:
    """theta and theta_c, q, sigma, command and servo, K1/K2, p and Mach, over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, d, o = rep.time_s, np.degrees, rep.series
    fig, ax = plt.subplots(6, 1, figsize=(8, 12), sharex=True)
    ax[0].plot(t, d(o["theta_rad"]), label="theta")
    ax[0].plot(t, d(o["theta_c_rad"]), "--", label="theta_c")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].plot(t, d(o["q_rad_s"]), label="q")
    ax[1].plot(t, d(o["dtheta_c_rad_s"]), "--", label="dtheta_c/dt")
    ax[1].set_ylabel("rate [deg/s]")
    ax[2].plot(t, o["sigma"], color="C2", label="sigma")
    ax[2].set_ylabel("sigma [rad/s]")
    ax[3].plot(t, d(o["u_rad"]), label="command u")
    ax[3].step(t, d(o["v_rad"]), where="post", label="servo v", lw=0.9)
    ax[3].set_ylabel("stabiliser [deg]")
    ax[4].plot(t, o["K1"], label="K1")
    ax[4].plot(t, o["K2"], label="K2")
    ax[4].set_ylabel("gains")
    ax[5].plot(t, o["p_psf"], color="C4", label="p [psf]")
    ax[5].set_ylabel("p [psf]")
    twin = ax[5].twinx()
    twin.plot(t, o["mach"], color="C5", ls="--", label="Mach")
    twin.set_ylabel("Mach")
    ax[5].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        if rep.engage_s is not None:
            a.axvline(rep.engage_s, color="0.6", lw=0.8, ls=":")
        a.legend(fontsize=7, loc="upper right" if a is not ax[5] else "upper left")
    twin.legend(fontsize=7, loc="lower right")
    m = rep.metrics_summary()
    title = f"report {Path(rep.path).name}"
    if m is not None:
        title += f": RMS e {m['rms_error_deg']['mean']:.4f} deg, max {m['max_error_deg']['mean']:.4f} deg"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=80)
    plt.close(fig)
    return out


def print_report(rep: FlightReport) -> None:
    from rich import box
    from rich.table import Table

    from tools.progress import console

    print(f"report {rep.path}: {rep.kind} tlog, vehicle {rep.vehicle_reason}")
    print(f"  {rep.time_s.size} samples over {rep.time_s[-1] - rep.time_s[0]:.2f} s, engaged from "
          f"t = {rep.engage_s:.3f} s")
    for name, how in rep.sources.items():
        print(f"  {name}: {how}")
    for line in rep.notes:
        print(f"  note: {line}")
    print(f"  {rep.metrics_note}")
    m = rep.metrics_summary()
    if m is None:
        return
    table = Table(box=box.SIMPLE_HEAD)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for name in METRIC_NAMES:
        v = m[name]["mean"]
        table.add_row(name, "n/a" if v is None else f"{v:.6g}")
    table.add_row("diverged", "YES" if m["diverged_runs"] else "no")
    console().print(table)


def cmd_report(args: argparse.Namespace) -> int:
    opts = ReportOptions(sysid=args.sysid, sim_sysid=args.sim_sysid,
                         params=parse_overrides(args.param, schedule_specs(args.schedule)),
                         channel=args.channel, pwm_min_us=args.pwm_min, pwm_max_us=args.pwm_max,
                         pwm_trim_us=args.pwm_trim, engage_at_s=args.engage_at,
                         window_s=tuple(args.window) if args.window else WINDOW_S, schedule=args.schedule)
    rep = build_report(args.tlog, opts)
    warn_log(rep.summary, "report")
    print_report(rep)
    if args.json:
        Path(args.json).write_text(json.dumps(rep.to_dict(), indent=2) + "\n")
        print(f"JSON written to {args.json}")
    if args.plot:
        plot_report(rep, args.plot)
        print(f"plot written to {args.plot}")
    return 1 if rep.metrics is not None and bool(rep.metrics.diverged.any()) else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="tracking metrics, plot and JSON summary of a recorded flight (tlog)")
    p.add_argument("tlog", help="a .tlog file")
    p.add_argument("--sysid", type=cli_args.sysid,
                   help="the vehicle (default: 1 if present, else the only/busiest vehicle)")
    p.add_argument("--sim-sysid", type=cli_args.sysid, default=SIM_SYSTEM_ID, help="the simulator's system id")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="PTCH_LAMBDA for a recomputed sigma")
    p.add_argument("--channel", type=cli_args.int_in(1, 16), metavar="N",
                   help="command from SERVO_OUTPUT_RAW servoN_raw")
    p.add_argument("--pwm-min", type=cli_args.finite_float, default=1000.0, metavar="US")
    p.add_argument("--pwm-max", type=cli_args.finite_float, default=2000.0, metavar="US")
    p.add_argument("--pwm-trim", type=cli_args.finite_float, metavar="US")
    p.add_argument("--engage-at", type=cli_args.non_negative_float, metavar="S",
                   help="engagement time, s from the first sample")
    p.add_argument("--window", type=cli_args.non_negative_float, nargs=2, metavar=("T0", "T1"),
                   help=f"metric window, s from the first sample (default {WINDOW_S[0]:g} {WINDOW_S[1]:g})")
    p.add_argument("--schedule", default=PAPER_SCHEDULE.name, metavar="FILE|NAME",
                   help="K1, K2 schedule for a log without them (default levant2000, the paper's fits)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON")
    p.add_argument("--plot", metavar="FILE", help="write the multi-panel plot")
    p.set_defaults(func=cmd_report)
