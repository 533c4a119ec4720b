"""Correspondence search and rejection shared by every ICP variant."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import InputError
from icpslam.registration import compiled as nb
from icpslam.spatial import fastkd
from icpslam.spatial.fastkd import FastKDTree
from icpslam.spatial.kdtree import KDTree
from icpslam.spatial.normals import estimate_covariances

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass
class TargetModel:
    """The target cloud with what the methods need of it, each computed once and reused every iteration.

    ``compiled``: the numba kernels (``FastKDTree``, ``compiled.NearestCache``) on ``workers`` threads; otherwise
    the NumPy / SciPy reference (cKDTree queries on ``workers`` threads)."""

    points: FloatArray
    normal_neighbors: int = 10
    workers: int = 1
    compiled: bool = False
    tree: KDTree | FastKDTree = field(init=False)
    _nn: _NearestCache | None = field(default=None, init=False, repr=False)
    _nn_compiled: nb.NearestCache | None = field(default=None, init=False, repr=False)
    # normals_at's rows computed so far (a partial copy of ``normals``).
    _some_normals: FloatArray | None = field(default=None, init=False, repr=False)
    _known: NDArray[np.bool_] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.tree = FastKDTree(self.points, workers=self.workers) if self.compiled else KDTree(self.points)

    def query_nearest(self, queries: FloatArray, max_dist: float) -> tuple[FloatArray, IntArray]:
        """Exact nearest target point of each query row within ``max_dist`` (strictly closer), as
        ``tree.query(queries, k=1, distance_upper_bound=max_dist)`` returns it: (distances, indices, -1 = none).

        ICP queries the same rows again and again while they move less and less, so the answer of the last tree
        search of each row is kept with the distance to its second-nearest point: a row that moved by delta
        since then still has the same nearest point j if d_1 + delta < d_2 - delta (triangle inequality; a
        strict, tie-free test with a rounding margin), and only the other rows are searched again. The result
        does not depend on which source the rows come from, only on their coordinates.
        """
        Q = np.ascontiguousarray(queries, dtype=float)
        if isinstance(self.tree, FastKDTree):
            cc = self._nn_compiled
            fresh = cc is None or cc.anchor.shape != Q.shape or cc.max_dist != max_dist
            if cc is None or fresh:
                cc = self._nn_compiled = nb.NearestCache.empty(self.tree, Q, max_dist, _SEARCH_SLACK)
            return cc.query(self.tree, Q, fresh, self.workers)
        c = self._nn
        if c is None or c.anchor.shape != Q.shape or c.max_dist != max_dist:
            c = self._nn = _NearestCache.search(self, Q, max_dist)
            return c.answer(Q)
        return c.update(self, Q)

    def nearest_within(self, queries: FloatArray, distance: float) -> tuple[FloatArray, IntArray]:
        """The nearest target point of each query row strictly closer than ``distance``, as ``tree.query(queries,
        k=1, distance_upper_bound=distance)`` returns it (the same point and distance, bar ties between equidistant
        points). Rows of the same count as the last :meth:`query_nearest` (a registration's source at its answer,
        when a judge measures its fit) are answered from that cache where it holds their nearest point: within
        the cache's distance the nearest point is the nearest point at any larger bound. The other rows are searched."""
        Q = np.ascontiguousarray(queries, dtype=float)
        cc = self._nn_compiled
        if cc is None or cc.anchor.shape != Q.shape or not isinstance(self.tree, FastKDTree):
            d, i = self.tree.query(Q, k=1, distance_upper_bound=distance)
            return d, i
        d, i = cc.query(self.tree, Q, False, self.workers)
        if distance <= cc.max_dist:
            beyond = d >= distance
            d[beyond], i[beyond] = np.inf, -1
            return d, i
        miss = np.flatnonzero(i < 0)
        if miss.size:
            d[miss], i[miss] = self.tree.query(Q[miss], k=1, distance_upper_bound=distance)
        return d, i

    def compiled_nearest_cache(self, queries: FloatArray, max_dist: float) -> nb.NearestCache:
        """An empty compiled nearest cache for the rows ``queries`` (their first positions) within ``max_dist``,
        installed as this model's: a compiled loop fills it (its first search is fresh), and later
        :meth:`query_nearest` calls on the same rows and distance reuse its answers."""
        assert isinstance(self.tree, FastKDTree)
        cc = self._nn_compiled = nb.NearestCache.empty(self.tree, queries, max_dist, _SEARCH_SLACK)
        return cc

    def normal_store(self) -> tuple[NDArray[np.bool_], FloatArray] | None:
        """The compiled backend's lazily filled normals (flags of the rows computed, their normals), for compiled
        loops to fill as :meth:`normals_at` does; None when :meth:`normals_at` answers otherwise (the NumPy
        backend, or the full eigen-decomposition already computed) or before its first call."""
        if "eigen" in self.__dict__ or not isinstance(self.tree, FastKDTree):
            return None
        if self._known is None or self._some_normals is None:
            return None
        return self._known, self._some_normals

    def forget_queries(self) -> None:
        """Drop the nearest-neighbour answers of the last query rows (before the model serves another source)."""
        self._nn = None
        self._nn_compiled = None

    @property
    def dim(self) -> int:
        return int(self.points.shape[1])

    @cached_property
    def covariances(self) -> FloatArray:
        """Neighbourhood covariances (N, D, D) by PCA over ``normal_neighbors`` points."""
        tree = self.tree if isinstance(self.tree, KDTree) else None
        cov, _ = estimate_covariances(self.points, k=self.normal_neighbors, tree=tree, workers=self.workers)
        return cov

    @cached_property
    def forward_segments(self) -> tuple[FloatArray, FloatArray]:
        """For a 2D target whose rows are consecutive beams: the unit normal perp(s) / |s| (perp(x, y) = (-y, x))
        and the length |s| of each segment s = P[j + 1] - P[j], (N - 1, 2) and (N - 1,); zero-length segments
        get a zero normal."""
        seg = self.points[1:] - self.points[:-1]
        length = np.sqrt(seg[:, 0] * seg[:, 0] + seg[:, 1] * seg[:, 1])
        safe = np.where(length > 0, length, 1.0)
        normal = np.column_stack([-seg[:, 1], seg[:, 0]]) / safe[:, None]
        return normal, length

    @cached_property
    def eigen(self) -> tuple[FloatArray, FloatArray]:
        """numpy.linalg.eigh of the covariances (ascending eigenvalues, eigenvectors), shared by the normals and
        GICP's plane regularization."""
        evals, evecs = np.linalg.eigh(self.covariances)
        return evals, evecs

    @cached_property
    def normals(self) -> FloatArray:
        # The smallest-eigenvalue eigenvector, as normals_from_covariances returns it.
        if self.compiled:
            return self.normals_at(np.arange(self.points.shape[0]))
        return self.eigen[1][..., :, 0]

    def normals_at(self, idx: IntArray) -> FloatArray:
        """``normals[idx]``, computing only the rows asked for so far: ICP pairs a coarse source with a small part of
        a dense target, so most of its normals are never used. Each row is the same neighbourhood PCA and eigh as
        in ``normals`` (per point, independent of the batch), so the values are equal. Raises InputError, as
        ``normals`` does, when the target cannot have normals (even for an empty ``idx``)."""
        if "eigen" in self.__dict__:
            return self.normals[idx]
        if isinstance(self.tree, FastKDTree):
            return self._compiled_normals_at(self.tree, idx)
        if self._some_normals is None or self._known is None:
            estimate_covariances(self.points, k=self.normal_neighbors, tree=self.tree, rows=idx[:0])
            self._some_normals = np.zeros_like(self.points)
            self._known = np.zeros(self.points.shape[0], dtype=bool)
        new = idx[~self._known[idx]]
        if new.size:
            new = np.unique(new)
            cov, _ = estimate_covariances(
                self.points, k=self.normal_neighbors, tree=self.tree, workers=self.workers, rows=new
            )
            self._some_normals[new] = np.linalg.eigh(cov)[1][..., :, 0]
            self._known[new] = True
        return self._some_normals[idx]

    def _compiled_normals_at(self, tree: FastKDTree, idx: IntArray) -> FloatArray:
        n, D = self.points.shape
        if self._some_normals is None or self._known is None:
            # The checks of estimate_covariances (the reference), with the same neighbour count min(k, n).
            if n < D:
                raise InputError(f"normal estimation needs at least {D} points, got {n}")
            if min(self.normal_neighbors, n) < D:
                raise InputError(f"normal estimation needs k >= {D}, got {self.normal_neighbors}")
            self._some_normals = np.zeros_like(self.points)
            self._known = np.zeros(n, dtype=bool)
        return fastkd.normals_at(
            tree, idx, min(self.normal_neighbors, n), self._known, self._some_normals, self.workers
        )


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


