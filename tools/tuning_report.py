"""``docs/tuning.md`` and its figure, from the tuning runs (``pitchloop tune --doc``).

Every figure on the page is a held-out one: the Pareto front of each law is picked from its
training history, then flown again on every Delilah point with the objective's test seeds
(campaign cells, cached in the law's tune folder); the verdict per family is counted from the rows
of a campaign of the tuned sets (``out/campaign/results.json``, seed 0, never tuned on).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from autopilot.param_region import judged, region_rules, to_unit
from autopilot.params import PARAM_BY_NAME
from autopilot.vehicle.param_file import PARAM_SETS_DIR, read_param_file
from tools.campaign import ROOT
from tools.campaign_report import NAMES, _fmt, controller_name
from tools.tune import (
    AIRFRAMES,
    LOST_COST,
    NOMINAL,
    Evaluator,
    airframe_points,
    airframe_specs,
    objective_terms,
    tuned_names,
)

PAGE = "tuning.md"
FIGURE = "figures/tuning_pareto.png"
FRONT_SETS = 5
"""Sets of each law's training front flown again on the test seeds (the chosen one and the defaults among them)."""
COLORS = {"hybrid": "tab:blue", "pid": "tab:orange", "super-twisting": "tab:green"}


def weighted_rms(result: dict, weights: dict[str, float]) -> float:
    """The objective's error part: the weighted mean over its terms of RMS e relative to the paper's hybrid law."""
    return sum(w * result["rms_ratio"][k] for k, w in weights.items()) / sum(weights.values())


def pareto_front(history: list[dict], weights: dict[str, float]) -> list[dict]:
    """The sets no other set beats on both RMS e and servo reversals (runs lost: never on it), by reversals."""
    kept = sorted((h for h in history if h["cost"] < LOST_COST),
                  key=lambda h: (h["rev_per_s"], weighted_rms(h, weights)))
    front, best = [], math.inf
    for h in kept:
        e = weighted_rms(h, weights)
        if e < best:
            front.append(h)
            best = e
    return front


def front_sample(front: list[dict], chosen: dict, k: int = FRONT_SETS) -> list[dict[str, float]]:
    """The chosen set, the defaults (always these two first, even when the same), then up to k - 2
    more sets of the front spread evenly along it."""
    picks = [front[int(i)] for i in np.unique(np.linspace(0, len(front) - 1, max(k - 2, 1)).round())] if front else []
    seen = {tuple(sorted(chosen.items())), ()}
    rest = []
    for h in picks:
        key = tuple(sorted(h["values"].items()))
        if key not in seen:
            seen.add(key)
            rest.append(h["values"])
    return [chosen, {}, *rest]


def held_out_front(doc: dict, out: Path, submitter, warn=None) -> list[dict]:
    """A tuning run's front, sampled, flown on every point of its aircraft with the test seeds
    (``warn``: the cache's refused records, as ``Evaluator``'s)."""
    ev = Evaluator.of(doc["law"], doc["objective"], "test", out, submitter, warn)
    return ev.costs(front_sample(pareto_front(doc["history"], doc["objective"]["families"]), doc["best"]))


def region_place(law: str, values: dict[str, float], specs=PARAM_BY_NAME) -> tuple[float | None, list]:
    """The set's score in its group of the validated region (<= 1 inside; None where the region does
    not judge the group on this airframe) and each parameter's (normalised coordinate in the
    airframe's range, share of the score), largest share first."""
    names = tuned_names(law)
    rule = next(r for r in region_rules() if r.names == names)
    if not judged(names, specs, PARAM_BY_NAME):
        zs = [to_unit(specs[n], values.get(n, specs[n].default)) for n in names]
        return None, sorted(((n, z, 0.0) for n, z in zip(names, zs, strict=True)), key=lambda x: -abs(x[1]))
    terms = rule.terms({n: values.get(n, PARAM_BY_NAME[n].default) for n in names}, PARAM_BY_NAME)
    score = math.fsum(t for _, _, t in terms)
    return score, sorted(((n, z, t / score if score else 0.0) for n, z, t in terms), key=lambda x: -x[2])


