"""``docs/robustness.md`` and its figures, from a campaign's ``results.json`` (``pitchloop campaign --doc``).

Every number on the page is read from the campaign's rows: per family a table (per level and
controller: mean and worst RMS e, max e, reversals/s, runs lost), a plot of RMS e against the swept
quantity, a heat map over (Mach, altitude) at the family's harshest level, and the verdict's
sentences, which are counts over the same rows.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from tools.metrics import WINDOW_S

PAGE = "robustness.md"
FIGURES = "figures"
COLORS = {"hybrid": "tab:blue", "pid": "tab:orange", "super-twisting": "tab:green", "twisting": "tab:red",
          "relay": "tab:purple"}
MARKERS = ("o", "s", "^", "D")
NAMES = {"hybrid": "hybrid", "pid": "PID", "super-twisting": "super-twisting", "twisting": "twisting",
         "relay": "relay"}


TUNED_COLORS = {"hybrid": "navy", "pid": "tab:red"}


def controller_name(c: str) -> str:
    """A results column's name for the page: the law's, ``tuned LAW`` for ``LAW@tuned-LAW``, else ``LAW@SET``."""
    law, _, stem = c.partition("@")
    name = NAMES.get(law, law)
    if not stem:
        return name
    return f"tuned {name}" if stem == f"tuned-{law}" else f"{name}@{stem}"


def controller_color(c: str) -> str | None:
    law, _, stem = c.partition("@")
    return TUNED_COLORS.get(law) if stem else COLORS.get(law)


def _fmt(v: float | None, digits: int = 3) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    if v == 0:
        return "0"
    return f"{v:.{max(digits - 1 - int(math.floor(math.log10(abs(v)))), 0)}f}"


def _levels(family: dict) -> list[dict]:
    """The family's levels in order, one per (label, series)."""
    seen, out = set(), []
    for lv in family["levels"]:
        k = (lv["label"], lv["series"])
        if k not in seen:
            seen.add(k)
            out.append(lv)
    return out


def _stats(rows: list[dict]) -> dict:
    """Over a level's cells (points) of one controller."""
    def vals(name):
        return [r[name] for r in rows if r.get(name) is not None]
    runs = sum(int(r["runs"]) for r in rows)
    lost = sum(int(r["diverged"]) for r in rows if r.get("diverged") is not None)
    rms, worst, max_e, rev = vals("rms_mean"), vals("rms_worst"), vals("max_e_worst"), vals("rev_per_s")
    return {"cells": len(rows), "runs": runs, "lost": lost,
            "rms_mean": float(np.mean(rms)) if rms else None, "rms_worst": max(worst) if worst else None,
            "max_e": max(max_e) if max_e else None, "rev": float(np.mean(rev)) if rev else None,
            "incomplete": len(rms) < len(rows)}


def _index(rows: list[dict]) -> dict:
    idx = defaultdict(list)
    for r in rows:
        idx[(r["family"], r["level"], r["series"], r["controller"])].append(r)
    return idx


def _plot_family(family: dict, idx: dict, controllers: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 4.2))
    series = list(dict.fromkeys(lv["series"] for lv in family["levels"]))
    for c in controllers:
        for s_i, s in enumerate(series):
            levels = [lv for lv in _levels(family) if lv["series"] == s]
            pts = [(lv["x"], _stats(idx[(family["name"], lv["label"], s, c)])) for lv in levels
                   if idx.get((family["name"], lv["label"], s, c))]
            pts = [(x, st) for x, st in sorted(pts, key=lambda p: p[0]) if st["rms_mean"] is not None]
            if not pts:
                continue
            xs = [x for x, _ in pts]
            label = controller_name(c) + (f", {s}" if s else "")
            style = {"marker": MARKERS[s_i % len(MARKERS)], "color": controller_color(c)}
            ax.plot(xs, [st["rms_mean"] for _, st in pts], **style, label=f"{label}: mean over points")
            ax.plot(xs, [st["rms_worst"] for _, st in pts], **style, linestyle=":", alpha=0.6,
                    label=f"{label}: worst run")
    ax.set_yscale("log")
    ax.set_xlabel(family["x_label"])
    ax.set_ylabel(f"RMS e over t in [{WINDOW_S[0]:g}, {WINDOW_S[1]:g}] s [deg]")
    if family["x_ticks"]:
        ax.set_xticks(range(len(family["x_ticks"])), family["x_ticks"])
    ax.set_title(family["title"])
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2 if len(series) > 1 else 1)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _grid(rows: list[dict]) -> tuple[list[float], list[float], dict]:
    alts = sorted({float(r["altitude_ft"]) for r in rows if r.get("altitude_ft") is not None})
    machs = sorted({round(float(r["mach"]), 3) for r in rows if r.get("mach") is not None})
    return alts, machs, {(float(r["altitude_ft"]), round(float(r["mach"]), 3)): r for r in rows
                         if r.get("altitude_ft") is not None}


