"""The robustness campaign's grid: scenario families, their levels, and one cell's run.

A cell is one Monte Carlo of one controller at one flight point under one level of one family;
its ``spec`` is plain JSON and ``run_cell(spec)`` flies it, here or on a Dask worker.
Details: docs/design_notes.md, section "Module notes: tools/campaign_grid.py".
"""

from __future__ import annotations

import functools
import json
import math
import time
from dataclasses import dataclass, field

import numpy as np

from autopilot.core.scenario import Scenario
from autopilot.loop.scheduler import PAPER_SCHEDULE, load_schedule
from autopilot.params import ParamTable, schedule_specs
from sim_bridge.disturbances import OneMinusCosineGust
from sim_bridge.envelope import get_point, grid_points
from sim_bridge.faults import SHARED_FIELDS, WorldFaults
from sim_bridge.jsbsim_plant import JsbsimPoint
from tools.flight_setup import FlightSetup, fly_blocks
from tools.schedule_choice import design_points

GUST_START_S = 6.0
JSBSIM_AIRCRAFT = "T38"
SETUP_KEYS = ("bias_rad_s2", "gust", "turbulence", "faults", "rate_sensors", "profile")


@dataclass(frozen=True)
class Level:
    """One value of a family's swept quantity."""

    label: str
    x: float
    """The swept quantity's value, in the family's ``x_label`` units (plot abscissa)."""
    setup: dict = field(default_factory=dict)
    series: str = ""
    """A second quantity within the family (a gust's length, which port), one plot line each."""


@dataclass(frozen=True)
class Family:
    name: str
    title: str
    x_label: str
    levels: tuple[Level, ...]
    why: str
    """Why this range: what the swept quantity stands for, in one or two sentences."""
    plant: str = "delilah"
    x_ticks: tuple[str, ...] = ()
    """Tick labels for categorical x values 0, 1, ...; empty for a numeric axis."""
    harsh: str = ""
    """The level the heat map shows (default: the last)."""

    def level(self, label: str) -> Level:
        for lv in self.levels:
            if lv.label == label:
                return lv
        raise KeyError(label)

    @property
    def harsh_level(self) -> Level:
        return self.level(self.harsh) if self.harsh else self.levels[-1]


NOMINAL = Level("nominal", 0.0)


def _faults(label: str, x: float, series: str = "", **fields) -> Level:
    return Level(label, x, {"faults": fields}, series)


