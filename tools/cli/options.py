"""Every option the ``pitchloop`` commands share, and every argparse type they read values with.

Types refuse a wrong value the same way everywhere: argparse's exit code 2 and one line naming the
option, the allowed range and the value (``pitchloop simulate: error: argument --bias: must be a
finite number, got 'nan'``), never a traceback and never a value silently accepted. Option groups
(``add_*``) declare each shared option once; ``*_from_args`` turn them into the library's values.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import NoReturn

from autopilot.core.scenario import Scenario
from autopilot.gcs.telemetry import DEFAULT_RATES_HZ, MAX_RATE_HZ
from autopilot.loop.scheduler import PAPER_SCHEDULE
from autopilot.params import schedule_specs
from autopilot.vehicle.modes import MODE_BY_NAME, REQUESTABLE
from autopilot.vehicle.param_file import flight_params
from sim_bridge.disturbances import OneMinusCosineGust, no_gust
from sim_bridge.envelope import point_ids as envelope_point_ids
from sim_bridge.faults import FAULT_NAMES, WorldFaults, faults_from_items
from sim_bridge.jsbsim_plant import AIRCRAFT, ALTITUDE_FT, MACH
from sim_bridge.plant_choice import (
    BIAS_MAX_RAD_S2,
    DEFAULT_AIRCRAFT,
    DEFAULT_ALTITUDE_FT,
    DEFAULT_MACH,
    PLANTS,
    PlantPoint,
    aircraft_or_default,
    check_plant,
    plant_point,
)
from sim_bridge.sensors import NOISE_PROFILES
from tools.campaign import engine, flown_of
from tools.flight_setup import FlightSetup
from tools.logs.reader import is_log_path
from tools.logs.signals import ServoFlags
from tools.metrics import WINDOW_S
from tools.mode_script import ModeStep
from tools.schedule_choice import schedule_for

SYSID_RANGE = (1, 255)
"""MAVLink system ids a vehicle or simulator may use (0 is broadcast)."""
PORT_RANGE = (1, 65535)
"""UDP/TCP ports."""


def _number(text: str, allowed: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None


def _whole(text: str, allowed: str) -> int:
    try:
        return int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}") from None


def float_in(lo: float = -math.inf, hi: float = math.inf, *, lo_open: bool = False,
             hi_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite float in the interval from ``lo`` to ``hi``.

    The ends are closed unless ``lo_open``/``hi_open``; an infinite end means unbounded
    on that side (the value itself must still be finite).
    """
    if lo == -math.inf and hi == math.inf:
        allowed = "a finite number"
    elif hi == math.inf:
        allowed = f"a finite number {'>' if lo_open else '>='} {lo:g}"
    elif lo == -math.inf:
        allowed = f"a finite number {'<' if hi_open else '<='} {hi:g}"
    else:
        allowed = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"

    def parse(text: str) -> float:
        v = _number(text, allowed)
        if not math.isfinite(v) or (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return v

    parse.__name__ = "float"
    return parse


def int_in(lo: int, hi: int | None = None) -> Callable[[str], int]:
    """An argparse ``type``: a whole number (decimal) in [lo, hi] (no upper bound if ``hi`` is None)."""
    allowed = f"a whole number >= {lo}" if hi is None else f"a whole number in {lo}..{hi}"

    def parse(text: str) -> int:
        v = _whole(text, allowed)
        if v < lo or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {allowed}, got {text!r}")
        return v

    parse.__name__ = "int"
    return parse


finite_float = float_in()
"""Any finite float (refuses nan, inf, -inf)."""
positive_float = float_in(0.0, lo_open=True)
"""A finite float > 0 (a speed factor, a duration, a rate)."""
non_negative_float = float_in(0.0)
"""A finite float >= 0 (an offset from a log's start, a pause)."""
fraction = float_in(0.0, 1.0, hi_open=True)
"""A finite float in [0, 1) (a drop probability: 1 would drop everything)."""
positive_int = int_in(1)
"""A whole number >= 1 (a count of runs)."""
non_negative_int = int_in(0)
"""A whole number >= 0 (a random seed)."""
sysid = int_in(*SYSID_RANGE)
"""A MAVLink system id, 1..255."""
port = int_in(*PORT_RANGE)
"""A UDP/TCP port, 1..65535."""


def add_gcs_sysid_argument(parser: argparse.ArgumentParser) -> None:
    """``--gcs-sysid ID`` (repeatable): the ground-station system ids allowed to change the flight,
    declared once for ``pitchloop autopilot`` and for ``pitchloop demo``, which passes each on to it
    (``tools.demo.gcs_sysid_argv``). Unset (None), the ground-station layer's default applies."""
    parser.add_argument("--gcs-sysid", action="append", type=sysid, metavar="ID",
                        help="a ground-station system id whose requests may change the flight (repeatable; "
                             "default: 245 MAVSDK and 255 MAVProxy/QGroundControl)")


class OneLineArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (usage stays in ``--help``).

    Sub-parsers made with ``add_subparsers().add_parser`` are of the same class, so one
    top-level parser of this class covers every sub-command.
    """

    def error(self, message: str) -> NoReturn:
        message = " ".join(message.split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


_URL_SCHEMES = ("udp:", "udpin:", "udpout:", "udpbcast:", "tcp:", "tcpin:")


def link_url(text: str) -> str:
    """An argparse ``type``: a link as pymavlink names it (``udpin:HOST:PORT``, ``udpout:...``,
    ``tcp:...``), with a port in 1..65535, or a serial device as ``DEV,BAUD`` / ``DEV``."""
    if text.startswith(_URL_SCHEMES):
        host, sep, port_text = text.split(":", 1)[1].rpartition(":")
        if not sep or not host:
            raise argparse.ArgumentTypeError(f"must be SCHEME:HOST:PORT, got {text!r}")
        port(port_text)
        return text
    dev, sep, baud = text.rpartition(",")
    if sep and dev:  # any path to a serial device (a /dev/serial/by-id link, a pty's name)
        int_in(1)(baud)
        return text
    if text.startswith(("/dev/", "COM")):
        return text
    raise argparse.ArgumentTypeError(
        f"must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial DEV,BAUD, got {text!r}")


def output_file(text: str) -> Path:
    """An argparse ``type``: a file to write, refused before any work when it cannot be one (its
    directory missing, or a directory itself) rather than after a run whose result is then lost."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a directory, not a file to write")
    parent = path.resolve().parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"no directory {str(parent)!r} to write {path.name!r} in")
    return path


