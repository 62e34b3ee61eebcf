"""The hybrid law and the re-tuned PID on the JSBSim T-38, measured for docs/jsbsim.md.

In the in-process Monte Carlo (tools/closed_loop.py), paper-mc noise, seed 0, the flight
computer scheduled by the shipped T-38 design file (``autopilot/schedules/T38.json``,
made by ``pitchloop design`` and ``tools/tune_pid.py``, since folded into ``pitchloop tune``;
``git show d1cd648:tools/tune_pid.py``):

1. **Envelope**: the paper scenario at every design point, hybrid with rate sensors and
   without (the primary problem), and the PID with its T-38 gains.
2. **Profiles**: step, doublet and sine sweep besides the paper's ramp at the envelope's
   corners: the lowest and highest altitude, each at its lowest and highest Mach (three
   points on the T-38, whose 40,000 ft row has one).
3. **Design**: the fit's residuals, from the design file; ``pitchloop design --aircraft
   delilah``'s check against the paper.

Figures go to docs/jsbsim.json and the tables between the ``<!-- jsbsim:NAME -->`` markers
of docs/jsbsim.md are regenerated from it. Run from the repository root:
    python -m bench.jsbsim_flights [--runs 10] [--quick] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import load_schedule, read_schedule_file
from autopilot.params import ParamTable, schedule_specs
from bench.doc_tables import write_marked
from bench.provenance import git_rev
from sim_bridge.jsbsim_plant import JsbsimPoint
from tools.closed_loop import run_closed_loop
from tools.design import DELILAH, delilah_check, delilah_models, design
from tools.schedule_choice import design_points

ROOT = Path(__file__).resolve().parent.parent
DOC = ROOT / "docs" / "jsbsim.md"
JSON = ROOT / "docs" / "jsbsim.json"
FIGURES = ROOT / "docs" / "figures"
AIRCRAFT = "T38"
CASES = (("hybrid", True), ("hybrid", False), ("pid", True))
"""(law, rate sensors) flown over the envelope."""
PROFILE_NAMES = ("paper", "step", "doublet", "sine-sweep")


def fly(point: JsbsimPoint, controller: str, rate_sensors: bool, runs: int, profile: str = "paper") -> dict:
    specs = schedule_specs(AIRCRAFT)
    t0 = time.perf_counter()
    r = run_closed_loop(point, runs=runs, controller=controller, rate_sensors=rate_sensors,
                        scenario=Scenario(profile=profile), params=ParamTable(None, specs),
                        schedule=load_schedule(AIRCRAFT))
    s = r.metrics.summary()
    return {"id": point.id, "altitude_ft": point.altitude_ft, "mach": point.mach, "p_psf": point.p_psf,
            "controller": controller, "rate_sensors": rate_sensors, "profile": profile, "runs": runs,
            "rms_e_mean_deg": s["rms_error_deg"]["mean"], "rms_e_worst_deg": s["rms_error_deg"]["worst"],
            "max_e_worst_deg": s["max_error_deg"]["worst"], "q_metric_deg_s": s["q_rms_error_deg_s"]["mean"],
            "reversals_per_s": s["servo_reversals_per_s"]["mean"], "diverged_runs": s["diverged_runs"],
            "altitude_change_ft": float(np.abs(r.x[:, -1, 2]).max()),
            "speed_change_ft_s": float(np.abs(r.x[:, -1, 0]).max()),
            "wall_s": time.perf_counter() - t0}


def corners(points: list[JsbsimPoint]) -> list[JsbsimPoint]:
    """Lowest and highest altitude, each at its lowest and highest Mach."""
    out = []
    for h in (min(p.altitude_ft for p in points), max(p.altitude_ft for p in points)):
        row = sorted((p for p in points if p.altitude_ft == h), key=lambda p: p.mach)
        out += [row[0], row[-1]] if len(row) > 1 else row
    return out


def _cell(rec: dict) -> str:
    mark = f", **{rec['diverged_runs']} diverged**" if rec["diverged_runs"] else ""
    return f"{rec['rms_e_mean_deg']:.4f} / {rec['rms_e_worst_deg']:.4f}{mark}"


def tables(doc: dict) -> dict[str, str]:
    out = {}
    by = {}
    for rec in doc["envelope"]:
        by.setdefault(rec["id"], {})[(rec["controller"], rec["rate_sensors"])] = rec
    labels = {("hybrid", True): "hybrid", ("hybrid", False): "hybrid, no rate sensors", ("pid", True): "PID"}
    lines = ["| point | altitude [ft] | M | p [psf] | " + " | ".join(
        f"{labels[c]}: RMS e mean / worst [deg]" for c in CASES) + " | reversals/s hybrid / PID |",
        "|---|---:|---:|---:|" + "---:|" * len(CASES) + "---:|"]
    for pid, cells in by.items():
        first = next(iter(cells.values()))
        lines.append(f"| {pid} | {first['altitude_ft']:.0f} | {first['mach']:.2f} | {first['p_psf']:.0f} | "
                     + " | ".join(_cell(cells[c]) for c in CASES)
                     + f" | {cells[('hybrid', True)]['reversals_per_s']:.1f} / "
                       f"{cells[('pid', True)]['reversals_per_s']:.1f} |")
    out["envelope"] = "\n".join(lines)
    lines = ["| law | points | worst mean RMS e [deg] | median [deg] | points with mean RMS e <= 0.10 deg "
             "| diverged runs | median reversals/s |", "|---|---:|---:|---:|---:|---:|---:|"]
    for c in CASES:
        recs = [r for r in doc["envelope"] if (r["controller"], r["rate_sensors"]) == c]
        means = np.array([r["rms_e_mean_deg"] for r in recs])
        worst = recs[int(np.argmax(means))]
        lines.append(f"| {labels[c]} | {len(recs)} | {means.max():.4f} ({worst['id']}) | {np.median(means):.4f} "
                     f"| {int(np.count_nonzero(means <= 0.10))} | {sum(r['diverged_runs'] for r in recs)} "
                     f"| {np.median([r['reversals_per_s'] for r in recs]):.1f} |")
    out["summary"] = "\n".join(lines)
    lines = ["| point | profile | hybrid: RMS e mean / worst [deg] | max e [deg] | PID: RMS e mean / worst [deg] "
             "| max e [deg] |", "|---|---|---:|---:|---:|---:|"]
    for row in doc["profiles"]:
        h, p = row["hybrid"], row["pid"]
        lines.append(f"| {row['id']} | {row['profile']} | {_cell(h)} | {h['max_e_worst_deg']:.3f} | {_cell(p)} "
                     f"| {p['max_e_worst_deg']:.3f} |")
    out["profiles"] = "\n".join(lines)
    d, t = doc["design"]["delilah"], doc["design"]["t38"]
    out["design"] = "\n".join([
        "| design | models | unstable | K1 fit residual max / RMS | K2 fit residual max / RMS | other check |",
        "|---|---:|---:|---:|---:|---|",
        f"| Delilah (`--aircraft delilah`) | {d['models']} | {d['unstable']} | {_pct(d['fit'], 'K1')} "
        f"| {_pct(d['fit'], 'K2')} | K1 vs 44/h5 of each model: {100 * d['check']['K1_vs_44_over_h5_max_rel']:.1g} %; "
        f"fit vs (19): max {100 * d['check']['K1_fit_vs_paper_19_max_rel']:.1f} %, (20): "
        f"{100 * d['check']['K2_fit_vs_paper_20_max_rel']:.1f} %; (19) vs 44/h5: "
        f"{100 * d['check']['paper_19_vs_44_over_h5_max_rel']:.1f} % |",
        f"| T-38 (`--aircraft T38`) | {t['models']} | {t['unstable']} | {_pct(t['fit'], 'K1')} "
        f"| {_pct(t['fit'], 'K2')} | short period {t['sp_omega'][0]:.2f} to {t['sp_omega'][1]:.2f} rad/s, "
        f"zeta {t['sp_zeta'][0]:.2f} to {t['sp_zeta'][1]:.2f}; h5 {t['h5'][0]:.2f} to {t['h5'][1]:.2f} "
        "rad/s^2 per rad |"])
    return out


def _pct(fit: dict, k: str) -> str:
    return f"{100 * fit[f'{k}_max_rel_residual']:.2f} % / {100 * fit[f'{k}_rms_rel_residual']:.2f} %"


def design_summary() -> dict:
    d = design(delilah_models(), DELILAH, "bench", 200.0)
    t = read_schedule_file(AIRCRAFT)
    pts = t["points"]
    return {"delilah": {"models": len(d["points"]), "unstable": len(d["unstable_models"]), "fit": d["fit"],
                        "check": delilah_check(d)},
            "t38": {"models": len(pts), "unstable": len(t["unstable_models"]), "fit": t["fit"],
                    "sp_omega": _span(r["short_period"]["omega_rad_s"] for r in pts),
                    "sp_zeta": _span(r["short_period"]["zeta"] for r in pts),
                    "h5": _span(r["h5"] for r in pts)}}


def _span(values) -> list[float]:
    v = list(values)
    return [min(v), max(v)]


def plot_envelope(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, len(CASES), figsize=(4.2 * len(CASES), 4), sharey=True)
    recs_all = doc["envelope"]
    vmax = max(r["rms_e_mean_deg"] for r in recs_all)
    for a, c in zip(ax, CASES, strict=True):
        recs = [r for r in recs_all if (r["controller"], r["rate_sensors"]) == c]
        sc = a.scatter([r["mach"] for r in recs], [r["altitude_ft"] for r in recs],
                       c=[r["rms_e_mean_deg"] for r in recs], s=120, marker="s", cmap="viridis", vmin=0, vmax=vmax)
        a.set_title(f"{c[0]}{'' if c[1] else ', no rate sensors'}")
        a.set_xlabel("Mach")
        a.grid(True, alpha=0.3)
    ax[0].set_ylabel("altitude [ft]")
    fig.colorbar(sc, ax=ax, label="mean RMS e over [5, 10] s [deg]")
    fig.suptitle("JSBSim T-38, paper scenario: mean RMS tracking error per design point")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def plot_traces(point: JsbsimPoint, path: Path) -> None:
    """One flight of each law: pitch and command, servo, and what the held axes let drift."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(4, 1, figsize=(7, 9), sharex=True)
    for controller in ("hybrid", "pid"):
        r = run_closed_loop(point, controller=controller, params=ParamTable(None, schedule_specs(AIRCRAFT)),
                            schedule=load_schedule(AIRCRAFT))
        t = r.time_s
        ax[0].plot(t, np.degrees(r.theta_rad[0]), label=f"theta, {controller}")
        ax[1].step(t, np.degrees(r.v_rad[0]), where="post", label=f"servo v, {controller}")
        ax[2].plot(t, r.x[0, :, 2], label=f"height change, {controller}")
        ax[3].plot(t, r.x[0, :, 0], label=f"u change, {controller}")
    ax[0].plot(t, np.degrees(r.theta_c_rad[0]), "k--", lw=0.8, label="theta_c")
    ax[0].set_ylabel("pitch [deg]")
    ax[1].set_ylabel("servo [deg]")
    ax[2].set_ylabel("h - h0 [ft]")
    ax[3].set_ylabel("u - u0 [ft/s]")
    ax[3].set_xlabel("time [s]")
    for a in ax:
        a.grid(True, alpha=0.3)
        a.legend(fontsize=7)
    fig.suptitle(f"JSBSim T-38 at {point.altitude_ft:.0f} ft, M {point.mach:.2f}: paper scenario, one run")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fly_args(args: tuple) -> dict:
    return fly(*args)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.jsbsim_flights", description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--quick", action="store_true", help="corners only, 2 runs: a smoke test")
    parser.add_argument("--from-json", action="store_true", help="only regenerate the tables and figures")
    args = parser.parse_args(argv)
    if args.from_json:
        doc = json.loads(JSON.read_text())
    else:
        t0 = time.perf_counter()
        data = read_schedule_file(AIRCRAFT)
        points = design_points(AIRCRAFT)
        runs = 2 if args.quick else args.runs
        flown = corners(points) if args.quick else points
        jobs = [(p, c, rs, runs) for p in flown for c, rs in CASES]
        jobs += [(p, c, True, runs, prof) for p in corners(points) for prof in PROFILE_NAMES[1:]
                 for c in ("hybrid", "pid")]
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(_fly_args, jobs))
        envelope = results[:len(flown) * len(CASES)]
        extra = results[len(flown) * len(CASES):]
        profiles = []
        for p in corners(points):
            for prof in PROFILE_NAMES:
                pick = envelope if prof == "paper" else extra
                cell = {c: next(r for r in pick if r["id"] == p.id and r["controller"] == c and r["rate_sensors"]
                                and r["profile"] == prof) for c in ("hybrid", "pid")}
                profiles.append({"id": p.id, "profile": prof, **cell})
        doc = {"git_rev": git_rev(), "runs": runs, "seed": 0, "noise": "paper-mc", "aircraft": AIRCRAFT,
               "params": data.get("params"), "params_source": data.get("params_source"),
               "envelope": envelope, "profiles": profiles, "design": design_summary(),
               "wall_s": time.perf_counter() - t0}
        JSON.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"{len(results)} cells in {doc['wall_s']:.0f} s; written to {JSON}")
    write_marked(DOC, "jsbsim", tables(doc))
    FIGURES.mkdir(exist_ok=True)
    plot_envelope(doc, FIGURES / "jsbsim_envelope.png")
    plot_traces(JsbsimPoint(AIRCRAFT, 15000.0, 0.6), FIGURES / "jsbsim_traces.png")
    for name, table in tables(doc).items():
        if name in ("summary", "design"):
            print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
