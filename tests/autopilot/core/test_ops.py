"""ops' inline float spellings give the bits of the general ones, the corners included."""

from __future__ import annotations

import itertools
import math

import numpy as np

from autopilot.core import ops

CORNERS = (math.nan, -math.inf, math.inf, 0.0, -0.0, 1.0, -1.0, 0.5, 2.0, -2.0)


def _bits(x) -> bytes:
    return np.float64(x).tobytes()


def test_clip_on_floats_is_maximum_of_minimum_bit_for_bit_at_every_corner():
    for x, lo, hi in itertools.product(CORNERS, repeat=3):
        got = ops.clip(x, lo, hi)
        assert type(got) is float
        assert _bits(got) == _bits(ops.maximum(lo, ops.minimum(x, hi))), (x, lo, hi)

