"""Elementwise maths that works the same on Python floats and on numpy run arrays.

Control laws are written once against these functions. A flight computer steps
them on floats (fast, a few microseconds), the Monte Carlo runner on arrays with a
run axis. Every function is exactly rounded IEEE arithmetic (or libm ``pow`` called
elementwise on both paths), so the two paths give bit-identical numbers; that is
what lets an in-process run and a run over the wire agree to the last bit.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

Num = TypeVar("Num", float, np.ndarray)

# Each function tests ``type(x) is float`` first: the flight computer's path, at about half the
# cost of the isinstance tests that sort arrays from other numbers.
_ARRAY = np.ndarray


def is_array(x: object) -> bool:
    return isinstance(x, _ARRAY)


def sign(x: Num) -> Num:
    """sign(x) in {-1, 0, +1}; sign(0) = 0 as in the paper's laws."""
    if type(x) is not float and isinstance(x, _ARRAY):
        return np.sign(x)
    return float(x > 0) - float(x < 0)


def sqrt(x: Num) -> Num:
    if type(x) is float:
        return math.sqrt(x)
    return np.sqrt(x) if isinstance(x, _ARRAY) else math.sqrt(x)


def minimum(a: Num, b: Num) -> Num:
    """Elementwise min; NaN propagates, as numpy's does."""
    if not (type(a) is float and type(b) is float) and (isinstance(a, _ARRAY) or isinstance(b, _ARRAY)):
        return np.minimum(a, b)
    if a != a:
        return a
    return a if a <= b else b


def maximum(a: Num, b: Num) -> Num:
    """Elementwise max; NaN propagates, as numpy's does."""
    if not (type(a) is float and type(b) is float) and (isinstance(a, _ARRAY) or isinstance(b, _ARRAY)):
        return np.maximum(a, b)
    if a != a:
        return a
    return a if a >= b else b


def clip(x: Num, lo: float, hi: float) -> Num:
    """maximum(lo, minimum(x, hi)); on three floats spelled out inline (the same comparisons)."""
    if type(x) is float and type(lo) is float and type(hi) is float:
        m = x if x != x or x <= hi else hi
        return lo if lo != lo or lo >= m else m
    return maximum(lo, minimum(x, hi))


def where(cond, a: Num, b: Num) -> Num:
    if not (type(cond) is bool and type(a) is float and type(b) is float) and (
            isinstance(cond, _ARRAY) or isinstance(a, _ARRAY) or isinstance(b, _ARRAY)):
        return np.where(cond, a, b)
    return a if cond else b


def power(x: Num, y: float) -> Num:
    """x ** y through libm's pow on both paths (numpy's SIMD pow may round differently)."""
    if type(x) is not float and isinstance(x, _ARRAY):
        return np.fromiter((math.pow(v, y) for v in x.ravel()), float, x.size).reshape(x.shape)
    return math.pow(x, y)


def exp(x: Num) -> Num:
    if type(x) is not float and isinstance(x, _ARRAY):
        return np.fromiter((math.exp(v) for v in x.ravel()), float, x.size).reshape(x.shape)
    return math.exp(x)


def isfinite(x) -> bool | np.ndarray:
    if type(x) is float:
        return math.isfinite(x)
    return np.isfinite(x) if isinstance(x, _ARRAY) else math.isfinite(x)


def shaped_like(value: float, template: Num) -> Num:
    """``value`` broadcast to the shape of ``template`` (a float stays a float)."""
    if isinstance(template, _ARRAY):
        return np.full(template.shape, value, dtype=float)
    return float(value)
