"""The validated region of the flight parameters: which combinations of in-range values may fly.

Values each within range can still fly badly together, so each law's parameters are also
scored as one point against measured weights (``autopilot/param_region.json``).
Details: docs/design_notes.md, section "Module notes: autopilot/param_region.py".
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Protocol

REGION_FILE = Path(__file__).with_name("param_region.json")
REGION_FORMAT = "pitchloop-param-region-1"
ACCEPT_SCORE = 1.0 + 1e-4
"""The edge, with room for the float32 a ground station sends and the six decimals MAVProxy's
``param save`` writes (up to 6e-5 of score summed over the hybrid law's parameters): a set the
vehicle accepted is accepted again when loaded back."""


class _Spec(Protocol):
    name: str
    default: float
    lo: float
    hi: float
    per_airframe: bool


def _logarithmic(default: float, end: float) -> bool:
    """A side of a range is logarithmic when both its ends are positive, else linear."""
    return default > 0.0 and end > 0.0


def to_unit(spec: _Spec, value: float) -> float:
    """``value`` in normalised coordinates: 0 at the default, +-1 at the range's ends."""
    d = spec.default
    end = spec.hi if value >= d else spec.lo
    if end == d:
        return 0.0
    log = _logarithmic(d, end) and value > 0.0
    z = math.log(value / d) / math.log(end / d) if log else (value - d) / (end - d)
    return z if value >= d else -z


def from_unit(spec: _Spec, z: float) -> float:
    """The value at normalised coordinate ``z`` in [-1, 1] (``to_unit``'s inverse)."""
    d = spec.default
    end = spec.hi if z >= 0.0 else spec.lo
    w = abs(z)
    v = d * (end / d) ** w if _logarithmic(d, end) else d + w * (end - d)
    return min(max(v, spec.lo), spec.hi)


@dataclass(frozen=True)
class GroupRule:
    """One law's parameters and their weights: ``up`` on z > 0, ``down`` on z < 0."""

    group: str
    title: str
    names: tuple[str, ...]
    up: tuple[float, ...]
    down: tuple[float, ...]

    def terms(self, values: Mapping[str, float], specs: Mapping[str, _Spec]) -> list[tuple[str, float, float]]:
        """(name, z, score term) of each parameter."""
        out = []
        for name, a, b in zip(self.names, self.up, self.down, strict=True):
            z = to_unit(specs[name], float(values[name]))
            out.append((name, z, a * z if z > 0 else -b * z))
        return out

    def score(self, values: Mapping[str, float], specs: Mapping[str, _Spec]) -> float:
        return math.fsum(t for _, _, t in self.terms(values, specs))


@cache
def region_rules(path: Path = REGION_FILE) -> tuple[GroupRule, ...]:
    """The measured rules, one per group (read once); a file that is not one is an error, not a
    region that accepts everything."""
    data = json.loads(path.read_text(encoding="utf-8"))
    if data.get("format") != REGION_FORMAT or data.get("generated_by") != "python -m bench.param_region":
        raise ValueError(f"{path}: not a region measured by bench/param_region.py ({REGION_FORMAT})")
    rules = tuple(GroupRule(g["group"], g["title"], tuple(g["names"]), tuple(map(float, g["up"])),
                            tuple(map(float, g["down"]))) for g in data["groups"])
    for rule in rules:
        weights = rule.up + rule.down
        if len(rule.up) != len(rule.names) or len(rule.down) != len(rule.names) or \
                not all(0.0 <= w <= 1.0 for w in weights):
            raise ValueError(f"{path}: {rule.group}: one weight in [0, 1] per side of each parameter")
    return rules


def judged(names: tuple[str, ...], specs: Mapping[str, _Spec], measured: Mapping[str, _Spec]) -> bool:
    """Whether a group is judged with these ranges: not if one of its parameters has a range of the
    airframe's own (``per_airframe`` and not the measured one)."""
    return not any(specs[n].per_airframe and specs[n] != measured[n] for n in names)


def region_violation(values: Mapping[str, float], specs: Mapping[str, _Spec],
                     measured: Mapping[str, _Spec] | None = None) -> str:
    """Why this combination is outside the validated region, "" if it is inside.

    ``specs``: the ranges the table holds; ``measured``: the ranges the rule was measured in
    (Delilah's, ``PARAM_BY_NAME``), whose coordinates it is judged in. An airframe file may
    narrow a scheduled law's range within Delilah's (still judged), but it gives a PID gain a
    range of its own: a group with such a parameter is not judged (its ranges only)."""
    box = measured if measured is not None else specs
    for rule in region_rules():
        if not judged(rule.names, specs, box):
            continue
        terms = rule.terms(values, box)
        score = math.fsum(t for _, _, t in terms)
        if score > ACCEPT_SCORE:
            worst = sorted((t for t in terms if t[2] > 0.0), key=lambda t: -t[2])[:3]
            why = ", ".join(f"{n} {values[n]:g} ({'+' if z > 0 else ''}{z:.2f} of its range: {t:.2f})"
                            for n, z, t in worst)
            return (f"outside the validated region of the {rule.title} parameters "
                    f"(score {score:.6g} > 1; most from {why}; docs/parameters.md)")
    return ""
