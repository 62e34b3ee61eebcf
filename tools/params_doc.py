"""``pitchloop params``: the parameter table, as text or as the Markdown of docs/parameters.md."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from autopilot.params import PARAM_SPECS

RANGES_JSON = Path(__file__).resolve().parent.parent / "docs" / "param_ranges.json"
"""Written by ``python -m bench.param_ranges``: how each flight parameter's range was found."""


def parameters_markdown(ranges_json: Path = RANGES_JSON) -> str:
    """docs/parameters.md, generated from the one table in autopilot/params.py (and the range sweep's JSON)."""
    lines = [
        "# Parameters",
        "",
        "Generated from `autopilot/params.py` by `pitchloop params --markdown > docs/parameters.md`;",
        "a test fails when this file and the table disagree. Every parameter can be set from a",
        "ground station (PARAM_SET, REAL32, validated against its range and echoed) or on the",
        "command line (`--param NAME=VALUE`). A value outside its range is refused with a message",
        "naming the parameter, the range and the value.",
        "",
        "The defaults and ranges below are Delilah's. A gain schedule file may carry another",
        "airframe's own (its `\"params\"`, `autopilot.params.airframe_specs`): with `--schedule T38`",
        "the flight computer flies the PID tuned for the JSBSim T-38 (docs/jsbsim.md).",
        "",
        "| index | name | default | range | unit | group | description |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, p in enumerate(PARAM_SPECS):
        kind = " (integer)" if p.integer else ""
        lines.append(f"| {i} | `{p.name}` | {p.default:g} | [{p.lo:g}, {p.hi:g}]{kind} | {p.unit} | {p.group} | "
                     f"{p.description} |")
    if ranges_json.exists():
        lines += ranges_markdown(json.loads(ranges_json.read_text()))
    return "\n".join(lines) + "\n"


def _limit(side: dict, point: str) -> str:
    m = side["measured"][point]
    if m["first_fail"] is None:
        return f"{m['limit']:.3g} (search end, passes)"
    why = "diverges" if m["fail_reason"] == "diverged" else "2 x RMS"
    return f"{m['limit']:.3g} ({why} at {m['first_fail']:.3g})"


def _worst_ratio(side: dict) -> str:
    ratio = max(r["rms_ratio"] for r in side["confirmed"]["points"].values())
    return f"{ratio:.2f}"


def _over(cases: list[dict], ratio: float) -> int:
    return sum(any(r["rms_ratio"] >= ratio for r in c["points"].values()) for c in cases)


def ranges_markdown(doc: dict) -> list[str]:
    """The "How the ranges were found" section, from the JSON of ``bench/param_ranges.py``."""
    s = doc["settings"]
    pts = s["search_points"]
    c, k = doc["combinations"], doc["confirmation"]
    way = f"{100 * s['way']:.0f} %"
    samples = ", ".join(f"{n} {m}" for m, n in s["lhs_samples"].items())
    lines = [
        "",
        "## How the ranges were found",
        "",
        f"Generated from `docs/param_ranges.json`, which `{doc['command']}` writes (run it",
        f"from the repository root; the last run took {doc['elapsed_s'] / 60.0:.0f} min on 2 shared cores, "
        f"code `{doc['code']}`).",
        "Each value is flown by the in-process runner as `pitchloop simulate --seed "
        f"{s['seed']} --param NAME=VALUE` flies it:",
        f"the {s['scenario']} scenario, `{s['noise']}` noise; `PID_*` with `--controller pid`, `DIFF_*` with",
        "`--no-rate-sensors` (the hybrid law, and the PID's diverged runs count too),",
        "`PTCH_RELAY_GAIN` with `--controller relay`, the other `PTCH_*` with the",
        "hybrid law and rate sensors. The `FS_*` (process timing) and `WD_*` (the watchdog, see",
        "`docs/watchdog.md`) parameters are not flight parameters and keep their declared ranges.",
        "",
        f"1. **Measured limit** ({s['runs']} run(s) per value, at points {' and '.join(pts)}): one parameter at a",
        "   time, from its default, the last value before a run diverges (|e| > 10 deg at any time after",
        "   engagement: the rule when the ranges were measured, stricter than today's loss of control)",
        f"   or the mean RMS error reaches {s['fail_ratio']:g} x its value at the defaults (same seed, same noise).",
        "   The search starts at the end of the table's range before issue 8 (if that passes, it is the",
        f"   limit), then doubles or halves from the default (at most {s['max_halvings']} halvings) and bisects",
        f"   the bracket {s['bisections']} times in log scale.",
        f"2. **Margin**: each range end is {way} of the way (log scale) from the default to the nearer",
        "   of the measured limits, rounded toward the default to 2 digits, or the old end when it",
        f"   passed everywhere. It is kept only if, at {', '.join(s['check_points'])}, no run diverges and",
        f"   the mean RMS error stays <= {s['accept_ratio']:g} x nominal; otherwise it moves {way} of the way",
        "   again toward the default.",
        f"3. **Combinations**: the four corners of {len(s['pairs'])} coupled pairs and a Latin hypercube over",
        f"   the parameters of each mode ({samples} samples; without rate sensors only `DIFF_*`",
        f"   vary), at {' and '.join(pts)}; a diverged run pulls the end(s) responsible in again (for a",
        "   hypercube sample, those whose return to the default alone saves it).",
        f"4. **Confirmation** with the {s['confirm_runs']}-run Monte Carlo at {' and '.join(pts)}: every end",
        "   one at a time, accepted as in 2; a failing end moves in again and all are confirmed again.",
        "",
        f"| name | default | measured limit below, {pts[0]}; {pts[1]} | measured limit above, {pts[0]}; {pts[1]} | "
        f"range | RMS ratio at lo / hi end ({s['confirm_runs']} runs, worst of {', '.join(pts)}) |",
        "|---|---|---|---|---|---|",
    ]
    for name, p in doc["params"].items():
        lo_lim = "; ".join(_limit(p["lo"], pt) for pt in pts)
        hi_lim = "; ".join(_limit(p["hi"], pt) for pt in pts)
        lo, hi = p["range"]
        lines.append(f"| `{name}` | {p['default']:g} | {lo_lim} | {hi_lim} | [{lo:g}, {hi:g}] | "
                     f"{_worst_ratio(p['lo'])} / {_worst_ratio(p['hi'])} |")
    pairs = ", ".join(f"{a} x {b}" for a, b in s["pairs"])
    lines += [
        "",
        "A limit marked \"search end, passes\" is the end of the old range, which did not fail; \"2 x RMS\"",
        "and \"diverges\" give the first value that failed and why.",
        "",
        f"Combinations: {len(c['final'])} at {' and '.join(pts)} (the corners of {pairs};",
        f"and the hypercube); diverged combinations per round {c['failed_per_round']}, worst mean RMS ratio",
        f"in the last round {c['max_rms_ratio']:.2f}. Confirmation: ends failing per round {k['failed_per_round']}.",
        f"A combination is only required not to diverge: {_over(c['final'], s['fail_ratio'])} of the last round's",
        f"reach {s['fail_ratio']:g} x the nominal RMS error (one run each), so extremes of several parameters at once",
        "cost tracking accuracy even where they stay below 10 deg of error.",
    ]
    tightened = c["tightened"]
    if tightened:
        pulled = "; ".join(f"`{n}` [{t['before'][0]:g}, {t['before'][1]:g}] -> [{t['after'][0]:g}, {t['after'][1]:g}]"
                           for n, t in tightened.items())
        lines.append(f"Ranges that combinations or the confirmation tightened after the one-at-a-time step: {pulled}.")
    else:
        lines.append("No combination failed, so no range was tightened after the one-at-a-time step.")
    return lines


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
