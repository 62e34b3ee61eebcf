"""The commands' JSON files: strict JSON (RFC 8259), which has no NaN or infinity.

A non-finite number (a diverged run's RMS, a window holding an inf pitch) is written as null, so
that jq, browsers and other strict parsers read the file; Python's default would write the
non-standard ``NaN`` and ``Infinity``."""

from __future__ import annotations

import json
import math
from pathlib import Path


def _finite(value: object) -> object:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


def json_text(data: object, indent: int = 2) -> str:
    """``data`` as strict JSON text, non-finite numbers as null, with a final newline."""
    return json.dumps(_finite(data), indent=indent, allow_nan=False) + "\n"


def write_json(path: Path | str, data: object, indent: int = 2) -> None:
    Path(path).write_text(json_text(data, indent))