def _plot_map(family: dict, level: dict, idx: dict, controllers: list[str], path: Path) -> bool:
    """Draw the heat map to ``path``; False (and no file there) if the level has no finite row to show."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.colors as mcolors
    import matplotlib.pyplot as plt

    per = {c: idx.get((family["name"], level["label"], level["series"], c), []) for c in controllers}
    all_rows = [r for rs in per.values() for r in rs]
    alts, machs, _ = _grid(all_rows)
    if not alts:
        path.unlink(missing_ok=True)  # an earlier campaign's map would be read as this one's
        return False

    def image(rows):
        img = np.full((len(alts), len(machs)), np.nan)
        for (a, m), r in _grid(rows)[2].items():
            if r.get("rms_mean") is not None:
                img[alts.index(a), machs.index(m)] = r["rms_mean"]
        return img
    imgs = {c: image(per[c]) for c in controllers}
    finite = np.concatenate([v[np.isfinite(v)] for v in imgs.values()])
    if finite.size == 0:
        path.unlink(missing_ok=True)
        return False
    norm = mcolors.LogNorm(vmin=max(finite.min(), 1e-4), vmax=max(finite.max(), finite.min() * 1.01))
    pair = len(controllers) >= 2
    n = len(controllers) + (1 if pair else 0)
    fig, axes = plt.subplots(1, n, figsize=(3.6 * n, 3.4), squeeze=False)
    extent_kw = {"origin": "lower", "aspect": "auto"}
    for ax, c in zip(axes[0], controllers, strict=False):
        im = ax.imshow(imgs[c], norm=norm, cmap="viridis", **extent_kw)
        ax.set_title(f"{controller_name(c)}: mean RMS e [deg]", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    if pair:
        a, b = controllers[0], controllers[1]
        ratio = np.log2(imgs[b] / imgs[a])
        lim = max(float(np.nanmax(np.abs(ratio))) if np.isfinite(ratio).any() else 1.0, 0.5)
        ax = axes[0][-1]
        im = ax.imshow(ratio, cmap="RdBu_r", vmin=-lim, vmax=lim, **extent_kw)
        ax.set_title(f"log2({controller_name(b)} / {controller_name(a)}): > 0 {controller_name(a)} better", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.046)
    for ax in axes[0]:
        ax.set_xticks(range(len(machs)), [f"{m:.2f}" for m in machs], fontsize=7, rotation=90)
        ax.set_yticks(range(len(alts)), [f"{a / 1000:.0f}k" for a in alts], fontsize=7)
        ax.set_xlabel("Mach")
        ax.set_ylabel("altitude [ft]")
    fig.suptitle(f"{family['title']}: {level['label']}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def _wins(family: dict, idx: dict, a: str, b: str, level: dict | None = None) -> tuple[int, int, int, float | None]:
    """(cells where a has the lower mean RMS e, where b has, compared, median b/a) over the family's levels."""
    wa = wb = 0
    ratios = []
    for lv in ([level] if level else _levels(family)):
        ra = {r["point"]: r for r in idx.get((family["name"], lv["label"], lv["series"], a), [])}
        rb = {r["point"]: r for r in idx.get((family["name"], lv["label"], lv["series"], b), [])}
        for p in ra.keys() & rb.keys():
            x, y = ra[p]["rms_mean"], rb[p]["rms_mean"]
            if x is None or y is None:
                continue
            wa += x < y
            wb += y < x
            ratios.append(y / x)
    return wa, wb, wa + wb, float(np.median(ratios)) if ratios else None