FAMILIES: tuple[Family, ...] = (
    Family("bias", "Pitching-moment bias", "bias [rad/s^2]",
           tuple(Level(f"bias {b:+g} rad/s^2" if b else "nominal", b, {"bias_rad_s2": b} if b else {})
                 for b in (-2.0, -1.0, 0.0, 1.0, 2.0)),
           "The paper's structural asymmetry, an unknown constant moment. 2 rad/s^2 is 40 % of the "
           "law's authority at point a (h5 x 0.209 rad = 4.9 rad/s^2), 7 % at b.", harsh="bias +2 rad/s^2"),
    Family("gust", "1-cosine vertical gust", "amplitude [ft/s]",
           (NOMINAL,
            Level("15 ft/s over 0.5 s", 15.0, {"gust": {"amplitude_ft_s": 15.0, "length_s": 0.5}}, "0.5 s"),
            Level("30 ft/s over 0.5 s", 30.0, {"gust": {"amplitude_ft_s": 30.0, "length_s": 0.5}}, "0.5 s"),
            Level("30 ft/s over 2 s", 30.0, {"gust": {"amplitude_ft_s": 30.0, "length_s": 2.0}}, "2 s")),
           "Discrete gusts from t = 6 s. 30 ft/s is MIL-F-8785C's discrete-gust magnitude for severe "
           "turbulence below 2000 ft (about 3 x sigma_w); 0.5 s and 2 s span the short period "
           "(1.5 s at a, 0.6 s at b).",
           harsh="30 ft/s over 0.5 s"),
    Family("turbulence", "Dryden turbulence (MIL-F-8785C)", "intensity",
           (NOMINAL, *(Level(lv, float(i + 1), {"turbulence": lv}) for i, lv in
                       enumerate(("light", "moderate", "severe")))),
           "Continuous vertical turbulence, one independent record per run: sigma_w and L_w from the "
           "specification's altitude table (light 1e-2, moderate 1e-3, severe 1e-5 probability of exceedance).",
           x_ticks=("none", "light", "moderate", "severe")),
    Family("control_power", "Control effectiveness error", "H scale (actual / assumed)",
           (_faults("H x 0.5", 0.5, h_scale=0.5), _faults("H x 0.7", 0.7, h_scale=0.7),
            Level("nominal", 1.0), _faults("H x 2", 2.0, h_scale=2.0)),
           "The elevator does half to twice what the schedule's K1 = 44/h5 assumes (a wrong "
           "installation, a damaged surface, a stale model).", harsh="H x 0.5"),
    Family("stability", "Stability-derivative error", "spread of each aerodynamic entry of G",
           (NOMINAL, _faults("G +/-15 %", 0.15, g_spread=0.15), _faults("G +/-30 %", 0.30, g_spread=0.30)),
           "Each aerodynamic derivative of the plant independently off by up to the spread, drawn per run; "
           "the schedule unchanged. 30 % is a typical wind-tunnel-to-flight discrepancy."),
    Family("air_data", "Air-data error", "port bias [Pa]",
           (Level("nominal", 0.0, {}, "pitot"),
            _faults("pitot -4000 Pa", -4000.0, "pitot", pitot_bias_pa=-4000.0),
            _faults("pitot +4000 Pa", 4000.0, "pitot", pitot_bias_pa=4000.0),
            Level("nominal", 0.0, {}, "static"),
            _faults("static +4000 Pa", 4000.0, "static", static_bias_pa=4000.0)),
           "Port errors that feed the schedule a wrong p and Mach: 4000 Pa is 40 % of the impact "
           "pressure at 200 psf, 9 % at 900 psf; +4000 Pa on the static port reads as 1100 ft lower at sea "
           "level and 2800 ft lower at 30,000 ft.", harsh="pitot +4000 Pa"),
    Family("delay", "Extra sensor delay", "extra delay [ms]",
           (NOMINAL, _faults("+25 ms", 25.0, extra_delay_s=0.025), _faults("+50 ms", 50.0, extra_delay_s=0.050)),
           "Added to both sensors' delays (theta 16 ms, q 5 ms): a slow bus or filter; 50 ms is three frames."),
    Family("noise", "Sensor noise", "noise scale (x the paper's)",
           (Level("nominal", 1.0), _faults("noise x3", 3.0, noise_scale=3.0),
            _faults("noise x10", 10.0, noise_scale=10.0)),
           "The paper's pitch and rate errors (Gauss-Markov 0.01 deg, white 0.1 deg/s) times 3 and 10."),
    Family("servo", "Servo faults", "severity (x the nominal step or stop; / the nominal top rate)",
           (Level("nominal", 1.0, {}, "step"), _faults("step x2", 2.0, "step", servo_step_scale=2.0),
            Level("nominal", 1.0, {}, "stop"), _faults("stop x4", 4.0, "stop", servo_stop_scale=4.0),
            Level("nominal", 1.0, {}, "rate"), _faults("rate / 4", 4.0, "rate", servo_move_interval=4)),
           "A 0.4 deg step (a coarser motor), a 1/8 s stop on each reversal (4 x the backlash pause), a "
           "top rate of 26 deg/s instead of 103 (one step every 4 samples: a stepper losing torque).",
           harsh="rate / 4"),
    Family("primary", "The primary problem (no rate sensors)", "rate sensors",
           (NOMINAL, Level("no rate sensors", 1.0, {"rate_sensors": False})),
           "q and dtheta_c/dt from the robust differentiators instead of sensors (paper section V).",
           x_ticks=("rate sensors", "differentiators")),
    Family("profile", "Command profiles", "profile",
           tuple(Level(p if p != "paper" else "nominal", float(i), {"profile": p} if p != "paper" else {})
                 for i, p in enumerate(("paper", "step", "doublet", "sine-sweep"))),
           "The pitch command: the paper's ramp and hold, a step, a doublet, a sine sweep (the metric "
           "window sees the doublet and the sweep moving).", x_ticks=("paper", "step", "doublet", "sine-sweep"),
           harsh="doublet"),
    Family("jsbsim", "The JSBSim T-38 (6-DOF, nonlinear)", "disturbance",
           (NOMINAL, Level("moderate turbulence", 1.0, {"turbulence": "moderate"}),
            Level("30 ft/s over 0.5 s", 2.0, {"gust": {"amplitude_ft_s": 30.0, "length_s": 0.5}})),
           "The loop on JSBSim's T-38 with its own schedule and PID (autopilot/schedules/T38.json), at eight "
           "of its design points across the envelope: the nonlinear aircraft, not a linearisation.",
           plant="jsbsim", x_ticks=("nominal", "moderate turbulence", "30 ft/s gust"),
           harsh="moderate turbulence"),
)
FAMILY_BY_NAME = {f.name: f for f in FAMILIES}
DEFAULT_CONTROLLERS = ("hybrid", "pid")
QUICK = {"families": ("bias", "turbulence", "servo"), "points": ("a", "b"), "runs": 5,
         "levels": {"bias": ("nominal", "bias +2 rad/s^2"), "turbulence": ("moderate",), "servo": ("step x2",)}}


