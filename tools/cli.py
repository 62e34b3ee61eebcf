"""The ``pitchloop`` console entry point: one command, a subcommand per job."""

from __future__ import annotations

import argparse
import sys

from autopilot import process as autopilot_process
from autopilot.core.cli_args import OneLineArgumentParser
from sim_bridge import process as sim_process
from tools import campaign, demo, design, modes, monitor, params_doc, replay, report, simulate, tune


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(
        prog="pitchloop",
        description="MAVLink pitch autopilot with the hybrid 2-sliding controller of Levant et al. (2000)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    simulate.register(sub)
    campaign.register(sub)
    tune.register(sub)
    modes.register(sub)
    autopilot_process.register(sub)
    sim_process.register(sub)
    demo.register(sub)
    design.register(sub)
    params_doc.register(sub)
    monitor.register(sub)
    replay.register(sub)
    report.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, KeyError, OSError) as exc:
        name = " ".join(filter(None, (args.command, getattr(args, "replay_command", None))))
        print(f"pitchloop {name}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pitchloop {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
