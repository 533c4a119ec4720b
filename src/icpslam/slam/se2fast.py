"""Scalar SE(2) helpers for the 2D pipeline's per-scan bookkeeping.

:mod:`icpslam.geometry.se2` is vectorized (it builds 3x3 matrices even for one pose); the pipeline composes a
handful of single poses per scan, where that costs more than the arithmetic. These give the same results
(``relative(a, b) == se2.relative_pose(a, b)``, ``compose(a, b) == se2.compose_poses(a, b)`` to rounding).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_TWO_PI = 2.0 * math.pi


def wrap(theta: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (theta + math.pi) % _TWO_PI - math.pi


def relative(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a^-1 (+) b for two (x, y, theta) poses: the pose of b in the frame of a."""
    ax, ay, at = (float(v) for v in np.asarray(a, dtype=float).reshape(3))
    bx, by, bt = (float(v) for v in np.asarray(b, dtype=float).reshape(3))
    c, s = math.cos(at), math.sin(at)
    dx, dy = bx - ax, by - ay
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap(bt - at)])


def compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a (+) b for two (x, y, theta) poses."""
    ax, ay, at = (float(v) for v in np.asarray(a, dtype=float).reshape(3))
    bx, by, bt = (float(v) for v in np.asarray(b, dtype=float).reshape(3))
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap(at + bt)])