def _plot_front(fronts: dict[str, list[dict]], weights: dict[str, float], title: str, path: Path) -> None:
    """``fronts``: per law, its held-out front (the chosen set first, then the defaults)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.6))
    for law, results in fronts.items():
        color = COLORS.get(law)
        drawn = [r for r in results if set(weights) <= set(r["rms_ratio"]) and math.isfinite(r["rev_per_s"])]
        xs = np.array([r["rev_per_s"] for r in drawn])
        ys = np.array([weighted_rms(r, weights) for r in drawn])
        lost = np.array([r["cost"] >= LOST_COST for r in drawn], dtype=bool)
        order = np.argsort(xs)
        ax.plot(xs[order], ys[order], "-", color=color, alpha=0.5)
        ax.plot(xs[~lost], ys[~lost], "o", color=color, label=f"{NAMES.get(law, law)}: training front, held out")
        if lost.any():
            ax.plot(xs[lost], ys[lost], "o", color=color, markerfacecolor="none", markersize=9,
                    label=f"{NAMES.get(law, law)}: lost runs on the test (hollow)")
        for r, marker, what in ((results[0], "*", "tuned"), (results[1], "X", "defaults")):
            if r in drawn:
                ax.plot(r["rev_per_s"], weighted_rms(r, weights), marker, color=color, markersize=14,
                        markeredgecolor="black", markerfacecolor=color if r["cost"] < LOST_COST else "none",
                        label=f"{NAMES.get(law, law)} {what}")
    ax.axhline(1.0, color="grey", linestyle=":", linewidth=1)
    ax.set_xlabel("servo reversals [1/s], mean over the cells")
    ax.set_ylabel("weighted mean RMS e / the paper's hybrid law")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def family_verdict(campaign: dict | None, a: str, b: str,
                    objectives: tuple[dict, ...] = ()) -> tuple[list[str], list[str]]:
    """Per family of the campaign, tuned law a against tuned law b: mean RMS e over (level, point)
    cells, cells won, runs lost, mean reversals; then the counts. And the families b wins.
    ``objectives``: the tuning runs' objectives, to say whether the search flew a cell where a loses runs."""
    if campaign is None:
        return ["No campaign of the tuned sets yet (`out/campaign/results.json`): run the campaign this page "
                "names."], []
    rows = [r for r in campaign["rows"] if not r.get("error")]
    have = {r["controller"] for r in rows}
    if a not in have or b not in have:
        return [f"The campaign in `out/campaign/results.json` has no rows of {a} and {b}: run the campaign this "
                "page names."], []
    na, nb = controller_name(a), controller_name(b)
    out = [f"| family | {na} mean RMS e | {nb} mean RMS e | lower | cells {na} / {nb} | {na} rev/s | {nb} rev/s | "
           f"lost {na} / {nb} |", "|---|---:|---:|---|---:|---:|---:|---:|"]
    won = lost_a = lost_b = 0
    b_wins = []
    revs = {a: [], b: []}
    compared = 0
    for fam in campaign["families"]:
        mine = {c: {(r["level"], r["series"], r["point"]): r for r in rows
                    if r["family"] == fam["name"] and r["controller"] == c} for c in (a, b)}
        keys = [k for k in mine[a].keys() & mine[b].keys()
                if mine[a][k]["rms_mean"] is not None and mine[b][k]["rms_mean"] is not None]
        if not keys:
            continue
        compared += 1
        ma, mb = (float(np.mean([mine[c][k]["rms_mean"] for k in keys])) for c in (a, b))
        wa = sum(mine[a][k]["rms_mean"] < mine[b][k]["rms_mean"] for k in keys)
        la, lb = (sum(int(r["diverged"] or 0) for r in mine[c].values()) for c in (a, b))
        ra, rb = (float(np.mean([mine[c][k]["rev_per_s"] for k in keys])) for c in (a, b))
        revs[a] += [mine[a][k]["rev_per_s"] for k in keys]
        revs[b] += [mine[b][k]["rev_per_s"] for k in keys]
        won += ma < mb
        if mb < ma:
            b_wins.append(fam["name"])
        lost_a += la
        lost_b += lb
        out.append(f"| {fam['title']} | {_fmt(ma)} | {_fmt(mb)} | {na if ma < mb else nb} | {wa} / {len(keys) - wa} | "
                   f"{_fmt(ra)} | {_fmt(rb)} | {la} / {lb} |")
    out += ["", f"**{na} has the lower mean RMS e in {won} of {compared} families**; runs lost {na} {lost_a}, "
                f"{nb} {lost_b}; mean servo reversals over every compared cell {_fmt(float(np.mean(revs[a])))} /s "
                f"against {_fmt(float(np.mean(revs[b])))} /s.", ""]
    losses = [r for r in rows if r["controller"] == a and r.get("diverged")]
    if losses:
        def trained(r: dict) -> str:
            for obj in objectives:
                if obj.get("aircraft", "delilah") != ("T38" if r["family"] == "jsbsim" else "delilah"):
                    continue
                term = any(t == (r["family"], r["level"]) for t in objective_terms(obj).values())
                point = r["point"] in (obj["train"].get("points") or [r["point"]])
                return ("a cell the search flew (on its own seeds)" if term and point else
                        "a level the search flew, not at this point" if term else "a level the search never flew")
            return "a cell of no tuning run"
        out.append(f"**{na} loses runs** in " + "; ".join(
            f"{r['family']} / {r['level']} at {r['point']} ({r['diverged']} of {r['runs']}: {trained(r)})"
            for r in losses) + ".")
        out.append("")
    nominal = {c: [r for r in rows if r["controller"] == c and r["level"] == NOMINAL and r["family"] != "jsbsim"
                   and r["rms_mean"] is not None] for c in dict.fromkeys(r["controller"] for r in rows)}
    worst = {c: max(rs, key=lambda r: r["rms_mean"]) for c, rs in nominal.items() if rs}
    if worst:
        out.append("The undisturbed scenario over the Delilah envelope (the nominal level, 20 runs a point): the "
                   "worst point's mean RMS e: " + "; ".join(
                       f"{controller_name(c)} {_fmt(r['rms_mean'])} deg at {r['point']}" for c, r in worst.items())
                   + ".")
    return out, b_wins