OUTPUTS = ("json", "plot", "write")
"""The arguments that name a file a command writes."""
INPUTS = ("tlog", "params", "schedule", "objective", "link")
"""The arguments that name a file a command reads."""


def check_outputs_spare_inputs(args: argparse.Namespace) -> None:
    """ValueError when a file to write is one the command reads (``report X.tlog --json X.tlog`` replaced
    the flight log with its summary), or two outputs are one file."""
    outputs = [(name, Path(v)) for name in OUTPUTS if (v := getattr(args, name, None))]
    inputs = [(name, Path(v)) for name in INPUTS if isinstance(v := getattr(args, name, None), str | Path)]
    for i, (out_name, out) in enumerate(outputs):
        for in_name, path in [*inputs, *outputs[i + 1:]]:
            same = out.resolve() == path.resolve() or (out.exists() and path.exists() and os.path.samefile(out, path))
            if same:
                raise ValueError(f"--{out_name} {out} is the file of "
                                 f"{'--' + in_name if in_name != 'tlog' else 'the tlog'}: it would be overwritten")


def link_or_log(text: str) -> str:
    """An argparse ``type``: a ``link_url``, or a log file to read (an existing file, or a name with a
    log's suffix, whose absence the reader reports)."""
    return text if is_log_path(text) else link_url(text)


duration_s = float_in(WINDOW_S[0], 24 * 3600.0)
"""--duration of simulate, envelope and demo: the run must reach the metric window (a point's record
needs its metrics), up to Scenario's day."""


# --- the plant --------------------------------------------------------------------------------