def _verdict(families: list[dict], idx: dict, controllers: list[str]) -> list[str]:
    """Sentences of counts: the first controller (the hybrid law) against each other one."""
    if len(controllers) < 2:
        return ["One controller only: nothing to compare."]
    a, na = controllers[0], controller_name(controllers[0])
    summary, lines = [], []
    for b in controllers[1:]:
        nb = controller_name(b)
        leads = {a: [], b: []}
        for fam in families:
            wa, wb, n, _ = _wins(fam, idx, a, b)
            if wa != wb:
                leads[a if wa > wb else b].append(f"{fam['title']} ({max(wa, wb)} of {n})")
        lost = {c: sum(_stats(rs)["lost"] for (_, _, _, cc), rs in idx.items() if cc == c) for c in (a, b)}
        summary.append(
            f"Against the {nb}, counting (level, point) cells by the lower mean RMS e: the {na} law leads in "
            f"{'; '.join(leads[a]) or 'no family'}. The {nb} leads in {'; '.join(leads[b]) or 'no family'}. "
            f"Runs lost, summed over every family's levels: {na} {lost[a]}, {nb} {lost[b]}.")
        summary.append("")
    for fam in families:
        harsh = next(lv for lv in _levels(fam) if lv["label"] == fam["harsh"])
        parts = []
        for b in controllers[1:]:
            nb = controller_name(b)
            wa, wb, n, med = _wins(fam, idx, a, b)
            ha, hb, hn, hmed = _wins(fam, idx, a, b, harsh)
            lost = {c: sum(_stats(idx.get((fam["name"], lv["label"], lv["series"], c), []))["lost"]
                           for lv in _levels(fam)) for c in (a, b)}
            at = (f"; at {harsh['label']} {na} {ha}, {nb} {hb} of {hn} points, median ratio {_fmt(hmed)}" if hn
                  else "")
            parts.append(f"against the {nb}, lower mean RMS e in {wa} of {n} cells ({nb} {wb}; median "
                         f"{nb}/{na} ratio {_fmt(med)}{at}); runs lost {na} {lost[a]}, {nb} {lost[b]}")
        lines.append(f"- **{fam['title']}**: the {na} law, " + "; ".join(parts) + ".")
    return summary + lines


def _flown(results: dict) -> tuple[list[dict], list[str]]:
    """The rows that flew (no error) and their controllers, in the order --controllers gave them:
    the first leads the verdict."""
    rows = [r for r in results["rows"] if not r.get("error")]
    have = {r["controller"] for r in rows}
    return rows, [c for c in results.get("controllers") or dict.fromkeys(r["controller"] for r in rows) if c in have]


def family_verdicts(results: dict) -> list[dict]:
    """The short verdict, one record per family of a campaign's results: per controller (keyed by its
    name on the page) the ``_stats`` of all its cells in the family (``rms_mean``: the mean over those
    cells of each cell's mean RMS e [deg]; ``lost``, ``runs``), and ``lower``, the controller whose mean
    is the lowest (None if no controller has one)."""
    rows, controllers = _flown(results)
    idx = _index(rows)
    out = []
    for fam in results["families"]:
        stats = {controller_name(c): _stats([r for lv in _levels(fam)
                                             for r in idx.get((fam["name"], lv["label"], lv["series"], c), [])])
                 for c in controllers}
        means = {name: st["rms_mean"] for name, st in stats.items() if st["rms_mean"] is not None}
        out.append({"family": fam["name"], "title": fam["title"], "controllers": stats,
                    "lower": min(means, key=means.get) if means else None})
    return out


