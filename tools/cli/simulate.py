"""``pitchloop simulate``, ``pitchloop envelope`` and ``pitchloop points``: in-process runs
(``tools.simulate``), their options, the summary tables they print, and the JSON and plots they
write; the exit code is 1 when a run diverged.
"""

from __future__ import annotations

import argparse

import numpy as np
from rich import box
from rich.table import Table

import tools.cli.options as options
from autopilot.loop.command_profiles import PROFILES
from autopilot.loop.pitch_loop import CONTROLLERS
from sim_bridge.envelope import get_point, grid_points
from tools.cli.json_out import write_json
from tools.metrics import WINDOW_S
from tools.progress import console, progress
from tools.simulate import envelope_points, fly_envelope, point_record


def _add_run_options(p: argparse.ArgumentParser, runs_default: int, json_help: str, plot_help: str) -> None:
    p.add_argument("--runs", type=options.positive_int, default=runs_default, help="Monte Carlo runs (vectorised)")
    p.add_argument("--seed", type=options.non_negative_int, default=0,
                   help="seed of the sensor noise: the same seed flies the same noise records (default 0)")
    p.add_argument("--controller", choices=CONTROLLERS, default="hybrid",
                   help="pitch control law (default hybrid: the paper's hybrid 2-sliding law)")
    p.add_argument("--no-rate-sensors", action="store_true",
                   help="q and dtheta_c/dt from differentiators (the paper's primary problem)")
    options.add_world_arguments(p)
    p.add_argument("--profile", choices=PROFILES, default="paper", help="pitch command profile")
    p.add_argument("--duration", type=options.duration_s, default=10.0,
                   help=f"scenario length [s], at least to the start of the metric window ({WINDOW_S[0]:g} s)")
    p.add_argument("--params", metavar="FILE",
                   help="a parameter file (NAME VALUE lines, MAVProxy's format: `pitchloop autopilot --params`'s "
                        "store, a `param save`), under the --param overrides")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="override a parameter of the table (repeatable)")
    p.add_argument("--allow-unvalidated", action="store_true",
                   help="fly a combination of in-range values outside the validated region "
                        "(docs/parameters.md); the loss-of-control watchdog still judges the runs")
    options.add_schedule_argument(p)
    p.add_argument("--json", type=options.output_file, metavar="FILE", help=json_help)
    p.add_argument("--plot", type=options.output_file, metavar="FILE", help=plot_help)


def _fmt(v: float | None, spec: str = ".4f") -> str:
    return "n/a" if v is None else format(v, spec)


def print_point(rec: dict) -> None:
    """The summary table of one point: each metric's mean and worst over the runs."""
    print(f"point {rec['id']}: p = {rec['p_psf']:.0f} psf, M = {rec['mach']:.2f}, "
          f"h = {rec['altitude_ft']:.0f} ft, {rec['runs']} run(s), diverged {rec['diverged_runs']}", flush=True)
    table = Table(box=box.SIMPLE_HEAD)
    table.add_column("metric")
    table.add_column("mean", justify="right")
    table.add_column("worst", justify="right")
    for name, stats in rec["metrics"].items():
        table.add_row(name, _fmt(stats["mean"]), _fmt(stats["worst"]))
    console().print(table)


def cmd_simulate(args: argparse.Namespace) -> int:
    setup = options.setup_from_args(args)
    point = setup.point
    with progress(f"simulate {point.id}, {args.runs} run(s)", setup.scenario.n_frames + 1, "frames") as advance:
        result = setup.fly(args.runs, on_frame=lambda k, n: advance(1))
    rec = point_record(point, result)
    print_point(rec)
    if args.json:
        write_json(args.json, rec)
    if args.plot:
        from tools.plots import plot_run

        plot_run(result, args.plot, f"point {point.id}, {args.controller}, noise {args.noise}")
        print(f"plot written to {args.plot}")
    return 1 if rec["diverged_runs"] else 0


def cmd_envelope(args: argparse.Namespace) -> int:
    points = envelope_points(args.plant, args.aircraft, args.schedule, args.bias)
    setup = options.setup_from_args(args, points[0])
    with progress(f"envelope, {args.runs} run(s) per point", len(points), "points") as advance:
        records = fly_envelope(setup, points, args.runs, advance)
    table = Table(box=box.SIMPLE_HEAD)
    for col in ("id", "p_psf", "mach", "alt_ft", "RMS e mean", "RMS e worst", "q RMS mean", "rev/s", "diverged"):
        table.add_column(col, justify="left" if col == "id" else "right")
    for rec in records:
        m = rec["metrics"]
        table.add_row(rec["id"], f"{rec['p_psf']:.0f}", f"{rec['mach']:.2f}", f"{rec['altitude_ft']:.0f}",
                      _fmt(m["rms_error_deg"]["mean"]), _fmt(m["rms_error_deg"]["worst"]),
                      _fmt(m["q_rms_error_deg_s"]["mean"], ".3f"), _fmt(m["servo_reversals_per_s"]["mean"], ".1f"),
                      str(rec["diverged_runs"]))
    console().print(table)
    means = np.array([r["metrics"]["rms_error_deg"]["mean"] for r in records])
    worst = records[int(np.argmax(means))]
    print(f"{len(records)} points: worst mean RMS e {means.max():.4f} deg at {worst['id']}, "
          f"median {np.median(means):.4f} deg, diverged runs {sum(r['diverged_runs'] for r in records)}")
    if args.json:
        write_json(args.json, {"points": records})
    if args.plot:
        from tools.plots import plot_envelope

        plot_envelope(records, args.plot, f"{args.controller}: mean RMS error, {args.runs} runs per point")
        print(f"plot written to {args.plot}")
    return 1 if any(r["diverged_runs"] for r in records) else 0


def cmd_points(args: argparse.Namespace) -> int:
    print(f"{'id':8s} {'altitude_ft':>11s} {'mach':>5s} {'p_psf':>6s} {'theta_trim_deg':>14s}  source")
    for p in (get_point("a"), get_point("b"), *grid_points()):
        src = "reconstructed" if p.reconstructed else "paper"
        print(f"{p.id:8s} {p.altitude_ft:11.0f} {p.mach:5.2f} {p.p_psf:6.0f} "
              f"{np.degrees(p.theta_trim_rad):14.2f}  {src}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="fly a scenario in-process at one envelope point")
    options.add_plant_arguments(p)
    _add_run_options(p, runs_default=1,
                     json_help="write the point's condition and each metric's mean and worst over the runs as JSON",
                     plot_help="plot the nominal run and, with --runs > 1, the Monte Carlo mean +/- 2 sigma "
                               "(PNG, PDF or SVG by the name's suffix)")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("envelope", help="fly the scenario at all 42 envelope points (--plant jsbsim: at the "
                                        "design file's points)")
    options.add_plant_arguments(p, point_default=None)
    _add_run_options(p, runs_default=20,
                     json_help="write every point's condition and metric summary as JSON",
                     plot_help="map of each point's mean RMS error [deg] over Mach and altitude "
                               "(PNG, PDF or SVG by the name's suffix)")
    p.set_defaults(func=cmd_envelope)
    p = sub.add_parser("points", help="list the envelope points and their ids")
    p.set_defaults(func=cmd_points)