_POINT_DEFAULT = "plant_point_default"
"""Namespace attribute holding the command's default Delilah point (None: the command flies many)."""


def add_plant_arguments(parser: argparse.ArgumentParser, *, point_default: str | None = "a") -> None:
    """``--plant``, ``--aircraft``, ``--point``, ``--altitude-ft``, ``--mach`` (``sim``, ``simulate``,
    ``envelope``, ``demo``). ``point_default=None``: the command flies a set of points (the envelope),
    so it takes ``--plant`` and ``--aircraft`` only."""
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
    parser.add_argument("--altitude-ft", type=float_in(*ALTITUDE_FT), default=None, metavar="FT",
                        help=f"JSBSim trim altitude above sea level (default {DEFAULT_ALTITUDE_FT:g})")
    parser.add_argument("--mach", type=float_in(*MACH), default=None,
                        help=f"JSBSim trim Mach (default {DEFAULT_MACH:g})")


def aircraft_from_args(args: argparse.Namespace) -> str:
    """The JSBSim aircraft the options name (``--plant jsbsim`` only)."""
    return aircraft_or_default(args.aircraft)


def point_from_args(args: argparse.Namespace) -> PlantPoint:
    """The point the plant options describe (``sim_bridge.plant_choice.plant_point``); ValueError
    naming the option that does not fit, or a ``--bias`` given with the JSBSim plant."""
    default = getattr(args, _POINT_DEFAULT, "a")
    if default is None:
        raise ValueError("this command flies a set of points, not one (no --point)")
    return plant_point(args.plant, getattr(args, "point", None), getattr(args, "aircraft", None),
                       getattr(args, "altitude_ft", None), getattr(args, "mach", None), default=default,
                       bias_rad_s2=getattr(args, "bias", 0.0))


def check_plant_args(args: argparse.Namespace) -> None:
    """For a command that flies a set of points: refuse what does not fit the plant."""
    check_plant(args.plant, getattr(args, "aircraft", None), getattr(args, "bias", 0.0))


# --- the world: noise, gust, faults ----------------------------------------------------------

def add_noise_argument(parser: argparse.ArgumentParser) -> None:
    """``--noise PROFILE``: the sensors' noise (``sim_bridge/sensors.py``), declared once."""
    parser.add_argument("--noise", choices=NOISE_PROFILES, default="paper-mc",
                        help="sensor noise: paper-mc, the paper's Monte Carlo runs (theta error Gauss-Markov, "
                             "sigma 0.01 deg; q error white, sigma 0.1 deg/s); bounded, its design bounds "
                             "(|theta error| <= 0.1 deg, |q error| <= 0.02 rad/s, uniform); none "
                             "(default paper-mc)")


def add_gust_arguments(parser: argparse.ArgumentParser) -> None:
    """``--gust FT_S [--gust-start S] [--gust-length S]``: the 1-cosine gust, declared once."""
    parser.add_argument("--gust", type=finite_float, default=0.0, metavar="FT_S",
                        help="1-cosine vertical gust amplitude (on the JSBSim plant: a downward wind)")
    parser.add_argument("--gust-start", type=non_negative_float, default=6.0, metavar="S",
                        help="time the gust starts [s] (default 6)")
    parser.add_argument("--gust-length", type=positive_float, default=1.0, metavar="S",
                        help="duration of the gust [s] (default 1)")


def gust_from_args(args: argparse.Namespace) -> Callable[[float], float]:
    return OneMinusCosineGust(args.gust, args.gust_start, args.gust_length) if args.gust else no_gust


def fault_item(text: str) -> tuple[str, float]:
    """``NAME=VALUE`` (argparse type): one field of ``WorldFaults`` and a finite number."""
    name, sep, value = text.partition("=")
    name = name.strip().lower()
    try:
        number = float(value)
    except ValueError:
        number = float("nan")
    if not sep or name not in FAULT_NAMES or not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE with NAME one of {', '.join(FAULT_NAMES)} and a "
                                         f"finite value, got {text!r}")
    return name, number


