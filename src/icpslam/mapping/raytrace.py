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
from numba import njit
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


@njit(cache=True)
def count_passes(c0: IntArray, c1: IntArray, nx: int, ny: int) -> IntArray:
    """(ny * nx,) how many of the beams from cells ``c0`` (B, 2) (x, y) to cells ``c1`` (B, 2) cross each cell of an
    nx by ny lattice before their end cell: :func:`bresenham_cells` with ``include_end=False``, counted per cell
    (compiled: no per-cell arrays). Cells off the lattice are not counted."""
    out = np.zeros(ny * nx, dtype=np.int64)
    for b in range(c0.shape[0]):
        x0, y0 = c0[b, 0], c0[b, 1]
        dx, dy = c1[b, 0] - x0, c1[b, 1] - y0
        n = max(abs(dx), abs(dy))
        nn = max(n, 1)
        for k in range(n):
            x = x0 + (2 * k * dx + nn) // (2 * nn)
            y = y0 + (2 * k * dy + nn) // (2 * nn)
            if 0 <= x < nx and 0 <= y < ny:
                out[y * nx + x] += 1
    return out


@njit(cache=True)
def first_marked(c0: IntArray, c1: IntArray, a: NDArray[np.bool_], b: NDArray[np.bool_]) -> tuple[
    NDArray[np.bool_], NDArray[np.bool_]
]:  # fmt: skip
    """Per beam from cell ``c0`` to cell ``c1`` (both included, :func:`bresenham_cells`): does it cross a cell marked
    in mask ``a`` (rows = y), and does it cross a cell marked in ``a`` or ``b``. Cells off the masks count as
    unmarked."""
    ny, nx = a.shape
    B = c0.shape[0]
    hit_a = np.zeros(B, dtype=np.bool_)
    hit_ab = np.zeros(B, dtype=np.bool_)
    for i in range(B):
        x0, y0 = c0[i, 0], c0[i, 1]
        dx, dy = c1[i, 0] - x0, c1[i, 1] - y0
        n = max(abs(dx), abs(dy))
        nn = max(n, 1)
        for k in range(n + 1):
            x = x0 + (2 * k * dx + nn) // (2 * nn)
            y = y0 + (2 * k * dy + nn) // (2 * nn)
            if 0 <= x < nx and 0 <= y < ny:
                if a[y, x]:
                    hit_a[i] = True
                    hit_ab[i] = True
                    break
                if b[y, x]:
                    hit_ab[i] = True
    return hit_a, hit_ab