def _why_lost(families: list[str], fronts: dict[str, list[dict]], docs: dict[str, dict],
              laws: tuple[str, str] = ("hybrid", "pid")) -> list[str]:
    """For each family the tuned PID wins: the best any set on the hybrid law's held-out front does
    at that family's term (on the aircraft whose objective has it), against the tuned PID's."""
    out = []
    for fam in families:
        runs = {d["law"]: r for r, d in docs.items() if fam in d["objective"]["families"]}
        if any(runs.get(law) is None for law in laws):
            continue
        hybrid, pid = (fronts[runs[law]] for law in laws)
        kept = [(i, r) for i, r in enumerate(hybrid) if r["cost"] < LOST_COST and fam in r["rms_ratio"]]
        if not kept or fam not in pid[0]["rms_ratio"]:
            continue
        i, best = min(kept, key=lambda x: x[1]["rms_ratio"][fam])
        which = "the tuned set" if i == 0 else "the defaults" if i == 1 else f"front set {i - 1}"
        hb, pt = best["rms_ratio"][fam], pid[0]["rms_ratio"][fam]
        verdict = ("no set on the hybrid law's front reaches the tuned PID there" if hb > pt else
                   "a set on the front would win it, at the cost of the other terms (the table above)")
        out.append(f"- **{fam}** (its harshest level, the test seeds): the best hybrid set on the front is "
                   f"{which}, {_fmt(hb)} x the reference at {_fmt(best['rev_per_s'])} reversals/s; the tuned "
                   f"PID {_fmt(pt)} x: {verdict}.")
    if out:
        out = ["Where the tuned PID wins, why, from the held-out fronts:", "", *out]
    return out


