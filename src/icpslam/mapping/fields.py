"""Fields that fall off with the distance to marked cells, up to a short radius: a compiled stamp.

A function f of the distance to the nearest marked cell, decreasing and zero beyond a radius R (a likelihood field
exp(-d^2 / 2 sigma^2) cut at 4 sigma; "within the margin of a wall"), equals at every cell the maximum over the
marked cells within R of f(distance to that cell). Stamping the kernel f(|(di, dj)| r) around each marked cell and
keeping the maximum therefore gives exactly what a Euclidean distance transform followed by f gives (the same
distances, sqrt(di^2 + dj^2) times the resolution), in time proportional to the marked cells times the kernel's
area instead of the whole grid: the submaps of loop closure mark a few thousand cells of grids ten times larger.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def offsets_distance(radius_cells: int, resolution: float) -> FloatArray:
    """(2R+1, 2R+1) distances sqrt(di^2 + dj^2) * resolution of the offsets of a kernel of radius R cells, computed
    as ``scipy.ndimage.distance_transform_edt`` does (the square root of the integer sum, then the scale)."""
    d = np.arange(-radius_cells, radius_cells + 1, dtype=np.float64)
    return np.sqrt(d[:, None] ** 2 + d[None, :] ** 2) * resolution


@njit(cache=True)
def stamp_max(marked: NDArray[np.bool_], kernel: NDArray[np.float32]) -> NDArray[np.float32]:
    """(ny, nx) float32: at every cell the maximum of ``kernel[R + di, R + dj]`` over the marked cells (i + di,
    j + dj) within the kernel's square ((2R+1, 2R+1), R its radius); 0 where none is."""
    ny, nx = marked.shape
    R = kernel.shape[0] // 2
    out = np.zeros((ny, nx), dtype=np.float32)
    for i in range(ny):
        for j in range(nx):
            if not marked[i, j]:
                continue
            for di in range(-R, R + 1):
                ii = i + di
                if ii < 0 or ii >= ny:
                    continue
                for dj in range(-R, R + 1):
                    jj = j + dj
                    if jj < 0 or jj >= nx:
                        continue
                    v = kernel[R + di, R + dj]
                    if v > out[ii, jj]:
                        out[ii, jj] = v
    return out