def write_report(results: dict, docs_dir: Path) -> Path:
    """Write ``docs_dir/robustness.md`` and ``docs_dir/figures/robustness_*.png``; return the page."""
    rows, controllers = _flown(results)
    failed = [r for r in results["rows"] if r.get("error")]
    families = results["families"]
    idx = _index(rows)
    fig_dir = docs_dir / FIGURES
    fig_dir.mkdir(parents=True, exist_ok=True)
    points = sorted({r["point"] for r in rows if r["family"] != "jsbsim"})
    runs = sorted({int(r["runs"]) for r in rows})
    out = [
        "# Robustness: where the sliding law earns its place",
        "",
        f"Generated by `{results.get('command', 'pitchloop campaign --doc')}` (from the repository root, on a "
        "Dask LocalCluster, cached in `out/campaign/`) from the campaign's `results.json`: do not edit by hand. "
        "The timing of the default campaign (hybrid and PID) is in `docs/benchmarks.md`.",
        "",
        f"{results['cells']} rows ({len({r.get('key') for r in results['rows']})} distinct cells: the nominal level "
        "each family shows is one cell, flown once): "
        f"{len(families)} scenario families x their levels x "
        f"{', '.join(controller_name(c) for c in controllers)} x {len(points)} Delilah envelope points (the JSBSim "
        f"family: eight T-38 design points) x {'/'.join(str(r) for r in runs)} Monte Carlo runs, the paper's scenario "
        f"(engage at 2 s, ramp and hold, 10 s), paper-mc noise, seed {results['rows'][0]['seed']} for every cell "
        "(so controllers and levels meet the same noise records)."
        + (f" {len(failed)} cells failed and are left out: {failed[0]['error']}" if failed else ""),
        "",
        f"- **RMS e** and **max e**: e = theta - theta_c over t in [{WINDOW_S[0]:g}, {WINDOW_S[1]:g}] s; "
        "the *mean* column averages each point's mean over its runs, the *worst* is the worst run anywhere.",
        "- **rev/s**: servo direction reversals per second in that window (wear, and the chattering the paper "
        "is about).",
        "- **lost**: runs that lost control, the one definition of `autopilot/loop/watchdog.py` applied to the true "
        "state (|e| > 10 deg, or its RMS over 2 s > 5 deg (a sustained oscillation), after a 2 s convergence "
        "allowance, or |theta| > 30 deg, for 0.5 s), out of all runs of the level.",
        "- Heat maps show each point's mean RMS e at the family's harshest level, and the ratio of the two "
        "controllers (red: the first is better).",
        "",
        "## Verdict",
        "",
        *_verdict(families, idx, controllers),
        "",
    ]
    for fam in families:
        levels = _levels(fam)
        has_series = any(lv["series"] for lv in levels)
        out += [f"## {fam['title']}", "", fam["why"], ""]
        head = ["level"] + (["series"] if has_series else [])
        for c in controllers:
            n = controller_name(c)
            head += [f"{n} RMS e mean / worst", f"{n} max e", f"{n} rev/s", f"{n} lost"]
        out += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for lv in levels:
            if not any(idx.get((fam["name"], lv["label"], lv["series"], c)) for c in controllers):
                continue
            cells = [lv["label"]] + ([lv["series"]] if has_series else [])
            for c in controllers:
                st = _stats(idx.get((fam["name"], lv["label"], lv["series"], c), []))
                if not st["cells"]:
                    cells += ["-"] * 4
                    continue
                cells += [_fmt(st["rms_mean"]) + ("*" if st["incomplete"] else "") + " / " + _fmt(st["rms_worst"]),
                          _fmt(st["max_e"]), _fmt(st["rev"]), f"{st['lost']}/{st['runs']}"]
            out.append("| " + " | ".join(cells) + " |")
        fig = fig_dir / f"robustness_{fam['name']}.png"
        _plot_family(fam, idx, controllers, fig)
        harsh = next(lv for lv in levels if lv["label"] == fam["harsh"])
        heat = fig_dir / f"robustness_map_{fam['name']}.png"
        drawn = _plot_map(fam, harsh, idx, controllers, heat)
        out += ["", "Errors in deg; * : some run of some point ended non-finite (its mean is left out).", "",
                f"![RMS e against {fam['x_label']}]({FIGURES}/{fig.name})", "",
                f"![{fam['title']} over the envelope at {harsh['label']}]({FIGURES}/{heat.name})" if drawn
                else f"No heat map: no cell of {harsh['label']} flew.", ""]
    page = docs_dir / PAGE
    page.write_text("\n".join(out))
    return page