# Rows are searched a little beyond the correspondence distance, so that a row with no target point in reach
# stays known as such while it moves by less than the slack.
_SEARCH_SLACK = 1.1


@dataclass
class _NearestCache:
    """Per query row, from its last tree search at ``anchor`` (within ``bound`` = slack * ``max_dist``): the nearest
    target point ``idx`` (-1: none within the bound) and ``lim2``, the square of how far (times two) the row may
    move with that answer still exact: for a hit, gap = d_2 - d_1 (d_2 = second-nearest distance, or the bound);
    for a miss, 2 (bound - max_dist). Negative when the row must be searched again."""

    points: FloatArray  # the target points (not a copy)
    max_dist: float
    anchor: FloatArray
    idx: IntArray
    safe: IntArray  # idx with misses replaced by 0, for gathering
    lim2: FloatArray
    margin: float

    @classmethod
    def search(cls, model: TargetModel, Q: FloatArray, max_dist: float) -> _NearestCache:
        # Far above the rounding error of the distances (~1e-16 * scale), far below any useful distance.
        scale = max(float(np.abs(model.points).max()), float(np.abs(Q).max()) if Q.size else 0.0, 1.0)
        n = Q.shape[0]
        c = cls(
            points=model.points,
            max_dist=max_dist,
            anchor=Q.copy(),
            idx=np.empty(n, dtype=np.intp),
            safe=np.empty(n, dtype=np.intp),
            lim2=np.empty(n),
            margin=1e-10 * scale,
        )
        c._search_rows(model, Q, np.arange(n))
        return c

    def _search_rows(self, model: TargetModel, Q: FloatArray, rows: IntArray) -> None:
        bound = self.max_dist * _SEARCH_SLACK
        d, i = model.tree.query(Q[rows], k=2, distance_upper_bound=bound, workers=model.workers)
        d, i = d.reshape(-1, 2), i.reshape(-1, 2)
        hit = i[:, 0] >= 0
        limit = np.where(hit, np.minimum(d[:, 1], bound) - d[:, 0], 2.0 * (bound - self.max_dist))
        limit -= 2.0 * self.margin
        self.anchor[rows] = Q[rows]
        self.idx[rows] = i[:, 0]
        self.safe[rows] = np.where(hit, i[:, 0], 0)
        self.lim2[rows] = np.where(limit > 0, limit * limit, -1.0)

    def update(self, model: TargetModel, Q: FloatArray) -> tuple[FloatArray, IntArray]:
        diff = Q - self.anchor
        # A row that moved by delta keeps its answer if 2 delta < limit (triangle inequality, strict: no ties).
        redo = np.flatnonzero(4.0 * np.einsum("ij,ij->i", diff, diff) >= self.lim2)
        if redo.size:
            self._search_rows(model, Q, redo)
        return self.answer(Q)

    def answer(self, Q: FloatArray) -> tuple[FloatArray, IntArray]:
        """Distances (inf = none) and indices (-1 = none) of the nearest point within ``max_dist`` of each row."""
        diff = Q - self.points[self.safe]
        # Squared distance summed coordinate by coordinate and compared with the squared bound, as the tree does.
        d2 = np.einsum("ij,ij->i", diff, diff)
        inside = (self.idx >= 0) & (d2 < self.max_dist * self.max_dist)
        return np.where(inside, np.sqrt(d2), np.inf), np.where(inside, self.idx, -1)


def nearest(model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
    """Closest target point of each transformed source point within ``max_dist``."""
    d, i = model.query_nearest(src_w, max_dist)
    if model.compiled:
        src, tgt, dist, q = nb.pairs_from_nearest(model.points, d, i)
        return Matches(src=src, tgt=tgt, dist=dist, q=q)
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
