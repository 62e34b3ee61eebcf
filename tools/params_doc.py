"""``pitchloop params``: the parameter table, as text or as the Markdown of docs/parameters.md."""

from __future__ import annotations

import argparse

from autopilot.params import PARAM_SPECS


def parameters_markdown() -> str:
    """docs/parameters.md, generated from the one table in autopilot/params.py."""
    lines = [
        "# Parameters",
        "",
        "Generated from `autopilot/params.py` by `pitchloop params --markdown > docs/parameters.md`;",
        "a test fails when this file and the table disagree. Every parameter can be set from a",
        "ground station (PARAM_SET, REAL32, validated against its range and echoed) or on the",
        "command line (`--param NAME=VALUE`).",
        "",
        "| index | name | default | range | unit | group | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, p in enumerate(PARAM_SPECS):
        kind = " (integer)" if p.integer else ""
        lines.append(f"| {i} | `{p.name}` | {p.default:g} | [{p.lo:g}, {p.hi:g}]{kind} | {p.unit} | {p.group} | "
                     f"{p.description} |")
    return "\n".join(lines) + "\n"


def cmd_params(args: argparse.Namespace) -> int:
    if args.markdown:
        print(parameters_markdown(), end="")
        return 0
    for i, p in enumerate(PARAM_SPECS):
        print(f"{i:3d} {p.name:16s} {p.default:10g}  [{p.lo:g}, {p.hi:g}] {p.unit}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="list the parameter table")
    p.add_argument("--markdown", action="store_true", help="print docs/parameters.md")
    p.set_defaults(func=cmd_params)
