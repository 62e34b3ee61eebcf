"""``pitchloop report TLOG``: a recorded flight cut into mode segments, each engaged one with its
metrics (``tools.report.build_report``): its options, the sources and segment table it prints, the
JSON and flight-review plot it writes, and ``--check``'s verdict (exit code 1 when a bound is missed).
"""

from __future__ import annotations

import argparse
import sys

from rich import box
from rich.table import Table

import tools.cli.options as options
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.params import parse_overrides, schedule_specs
from autopilot.wire.sim_link import SIM_SYSTEM_ID
from tools.cli.json_out import write_json
from tools.logs.reader import log_warnings
from tools.logs.signals import check_passed
from tools.metrics import SEGMENT_WINDOW_S
from tools.progress import console
from tools.report import FlightReport, ReportOptions, build_report


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


def print_report(rep: FlightReport) -> None:
    print(f"report {rep.path}: {rep.kind} tlog, vehicle {rep.vehicle_reason}, {rep.vehicle_type.describe()}")
    print(f"  {rep.samples} samples over {rep.duration_s:.2f} s, {len(rep.segments)} segments, "
          f"{len(rep.engaged)} engaged; metric window t in [{rep.window_s[0]:g}, {rep.window_s[1]:g}] s of each")
    for name, how in rep.sources.items():
        print(f"  {name}: {how}")
    for line in rep.notes:
        print(f"  note: {line}")
    for line in rep.not_judged:
        print(f"  not judged: {line}")
    table = Table(box=box.SIMPLE_HEAD)
    for name, justify in (("#", "right"), ("mode", "left"), ("start s", "right"), ("length s", "right"),
                          ("RMS e deg", "right"), ("max e deg", "right"), ("rev/s", "right"),
                          ("conv s", "right"), ("lost control", "left"), ("clamped s", "right")):
        table.add_column(name, justify=justify)
    for s in rep.segments:
        seg, m = s.segment, s.metrics_dict()
        row = [str(seg.index), seg.label, f"{seg.start_s:.2f}", f"{seg.duration_s:.2f}"]
        if m is None:
            row += ["", "", "", "", "" if not seg.engaged else "n/a"]
        else:
            row += [_fmt(m["rms_error_deg"]), _fmt(m["max_error_deg"]), _fmt(m["servo_reversals_per_s"]),
                    _fmt(m["convergence_time_s"]), "YES" if m["diverged"] else "no"]
        row.append(f"{s.clamped_s:.2f}" if seg.engaged else "")
        table.add_row(*row)
    console().print(table)
    for s in rep.engaged:
        line = f"  segment {s.segment.index}: {s.note}"
        if s.clamped_s:
            line += f"; gains clamped for {s.clamped_s:.2f} s ({s.clamped_why})"
        print(line)


def cmd_report(args: argparse.Namespace) -> int:
    opts = ReportOptions(sysid=args.sysid, sim_sysid=args.sim_sysid,
                         params=parse_overrides(args.param, schedule_specs(args.schedule)),
                         servo=options.servo_flags_from_args(args), engage_at_s=args.engage_at,
                         window_s=tuple(args.window) if args.window else SEGMENT_WINDOW_S, schedule=args.schedule,
                         max_rms_deg=args.max_rms_deg, max_error_deg=args.max_error_deg)
    rep = build_report(args.tlog, opts)
    for line in log_warnings(rep.summary, "report"):
        print(line, file=sys.stderr)
    print_report(rep)
    if args.json:
        write_json(args.json, rep.to_dict())
        print(f"JSON written to {args.json}")
    if args.plot:
        from tools.review_plot import plot_review  # matplotlib: 2 s of import a report without --plot spares

        plot_review(rep, args.plot)
        print(f"plot written to {args.plot}")
    if not (args.check or args.max_rms_deg is not None or args.max_error_deg is not None):
        return 0
    failures = rep.check(args.max_rms_deg, args.max_error_deg)
    for line in failures:
        print(f"check: FAIL: {line}")
    if not failures:
        print(check_passed(len(rep.engaged), rep.not_judged))
    return 1 if failures else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="a recorded flight (tlog) by mode segment: metrics, flight-review plot, JSON",
                       description="Cut a tlog's flight into segments by mode and engagement and report the "
                                   "tracking metrics of each engaged segment. Exits 0 when the report is written; "
                                   "--check exits 1 when a bound is missed.")
    p.add_argument("tlog", help="a .tlog file")
    p.add_argument("--sysid", type=options.sysid,
                   help="the vehicle (default: 1 if present, else the only/busiest vehicle)")
    p.add_argument("--sim-sysid", type=options.sysid, default=SIM_SYSTEM_ID, help="the simulator's system id")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="PTCH_LAMBDA for a recomputed sigma")
    options.add_servo_arguments(p)
    p.add_argument("--engage-at", type=options.non_negative_float, metavar="S",
                   help="one engaged segment from this time (s from the first sample) instead of the log's modes")
    p.add_argument("--window", type=options.non_negative_float, nargs=2, metavar=("T0", "T1"),
                   help=f"metric window, s from each engaged segment's start "
                        f"(default {SEGMENT_WINDOW_S[0]:g} {SEGMENT_WINDOW_S[1]:g})")
    p.add_argument("--schedule", default=PAPER_SCHEDULE.name, metavar="FILE|NAME",
                   help="K1, K2 schedule for a log without them, and the envelope clamping is judged by "
                        "(default levant2000, the paper's fits)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if an engaged segment lost control or misses a bound, or none has metrics")
    p.add_argument("--max-rms-deg", type=options.positive_float, metavar="DEG",
                   help="(implies --check) bound on each engaged segment's RMS e")
    p.add_argument("--max-error-deg", type=options.positive_float, metavar="DEG",
                   help="(implies --check) bound on each engaged segment's max e")
    p.add_argument("--json", type=options.output_file, metavar="FILE", help="write the summary as JSON")
    p.add_argument("--plot", type=options.output_file, metavar="FILE", help="write the flight-review plot")
    p.set_defaults(func=cmd_report)
