"""The parameter table's documents (``pitchloop params`` writes them): the Markdown of
docs/parameters.md, ArduPilot's ``apm.pdef.xml`` and the MAVLink component-metadata parameter
JSON, all from the one table in ``autopilot/params.py``.
Details: docs/design_notes.md, section "Module notes: tools/params_doc.py".
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from autopilot.params import PARAM_BY_NAME, PARAM_GROUP_TITLES, PARAM_SPECS, ParamSpec, schedule_specs

RANGES_JSON = Path(__file__).resolve().parent.parent / "docs" / "param_ranges.json"
"""Written by ``python -m bench.param_ranges``: how each flight parameter's range was found."""
REGION_JSON = RANGES_JSON.with_name("param_region.json")
"""Written by ``python -m bench.param_region``: the validated region's samples and figures."""


def parameters_markdown(ranges_json: Path = RANGES_JSON) -> str:
    """docs/parameters.md, generated from the one table in autopilot/params.py (and the range sweep's JSON)."""
    lines = [
        "# Parameters",
        "",
        "Generated from `autopilot/params.py` by `pitchloop params --markdown > docs/parameters.md`;",
        "a test fails when this file and the table disagree. Every parameter can be set from a",
        "ground station (PARAM_SET, validated against its range and echoed; an integer parameter",
        "travels as INT32 and keeps the whole number ArduPilot's cast makes of a fraction), on the",
        "command line (`--param NAME=VALUE`) or from a parameter file (`--params FILE`). A value",
        "outside its range is refused with a message naming the parameter, the range and the value;",
        "so is a combination of in-range values outside the validated region (below, \"The validated",
        "region\"), with the parameters that put it there.",
        "Ground-station metadata: `pitchloop params --xml FILE` (MAVProxy) and `--qgc-json FILE`",
        "(QGroundControl), see docs/gcs.md.",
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
    region_json = ranges_json.with_name(REGION_JSON.name)
    if region_json.exists():
        lines += region_markdown(json.loads(region_json.read_text()))
    if ranges_json.exists():
        lines += ranges_markdown(json.loads(ranges_json.read_text()))
    return "\n".join(lines) + "\n"


def _pct(x: float) -> str:
    """A share of the box (a sample of 65,536 points): two significant digits, or below one point."""
    return f"{100.0 * x:.2g} %" if x > 0.0 else "< 0.002 % (none of 65,536 points)"


def region_markdown(doc: dict) -> list[str]:
    """The "validated region" section: the rule, its weights, and what was flown to find and check it."""
    groups = doc["groups"]
    val_total = sum(g["validate"]["samples"] for g in groups)
    lines = [
        "",
        "## The validated region",
        "",
        f"Generated from `docs/param_region.json`, which `{doc['command'].strip()}` writes with the rule",
        f"`autopilot/param_region.json` (run from the repository root; the last run took "
        f"{doc['wall_s'] / 60:.0f} min on 2 shared cores, code `{doc['code']}`).",
        "",
        "Each range above was measured one parameter at a time; values each in range can still fly",
        "badly together. So each law's parameters are also judged as one point, in normalised",
        "coordinates z (0 at the default, +1 at the upper end of the range, -1 at the lower; logarithmic",
        "on a side whose ends are both positive, linear on a side that reaches 0). A combination is",
        "accepted when its score",
        "",
        "    s = sum over the law's parameters of  up * max(z, 0) + down * max(-z, 0)  <=  1,",
        "",
        "with the weights below, each in [0, 1] so that every single range end stays valid as measured.",
        "A ground station's PARAM_SET that would leave the region is refused (the value is echoed",
        "unchanged, a STATUSTEXT says why); `--param` and `--params FILE` are judged as one combination",
        "(a file, whatever the order of its lines). `--allow-unvalidated` flies any in-range combination",
        "(simulate, envelope, autopilot); the loss-of-control watchdog still guards it. The rule judges",
        "in the coordinates of Delilah's box, where it was measured: an airframe file that narrows a",
        "scheduled law's range is still judged, a law with gains of the airframe's own (the T-38's PID)",
        "is checked against its ranges only. A score up to 1 + 1e-4 is accepted: room for the float32",
        "a ground station sends and the six decimals of MAVProxy's `param save`.",
        "",
        "A ground station's parameter load (MAVProxy's `param load`) sends one PARAM_SET per line, in",
        "the file's order, and each is judged on its own: from one valid set to another, a line may be",
        "refused on the way, when the mix of old and new values is outside. The score is a sum of one",
        "term per parameter, so a second load of the same file takes the rest (every lowering step was",
        "taken in the first, and each raising step then stays below the target's score). A file given",
        "to `--params` is judged whole.",
        "",
        "How the weights were found:",
        "1. **Sample** each law's parameters together: a scrambled Sobol sequence (`scipy.stats.qmc`) in",
        "   z, as a radial design (a point of the box, and the fraction of the way to it from the defaults:",
        "   a plain box sample of 14 dimensions lies far out in most of them at once and never near the",
        "   defaults, where the region's edge is).",
        "2. **Fly** each sample, one run of the paper scenario at seed 0, at every condition of its law.",
        "   It *keeps control with margin* when the watchdog never trips and the RMS error stays within",
        f"   {doc['label_ratio']:g} x that condition's nominal (the defaults, same seed) at every condition.",
        "3. **Fit** the weights with a linear program (`scipy.optimize.linprog`): minimise the mean score",
        "   of the samples that keep control, so that as many as possible are accepted, with every other",
        f"   sample scoring at least {doc['margin']:g} (outside, with room).",
        "4. **Refine**: fly fresh samples the fit accepts, add them to the fit, and fit again, "
        f"{doc['rounds'] - 1} times.",
        "5. **Validate** the last fit on fresh samples it accepts (never fitted on) and fly them all.",
        "6. **Calibrate**, where that sample holds a run over 10 x the nominal RMS error without a",
        "   loss-of-control verdict: it becomes a calibration set, every weight is divided by a factor just",
        "   below the lowest score of such a run (the region shrinks toward the defaults, keeping its shape),",
        "   and another fresh sample of as many accepted sets validates the shrunk rule (the last one is",
        "   the validation in the table; each earlier one is listed below).",
        "",
        "| law | conditions | design: samples, keep control, lose control, over 10 x with no verdict "
        "| fitted on (failing inside) | validated: accepted sets | lose control | over 3 x nominal "
        "| over 10 x, no verdict | share of the box accepted |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for g in groups:
        de, va, last = g["design"], g["validate"], g["rounds"][-1]
        conds = "; ".join(f"{c[0]} {c[1]}{'' if c[2] else ' no rate sensors'}{f' gust {c[3]:g} ft/s' if c[3] else ''}"
                          for c in g["conditions"])
        lines.append(f"| {g['title']} | {conds} | {de['samples']}, {de['keep_control']}, {de['lost']}, "
                     f"{de['over_10x_unflagged']} | {last['fit_on']} ({last['failing_inside']}) | {va['samples']} | "
                     f"{va['lost']} | {va['over_3x']} | {va['over_10x_unflagged']} | {_pct(g['box_share'])} |")
    for g in groups:
        for j, cal in enumerate(g.get("calibration") or [], 1):
            source = "the last round's probes" if j == 1 else "the validation before"
            lines += ["", f"Calibration {j}, {g['title']}: {source}, {cal['from']['samples']} accepted sets, held "
                      f"{cal['from']['over_10x_unflagged']} run(s) over 10 x without a verdict, the lowest at score "
                      f"{cal['lowest_score_over']:.3f}; every weight was divided by {cal['factor']:g} x that "
                      f"= {cal['shrink']:.3f} (rounded up to 0.001, at most 1), and a fresh sample of the shrunk "
                      "rule validated it."]
    lines += [
        "",
        f"In all, {val_total} accepted sets were flown in the last validation, "
        f"{sum(g['validate']['over_10x_unflagged'] for g in groups)} of them over 10 x the nominal RMS error "
        "without a loss-of-control verdict. Each round: what it was fitted on, and the fresh samples it",
        "accepted, flown after it (added to the next fit; the last round's are the validation above, or",
        "the first calibration set):",
        "",
        "| law | round | fitted on | probes accepted | lose control | over 3 x | over 10 x, no verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for g in groups:
        for k, r in enumerate(g["rounds"], 1):
            v = r["validate"]
            lines.append(f"| {g['title']} | {k} | {r['fit_on']} | {v['samples']} | {v['lost']} | {v['over_3x']} | "
                         f"{v['over_10x_unflagged']} |")
    lines += [
        "",
        "The weights (0: that side of the range is free; 1: its end alone uses the whole budget):",
        "",
        "| law | parameter | up (toward hi) | down (toward lo) |",
        "|---|---|---|---|",
    ]
    for g in groups:
        for name, a, b in zip(g["names"], g["up"], g["down"], strict=True):
            lines.append(f"| {g['title']} | `{name}` | {a:.3g} | {b:.3g} |")
    lines += [
        "",
        "What it costs: the share of the box accepted (last column of the first table) is the part of",
        "the one-at-a-time ranges that may be flown in combination; a change that would leave the region",
        "must be made in another order, or together from a file or the command line. Every single range",
        "end stays valid, but the parameters of a law share one budget: with weights near 1, two",
        "parameters may go about halfway to their ends together, four a quarter. "
        + " ".join(f"The {g['title']}: {sum(w >= 1.0 for w in g['up'] + g['down'])} of its "
                   f"{2 * len(g['names'])} weights are 1{' after calibrating' if g.get('calibration') else ''}."
                   for g in groups),
        "The rule is convex and linear in z: it refuses many combinations that would have flown (the",
        "samples that keep control but score above 1), the price of a rule simple enough to state and",
        "to check at every PARAM_SET; `--allow-unvalidated` flies them, still under the watchdog.",
    ]
    return lines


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
        "   The search starts at the end of the table's first, unmeasured range (if that passes, it is the",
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


XML_VEHICLE = "ArduPlane"
"""The name of the XML's vehicle element and its parameters' ``VEHICLE:`` prefix: what MAVProxy calls a
``MAV_TYPE_FIXED_WING`` vehicle (its ``vehicle_name``; without ``set_xml_filepath`` it opens
``~/.mavproxy/ArduPlane.xml``). MAVProxy itself reads the first vehicle element whatever its name."""
VEHICLE_GROUPS = ("pitch", "command")
"""The loop's own parameters, in the vehicle element (as ArduPlane's Parameters.cpp holds its own);
each other group is a library element named by its prefix, as ArduPilot's libraries are."""
ADVANCED_GROUPS = ("differentiator", "pid", "watchdog")


def _user(p: ParamSpec) -> str:
    return "Advanced" if p.group in ADVANCED_GROUPS else "Standard"


def _prefix(group: str) -> str:
    names = [p.name for p in PARAM_SPECS if p.group == group]
    return names[0].split("_", 1)[0] + "_"


def _xml_param(parent: ET.Element, p: ParamSpec, name: str) -> None:
    doc = p.description + (" (a whole number)" if p.integer else "")
    e = ET.SubElement(parent, "param", humanName=p.title, name=name, documentation=doc, user=_user(p))
    if p.values:  # first child: MAVProxy reads a parameter's values from its first element
        values = ET.SubElement(e, "values")
        for code, label in p.values:
            ET.SubElement(values, "value", code=str(code)).text = label
    ET.SubElement(e, "field", name="Range").text = f"{p.lo:g} {p.hi:g}"
    if p.unit:
        ET.SubElement(e, "field", name="Units").text = p.unit
    if p.integer:
        ET.SubElement(e, "field", name="Increment").text = "1"


def parameters_xml(specs: Sequence[ParamSpec] = PARAM_SPECS) -> str:
    """The table in ArduPilot's ``apm.pdef.xml`` layout: ``<paramfile><vehicles><parameters name=...>``
    with ``VEHICLE:NAME`` params, then ``<libraries>`` with one ``<parameters name="PREFIX_">`` a group;
    each ``<param humanName name documentation user>`` holds ``<field name="Range">lo hi</field>``,
    ``Units`` and, for an enumeration, ``<values><value code=...>``. MAVProxy needs both
    sections, each with at least one param (it iterates ``vehicles.parameters.param`` and every
    ``libraries.parameters.param``). ``specs``: the table with an airframe's ranges (``table_specs``)."""
    root = ET.Element("paramfile")
    vehicle = ET.SubElement(ET.SubElement(root, "vehicles"), "parameters", name=XML_VEHICLE)
    libraries = ET.SubElement(root, "libraries")
    groups: dict[str, ET.Element] = {}
    for p in specs:
        if p.group in VEHICLE_GROUPS:
            _xml_param(vehicle, p, f"{XML_VEHICLE}:{p.name}")
            continue
        if p.group not in groups:
            groups[p.group] = ET.SubElement(libraries, "parameters", name=_prefix(p.group))
        _xml_param(groups[p.group], p, p.name)
    ET.indent(root)
    return ('<?xml version="1.0" encoding="utf-8"?>\n'
            "<!-- generated from autopilot/params.py by pitchloop params (option xml) -->\n"
            + ET.tostring(root, encoding="unicode") + "\n")


def _decimals(p: ParamSpec) -> int:
    """Enough decimal places to show the default and both ends of the range (at most 7)."""
    if p.integer:
        return 0
    places = [len(f"{v:.7f}".rstrip("0").split(".")[1]) for v in (p.default, p.lo, p.hi)]
    return max(1, *places)


def qgc_parameter(p: ParamSpec) -> dict:
    """One entry of the component-metadata ``parameters`` array (keys as parameter.schema.json)."""
    entry = {"name": p.name, "type": "Int32" if p.integer else "Float", "shortDesc": p.title,
             "longDesc": p.description, "units": p.unit, "default": p.default, "min": p.lo, "max": p.hi,
             "decimalPlaces": _decimals(p), "group": PARAM_GROUP_TITLES[p.group], "category": _user(p)}
    if p.integer:
        entry.update(default=int(p.default), min=int(p.lo), max=int(p.hi), increment=1)
    if p.values:
        entry["values"] = [{"value": code, "description": label} for code, label in p.values]
    return entry


def parameters_qgc_json(specs: Sequence[ParamSpec] = PARAM_SPECS) -> str:
    """QGroundControl's parameter metadata: ``{"version": 1, "parameters": [...]}`` (QGC's
    ``CompInfoParam`` accepts version 1 only)."""
    return json.dumps({"version": 1, "parameters": [qgc_parameter(p) for p in specs]}, indent=2) + "\n"


def table_specs(schedule: str | None) -> list[ParamSpec]:
    """The table in order, with the defaults and ranges a schedule file gives its airframe: the
    ranges the flight computer run with ``--schedule`` validates against."""
    own = schedule_specs(schedule) if schedule else {}
    return [own.get(p.name, PARAM_BY_NAME[p.name]) for p in PARAM_SPECS]
