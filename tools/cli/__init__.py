"""The ``pitchloop`` console entry point, the one front door: ``build_parser`` gathers one thin
module per command (``register`` adds its sub-command, ``cmd_*`` runs it and prints), the shared
options live in ``options.py``; ``main`` parses, runs, and turns the library's errors into one line
and exit code 2. Only this package reads the command line or writes to the terminal.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import sys

from tools.cli import (
    autopilot,
    campaign,
    demo,
    design,
    modes,
    monitor,
    params,
    replay,
    report,
    sim,
    simulate,
    tune,
)
from tools.cli.options import OneLineArgumentParser, check_outputs_spare_inputs


def version_text() -> str:
    """``pitchloop X.Y.Z``: the installed distribution's version (importlib.metadata)."""
    try:
        return f"pitchloop {importlib.metadata.version('pitchloop')}"
    except importlib.metadata.PackageNotFoundError:
        return "pitchloop: version unknown (not installed as a package: pip install . or pip install -e .)"


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineArgumentParser(
        prog="pitchloop",
        description="MAVLink pitch autopilot with the hybrid 2-sliding controller of Levant et al. (2000)")
    parser.add_argument("--version", action="version", version=version_text(),
                        help="print the installed version and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    simulate.register(sub)
    campaign.register(sub)
    tune.register(sub)
    modes.register(sub)
    autopilot.register(sub)
    sim.register(sub)
    demo.register(sub)
    design.register(sub)
    params.register(sub)
    monitor.register(sub)
    replay.register(sub)
    report.register(sub)
    return parser


def _stdout_closed() -> int:
    """The reader of stdout went away (``pitchloop points | head -1``): stop quietly, as the Python
    docs recommend (the rest of the output goes to devnull, so the flush at exit cannot fail again);
    0, since the reader took what it wanted."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        check_outputs_spare_inputs(args)
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe is found here, not at exit where it cannot be caught
        return rc
    except BrokenPipeError:
        return _stdout_closed()
    except (ValueError, KeyError, OSError) as exc:
        name = " ".join(filter(None, (args.command, getattr(args, "replay_command", None))))
        print(f"pitchloop {name}: error: {exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print(f"pitchloop {args.command}: error: not enough memory for this run (fewer --runs?)", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pitchloop {args.command}: interrupted", file=sys.stderr)
        return 130
