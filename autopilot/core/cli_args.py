"""Command-line argument types and a parser whose errors are one line.

Every ``pitchloop`` command (tools/, and the autopilot and bridge processes) reads numbers
from the command line through these, so a wrong value is refused the same way everywhere:
argparse's exit code 2 and one line naming the option, the allowed range and the value,

    pitchloop simulate: error: argument --bias: must be a finite number, got 'nan'

never a traceback and never a value silently accepted (``float("nan")`` parses, and a NaN
bias or speed then fails far from the command line, or not at all). Standard library only.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import NoReturn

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
    (``gcs_sysid_argv``). Unset (None), the ground-station layer's default applies."""
    parser.add_argument("--gcs-sysid", action="append", type=sysid, metavar="ID",
                        help="a ground-station system id whose requests may change the flight (repeatable; "
                             "default: 245 MAVSDK and 255 MAVProxy/QGroundControl)")


def gcs_sysid_argv(ids: list[int] | None) -> list[str]:
    """The ``pitchloop autopilot`` arguments that give it these ``--gcs-sysid`` ids (none: its default)."""
    return [arg for i in ids or () for arg in ("--gcs-sysid", str(i))]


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
    if text.startswith(("/dev/", "COM")):
        dev, sep, baud = text.partition(",")
        if sep:
            int_in(1)(baud)
        return text
    raise argparse.ArgumentTypeError(
        f"must be udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT or a serial DEV,BAUD, got {text!r}")
