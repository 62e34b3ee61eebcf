"""The coupled validity region of the flight parameters: measured, fitted, validated.

    python -m bench.param_region [--train 1024] [--validate 2048] [--rounds 3] [--jobs 2] [--seed 0]

Run it from the repository root. It writes ``autopilot/param_region.json`` (the rule the
parameter table enforces, ``autopilot/param_region.py``), ``docs/param_region.json`` (what was
flown, for ``pitchloop params --markdown``'s section in docs/parameters.md) and each round's
flown samples under ``out/param_region/`` (.npz).

1. **Sample** each law's parameters together with a scrambled Sobol sequence
   (``scipy.stats.qmc``), in the normalised coordinates of ``autopilot/param_region.py``, as a
   radial design (``sample``): a point of the box and the fraction of the way to it from the
   default, so that every distance from the defaults is covered, not only the box's far shell.
2. **Fly** every sample at each of its group's conditions (``GROUPS``), one run of the paper
   scenario at seed 0, as ``pitchloop simulate --seed 0 --runs 1`` flies it. A sample *keeps
   control with margin* when at every condition the loss-of-control watchdog does not trip
   (``tools/metrics.py``) and the RMS error over t in [5, 10] s stays <= ``LABEL_RATIO`` x that
   condition's nominal (the defaults, same seed).
3. **Fit** the weights of the score (``autopilot/param_region.py``) with a linear program
   (``scipy.optimize.linprog``): minimise the mean score of the samples that keep control, so
   that as many as possible are accepted, subject to every other sample scoring at least
   ``MARGIN`` (outside the region with room), weights in [0, 1] (each single range end stays
   valid, as measured one at a time). A failing sample no such weights can exclude is reported.
4. **Refine**: fly ``PROBE`` fresh samples the fit accepts, add them to what is fitted on and fit
   again, ``--rounds`` - 1 times (the edge is where a fit is least sure, and the probes look there).
5. **Validate** the last fit on ``--validate`` fresh samples it accepts (an independent scramble,
   never fitted on), and count the runs that lose control, exceed 3 x and exceed 10 x the nominal
   RMS error (a run over 10 x without a loss-of-control verdict must not happen). The
   cost: the share of the box the rule accepts (``box_share``).
6. **Calibrate**, if that sample holds such a run: it becomes the calibration set, the region
   shrinks (the weights divided by ``CALIBRATE`` x the lowest score of such a run) and another
   fresh scramble of ``--validate`` accepted samples validates the shrunk rule.

``--resume DIR`` takes the runs an earlier run left in DIR instead of flying them again (the fits
are deterministic, so a rerun with a new step flies only what is new).

This is a benchmark, not a test: nothing here asserts; the figures go into docs/parameters.md.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import linprog
from scipy.stats import qmc

from autopilot.param_region import REGION_FILE, from_unit, to_unit
from autopilot.params import PARAM_BY_NAME, ParamTable
from bench.provenance import git_rev
from sim_bridge.disturbances import OneMinusCosineGust
from sim_bridge.envelope import get_point
from tools.closed_loop import run_closed_loop

LABEL_RATIO = 3.0
"""A sample keeps control with margin while its RMS error stays within this multiple of nominal."""
MARGIN = 1.25
"""Every failing training sample scores at least this (the region's edge is at 1)."""
PROBE = 512
"""Accepted samples flown in each round before the last, to refine the fit (hybrid; pid 1/2, diff 1/4)."""
REPORT_RATIO = 10.0
"""The bound: no accepted run over this multiple of nominal without a loss-of-control verdict."""
CALIBRATE = 0.97
"""If the last round's probes (never fitted on) hold a run over ``REPORT_RATIO`` without a verdict,
the region shrinks (every weight divided by c) so that the lowest such score, times this, becomes
its edge; a fresh sample then validates the shrunk rule (and is the next calibration set if it
holds such a run too, at most ``CALIBRATIONS`` times: every one is reported)."""
CALIBRATIONS = 3

Condition = tuple[str, str, bool, float]
"""(point id, controller, rate sensors, 1-cosine gust amplitude [ft/s] from t = 6 s over 0.5 s)."""
CORNERS = ("a", "b", "h00-m75", "h30-m70")

HYBRID = ("PTCH_LAMBDA", "PTCH_ST_LAMBDA", "PTCH_MU", "PTCH_R1_B0", "PTCH_R1_B1", "PTCH_R1_B2", "PTCH_R1_GAMMA",
          "PTCH_R2_B0", "PTCH_R2_B1", "PTCH_R2_B2", "PTCH_R2_GAMMA", "PTCH_U_MAX", "PTCH_K1_SCALE", "PTCH_K2_SCALE")
PID = ("PID_TCONST", "PID_RATE_P", "PID_RATE_I", "PID_RATE_D", "PID_RATE_FF", "PID_IMAX", "PID_REF_EAS",
       "PID_SCALE_MIN", "PID_SCALE_MAX")
DIFF = ("DIFF_U_RATE", "DIFF_DELAY_S", "DIFF_CMD_L")


@dataclass(frozen=True)
class Group:
    name: str
    title: str
    names: tuple[str, ...]
    conditions: tuple[Condition, ...]
    train: int
    """Training samples, as a multiple of ``--train`` (a power of 2 for Sobol's balance)."""


GROUPS = (
    Group("hybrid", "hybrid 2-sliding law", HYBRID,
          tuple((p, "hybrid", True, 0.0) for p in CORNERS)
          + (("a", "hybrid", True, 30.0), ("a", "hybrid", False, 0.0), ("b", "hybrid", False, 0.0)), 1.0),
    Group("pid", "PID baseline", PID,
          tuple((p, "pid", True, 0.0) for p in CORNERS)
          + (("a", "pid", True, 30.0), ("a", "pid", False, 0.0), ("b", "pid", False, 0.0)), 0.5),
    Group("diff", "differentiator (no rate sensors)", DIFF,
          tuple((p, "hybrid", False, 0.0) for p in CORNERS) + (("a", "pid", False, 0.0), ("b", "pid", False, 0.0)),
          0.25),
)
"""Each law's parameters and where they are flown: the four check points of the one-at-a-time
ranges (a, b and two opposite grid corners: sea level M 0.75, 30000 ft M 0.70), a 30 ft/s gust at
a, and the laws without rate sensors (the differentiators' own group flies the hybrid law and
the PID on their estimates). The relay law's one parameter has no combination to check; the
twisting and super-twisting laws are comparison laws flown at the defaults."""


def fly(values: dict[str, float], condition: Condition) -> tuple[float, bool]:
    """(RMS error over [5, 10] s [deg], lost control) of one run."""
    point_id, controller, rate_sensors, gust_ft_s = condition
    params = ParamTable(values, check_region=False)
    kwargs = {"gust": OneMinusCosineGust(gust_ft_s)} if gust_ft_s else {}
    r = run_closed_loop(get_point(point_id), runs=1, seed=0, controller=controller, rate_sensors=rate_sensors,
                        params=params, **kwargs)
    m = r.metrics
    rms = float(m.rms_error_deg[0])
    return (rms if math.isfinite(rms) else math.inf), bool(m.diverged[0])


def _fly_sample(job: tuple[dict[str, float], tuple[Condition, ...]]) -> list[tuple[float, bool]]:
    values, conditions = job
    return [fly(values, c) for c in conditions]


def sample(group: Group, n: int, seed: int) -> np.ndarray:
    """n points of a radial design in z-coordinates, (n, len(names)): a scrambled Sobol sequence in
    d + 1 dimensions, the first d a point of the box and the last the fraction rho of the way to it
    from the default. A plain box sample of 14 dimensions lies far out in most of them at once
    (its L1 norm is about 7, never below 4), so it says nothing of the combinations near the
    defaults where a region's edge lies; rho uniform in [0, 1] fills every distance alike."""
    u = qmc.Sobol(len(group.names) + 1, scramble=True, seed=seed).random(n)
    return u[:, -1:] * (2.0 * u[:, :-1] - 1.0)


def box_share(group: Group, w: np.ndarray, seed: int, n: int = 1 << 16) -> float:
    """The share of the box (z uniform, a scrambled Sobol sample) the rule accepts: what it costs."""
    z = 2.0 * qmc.Sobol(len(group.names), scramble=True, seed=seed).random(n) - 1.0
    phi = np.hstack([np.maximum(z, 0.0), np.maximum(-z, 0.0)])
    return float((phi @ w <= 1.0).mean())


def values_of(group: Group, z: np.ndarray) -> dict[str, float]:
    return {name: float(from_unit(PARAM_BY_NAME[name], float(zi))) for name, zi in zip(group.names, z, strict=True)}


def features(group: Group, values: list[dict[str, float]]) -> np.ndarray:
    """(n, 2 d): max(z, 0) then max(-z, 0) of each parameter, z of the values as flown."""
    z = np.array([[to_unit(PARAM_BY_NAME[n], v[n]) for n in group.names] for v in values])
    return np.hstack([np.maximum(z, 0.0), np.maximum(-z, 0.0)])


FLOWN: dict[tuple, list[tuple[float, bool]]] = {}
"""Samples already flown (``--resume``: read from an earlier run's .npz), by group and z."""


def _flown_key(group: Group, z: np.ndarray) -> tuple:
    return (group.name, *np.round(np.asarray(z, dtype=float), 9).tolist())


def load_flown(samples: Path) -> int:
    """Fill ``FLOWN`` from the .npz files of an earlier run (same code, same seed: the same runs)."""
    by_name = {g.name: g for g in GROUPS}
    n = 0
    for path in sorted(samples.glob("*-round*.npz")):
        group = by_name.get(path.name.split("-round")[0])
        if group is None:
            continue
        d = np.load(path)
        for zk, rk in (("z_train", "train"), ("z_val", "val")):
            if zk not in d:
                continue
            for z, row in zip(d[zk], d[rk], strict=True):
                FLOWN[_flown_key(group, z)] = [(float(row[2 * i]), bool(row[2 * i + 1]))
                                               for i in range(len(group.conditions))]
                n += 1
    return n


def fly_all(pool: ProcessPoolExecutor, group: Group, values: list[dict[str, float]]) -> list[list[tuple[float, bool]]]:
    keys = [_flown_key(group, [to_unit(PARAM_BY_NAME[n], v[n]) for n in group.names]) for v in values]
    todo = [(k, v) for k, v in zip(keys, values, strict=True) if k not in FLOWN]
    for (k, _), row in zip(todo, pool.map(_fly_sample, [(v, group.conditions) for _, v in todo], chunksize=8),
                           strict=True):
        FLOWN[k] = row
    return [FLOWN[k] for k in keys]


def verdicts(flown: list[list[tuple[float, bool]]], nominal: list[float]) -> dict[str, np.ndarray]:
    ratio = np.array([[rms / nom for (rms, _), nom in zip(row, nominal, strict=True)] for row in flown])
    lost = np.array([[lo for _, lo in row] for row in flown])
    worst = np.where(lost.any(axis=1), math.inf, ratio.max(axis=1))
    return {"worst_ratio": ratio.max(axis=1), "lost": lost.any(axis=1), "ok": worst <= LABEL_RATIO,
            "unflagged_over": (~lost & (ratio > REPORT_RATIO)).any(axis=1)}


def fit(phi: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, int]:
    """Weights (2 d,) and the number of failing samples they leave inside the region."""
    n_bad, dim = int((~ok).sum()), phi.shape[1]
    # variables: weights w (dim) then one slack per failing sample; score_f + slack_f >= MARGIN
    c = np.concatenate([phi[ok].mean(axis=0) if ok.any() else np.ones(dim), np.full(n_bad, 1e3)])
    a_ub = np.hstack([-phi[~ok], -np.eye(n_bad)]) if n_bad else None
    b_ub = np.full(n_bad, -MARGIN) if n_bad else None
    res = linprog(c, A_ub=a_ub, b_ub=b_ub, bounds=[(0.0, 1.0)] * dim + [(0.0, None)] * n_bad, method="highs")
    if not res.success:
        raise RuntimeError(f"linprog: {res.message}")
    w = np.minimum(np.ceil(res.x[:dim] * 1e3) / 1e3, 1.0)  # rounded up: never looser than the fit
    inside = int(((phi[~ok] @ w) <= 1.0).sum()) if n_bad else 0
    return w, inside


def score(phi: np.ndarray, w: np.ndarray) -> np.ndarray:
    return phi @ w


def _summary(v: dict[str, np.ndarray], accepted: np.ndarray | None = None) -> dict:
    m = np.ones(v["ok"].shape, dtype=bool) if accepted is None else accepted
    return {"samples": int(m.sum()), "keep_control": int(v["ok"][m].sum()), "lost": int(v["lost"][m].sum()),
            "over_3x": int((v["worst_ratio"][m] > LABEL_RATIO).sum()),
            "over_10x": int((v["worst_ratio"][m] > REPORT_RATIO).sum()),
            "over_10x_unflagged": int(v["unflagged_over"][m].sum()),
            "worst_ratio": _finite_max(v["worst_ratio"][m & ~v["lost"]])}


def _accepted_sample(group: Group, w: np.ndarray, want: int, seed: int) -> tuple[list[dict[str, float]], int]:
    """``want`` samples of the radial design (scramble ``seed``) that the rule accepts, and how many were drawn."""
    drawn, kept = 0, []
    sobol = qmc.Sobol(len(group.names) + 1, scramble=True, seed=seed)
    while len(kept) < want and drawn < 256 * want:
        u = sobol.random(1024)
        block = [values_of(group, z) for z in u[:, -1:] * (2.0 * u[:, :-1] - 1.0)]
        drawn += len(block)
        keep = score(features(group, block), w) <= 1.0
        kept += [v for v, k in zip(block, keep, strict=True) if k]
    return kept[:want], drawn


def run_group(pool: ProcessPoolExecutor, group: Group, n_train: int, n_validate: int, seed: int,
              rounds: int, out_dir: Path) -> dict:
    """Fit on the design; fly ``PROBE`` fresh accepted samples and add them to what is fitted on
    (the region's edge is where the fit is least sure: the probes look there), ``rounds - 1``
    times; then validate the last fit on ``n_validate`` fresh accepted samples, never fitted on."""
    t0 = time.perf_counter()
    nominal = [rms for rms, _ in _fly_sample(({}, group.conditions))]
    n = int(n_train * group.train)
    values = [values_of(group, z) for z in sample(group, n, seed)]
    flown = fly_all(pool, group, values)
    history = []
    for k in range(rounds):
        v = verdicts(flown, nominal)
        phi = features(group, values)
        w, inside = fit(phi, v["ok"])
        final = k == rounds - 1
        want = int((n_validate if final else PROBE) * group.train)
        val_values, drawn = _accepted_sample(group, w, want, seed + 1000 * (k + 1))
        val_flown = fly_all(pool, group, val_values)
        val = verdicts(val_flown, nominal)
        history.append({"fit_on": len(values), "keep_control": int(v["ok"].sum()), "failing_inside": inside,
                        "up": w[:len(group.names)].tolist(), "down": w[len(group.names):].tolist(),
                        "validate": {**_summary(val), "drawn": drawn}})
        print(json.dumps({"group": group.name, "round": k + 1, **history[-1]}), flush=True)
        np.savez(out_dir / f"{group.name}-round{k + 1}.npz",
                 z_train=np.array([[to_unit(PARAM_BY_NAME[nm], x[nm]) for nm in group.names] for x in values]),
                 train=np.array([[c for r, lo in row for c in (r, lo)] for row in flown]),
                 z_val=np.array([[to_unit(PARAM_BY_NAME[nm], x[nm]) for nm in group.names] for x in val_values]),
                 val=np.array([[c for r, lo in row for c in (r, lo)] for row in val_flown]), nominal=np.array(nominal))
        if final:
            break
        values, flown = values + val_values, flown + val_flown
    last = history[-1]
    w = np.array(last["up"] + last["down"])
    validate, calibration = last["validate"], []
    check_values, check = val_values, val
    while check["unflagged_over"].any() and len(calibration) < CALIBRATIONS:
        # The last sample becomes a calibration set; a fresh scramble validates the shrunk rule.
        lowest = float(score(features(group, check_values), w)[check["unflagged_over"]].min())
        shrink = CALIBRATE * lowest
        w = np.minimum(np.ceil(w / shrink * 1e3) / 1e3, 1.0)
        j = len(calibration) + 1
        check_values, drawn = _accepted_sample(group, w, int(n_validate * group.train), seed + 7777 * j)
        check_flown = fly_all(pool, group, check_values)
        check = verdicts(check_flown, nominal)
        np.savez(out_dir / f"{group.name}-round{rounds}-calibrated{j}.npz",
                 z_val=np.array([[to_unit(PARAM_BY_NAME[nm], x[nm]) for nm in group.names] for x in check_values]),
                 val=np.array([[c for r, lo in row for c in (r, lo)] for row in check_flown]),
                 nominal=np.array(nominal))
        calibration.append({"from": validate, "lowest_score_over": lowest, "factor": CALIBRATE, "shrink": shrink,
                            "up": w[:len(group.names)].tolist(), "down": w[len(group.names):].tolist()})
        validate = {**_summary(check), "drawn": drawn}
        print(json.dumps({"group": group.name, "calibrated": shrink, "validate": validate}), flush=True)
    up, down = w[:len(group.names)].tolist(), w[len(group.names):].tolist()
    train0 = verdicts(flown[:n], nominal)
    return {
        "group": group.name, "title": group.title, "names": list(group.names), "up": up, "down": down,
        "calibration": calibration,
        "conditions": [list(c) for c in group.conditions], "nominal_rms_deg": nominal,
        "design": {**_summary(train0), "over_10x_unflagged": int(train0["unflagged_over"].sum())},
        "rounds": history, "validate": validate, "box_share": box_share(group, w, seed + 99),
        "wall_s": time.perf_counter() - t0,
    }


def _finite_max(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=float)
    return float(x.max()) if x.size else None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, default=1024, help="training samples of the hybrid group (pid 1/2, diff 1/4)")
    ap.add_argument("--validate", type=int, default=2048, help="accepted validation samples of the hybrid group")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--groups", default=",".join(g.name for g in GROUPS))
    ap.add_argument("--rounds", type=int, default=3, help="fits at most (each validated on a fresh sample)")
    ap.add_argument("--rule", type=Path, default=REGION_FILE)
    ap.add_argument("--json", type=Path, default=Path("docs/param_region.json"))
    ap.add_argument("--samples", type=Path, default=Path("out/param_region"),
                    help="where each round's flown samples go (.npz), for a look at what failed")
    ap.add_argument("--resume", type=Path, default=None, metavar="DIR",
                    help="take the runs an earlier run of the same code and seed left in DIR (.npz) instead of "
                         "flying them again")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.resume is not None:
        print(json.dumps({"resumed_samples": load_flown(args.resume)}), flush=True)
    args.samples.mkdir(parents=True, exist_ok=True)
    chosen = [g for g in GROUPS if g.name in args.groups.split(",")]
    with ProcessPoolExecutor(args.jobs) as pool:
        results = []
        for g in chosen:
            results.append(run_group(pool, g, args.train, args.validate, args.seed, args.rounds, args.samples))
    rule = {"format": "pitchloop-param-region-1", "generated_by": "python -m bench.param_region",
            "groups": [{k: r[k] for k in ("group", "title", "names", "up", "down")} for r in results]}
    args.rule.write_text(json.dumps(rule, indent=1) + "\n", encoding="utf-8")
    flags = sys.argv[1:] if argv is None else argv
    report = {"command": " ".join(["python -m bench.param_region", *flags]), "code": git_rev(),
              "machine": platform.processor() or platform.machine(), "label_ratio": LABEL_RATIO, "margin": MARGIN,
              "seed": args.seed, "train": args.train, "validate": args.validate, "rounds": args.rounds,
              "wall_s": time.perf_counter() - t0, "groups": results}
    args.json.write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
