"""Plain-float vector helpers for the vehicle's per-tick code.

The control cascade runs at 250-1000 Hz on 3- and 4-vectors. numpy costs about a
microsecond per call on arrays that small, more than the arithmetic itself, so the hot
path works on float tuples; public methods convert at their boundary (``as_floats``,
``vec3``, ``quat4``) and return arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Vec = NDArray[np.float64]
V3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

FLT_EPSILON = 1.1920929e-07  # float32 epsilon: PX4's thresholds are written with it


def as_floats(value: ArrayLike, size: int) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` floats (ValueError for another shape)."""
    out = np.asarray(value, dtype=float).reshape(size).tolist()
    return tuple(out)


def float_list(values: ArrayLike) -> list[float]:
    """``values`` flattened to a list of floats; a flat list or tuple (what the vehicle
    passes every tick) skips the numpy round trip."""
    if isinstance(values, list | tuple):
        try:
            return [float(v) for v in values]
        except TypeError:
            pass  # nested: numpy flattens it
    return np.asarray(values, dtype=float).reshape(-1).tolist()


def vec3(value: ArrayLike) -> V3:
    x, y, z = as_floats(value, 3)
    return x, y, z


def quat4(value: ArrayLike) -> Quat:
    w, x, y, z = as_floats(value, 4)
    return w, x, y, z


def clamp(value: float, lo: float, hi: float) -> float:
    """``np.clip`` of one float, ``lo <= hi`` (NaN passes through). Comparisons rather
    than ``min(max())``: the control loop clamps dozens of values per tick."""
    return lo if value < lo else hi if value > hi else value


def finite_or_zero(value: float) -> float:
    return value if math.isfinite(value) else 0.0


def div(a: float, b: float) -> float:
    """``a / b`` with numpy's semantics for ``b == 0`` (inf or NaN, no exception)."""
    if b != 0.0:
        return a / b
    with np.errstate(divide="ignore", invalid="ignore"):
        return float(np.float64(a) / b)


def norm3(v: V3) -> float:
    x, y, z = v
    return math.sqrt(x * x + y * y + z * z)


def cross(a: V3, b: V3) -> V3:
    ax, ay, az = a
    bx, by, bz = b
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def dot3(a: V3, b: V3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def dot(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    total = 0.0
    for x, y in zip(a, b, strict=True):
        total += x * y
    return total
