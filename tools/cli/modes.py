"""``pitchloop modes``: the flight modes listed one a line, and with ``--pymavlink-map`` the custom
mode map written where pymavlink (MAVProxy, mavlogdump) reads it (``tools.modes``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from tools.modes import DEFAULT_MAP, mode_lines, write_custom_mode_map


def cmd_modes(args: argparse.Namespace) -> int:
    for line in mode_lines():
        print(line)
    if args.pymavlink_map:
        path = write_custom_mode_map(args.pymavlink_map)
        print(f"pymavlink custom mode map written to {path}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("modes", help="list the flight modes; write pymavlink's custom mode map for MAVProxy")
    p.add_argument("--pymavlink-map", type=Path, nargs="?", const=DEFAULT_MAP, metavar="FILE",
                   help=f"write the custom mode map (default {DEFAULT_MAP}, where pymavlink reads it)")
    p.set_defaults(func=cmd_modes)
