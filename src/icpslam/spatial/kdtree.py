"""A thin K-D tree over ``scipy.spatial.cKDTree``: built once, queried every ICP iteration.

Misses (no neighbour within ``distance_upper_bound``) come back as index -1 and distance inf, rather than
cKDTree's index n, so callers can mask them with ``idx >= 0``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from icpslam.errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


def scipy_workers(workers: int) -> int:
    """SciPy's thread count for ``workers`` as the configs take it: 0 and -1 both mean all cores (as the compiled
    kernels' ``resolve_threads``), where SciPy accepts only -1."""
    return -1 if workers <= 0 else workers


class KDTree:
    """K-D tree on an (N, D) point set."""

    def __init__(self, points: ArrayLike, leafsize: int = 16) -> None:
        P = np.ascontiguousarray(points, dtype=float)
        if P.ndim != 2 or P.shape[0] == 0:
            raise InputError(f"KDTree needs a non-empty (N, D) array, got shape {P.shape}")
        if not np.all(np.isfinite(P)):
            raise InputError("KDTree: points contain NaN or inf")
        self.points = P
        # A median-split, shrunk-box tree costs twice the (sub-millisecond) build but answered ICP's repeated
        # queries 5-12 % faster on laserazos scans and 1 m / 0.5 m voxelized KITTI clouds (one k=10 and four k=2
        # query sets per build). Exact either way; only ties between equidistant points may break differently.
        self._tree = cKDTree(P, leafsize=leafsize, balanced_tree=True, compact_nodes=True)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def dim(self) -> int:
        return int(self.points.shape[1])

    def query(
        self,
        queries: ArrayLike,
        k: int = 1,
        distance_upper_bound: float = np.inf,
        workers: int = 1,
    ) -> tuple[FloatArray, IntArray]:
        """Nearest ``k`` neighbours of each query: (distances, indices), shapes (M,) for k=1 else (M, k)."""
        Q = np.asarray(queries, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.dim:
            raise InputError(f"query points must be (M, {self.dim}), got shape {Q.shape}")
        d, i = self._tree.query(Q, k=k, distance_upper_bound=distance_upper_bound, workers=scipy_workers(workers))
        i = np.asarray(i, dtype=np.intp)
        miss = i >= len(self)
        if np.any(miss):
            i = np.where(miss, -1, i)
        return np.asarray(d, dtype=float), i

    def query_radius(self, queries: ArrayLike, radius: float, workers: int = 1) -> list[list[int]]:
        """Indices of all points within ``radius`` of each query."""
        Q = np.asarray(queries, dtype=float)
        out = self._tree.query_ball_point(Q, r=radius, workers=scipy_workers(workers))
        return [list(x) for x in out]
