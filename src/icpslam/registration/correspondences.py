"""Correspondence search and rejection shared by every ICP variant."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from icpslam.spatial.kdtree import KDTree
from icpslam.spatial.normals import estimate_covariances, normals_from_covariances

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass
class TargetModel:
    """The target cloud with what the methods need of it, each computed once and reused every iteration."""

    points: FloatArray
    normal_neighbors: int = 10
    workers: int = 1
    tree: KDTree = field(init=False)

    def __post_init__(self) -> None:
        self.tree = KDTree(self.points)

    @property
    def dim(self) -> int:
        return int(self.points.shape[1])

    @cached_property
    def covariances(self) -> FloatArray:
        """Neighbourhood covariances (N, D, D) by PCA over ``normal_neighbors`` points."""
        cov, _ = estimate_covariances(self.points, k=self.normal_neighbors, tree=self.tree, workers=self.workers)
        return cov

    @cached_property
    def normals(self) -> FloatArray:
        normals, _ = normals_from_covariances(self.covariances)
        return normals


@dataclass
class Matches:
    """Accepted pairs: source row ``src``, target row ``tgt``, their distance, and the target geometry used."""

    src: IntArray
    tgt: IntArray
    dist: FloatArray
    q: FloatArray  # (K, D) target point of the residual
    n: FloatArray | None = None  # (K, D) unit normal of the target line / plane
    tgt2: IntArray | None = None  # second target point (point_to_line segments)

    def __len__(self) -> int:
        return int(self.src.size)

    def subset(self, keep: NDArray[np.bool_] | IntArray) -> Matches:
        return replace(
            self,
            src=self.src[keep],
            tgt=self.tgt[keep],
            dist=self.dist[keep],
            q=self.q[keep],
            n=None if self.n is None else self.n[keep],
            tgt2=None if self.tgt2 is None else self.tgt2[keep],
        )

    def key(self) -> tuple[bytes, ...]:
        """A hashable identity of the correspondence set (to detect a repeated set)."""
        parts = [self.src.tobytes(), self.tgt.tobytes()]
        if self.tgt2 is not None:
            parts.append(self.tgt2.tobytes())
        return tuple(parts)


def nearest(model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
    """Closest target point of each transformed source point within ``max_dist``."""
    d, i = model.tree.query(src_w, k=1, distance_upper_bound=max_dist, workers=model.workers)
    ok = i >= 0
    src = np.flatnonzero(ok)
    tgt = i[ok]
    return Matches(src=src, tgt=tgt, dist=d[ok], q=model.points[tgt])


def reject_duplicates(m: Matches) -> Matches:
    """Keep, for each target point matched several times, only its closest source point."""
    if len(m) == 0:
        return m
    order = np.lexsort((m.dist, m.tgt))
    first = np.ones(order.size, dtype=bool)
    first[1:] = m.tgt[order][1:] != m.tgt[order][:-1]
    keep = np.sort(order[first])
    return m.subset(keep)


def trim(m: Matches, residuals: FloatArray, fraction: float) -> tuple[Matches, FloatArray]:
    """Trimmed ICP (Chetverikov et al. 2002): keep the ``fraction`` of pairs with the smallest |residual|."""
    if fraction >= 1.0 or len(m) == 0:
        return m, residuals
    n_keep = max(1, int(np.ceil(fraction * len(m))))
    keep = np.sort(np.argpartition(np.abs(residuals), n_keep - 1)[:n_keep])
    return m.subset(keep), residuals[keep]
