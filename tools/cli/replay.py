"""``pitchloop replay``: recorded flights again. ``replay refly`` re-runs the controller on a tlog
and compares its commands (``tools.replay``); ``replay play`` plays a tlog's vehicle messages onto a
link (``tools.replay_play``). Options, progress bar, tables, JSON, plot and ``--check`` verdicts.
"""

from __future__ import annotations

import argparse
import signal
import sys
from pathlib import Path

from rich import box
from rich.table import Table

import tools.cli.options as options
from autopilot.loop.command_profiles import PROFILES
from autopilot.loop.pitch_loop import CONTROLLERS
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.params import parse_overrides, schedule_specs
from autopilot.wire.link import GCS_COMPONENT_ID, GCS_SYSTEM_ID, Link
from autopilot.wire.sim_link import SIM_SYSTEM_ID
from tools.cli.json_out import write_json
from tools.logs.reader import TlogSummary, choose_system, log_warnings, scan
from tools.logs.signals import check_passed
from tools.progress import console, progress
from tools.replay import ReflyOptions, ReflyResult, refly
from tools.replay_play import check_options, play, serves


def _warn_log(summary: TlogSummary | None, command: str) -> None:
    """Damage and ambiguity of the log, on stderr: one line each (``report`` and ``replay refly``)."""
    for line in log_warnings(summary, command):
        print(line, file=sys.stderr)


def _fmt(x: float | None, spec: str = ".4g") -> str:
    return "n/a" if x is None else format(x, spec)


def print_refly(result: ReflyResult) -> None:
    """What was used, the summary table, then one row per segment (stdout)."""
    print(f"refly {result.path}: {result.kind} tlog, vehicle {result.vehicle_reason}, "
          f"{result.vehicle_type.describe()}")
    for line in result.used:
        print(f"  used: {line}")
    for line in result.notes:
        print(f"  note: {line}")
    for line in result.not_judged:
        print(f"  not judged: {line}")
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
             ("segments (engaged)", f"{len(result.segments)} ({len(result.engaged_segments)})"),
             ("records read", str(result.records)),
             ("wall time (s)", f"{result.wall_s:.3f}"),
             ("records/s", f"{result.records_per_s:,.0f}")]
    for name, value in rows:
        table.add_row(name, value)
    console().print(table)
    seg_table = Table(box=box.SIMPLE_HEAD, title="per segment")
    for name in ("#", "mode", "start s", "length s", "frames", "compared", "mismatches", "RMS diff deg",
                 "max diff deg", "correlation"):
        seg_table.add_column(name, justify="left" if name == "mode" else "right")
    for s in result.segments:
        g, st = s.segment, s.stats.summary()
        seg_table.add_row(str(g.index), g.label, f"{g.start_s:.2f}",
                          f"{g.duration_s:.2f}", str(s.frames), str(st["compared"]),
                          str(s.mismatches) if result.kind == "pitchloop" else "", _fmt(st["diff_rms_deg"]),
                          _fmt(st["diff_max_deg"]), _fmt(st["correlation"], ".4f"))
    console().print(seg_table)


def cmd_refly(args: argparse.Namespace) -> int:
    opts = ReflyOptions(
        controller=args.controller, params=parse_overrides(args.param, schedule_specs(args.schedule)),
        profile=args.profile, rate_sensors=not args.no_rate_sensors, schedule=args.schedule, start_s=args.start,
        end_s=args.end, sysid=args.sysid, sim_sysid=args.sim_sysid, foreign=args.foreign,
        servo=options.servo_flags_from_args(args), engage_at_s=args.engage_at,
        target=args.target, air_data=args.air_data, keep_traces=args.plot is not None)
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
    _warn_log(result.summary, "replay refly")
    print_refly(result)
    if args.json:
        write_json(args.json, result.to_dict())
        print(f"JSON written to {args.json}")
    if args.plot:
        from tools.review_plot import plot_refly_review  # matplotlib: imported for --plot only

        plot_refly_review(result, args.plot)
        print(f"plot written to {args.plot}")
    if not (args.check or args.max_rms_diff_deg is not None):
        return 0
    failures = result.check(args.max_rms_diff_deg)
    for line in failures:
        print(f"check: FAIL: {line}")
    if not failures:
        print(check_passed(len(result.engaged_segments), result.not_judged))
    return 1 if failures else 0


