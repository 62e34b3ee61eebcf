"""``pitchloop design``: trim, linearise and fit K1, K2 schedules for an aircraft (``tools.design``):
its options, the progress bar over the trims, the per-model table and the fit it prints, and the
design file and plot it writes.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

from rich import box
from rich.table import Table

import tools.cli.options as options
from autopilot.loop.scheduler import BASIS_TERMS
from sim_bridge.envelope import ENVELOPE_P_PSF
from sim_bridge.jsbsim_plant import AIRCRAFT
from tools.cli.json_out import write_json
from tools.design import (
    DEFAULT_ALTITUDES_FT,
    DEFAULT_MACHS,
    DELILAH,
    delilah_design,
    design_grid,
    jsbsim_design,
    plot_design,
    trim_models,
)
from tools.progress import console, progress


def print_design(record: dict) -> None:
    table = Table(box=box.SIMPLE_HEAD)
    for col in ("id", "alt_ft", "M", "p_psf", "theta0", "SP wn", "SP zeta", "ph wn", "stable", "h5",
                "K1", "K1 fit", "K2", "K2 fit"):
        table.add_column(col, justify="left" if col == "id" else "right")
    for r in record["points"]:
        sp, ph = r["short_period"], r["phugoid"]
        table.add_row(r["id"], f"{r['altitude_ft']:.0f}", f"{r['mach']:.2f}", f"{r['p_psf']:.0f}",
                      f"{math.degrees(r['theta0_rad']):.2f}",
                      "-" if sp is None else f"{sp['omega_rad_s']:.2f}", "-" if sp is None else f"{sp['zeta']:.2f}",
                      "-" if ph is None else f"{ph['omega_rad_s']:.3f}", "yes" if r["stable"] else "NO",
                      f"{r['h5']:.3f}", f"{r['K1']:.4f}", f"{r['K1_fit']:.4f}", f"{r['K2']:.4f}", f"{r['K2_fit']:.4f}")
    console().print(table)
    s, f = record["schedule"], record["fit"]
    unstable = ", ".join(record["unstable_models"]) or "none"
    print(f"{record['aircraft']}: {len(record['points'])} models, unstable: {unstable}")
    print(f"fit on {', '.join(BASIS_TERMS)} with p_pole {s['p_pole_psf']:.4g} psf, M_pole {s['mach_pole']:.4g}:")
    print(f"  K1 = {_formula(s['k1'], s)}   residual max {100 * f['K1_max_rel_residual']:.2f} %, "
          f"RMS {100 * f['K1_rms_rel_residual']:.2f} %")
    print(f"  K2 = {_formula(s['k2'], s)}   residual max {100 * f['K2_max_rel_residual']:.2f} %, "
          f"RMS {100 * f['K2_rms_rel_residual']:.2f} %")
    for key, value in record.get("check", {}).items():
        print(f"  check {key}: {100 * value:.3g} %")
    print(f"  valid for p in [{s['p_range_psf'][0]:.1f}, {s['p_range_psf'][1]:.1f}] psf, "
          f"M in [{s['mach_range'][0]:.2f}, {s['mach_range'][1]:.2f}]")


def _formula(c: Sequence[float], s: dict) -> str:
    return (f"{c[0]:.5g}/(p - {s['p_pole_psf']:.4g}) + {c[1]:.5g} p + {c[2]:.5g}/({s['mach_pole']:.4g} - M) "
            f"+ {c[3]:.5g} M + {c[4]:.5g}")


def _warn(text: str) -> None:
    print(f"pitchloop design: warning: {text}", file=sys.stderr)


def cmd_design(args: argparse.Namespace) -> int:
    if args.aircraft.lower() == DELILAH:
        given = [flag for flag, value in (("--altitudes", args.altitudes), ("--machs", args.machs),
                                           ("--p-range", args.p_range)) if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: the Delilah design flies its 42 models, not a grid")
        record = delilah_design()
    else:
        points = design_grid(args.aircraft, args.altitudes, args.machs, args.p_range)
        with progress(f"design {args.aircraft}: trim and linearise", len(points), "points") as advance:
            models, untrimmed = trim_models(points, advance, _warn)
        record = jsbsim_design(models, untrimmed, points[0].aircraft, (args.p_range or ENVELOPE_P_PSF)[0])
    print_design(record)
    for warning in record["warnings"]:
        _warn(warning)
    if args.json:
        write_json(args.json, record, indent=1)
        print(f"schedule and models written to {args.json} (load with --schedule {args.json})")
    if args.plot:
        plot_design(record, args.plot)
        print(f"plot written to {args.plot}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="trim, linearise and fit K1, K2 schedules for an aircraft (paper section IV)")
    p.add_argument("--aircraft", default="T38", help=f"JSBSim aircraft ({', '.join(AIRCRAFT)}) or {DELILAH}")
    p.add_argument("--altitudes", type=options.non_negative_float, nargs="+", metavar="FT",
                   help=f"grid altitudes [ft] (default {DEFAULT_ALTITUDES_FT[0]:g} to {DEFAULT_ALTITUDES_FT[-1]:g} "
                        "in 5000 ft steps)")
    p.add_argument("--machs", type=options.positive_float, nargs="+", metavar="M",
                   help=f"grid Mach numbers (default {DEFAULT_MACHS[0]:g} to {DEFAULT_MACHS[-1]:g} in 0.05 steps)")
    p.add_argument("--p-range", type=options.positive_float, nargs=2,
                   metavar=("LO", "HI"), help="dynamic-pressure limits of the grid [psf] (the paper's 200 900)")
    p.add_argument("--json", type=options.output_file, metavar="FILE",
                   help="write the design: schedule, models, gains, residuals")
    p.add_argument("--plot", type=options.output_file, metavar="FILE", help="per-model gains against the fit")
    p.set_defaults(func=cmd_design)
