"""Which plant a command flies: a Delilah ``FlightPoint`` (the paper's linear models, by id) or a
``JsbsimPoint`` (a JSBSim aircraft trimmed at an altitude and Mach), from plain values.

``plant_point`` resolves a plant name, a point id, an aircraft, an altitude and a Mach into one
point, refusing values of the other plant (ValueError naming the option); ``plant_argv`` is the
inverse, the ``pitchloop sim`` options that fly a point; ``describe`` names it for logs. The
options themselves are declared in ``tools/cli/options.py``; the gain schedule that goes with a
plant is chosen in ``tools/schedule_choice.py`` (the schedules belong to the flight computer).
"""

from __future__ import annotations

from autopilot.core.validation import require_in_range
from sim_bridge.envelope import FlightPoint, get_point
from sim_bridge.jsbsim_plant import JsbsimPoint

PLANTS = ("delilah", "jsbsim")
"""delilah: the paper's linear models (sim_bridge/envelope.py); jsbsim: a JSBSim 6-DOF airframe."""
DEFAULT_AIRCRAFT = "T38"
DEFAULT_ALTITUDE_FT = 15000.0
DEFAULT_MACH = 0.6

PlantPoint = FlightPoint | JsbsimPoint


def aircraft_or_default(aircraft: str | None) -> str:
    """The JSBSim aircraft named (``--plant jsbsim`` only), else the default one."""
    return (aircraft or DEFAULT_AIRCRAFT).upper()


def plant_point(plant: str, point: str | None = None, aircraft: str | None = None, altitude_ft: float | None = None,
                mach: float | None = None, *, default: str = "a", bias_rad_s2: float = 0.0) -> PlantPoint:
    """The point these values describe (None: not given); ValueError naming the option that does not fit.

    ``default``: the Delilah point flown when none is given. A pitching-moment bias is refused with
    the JSBSim plant here, before anything starts, as the plant itself would refuse it in its first frame.
    """
    if plant == "delilah":
        for value, option in ((aircraft, "--aircraft"), (altitude_ft, "--altitude-ft"), (mach, "--mach")):
            if value is not None:
                raise ValueError(f"{option} sets the JSBSim plant's trim: give it with --plant jsbsim")
        return get_point(point if point is not None else default)
    if point is not None:
        raise ValueError(f"--point {point} names a Delilah model: the JSBSim plant flies "
                         "--altitude-ft and --mach (or leave out --plant jsbsim)")
    chosen = JsbsimPoint(aircraft_or_default(aircraft), altitude_ft if altitude_ft is not None else DEFAULT_ALTITUDE_FT,
                         mach if mach is not None else DEFAULT_MACH)
    check_bias(plant, bias_rad_s2)
    return chosen


def check_plant(plant: str, aircraft: str | None = None, bias_rad_s2: float = 0.0) -> None:
    """For a command that flies a set of points: refuse what does not fit the plant."""
    if plant == "delilah" and aircraft is not None:
        raise ValueError("--aircraft names a JSBSim aircraft: give it with --plant jsbsim")
    check_bias(plant, bias_rad_s2)


def plant_name(point: PlantPoint) -> str:
    """The ``--plant`` that flies ``point``."""
    return "jsbsim" if isinstance(point, JsbsimPoint) else "delilah"


BIAS_MAX_RAD_S2 = 20.0
"""Largest pitching-moment bias on dq/dt: 10 x the campaign's harshest (+2) and 4 x the law's whole
authority at point a (4.9 rad/s^2); beyond it a flight is no test of anything, and a bias of 1e300
overflowed the simulator's float32 messages."""


def check_bias(plant: str, bias_rad_s2: float) -> None:
    """A bias within +-BIAS_MAX_RAD_S2, and none on a JSBSim aircraft (it has no such input): refused up front."""
    require_in_range("--bias", bias_rad_s2, -BIAS_MAX_RAD_S2, BIAS_MAX_RAD_S2, "rad/s^2")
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