def cmd_play(args: argparse.Namespace) -> int:
    check_options(args.speed, args.seek, args.until, args.pause_at, args.pause_for, args.max_gap)
    summary = scan(args.tlog)
    sysid, why = choose_system(summary, args.sysid)
    for line in summary.problems():
        print(f"pitchloop replay play: warning: {line}", file=sys.stderr)
    mine = summary.systems[sysid].messages
    print(f"replay play: {args.tlog}: vehicle {why}; {mine} of its messages "
          f"over {summary.duration_s:.1f} s, to {args.out} at {args.speed:g}x", file=sys.stderr, flush=True)
    link = Link(args.out, GCS_SYSTEM_ID, GCS_COMPONENT_ID)
    if serves(link):
        print(f"replay play: {args.out} is a UDP server: waiting for a client to send it a packet (a ground "
              "station's HEARTBEAT), then playing", file=sys.stderr, flush=True)
    stopping: list[int] = []

    def stop(signum, _frame) -> None:
        stopping.append(signum)
        raise KeyboardInterrupt

    # Ctrl-C and a kill end the playback alike, even where SIGINT came ignored (a background job)
    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        stats = play(args.tlog, link, sysid, args.speed, args.seek, args.until, args.pause_at, args.pause_for,
                     args.max_gap)
    except KeyboardInterrupt:
        print("replay play: interrupted", file=sys.stderr)
        return 128 + (stopping[0] if stopping else signal.SIGINT)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        link.close()
    span = (stats.last_offset_s or 0.0) - (stats.first_offset_s or 0.0)
    if stats.gaps_skipped or stats.gaps_backwards:
        print(f"pitchloop replay play: warning: the log's clock is not to be trusted everywhere: "
              f"{stats.gaps_skipped} gaps longer than the bound ({stats.skipped_s:.3g} s in all) and "
              f"{stats.gaps_backwards} steps back were played at once (--max-gap sets the bound)", file=sys.stderr)
    print(f"replay play: sent {stats.sent} messages covering {span:.2f} s of the log in {stats.wall_s:.2f} s")
    if not stats.sent and args.seek > stats.timeline_s:
        print(f"pitchloop replay play: error: --seek {args.seek:g} s is past the end of the vehicle's records "
              f"({stats.timeline_s:.2f} s along the log, long gaps skipped)", file=sys.stderr)
    return 0 if stats.sent else 1


def _add_play(replay_sub: argparse._SubParsersAction) -> None:
    p = replay_sub.add_parser("play", help="play a tlog's vehicle messages onto a link at the recorded timing")
    p.add_argument("tlog", help="a .tlog file; only the vehicle's own records are played")
    p.add_argument("--out", required=True, metavar="LINK", type=options.link_url,
                   help="e.g. udpout:127.0.0.1:14550")
    p.add_argument("--speed", type=options.positive_float, default=1.0, help="times faster than recorded")
    p.add_argument("--sysid", type=options.sysid,
                   help="the vehicle to play (default: the autopilot, or the only vehicle)")
    p.add_argument("--seek", type=options.non_negative_float, default=0.0, metavar="S",
                   help="start at this offset from the log start")
    p.add_argument("--until", type=options.non_negative_float, metavar="S", help="stop at this offset")
    p.add_argument("--pause-at", type=options.non_negative_float, metavar="S",
                   help="pause when the playback reaches this offset")
    p.add_argument("--pause-for", type=options.non_negative_float, default=0.0, metavar="S", help="how long to pause")
    p.add_argument("--max-gap", type=options.positive_float, metavar="S",
                   help="longest gap between records that is waited; a longer one (a clock step, a damaged "
                        "timestamp) is played at once with a warning (default: 4 x the log's 99th-percentile "
                        "gap, at least 5 s)")
    p.set_defaults(func=cmd_play)


