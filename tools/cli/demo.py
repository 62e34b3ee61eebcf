"""``pitchloop demo``: the paper scenario flown by the bridge and the autopilot as two processes
(``tools.demo.run_demo``): its options, the metrics it prints, and the plot and summary it writes
beside the children's logs; exit code 1 when a child failed or a run diverged.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import tools.cli.options as options
from autopilot.loop.command_profiles import PROFILES
from autopilot.loop.pitch_loop import CONTROLLERS
from sim_bridge.bridge import read_true_log
from tools.cli.json_out import write_json
from tools.demo import DemoError, plot_true_log, run_demo
from tools.metrics import WINDOW_S


def cmd_demo(args: argparse.Namespace) -> int:
    out = Path(args.out)
    t0 = time.monotonic()
    try:
        rec = run_demo(out, options.setup_from_args(args), speed=args.speed, realtime=args.realtime, drop=args.drop,
                       gcs=args.gcs, mode_steps=args.mode_at, gcs_sysids=args.gcs_sysid)
    except DemoError as exc:
        print(f"pitchloop demo: error: {exc}", file=sys.stderr)
        return 1
    wall = time.monotonic() - t0
    m = rec["metrics"]
    mode = "real time" if args.realtime else (f"lockstep {args.speed:g}x" if args.speed else "lockstep, unpaced")
    if args.no_rate_sensors:
        mode += ", no rate sensors"
    print(f"pitchloop demo: point {rec['id']} (p {rec['p_psf']:.0f} psf, M {rec['mach']:.2f}), {args.controller}, "
          f"{mode}, {rec['frames']} frames in {wall:.2f} s wall (start-up included)")
    window = f"t in [{WINDOW_S[0]:g}, {min(WINDOW_S[1], args.duration):g}] s"
    print(f"  RMS theta error, {window}: {m['rms_error_deg']['mean']:.4f} deg   "
          f"max {m['max_error_deg']['mean']:.4f} deg")
    print(f"  RMS q error:                     {m['q_rms_error_deg_s']['mean']:.4f} deg/s")
    print(f"  servo reversals:                 {m['servo_reversals_per_s']['mean']:.2f} /s")
    conv = m["convergence_time_s"]["mean"]
    print(f"  convergence time:                {'never' if conv is None else f'{conv:.3f} s'} after engagement")
    print(f"  diverged: {'YES' if rec['diverged_runs'] else 'no'}")
    for event in rec["autopilot_modes"]:
        print(f"  autopilot: {event}")
    if args.mode_at:
        print(f"  (the metrics above count the flight as one engagement from 2 s; per mode segment: "
              f"pitchloop report {out / 'autopilot-sim.tlog'})")
    plot_true_log(read_true_log(out / "true_state.csv"), out / "demo.png",
                  f"pitchloop demo over UDP: point {rec['id']}, {args.controller}")
    write_json(out / "summary.json", rec)
    wrote = sorted(name for name in {*rec["files"], "demo.png", "summary.json"} if (out / name).exists())
    print(f"  wrote in {out}: {', '.join(wrote)}")
    return 1 if rec["diverged_runs"] else 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="fly the paper scenario with the bridge and the autopilot as two processes")
    options.add_plant_arguments(p)
    options.add_schedule_argument(p)
    p.add_argument("--controller", choices=CONTROLLERS, default="hybrid",
                   help="the autopilot's pitch control law (default hybrid: the paper's hybrid 2-sliding law)")
    p.add_argument("--seed", type=options.non_negative_int, default=0,
                   help="seed of the simulator's sensor noise (default 0)")
    p.add_argument("--no-rate-sensors", action="store_true",
                   help="the autopilot estimates q and dtheta_c/dt (the paper's primary problem)")
    options.add_world_arguments(p)
    p.add_argument("--profile", choices=PROFILES, default="paper", help="pitch command profile")
    p.add_argument("--duration", type=options.duration_s, default=10.0,
                   help="scenario length [s], at least to the start of the metric window")
    p.add_argument("--speed", type=options.positive_float, help="pace the lockstep at N x real time (default unpaced)")
    p.add_argument("--realtime", action="store_true", help="free-running real time instead of lockstep")
    p.add_argument("--drop", type=options.fraction, default=0.0, help="real time: fraction of frames dropped each way")
    p.add_argument("--gcs", action="append", metavar="URL",
                   help="also serve a ground station, e.g. udpout:127.0.0.1:14550")
    options.add_gcs_sysid_argument(p)
    p.add_argument("--mode-at", action="append", type=options.mode_step, metavar="T=MODE",
                   help="a scripted ground station asks for MODE (STANDBY, ENGAGED) at T s of flight, as "
                        "`mode STANDBY` in MAVProxy would (repeatable)")
    p.add_argument("--params", metavar="FILE|NAME",
                   help="fly this parameter file or shipped set (tuned-hybrid, tuned-pid; MAVProxy's format), "
                        "copied to OUT/params.parm as the autopilot's store")
    p.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="set a parameter for this flight (over --params); repeatable")
    p.add_argument("--out", default="out/demo", help="folder for tlogs, true-state log, plot, summary")
    p.set_defaults(func=cmd_demo)