def write_tuning_doc(docs: dict[str, dict], fronts: dict[str, list[dict]], campaign: dict | None,
                     command: str, docs_dir: Path) -> Path:
    """Write ``docs_dir/tuning.md`` and one front figure per aircraft, from each run's ``tune.json``
    (keyed by run: LAW or AIRCRAFT-LAW) and its held-out front."""
    out = [
        "# Tuning: one procedure for every law",
        "",
        f"Generated by `{command}` from the tuning runs in `out/tune/*/tune.json` and the campaign in "
        "`out/campaign/results.json`: do not edit by hand. Every figure below is held out: flown on seeds the "
        "search never saw, at every envelope point of the aircraft.",
        "",
        "    pitchloop tune --law hybrid; pitchloop tune --law pid                        # Delilah",
        "    pitchloop tune --law hybrid --aircraft T38; pitchloop tune --law pid --aircraft T38",
        "    pitchloop campaign --controllers hybrid@tuned-hybrid,pid@tuned-pid,hybrid --doc   # docs/robustness.md",
        "    pitchloop tune --doc                                                          # this page",
        "",
        "## The procedure",
        "",
        "The same for every law, on each aircraft:",
        "",
        "- **Objective** (a JSON file to copy and edit, `--objective`): the weighted mean over its terms of RMS e "
        "relative to the hybrid law at its defaults (the paper's, on Delilah) on the same cell: one reference for "
        "every law, so the costs of two laws compare. Plus `reversal_weight` per servo reversal per second "
        "(chattering). A set that loses a run costs 10^6 x (1 + the share lost): any set that keeps control is "
        f"better. Terms: `{NOMINAL}`, the undisturbed scenario; a family, at its harshest level; `FAMILY:LEVEL`.",
        "- **Search**: CMA-ES (the `cmaes` library) over the law's parameters in normalised coordinates "
        "(0 the default, +/-1 the ends of the range), started at the defaults, the box mapped onto the validated "
        "region where the region judges the group, so every set tried may be set on the vehicle. The defaults are "
        "the first set flown. The budget is counted in sets, the same for every law: `--population` a generation, "
        "`--maxiter` generations after the first. CMA-ES replaced `scipy.optimize.differential_evolution`, whose "
        "best set after the same 120 sets cost 1.6 x CMA-ES's on the hybrid law's Delilah objective "
        "(docs/design_notes.md).",
        "- **Train and test apart**: the search flies only the training points and seeds; every figure here is "
        "from the test seeds at every point, or from the campaign (seed 0).",
        "",
    ]
    for aircraft in AIRFRAMES:
        runs = {r: d for r, d in docs.items() if d.get("aircraft", "delilah") == aircraft}
        if not runs:
            continue
        obj = next(iter(runs.values()))["objective"]
        weights = obj["families"]
        train, test = obj["train"], obj["test"]
        figure = FIGURE if aircraft == "delilah" else FIGURE.replace(".png", f"_{aircraft}.png")
        (docs_dir / figure).parent.mkdir(parents=True, exist_ok=True)
        title = "Delilah" if aircraft == "delilah" else f"The JSBSim {aircraft}"
        _plot_front({d["law"]: fronts[r] for r, d in runs.items()}, weights,
                    f"{title}: RMS e against chattering, held out", docs_dir / figure)
        given = Path(next(iter(runs.values())).get("objective_file", "tools/objectives/default.json"))
        shown = given.relative_to(ROOT).as_posix() if given.is_absolute() and given.is_relative_to(ROOT) else given
        out += [f"## {title}", "",
                f"- Objective `{shown}`: "
                + ", ".join(f"{k} {w:g}" for k, w in weights.items())
                + f"; reversal weight {obj['reversal_weight']:g}; limits (worst cell, deg) "
                f"{obj.get('limits') or 'none'}.",
                f"- Training: points {', '.join(train.get('points') or ['all'])}; seeds {train['seeds']}; "
                f"{train['runs']} runs a cell.",
                f"- Test: {', '.join(test['points']) if test.get('points') else 'every point'}; seeds {test['seeds']}; "
                f"{test['runs']} runs a cell.", "",
                "| law | parameters | sets (population x generations) | training cells | best training cost "
                "| defaults' "
                "| test cost, tuned / defaults | test runs lost |",
                "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for d in runs.values():
            defaults = next((h["cost"] for h in d["history"] if not h["values"]), math.nan)
            t = d.get("test", {})
            tc = f"{t['tuned']['cost']:.4f} / {t['defaults']['cost']:.4f}" if t else "-"
            tl = f"{t['tuned']['lost']} / {t['defaults']['lost']}" if t else "-"
            n_points = len(train.get("points") or ()) or len(airframe_points(aircraft))
            cells = d["evaluations"] * len(weights) * n_points * len(train["seeds"])
            out.append(f"| {NAMES.get(d['law'], d['law'])} | {len(d['names'])} | {d['evaluations']} "
                       f"({d['search']['population']} x {d['search']['generations']}) | {cells} | {d['best_cost']:.4f} "
                       f"| {defaults:.4f} | {tc} | {tl} |")
        out += ["", "### RMS e against chattering", "",
                f"Each law's training front (the sets no other beats on both), up to {FRONT_SETS} of them spread "
                "along it with the chosen set (star) and the defaults (cross), flown again on the test seeds at "
                "every point. 1 on the vertical axis is the reference.", "",
                f"![Pareto front, {title}]({figure})", "",
                "| law | set | weighted RMS e / reference | rev/s | runs lost | " + " | ".join(weights) + " |",
                "|---|---|---:|---:|---:|" + "---:|" * len(weights)]
        for r, d in runs.items():
            for i, res in enumerate(fronts[r]):
                what = "tuned" if i == 0 else "defaults" if i == 1 else f"front {i - 1}"
                ratios = " | ".join(_fmt(res["rms_ratio"].get(k)) for k in weights)
                err = _fmt(weighted_rms(res, weights)) if set(weights) <= set(res["rms_ratio"]) else "n/a"
                err += "" if res["cost"] < LOST_COST else " (lost runs)"
                out.append(f"| {NAMES.get(d['law'], d['law'])} | {what} | {err} | {_fmt(res['rev_per_s'])} | "
                           f"{res['lost']} | {ratios} |")
        out += ["", "### The chosen sets", "",
                "Each the set of lowest training cost (error and chattering as the objective weighs them, among "
                "the sets that lost no run if any did not), shipped as a named set (`autopilot/param_sets/`): "
                "`--params NAME` on `autopilot`, "
                "`simulate`, `envelope`, `demo`; `--controllers LAW@NAME` on the campaign. The defaults stay the "
                "paper's.", ""]
        specs = airframe_specs(aircraft)
        for d in runs.values():
            law = d["law"]
            score, terms = region_place(law, d["best"], specs)
            shipped = PARAM_SETS_DIR / ("" if aircraft == "delilah" else aircraft) / f"tuned-{law}.parm"
            same = shipped.is_file() and read_param_file(shipped, specs) == d["best"]
            where = (f"Region score {score:.3f} (inside: at most 1)." if score is not None else
                     "The region does not judge this group on this airframe (its ranges are the airframe's own); "
                     "z is in those ranges.")
            ship_name = shipped.relative_to(PARAM_SETS_DIR.parent.parent).as_posix()
            lost_all = d["best_cost"] >= LOST_COST
            survival = (" **Every set this search tried lost runs in training**, so they were ranked by the "
                        "share of runs lost alone (the cost of a lost run outweighs any error): this set is the one "
                        "that lost fewest, not one tuned for error; its figures on the other terms are what that "
                        "ranking left them." if lost_all else "")
            out += [f"#### {NAMES.get(law, law)}: `{ship_name if same else 'not shipped'}`",
                    "", where + " Normalised coordinate z: 0 the default, +/-1 the range's end." +
                    ("" if same else f" **This run's set is not the shipped one** (`{ship_name}`).") + survival, "",
                    "| parameter | default | tuned | z | share of the score |", "|---|---:|---:|---:|---:|"]
            for name, z, share in terms:
                spec = specs[name]
                out.append(f"| {name} | {spec.default:g} | {d['best'].get(name, spec.default):g} | {z:+.2f} | "
                           f"{f'{share:.0%}' if score is not None else '-'} |")
            out.append("")
    verdict, b_wins = family_verdict(campaign, "hybrid@tuned-hybrid", "pid@tuned-pid",
                                      tuple(d["objective"] for d in docs.values()))  # an airframe's laws: alike
    out += ["## Verdict per family", "",
            "From the campaign's rows, every level of every family at every point (seed 0, 20 runs a cell): the "
            "tuned hybrid set against the tuned PID set (on the T-38's family, the T-38's sets). *mean RMS e*: "
            "over the family's (level, point) cells; *cells*: how many each has the lower mean RMS e in.", "",
            *verdict, "", *_why_lost(b_wins, fronts, docs), ""]
    page = docs_dir / PAGE
    page.write_text("\n".join(out))
    return page
