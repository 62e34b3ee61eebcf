"""Which plant a command flies, declared once: ``--plant``, ``--point``, ``--aircraft``,
``--altitude-ft``, ``--mach``.

``pitchloop sim``, ``simulate``, ``envelope`` and ``demo`` add these options with
``add_plant_arguments`` and turn them into a point with ``point_from_args``: a Delilah
``FlightPoint`` (the paper's linear models, by id) or a ``JsbsimPoint`` (a JSBSim
aircraft trimmed at an altitude and Mach). Options of the other plant are refused, not
ignored. ``plant_argv`` is the inverse, for a parent that starts ``pitchloop sim``.

The gain schedule that goes with a plant is chosen in ``tools/schedule_choice.py``: the
schedules belong to the flight computer, which this package does not import.
"""

from __future__ import annotations

import argparse

from autopilot.core import cli_args
from sim_bridge.envelope import FlightPoint, get_point
from sim_bridge.jsbsim_plant import AIRCRAFT, ALTITUDE_FT, MACH, JsbsimPoint

PLANTS = ("delilah", "jsbsim")
"""delilah: the paper's linear models (sim_bridge/envelope.py); jsbsim: a JSBSim 6-DOF airframe."""
DEFAULT_AIRCRAFT = "T38"
DEFAULT_ALTITUDE_FT = 15000.0
DEFAULT_MACH = 0.6

PlantPoint = FlightPoint | JsbsimPoint

_JSBSIM_OPTIONS = (("aircraft", "--aircraft"), ("altitude_ft", "--altitude-ft"), ("mach", "--mach"))
_POINT_DEFAULT = "plant_point_default"
"""Namespace attribute holding the command's default Delilah point (None: the command flies many)."""


def add_plant_arguments(parser: argparse.ArgumentParser, *, point_default: str | None = "a") -> None:
    """Add the plant options. ``point_default=None``: the command flies a set of points (the
    envelope), so it takes ``--plant`` and ``--aircraft`` only."""
    parser.add_argument("--plant", choices=PLANTS, default="delilah",
                        help="delilah: the paper's linear models; jsbsim: a JSBSim airframe trimmed at "
                             "--altitude-ft and --mach (default delilah)")
    parser.add_argument("--aircraft", type=str.upper, choices=AIRCRAFT, default=None,
                        help=f"JSBSim aircraft (default {DEFAULT_AIRCRAFT})")
    parser.set_defaults(**{_POINT_DEFAULT: point_default})
    if point_default is None:
        return
    parser.add_argument("--point", default=None,
                        help=f"Delilah point: a, b or a grid id, see `pitchloop points` (default {point_default})")
    parser.add_argument("--altitude-ft", type=cli_args.float_in(*ALTITUDE_FT), default=None, metavar="FT",
                        help=f"JSBSim trim altitude above sea level (default {DEFAULT_ALTITUDE_FT:g})")
    parser.add_argument("--mach", type=cli_args.float_in(*MACH), default=None,
                        help=f"JSBSim trim Mach (default {DEFAULT_MACH:g})")


def _given(args: argparse.Namespace, name: str) -> bool:
    return getattr(args, name, None) is not None


def aircraft_from_args(args: argparse.Namespace) -> str:
    """The JSBSim aircraft the options name (``--plant jsbsim`` only)."""
    return (args.aircraft or DEFAULT_AIRCRAFT).upper()


def point_from_args(args: argparse.Namespace) -> PlantPoint:
    """The point the plant options describe; ValueError naming the option that does not fit.

    A ``--bias`` (when the command has one) is refused with the JSBSim plant here, before
    anything starts, as the plant itself would refuse it in its first frame.
    """
    default = getattr(args, _POINT_DEFAULT, "a")
    if default is None:
        raise ValueError("this command flies a set of points, not one (no --point)")
    if args.plant == "delilah":
        for name, option in _JSBSIM_OPTIONS:
            if _given(args, name):
                raise ValueError(f"{option} sets the JSBSim plant's trim: give it with --plant jsbsim")
        return get_point(args.point if _given(args, "point") else default)
    if _given(args, "point"):
        raise ValueError(f"--point {args.point} names a Delilah model: the JSBSim plant flies "
                         "--altitude-ft and --mach (or leave out --plant jsbsim)")
    point = JsbsimPoint(aircraft_from_args(args),
                        args.altitude_ft if _given(args, "altitude_ft") else DEFAULT_ALTITUDE_FT,
                        args.mach if _given(args, "mach") else DEFAULT_MACH)
    check_bias(args.plant, getattr(args, "bias", 0.0))
    return point


def check_plant_args(args: argparse.Namespace) -> None:
    """For a command that flies a set of points: refuse what does not fit the plant."""
    if args.plant == "delilah" and _given(args, "aircraft"):
        raise ValueError("--aircraft names a JSBSim aircraft: give it with --plant jsbsim")
    check_bias(args.plant, getattr(args, "bias", 0.0))


def plant_name(point: PlantPoint) -> str:
    """The ``--plant`` that flies ``point``."""
    return "jsbsim" if isinstance(point, JsbsimPoint) else "delilah"


def check_bias(plant: str, bias_rad_s2: float) -> None:
    """A pitching-moment bias has no input on a JSBSim aircraft: refuse it up front."""
    if plant == "jsbsim" and bias_rad_s2 != 0.0:
        raise ValueError(f"--bias {bias_rad_s2:g}: a pitching-moment bias has no input on the JSBSim "
                         "plant: fly it with --plant delilah")


def plant_argv(point: PlantPoint) -> list[str]:
    """The ``pitchloop sim`` options that fly ``point`` (``repr`` keeps every float's bits)."""
    if isinstance(point, JsbsimPoint):
        return ["--plant", "jsbsim", "--aircraft", point.aircraft, "--altitude-ft", repr(float(point.altitude_ft)),
                "--mach", repr(float(point.mach))]
    return ["--plant", "delilah", "--point", point.id]


def describe(point: PlantPoint) -> str:
    """One phrase naming the plant and the point, for logs."""
    if isinstance(point, JsbsimPoint):
        return (f"plant jsbsim, {point.aircraft} trimmed at {point.altitude_ft:g} ft, Mach {point.mach:g} "
                f"(point {point.id}, p {point.p_psf:.0f} psf)")
    return f"plant delilah, point {point.id} (p {point.p_psf:.0f} psf, M {point.mach:.2f})"