def add_fault_arguments(parser: argparse.ArgumentParser) -> None:
    """``--fault NAME=VALUE`` (repeatable): the world's model error and sensor and servo faults, declared once."""
    parser.add_argument("--fault", action="append", type=fault_item, metavar="NAME=VALUE",
                        help="a fault of the simulated world (repeatable): " + ", ".join(FAULT_NAMES)
                             + " (sim_bridge/faults.py; e.g. servo_stop_scale=4, h_scale=0.5)")


def add_world_arguments(parser: argparse.ArgumentParser) -> None:
    """The simulated world's options, one group for ``simulate``, ``envelope``, ``demo`` and ``sim``: the
    sensor noise, the pitching-moment bias, the 1-cosine gust and the faults."""
    add_noise_argument(parser)
    parser.add_argument("--bias", type=float_in(-BIAS_MAX_RAD_S2, BIAS_MAX_RAD_S2), default=0.0, metavar="RAD_S2",
                        help=f"pitching-moment bias on dq/dt [rad/s^2], at most {BIAS_MAX_RAD_S2:g} either way "
                             "(Delilah plant only)")
    add_gust_arguments(parser)
    add_fault_arguments(parser)


def faults_from_args(args: argparse.Namespace) -> WorldFaults:
    """The ``WorldFaults`` the ``--fault`` options give (ValueError for a value out of its range)."""
    return faults_from_items(getattr(args, "fault", None))


# --- the gain schedule and the whole flight ---------------------------------------------------

def add_schedule_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--schedule", default=None, metavar="FILE|NAME",
                        help="K1, K2 gain schedule: a `pitchloop design` file or a shipped name (default: the "
                             f"plant's own, {PAPER_SCHEDULE.name} for delilah, the aircraft's name for jsbsim)")


def schedule_choice(args: argparse.Namespace) -> str:
    """The schedule name or path to fly with: ``--schedule``, else the plant's own."""
    return schedule_for(args.schedule, args.plant, args.aircraft)


def setup_from_args(args: argparse.Namespace, point: PlantPoint | None = None) -> FlightSetup:
    """The ``FlightSetup`` the shared options describe (plant, schedule, law, parameters, scenario,
    noise, disturbances): the one place options become a flight. The parameter table is the schedule
    file's airframe defaults under ``--params`` and the ``--param`` overrides. ``point``: for a
    command that flies many (the envelope), the first of them."""
    point = point_from_args(args) if point is None else point
    schedule = schedule_choice(args)
    params = flight_params(getattr(args, "params", None), getattr(args, "param", None), schedule_specs(schedule),
                           schedule, check_region=not getattr(args, "allow_unvalidated", False))[0]
    gust = gust_from_args(args)
    return FlightSetup(point, law=args.controller, rate_sensors=not args.no_rate_sensors, schedule_name=schedule,
                       params=params, scenario=Scenario(profile=getattr(args, "profile", "paper"),
                                                        duration_s=args.duration),
                       noise=args.noise, seed=args.seed, bias_rad_s2=args.bias,
                       gust=None if gust is no_gust else gust, faults=faults_from_args(args))


# --- ground stations, the autopilot's telemetry, scripted modes ----------------------------------

def telemetry_rate(text: str) -> tuple[str, float]:
    """``MSG=HZ`` of ``--rate``: a telemetry message of the ground-station link and its rate."""
    name, sep, value = text.partition("=")
    name = name.strip().upper()
    if not sep or name not in DEFAULT_RATES_HZ:
        raise argparse.ArgumentTypeError(f"expected MSG=HZ with MSG one of {', '.join(DEFAULT_RATES_HZ)}, got {text!r}")
    try:
        rate = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{name}: rate must be a number of Hz, got {value!r}") from None
    if not (math.isfinite(rate) and 0.0 <= rate <= MAX_RATE_HZ):
        raise argparse.ArgumentTypeError(f"{name}: rate must be in [0, {MAX_RATE_HZ:g}] Hz, got {value!r}")
    return name, rate