def jsbsim_points(n: int = 8) -> list[JsbsimPoint]:
    """``n`` of the T-38 design file's points, spread evenly over it in dynamic pressure."""
    points = sorted(design_points(JSBSIM_AIRCRAFT), key=lambda p: p.p_psf)
    idx = np.unique(np.round(np.linspace(0, len(points) - 1, n)).astype(int))
    return [points[i] for i in idx]


def point_spec(point) -> dict:
    """A point as JSON: a Delilah model id, or a JSBSim trim condition."""
    if isinstance(point, JsbsimPoint):
        return {"plant": "jsbsim", "aircraft": point.aircraft, "altitude_ft": point.altitude_ft, "mach": point.mach}
    return {"plant": "delilah", "id": point.id}


def point_from_spec(spec: dict):
    if spec["plant"] == "jsbsim":
        return JsbsimPoint(spec["aircraft"], float(spec["altitude_ft"]), float(spec["mach"]))
    return get_point(spec["id"])


@dataclass(frozen=True)
class Flown:
    """A controller as the campaign flies it: a law, with the defaults or a parameter set (the
    values of a file, ``--controllers LAW@FILE``), named ``label`` in the results."""

    law: str
    params: tuple[tuple[str, float], ...] = ()
    label: str = ""
    given: str = ""
    """How the command line named it (LAW@FILE), for the command that flies the grid again."""
    jsbsim_params: tuple[tuple[str, float], ...] | None = None
    """The set for the JSBSim family's cells where it has its own (a set shipped for each airframe);
    None: ``params`` there too."""

    @property
    def name(self) -> str:
        return self.label or self.law


@dataclass(frozen=True)
class Cell:
    family: str
    level: Level
    controller: str
    """The name in the results: a law, or LAW@SET."""
    point: dict
    runs: int
    seed: int
    law: str = ""
    params: tuple[tuple[str, float], ...] = ()

    @property
    def spec(self) -> dict:
        """What the cell's result depends on (not its family's name: shared setups are one cell;
        not a parameter set's name: its values)."""
        spec = {"point": self.point, "controller": self.law or self.controller, "runs": self.runs, "seed": self.seed,
                "setup": self.level.setup}
        if self.params:
            spec["params"] = dict(self.params)
        return spec


def cells(families: tuple[Family, ...], controllers: tuple[str | Flown, ...], runs: int, seed: int,
          points: tuple[str, ...] | None = None, levels: dict[str, tuple[str, ...]] | None = None) -> list[Cell]:
    """The grid, family by family: each level x controller x point. ``controllers``: law names, or
    ``Flown`` with a parameter set. ``points`` (Delilah ids) and ``levels`` (per family, by label)
    narrow it."""
    flown = [c if isinstance(c, Flown) else Flown(c) for c in controllers]
    out = []
    for fam in families:
        if fam.plant == "jsbsim":
            fam_points = jsbsim_points()
        else:
            fam_points = [get_point(p) for p in points] if points else list(grid_points())
        wanted = (levels or {}).get(fam.name)
        for lv in fam.levels:
            if wanted is not None and lv.label not in wanted:
                continue
            for c in flown:
                for p in fam_points:
                    params = c.jsbsim_params if fam.plant == "jsbsim" and c.jsbsim_params is not None else c.params
                    out.append(Cell(fam.name, lv, c.name, point_spec(p), runs, seed, c.law, params))
    return out


def setup_of(spec: dict) -> FlightSetup:
    """The flight a cell's spec describes: its point, law and parameters on the airframe's own schedule,
    its scenario's profile, and the level's bias, gust or turbulence and faults."""
    setup = spec["setup"]
    point = point_from_spec(spec["point"])
    schedule_name = JSBSIM_AIRCRAFT if isinstance(point, JsbsimPoint) else PAPER_SCHEDULE.name
    g = setup.get("gust")
    return FlightSetup(
        point, law=spec["controller"], rate_sensors=bool(setup.get("rate_sensors", True)),
        schedule_name=schedule_name, params=ParamTable(spec.get("params", {}), specs=schedule_specs(schedule_name)),
        scenario=Scenario(profile=setup.get("profile", "paper")), seed=int(spec["seed"]),
        bias_rad_s2=float(setup.get("bias_rad_s2", 0.0)),
        gust=OneMinusCosineGust(float(g["amplitude_ft_s"]), GUST_START_S, float(g["length_s"])) if g else None,
        turbulence=None if g else setup.get("turbulence"), faults=WorldFaults(**setup.get("faults", {})),
        schedule=_schedule(schedule_name))


