"""``pitchloop params``: the parameter table listed as text, or written as the Markdown of
docs/parameters.md (to stdout) and as the ground stations' metadata files (``tools.params_doc``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from autopilot.params import PARAM_SPECS
from tools.params_doc import parameters_markdown, parameters_qgc_json, parameters_xml, table_specs


def cmd_params(args: argparse.Namespace) -> int:
    specs = table_specs(args.schedule)
    if args.xml:
        Path(args.xml).write_text(parameters_xml(specs), encoding="utf-8")
    if args.qgc_json:
        Path(args.qgc_json).write_text(parameters_qgc_json(specs), encoding="utf-8")
    if args.markdown:
        print(parameters_markdown(), end="")
        return 0
    if args.xml or args.qgc_json:
        return 0
    for i, p in enumerate(PARAM_SPECS):
        print(f"{i:3d} {p.name:16s} {p.default:10g}  [{p.lo:g}, {p.hi:g}] {p.unit}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("params", help="list the parameter table, or write its documentation and metadata")
    p.add_argument("--markdown", action="store_true", help="print docs/parameters.md")
    p.add_argument("--xml", metavar="FILE",
                   help="write ArduPilot-format (apm.pdef.xml) metadata for MAVProxy's param set_xml_filepath")
    p.add_argument("--qgc-json", metavar="FILE", help="write QGroundControl's parameter-metadata JSON")
    p.add_argument("--schedule", metavar="FILE|NAME",
                   help="for --xml and --qgc-json: the defaults and ranges of this schedule's airframe "
                        "(as `pitchloop autopilot --schedule` flies it)")
    p.set_defaults(func=cmd_params)
