"""The gain schedule a command flies with (``schedule_for``), the check that it fits the plant's
airframe, and the JSBSim points a design file lists (``design_points``). A schedule is made for one
airframe: the paper's fits (19)-(20) for Delilah, a ``pitchloop design`` output for a JSBSim
aircraft; with none given the plant's own flies (``levant2000``, or the schedule shipped under the
aircraft's name, ``autopilot/schedules/T38.json``). The ``--schedule`` option is ``tools/cli/options.py``'s.
"""

from __future__ import annotations

import math

from autopilot.loop.scheduler import PAPER_SCHEDULE, read_schedule_file, shipped_schedule_names
from sim_bridge.jsbsim_plant import JsbsimPoint
from sim_bridge.plant_choice import PlantPoint, aircraft_or_default
from tools.design import DESIGN_FORMAT


def schedule_for(schedule: str | None, plant: str, aircraft: str | None = None) -> str:
    """The schedule name or path to fly with: ``schedule`` if given, else the plant's own."""
    if schedule is not None:
        return schedule
    return PAPER_SCHEDULE.name if plant == "delilah" else aircraft_schedule(aircraft_or_default(aircraft))


def plant_schedule(point: PlantPoint) -> str:
    """The schedule made for ``point``'s airframe: the paper's for Delilah, else the aircraft's."""
    return aircraft_schedule(point.aircraft) if isinstance(point, JsbsimPoint) else PAPER_SCHEDULE.name


def aircraft_schedule(aircraft: str) -> str:
    """The shipped schedule of a JSBSim aircraft; ValueError naming ``pitchloop design`` if none ships."""
    if aircraft not in shipped_schedule_names():
        raise ValueError(f"no gain schedule ships for the {aircraft} (the paper's is Delilah's): make one with "
                         f"`pitchloop design` and give it with --schedule FILE")
    return aircraft


def check_schedule_airframe(schedule: str, point: PlantPoint) -> None:
    """Refuse a schedule made for another airframe than the plant flies (K1 = 44/h5 of the
    wrong aircraft is off by up to 50 x). A bare schedule file names no airframe: not checked."""
    data = read_schedule_file(schedule)
    made_for = "delilah" if data is None else data.get("aircraft")
    flies = point.aircraft if isinstance(point, JsbsimPoint) else "delilah"
    if isinstance(made_for, str) and made_for.lower() != flies.lower():
        raise ValueError(f"schedule {schedule} was made for the {made_for}, the plant flies the {flies}: "
                         f"give the {flies}'s schedule with --schedule (or none for its own)")


def design_points(schedule_name_or_path: str) -> list[JsbsimPoint]:
    """The JSBSim trim points a ``pitchloop design`` file lists (a shipped name or a path)."""
    data = read_schedule_file(schedule_name_or_path)
    if data is None:
        raise ValueError(f"the {PAPER_SCHEDULE.name} schedule lists no JSBSim points: give a `pitchloop design` "
                         "file with --schedule")
    return points_from_design(data, data["_path"])


def points_from_design(data: dict, where: str) -> list[JsbsimPoint]:
    """The trim points of a ``pitchloop design`` file (its parsed JSON) as JsbsimPoints."""
    if data.get("format") != DESIGN_FORMAT:
        raise ValueError(f"{where}: not a `pitchloop design` file (no \"format\": \"{DESIGN_FORMAT}\"), "
                         "so it lists no JSBSim points to fly")
    aircraft, rows = data.get("aircraft"), data.get("points")
    if not isinstance(aircraft, str):
        raise ValueError(f"{where}: no \"aircraft\" the points are trim conditions of")
    if not isinstance(rows, list) or not rows:
        raise ValueError(f"{where}: no \"points\" to fly")
    points = []
    for i, row in enumerate(rows):
        try:
            altitude_ft, mach = row["altitude_ft"], row["mach"]
        except (KeyError, TypeError):
            raise ValueError(f"{where}: point {i} needs \"altitude_ft\" and \"mach\"") from None
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in (altitude_ft, mach)):
            raise ValueError(f"{where}: point {i}: altitude_ft and mach must be finite numbers")
        points.append(JsbsimPoint(aircraft, float(altitude_ft), float(mach)))
    return points
