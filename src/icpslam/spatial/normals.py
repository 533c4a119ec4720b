"""Normal and covariance estimation by PCA over neighbourhoods, vectorized.

``estimate_covariances`` gives each point the sample covariance of its k nearest neighbours (or those within a
radius); the normal is the eigenvector of the smallest eigenvalue. For ordered 2D laser scans,
``scan_normals`` uses neighbouring beams instead of a tree search.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.spatial.kdtree import KDTree

FloatArray = NDArray[np.float64]


def estimate_covariances(
    points: ArrayLike,
    k: int = 10,
    radius: float | None = None,
    tree: KDTree | None = None,
    workers: int = 1,
    rows: ArrayLike | None = None,
) -> tuple[FloatArray, NDArray[np.intp]]:
    """Covariance (N, D, D) of each point's neighbourhood and the neighbour count used per point.

    With ``radius`` set, only the k nearest neighbours within that radius count (points with fewer than D
    neighbours get a zero-count row, whose covariance is zero). ``rows`` (indices into ``points``) limits the
    output to those points, (len(rows), D, D), each equal to its row of the full result (neighbours are still
    searched among all points).
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] not in (2, 3):
        raise InputError(f"normal estimation needs (N, 2) or (N, 3) points, got shape {P.shape}")
    n, D = P.shape
    if n < D:
        raise InputError(f"normal estimation needs at least {D} points, got {n}")
    kk = min(k, n)
    if kk < D:
        raise InputError(f"normal estimation needs k >= {D}, got {k}")
    Q = P
    if rows is not None:
        Q = P[np.asarray(rows, dtype=np.intp)]
        n = Q.shape[0]
        if n == 0:
            return np.zeros((0, D, D)), np.zeros(0, dtype=np.intp)
    tree = tree or KDTree(P)
    bound = np.inf if radius is None else radius
    _, idx = tree.query(Q, k=kk, distance_upper_bound=bound, workers=workers)
    idx = idx.reshape(n, kk)
    if radius is None:
        # k <= n neighbours always exist: no masking (what the general path below computes with all weights 1).
        nb = P[idx]
        mean = np.einsum("nkd->nd", nb) / kk
        diff = nb - mean[:, None, :]
        # diff^T diff per point as a stacked matmul: 3x faster than the einsum below, equal to rounding.
        return np.matmul(np.swapaxes(diff, 1, 2), diff) / kk, np.full(n, kk, dtype=np.intp)
    valid = idx >= 0
    counts = valid.sum(1)
    safe = np.where(valid, idx, 0)
    nb = P[safe]  # (n, k, D)
    w = valid.astype(float)
    cnt = np.maximum(counts, 1)[:, None]
    mean = np.einsum("nk,nkd->nd", w, nb) / cnt
    diff = (nb - mean[:, None, :]) * w[..., None]
    cov = np.einsum("nki,nkj->nij", diff, diff) / cnt[..., None]
    too_few = counts < D
    if np.any(too_few):
        cov[too_few] = 0.0
        counts = np.where(too_few, 0, counts)
    return cov, counts


def normals_from_covariances(cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit normals (smallest-eigenvalue eigenvectors) and eigenvalues (ascending) of (N, D, D) covariances."""
    evals, evecs = np.linalg.eigh(cov)
    return evecs[..., :, 0], evals


def estimate_normals(
    points: ArrayLike,
    k: int = 10,
    radius: float | None = None,
    tree: KDTree | None = None,
    workers: int = 1,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Unit normals (N, D) by PCA over k nearest neighbours, and a validity mask (enough neighbours)."""
    cov, counts = estimate_covariances(points, k=k, radius=radius, tree=tree, workers=workers)
    normals, _ = normals_from_covariances(cov)
    P = np.asarray(points, dtype=float)
    return normals, counts >= P.shape[1]


def scan_normals(points: ArrayLike, max_gap: float = 0.5, window: int = 1) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Normals of an ordered 2D scan from its neighbouring beams (i - window .. i + window).

    A neighbour farther than ``max_gap`` metres from point i is ignored (depth jumps). Points left with fewer than
    one neighbour are marked invalid.
    """
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2:
        raise InputError(f"scan_normals needs an ordered (N, 2) scan, got shape {P.shape}")
    n = P.shape[0]
    cov = np.zeros((n, 2, 2))
    sum_p = P.copy()
    cnt = np.ones(n)
    sum_pp = np.einsum("ni,nj->nij", P, P)
    for off in range(-window, window + 1):
        if off == 0:
            continue
        j = np.arange(n) + off
        ok = (j >= 0) & (j < n)
        jj = np.clip(j, 0, n - 1)
        ok &= np.linalg.norm(P[jj] - P, axis=1) <= max_gap
        Q = np.where(ok[:, None], P[jj], 0.0)
        sum_p += Q
        sum_pp += np.einsum("ni,nj->nij", Q, Q)
        cnt += ok
    mean = sum_p / cnt[:, None]
    cov = sum_pp / cnt[:, None, None] - np.einsum("ni,nj->nij", mean, mean)
    normals, _ = normals_from_covariances(cov)
    return normals, cnt >= 2
