"""Every pitch law behind one interface (``base``): the flown sliding laws (``pitch``) and a PID (``pid``)."""

from __future__ import annotations

from autopilot.laws.base import PitchLaw
from autopilot.laws.pid import Pid
from autopilot.laws.pitch import Hybrid, Relay, SuperTwisting, Twisting
from autopilot.params import ParamTable

LAWS: dict[str, type[PitchLaw]] = {law.name: law for law in (Hybrid, SuperTwisting, Twisting, Relay, Pid)}
"""The laws the flight computer can fly, by the name ``--controller`` takes; hybrid first (the default)."""


def make_law(name: str, params: ParamTable | None = None) -> PitchLaw:
    """The law called ``name``, reading ``params`` (a ValueError names the choices)."""
    if name not in LAWS:
        raise ValueError(f"controller must be one of {', '.join(LAWS)}, got {name!r}")
    return LAWS[name](params)