def _add_refly(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("refly", help="re-fly the controller on a recorded tlog and compare its commands",
                       description="Feed a tlog's sensor messages through the pitch loop offline and compare "
                                   "its commands with the recorded ones (bit for bit for a pitchloop tlog), per "
                                   "mode segment. Exits 0 when done; --check exits 1 when a bound is missed.")
    p.add_argument("tlog", help="a .tlog file (autopilot-sim.tlog, sim.tlog, or another autopilot's log)")
    p.add_argument("--controller", choices=CONTROLLERS, default="hybrid",
                   help="the pitch control law to re-fly (default hybrid: the paper's hybrid 2-sliding law)")
    p.add_argument("--param", action="append", metavar="NAME=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--profile", choices=PROFILES, default="paper", help="pitch command profile from engagement")
    p.add_argument("--target", choices=("auto", "profile", "recorded"), default="auto",
                   help="pitch command theta_c: the profile, or the recorded target (auto: the recorded one for "
                        "foreign logs that have one, the profile for pitchloop logs)")
    p.add_argument("--no-rate-sensors", action="store_true", help="q from the differentiator, as the autopilot can")
    p.add_argument("--schedule", default=PAPER_SCHEDULE.name, metavar="FILE|NAME",
                   help="K1, K2 schedule to re-fly with, as `pitchloop autopilot --schedule` (default levant2000)")
    p.add_argument("--start", type=options.non_negative_float, metavar="S",
                   help="window start, s of flight time from the log start")
    p.add_argument("--end", type=options.non_negative_float, metavar="S",
                   help="window end, s of flight time from the log start")
    p.add_argument("--sysid", type=options.sysid,
                   help="the vehicle (default: 1 if present, else the only/busiest vehicle)")
    p.add_argument("--sim-sysid", type=options.sysid, default=SIM_SYSTEM_ID,
                   help="the simulator's system id in pitchloop logs")
    p.add_argument("--foreign", action="store_true", help="treat the log as a foreign one even if it is pitchloop's")
    options.add_servo_arguments(p)
    p.add_argument("--engage-at", type=options.non_negative_float, metavar="S",
                   help="foreign: engage at this flight time (default: where the vehicle's modes say its pitch "
                        "loop flies, else from the start)")
    p.add_argument("--air-data", choices=("auto", "pressure", "vfr"), default="auto",
                   help="foreign: SCALED_PRESSURE, or VFR_HUD airspeed and alt with the ISA "
                        "(auto: pressure if present)")
    p.add_argument("--check", action="store_true",
                   help="exit 1 if a pitchloop log is not re-flown bit for bit, or a foreign one compares nothing "
                        "or misses --max-rms-diff-deg")
    p.add_argument("--max-rms-diff-deg", type=options.positive_float, metavar="DEG",
                   help="(implies --check) bound on each engaged segment's RMS command difference")
    p.add_argument("--json", type=options.output_file, metavar="FILE", help="write the result as JSON")
    p.add_argument("--plot", type=options.output_file, metavar="FILE",
                   help="plot recorded vs re-flown command and pitch, with the mode bands")
    p.set_defaults(func=cmd_refly)


def register(sub: argparse._SubParsersAction) -> argparse._SubParsersAction:
    """Add ``replay`` and its sub-commands; return the sub-parsers so others can add theirs."""
    p = sub.add_parser("replay", help="recorded flights: refly the controller on a tlog (and play it back)")
    replay_sub = p.add_subparsers(dest="replay_command", required=True, metavar="SUBCOMMAND")
    _add_refly(replay_sub)
    _add_play(replay_sub)
    return replay_sub