@functools.cache
def _schedule(name: str):
    """A shipped schedule, read once per process (a campaign sets up thousands of cells)."""
    return load_schedule(name)


def batch_key(spec: dict) -> str:
    """Cells with the same key can fly as blocks of one world (``run_batch``): the same point,
    controller, runs, seed, profile and rate sensors, and the faults a world shares."""
    setup = spec["setup"]
    faults = setup.get("faults", {})
    shared = {k: faults.get(k) for k in SHARED_FIELDS}
    return json.dumps([spec["point"], spec["controller"], spec.get("params", {}), spec["runs"], spec["seed"],
                       setup.get("profile"), setup.get("rate_sensors", True), shared], sort_keys=True)


def _check(spec: dict) -> None:
    if not isinstance(spec.get("params", {}), dict):
        raise ValueError("a cell's params must be an object of NAME: value")
    unknown = set(spec["setup"]) - set(SETUP_KEYS)
    if unknown:
        raise ValueError(f"unknown setup {sorted(unknown)}: expected some of {', '.join(SETUP_KEYS)}")


def run_batch(specs: list[dict]) -> list[dict]:
    """Fly cells of one ``batch_key`` as equal blocks of one world; their records, in order.

    Each block flies what its cell alone would, to the bit (``FaultBlocks``: its own model draw and
    the same noise records; every operation of the loop is elementwise over runs), for a fraction of
    the time: most of a 20-run world's cost is numpy's per-call overhead. A batch that fails is
    flown again cell by cell, so an error is the one cell's.
    """
    t0 = time.perf_counter()
    if len(specs) > 1:
        try:
            if len({batch_key(s) for s in specs}) != 1:
                raise ValueError("a batch's cells must share one batch_key")
            records = _fly(specs)
        except Exception:  # noqa: BLE001 - flown one by one below, where the error is reported
            return [run_batch([spec])[0] for spec in specs]
        for rec in records:
            rec["wall_s"] = (time.perf_counter() - t0) / len(specs)
        return records
    try:
        rec = _fly(specs)[0]
    except Exception as exc:  # noqa: BLE001 - a cell's failure is data, reported with its cause
        rec = {"rms_mean": None, "rms_worst": None, "max_e_worst": None, "rev_per_s": None, "convergence_s": None,
               "diverged": None, "rms_peak_kept": None, "p_psf": None, "mach": None, "altitude_ft": None,
               "point_id": specs[0].get("point", {}).get("id", ""), "error": f"{type(exc).__name__}: {exc}"}
    rec["wall_s"] = time.perf_counter() - t0
    return [rec]


def run_cell(spec: dict) -> dict:
    """Fly one cell and return its record: the metric summary over its runs (JSON-ready).

    An error (a point JSBSim cannot trim, a setup out of range) is the record's ``error``, so one
    bad cell does not stop a campaign; the campaign does not cache it.
    """
    return run_batch([spec])[0]


def _fly(specs: list[dict]) -> list[dict]:
    for spec in specs:
        _check(spec)
    setups = [setup_of(spec) for spec in specs]
    m = int(specs[0]["runs"])
    point = setups[0].point
    result = fly_blocks(setups, m)
    records = []
    for i in range(len(specs)):
        block = result.metrics.select(slice(i * m, (i + 1) * m))
        summary = block.summary()
        kept = block.error_rms_peak_deg[~block.diverged]
        rec = {"rms_mean": summary["rms_error_deg"]["mean"], "rms_worst": summary["rms_error_deg"]["worst"],
               "max_e_worst": summary["max_error_deg"]["worst"],
               "rev_per_s": summary["servo_reversals_per_s"]["mean"],
               "convergence_s": summary["convergence_time_s"]["mean"], "diverged": summary["diverged_runs"],
               "rms_peak_kept": float(kept.max()) if kept.size else None,
               "p_psf": point.p_psf, "mach": point.mach, "altitude_ft": point.altitude_ft, "point_id": point.id,
               "error": ""}
        records.append({k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in rec.items()})
    return records
