"""Vectorized ray traversal on an integer cell lattice: every beam of a scan at once, no Python loop per cell.

For a beam from cell (x0, y0) to cell (x1, y1), with n = max(|x1 - x0|, |y1 - y0|), the cells are

    x_k = x0 + floor(k (x1 - x0) / n + 1/2),   y_k = y0 + floor(k (y1 - y0) / n + 1/2),   k = 0 .. n,

which is Bresenham's line (one cell per step along the major axis, 8-connected), computed in exact integer
arithmetic as ``(2 k dx + n) // (2 n)``. All beams are laid out in one flat array (``np.repeat`` of the per-beam
quantities, a running index k per beam), so the cost is a handful of array operations per scan whatever the
number of beams.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError

IntArray = NDArray[np.int64]


def bresenham_cells(
    x0: ArrayLike, y0: ArrayLike, x1: ArrayLike, y1: ArrayLike, include_end: ArrayLike = True
) -> tuple[IntArray, IntArray, IntArray]:
    """Cells of every beam from (x0, y0) to (x1, y1) (integer arrays, broadcast to (B,)).

    Returns (beam index, x, y) of the visited cells, beam by beam in order from the start cell. ``include_end``
    (bool or (B,) bools) says whether each beam's end cell is part of the output.
    """
    bx0, by0, bx1, by1, inc = np.broadcast_arrays(
        np.asarray(x0, dtype=np.int64),
        np.asarray(y0, dtype=np.int64),
        np.asarray(x1, dtype=np.int64),
        np.asarray(y1, dtype=np.int64),
        np.asarray(include_end, dtype=bool),
    )
    if bx0.ndim > 1:
        raise InputError("bresenham_cells takes scalars or 1-D arrays")
    bx0, by0, bx1, by1, inc = (np.atleast_1d(a).ravel() for a in (bx0, by0, bx1, by1, inc))
    dx = bx1 - bx0
    dy = by1 - by0
    n = np.maximum(np.abs(dx), np.abs(dy))
    m = n + inc.astype(np.int64)  # cells per beam: k = 0 .. m-1
    total = int(m.sum())
    beam = np.repeat(np.arange(m.shape[0], dtype=np.int64), m)
    start = np.cumsum(m) - m
    k = np.arange(total, dtype=np.int64) - np.repeat(start, m)
    nn = np.repeat(np.maximum(n, 1), m)
    two_n = 2 * nn
    x = np.repeat(bx0, m) + (2 * k * np.repeat(dx, m) + nn) // two_n
    y = np.repeat(by0, m) + (2 * k * np.repeat(dy, m) + nn) // two_n
    return beam, x, y


def ray_cells_from_origin(
    x0: int, y0: int, x1: ArrayLike, y1: ArrayLike, include_end: ArrayLike
) -> tuple[IntArray, IntArray]:
    """(x, y) of the cells of beams that all start in cell (x0, y0) (a scan), without the beam index.

    The same cells as :func:`bresenham_cells`, with fewer temporaries (the shared start needs no repeat).
    """
    ex = np.asarray(x1, dtype=np.int64).ravel()
    ey = np.asarray(y1, dtype=np.int64).ravel()
    inc = np.broadcast_to(np.asarray(include_end, dtype=bool), ex.shape)
    dx = ex - x0
    dy = ey - y0
    n = np.maximum(np.abs(dx), np.abs(dy))
    m = n + inc
    start = np.cumsum(m) - m
    k = np.arange(int(m.sum()), dtype=np.int64) - np.repeat(start, m)
    nn = np.repeat(np.maximum(n, 1), m)
    k2 = 2 * k
    x = x0 + (k2 * np.repeat(dx, m) + nn) // (2 * nn)
    y = y0 + (k2 * np.repeat(dy, m) + nn) // (2 * nn)
    return x, y
