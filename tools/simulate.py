"""In-process flights of ``pitchloop simulate`` and ``pitchloop envelope``: ``point_record`` (one
point's JSON record, each metric's mean and worst over the runs), ``envelope_points`` (the points
the envelope flies: Delilah's 42 grid models or a design file's JSBSim trims) and ``fly_envelope``.
The commands' options and tables are ``tools/cli/simulate.py``'s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

from sim_bridge.envelope import grid_points
from sim_bridge.plant_choice import PlantPoint, aircraft_or_default, check_plant
from tools.closed_loop import RunResult
from tools.flight_setup import FlightSetup
from tools.schedule_choice import design_points, schedule_for


def point_record(point: PlantPoint, result: RunResult) -> dict:
    """The JSON record of one point: id, condition and the metric summary over runs."""
    if result.metrics is None:
        raise ValueError(f"the run ends at {result.time_s[-1]:g} s, before the metric window "
                         f"t in [5, 10] s: use --duration 10")
    summary = result.metrics.summary()
    diverged = summary.pop("diverged_runs")
    return {"id": point.id, "p_psf": point.p_psf, "mach": point.mach,
            "altitude_ft": point.altitude_ft, "runs": int(result.theta_rad.shape[0]),
            "metrics": summary, "diverged_runs": diverged}


def envelope_points(plant: str, aircraft: str | None = None, schedule: str | None = None,
                    bias_rad_s2: float = 0.0) -> list[PlantPoint]:
    """The points ``envelope`` flies: Delilah's 42 grid models, or the design file's JSBSim trims
    (``schedule``: the design file or shipped name, None for the aircraft's own)."""
    check_plant(plant, aircraft, bias_rad_s2)
    if plant == "delilah":
        return list(grid_points())
    points = design_points(schedule_for(schedule, plant, aircraft))
    if aircraft is not None and points[0].aircraft != aircraft_or_default(aircraft):
        raise ValueError(f"--aircraft {aircraft}: the schedule's design points are of the {points[0].aircraft}")
    return points


def fly_envelope(setup: FlightSetup, points: list[PlantPoint], runs: int,
                 advance: Callable[[int], None] = lambda n: None) -> list[dict]:
    """``setup`` flown at each point (``runs`` runs each), one record a point; ``advance(1)`` after each."""
    records = []
    for point in points:
        records.append(point_record(point, replace(setup, point=point).fly(runs)))
        advance(1)
    return records