def mode_step(text: str) -> ModeStep:
    """``T=MODE`` (argparse type): a time in s of flight and a mode name."""
    at, sep, name = text.partition("=")
    try:
        at_s = float(at)
    except ValueError:
        at_s = float("nan")
    mode = MODE_BY_NAME.get(name.strip().lower())
    if not sep or not at_s >= 0.0 or at_s == float("inf") or mode not in REQUESTABLE:
        raise argparse.ArgumentTypeError(f"expected T=MODE with T >= 0 s and MODE one of "
                                         f"{', '.join(m.name for m in REQUESTABLE)} (the modes a ground station "
                                         f"may ask for), got {text!r}")
    return ModeStep(at_s, mode)


# --- recorded flights: the elevator's servo channel ---------------------------------------------

def add_servo_arguments(p: argparse.ArgumentParser) -> None:
    """The recorded command's SERVO_OUTPUT_RAW channel and PWM map (report and refly alike)."""
    p.add_argument("--channel", type=int_in(1, 16), metavar="N",
                   help="command from SERVO_OUTPUT_RAW servoN_raw (default: the log's SERVOn_FUNCTION = 19, "
                        "elevator, else 2)")
    p.add_argument("--pwm-min", type=finite_float, metavar="US",
                   help="PWM at -25 deg (default: the log's SERVOn_MIN, else 1000); above --pwm-max: reversed")
    p.add_argument("--pwm-max", type=finite_float, metavar="US",
                   help="PWM at +25 deg (default: the log's SERVOn_MAX, else 2000)")
    p.add_argument("--pwm-trim", type=finite_float, metavar="US",
                   help="PWM at 0 (default: the log's SERVOn_TRIM, else midway)")
    p.add_argument("--reversed", action="store_true",
                   help="the channel is reversed (on top of the log's SERVOn_REVERSED)")


def servo_flags_from_args(args: argparse.Namespace) -> ServoFlags:
    return ServoFlags(args.channel, args.pwm_min, args.pwm_max, args.pwm_trim, args.reversed)


# --- campaign cells: where they fly, what they are ---------------------------------------------

def add_engine_arguments(p: argparse.ArgumentParser) -> None:
    """Where cells fly: --scheduler, --in-process or a LocalCluster of --workers (campaign, tune)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--scheduler", metavar="tcp://HOST:PORT", help="an existing Dask scheduler to run on")
    where.add_argument("--in-process", action="store_true", help="fly the cells here, one by one, without Dask")
    p.add_argument("--workers", type=positive_int, default=os.cpu_count() or 1,
                   help="LocalCluster worker processes (default: one per core)")


def engine_from_args(stack: contextlib.ExitStack, args: argparse.Namespace):
    """``tools.campaign.run_campaign``'s submitter for the engine arguments (``tools.campaign.engine``)."""
    return engine(stack, args.in_process, args.scheduler, args.workers)


def names_of(valid: Iterable[str], what: str) -> Callable[[str], tuple[str, ...]]:
    """An argparse ``type``: comma-separated names, each one of ``valid``."""
    valid = tuple(valid)

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(n.strip() for n in text.split(",") if n.strip())
        bad = [n for n in names if n not in valid]
        if bad or not names:
            raise argparse.ArgumentTypeError(f"unknown {what} {', '.join(bad) or '(none)'}: "
                                             f"choose from {', '.join(valid)}")
        return names
    return parse


def labels(text: str) -> tuple[str, ...]:
    """``--levels LABEL,...``: level labels (checked against the chosen families when the grid is made)."""
    return tuple(x.strip() for x in text.split(","))


def point_ids(text: str) -> tuple[str, ...]:
    """``--points ID,...``: Delilah point ids."""
    return names_of(envelope_point_ids(), "point")(text)


def controllers(text: str):
    """Comma-separated controllers, each as ``tools.campaign.flown_of`` reads it."""
    out = []
    for item in (x.strip() for x in text.split(",")):
        if not item:
            continue
        try:
            out.append(flown_of(item))
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    if not out:
        raise argparse.ArgumentTypeError("no controller given")
    names = [c.name for c in out]
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"a controller named twice: {', '.join(names)}")
    return tuple(out)
