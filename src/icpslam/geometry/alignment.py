"""Closed-form least-squares rigid alignment of corresponding points (2D or 3D).

Minimises sum_i w_i ||x_i - (R p_i + t)||^2 (lab-robot paper eq 2): centroids (eq 3), centred sets (eq 4),
SVD of the cross-covariance W = sum x'_i p'_i^T = U S V^T (eq 5) and R, t from it (eq 6). Written with W as
defined here (target times source transpose) the optimal rotation is R = U diag(1, .., det(U V^T)) V^T; the
paper's "R = V U^T" is the same result for the transposed matrix W^T. The determinant factor forbids reflections
(Umeyama 1991), which matters for nearly collinear or planar sets.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DegenerateGeometryError, InputError

FloatArray = NDArray[np.float64]


def rigid_align(
    source: ArrayLike,
    target: ArrayLike,
    weights: ArrayLike | None = None,
) -> FloatArray:
    """Rigid transform T_target_source minimising the weighted squared distances of corresponding points.

    ``source`` and ``target`` are (N, D) with D = 2 or 3, row i of one corresponding to row i of the other.
    Returns a (D+1, D+1) homogeneous matrix. Raises :class:`InputError` on bad shapes or non-finite values and
    :class:`DegenerateGeometryError` when the points do not fix a rotation (fewer than 2 distinct points in 2D,
    collinear points in 3D).
    """
    P = np.asarray(source, dtype=float)
    X = np.asarray(target, dtype=float)
    if P.ndim != 2 or P.shape != X.shape or P.shape[1] not in (2, 3):
        raise InputError(f"rigid_align needs two (N, 2) or (N, 3) arrays of equal shape, got {P.shape} and {X.shape}")
    D = P.shape[1]
    if P.shape[0] < D:
        raise DegenerateGeometryError(f"rigid_align needs at least {D} point pairs in {D}D, got {P.shape[0]}")
    if weights is None:
        w = np.full(P.shape[0], 1.0 / P.shape[0])
    else:
        w = np.asarray(weights, dtype=float)
        if w.shape != (P.shape[0],) or np.any(w < 0) or not np.all(np.isfinite(w)):
            raise InputError("weights must be a finite non-negative vector, one per point pair")
        total = w.sum()
        if total <= 0:
            raise DegenerateGeometryError("all weights are zero")
        w = w / total
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(X))):
        raise InputError("rigid_align: points contain NaN or inf")
    mu_p = w @ P  # eq 3
    mu_x = w @ X
    Pc = P - mu_p  # eq 4
    Xc = X - mu_x
    W = (Xc * w[:, None]).T @ Pc  # eq 5 (weighted): sum w_i x'_i p'_i^T
    return rigid_from_moments(mu_p, mu_x, W)


def rigid_from_moments(mu_p: FloatArray, mu_x: FloatArray, W: FloatArray) -> FloatArray:
    """Eq 6: T_target_source from the weighted centroids ``mu_p`` (source), ``mu_x`` (target) and the cross-covariance
    W = sum w_i x'_i p'_i^T of the centred pairs (weights summing to 1), as :func:`rigid_align` computes them.
    Raises :class:`DegenerateGeometryError` when W does not fix a rotation."""
    D = mu_p.shape[0]
    U, S, Vt = np.linalg.svd(W)
    scale = max(float(S[0]), np.finfo(float).tiny)
    # Rank test: in 2D one non-zero singular value suffices; in 3D two are needed (collinear sets spin freely).
    needed = D - 1
    if float(S[needed - 1]) <= 1e-12 * scale or float(S[0]) <= 1e-300:
        raise DegenerateGeometryError(
            f"points are degenerate for rigid alignment in {D}D (singular values {S.tolist()})"
        )
    d = np.ones(D)
    d[-1] = np.sign(np.linalg.det(U @ Vt)) or 1.0
    R = (U * d) @ Vt  # eq 6 with the reflection guard
    t = mu_x - R @ mu_p
    T = np.eye(D + 1)
    T[:D, :D] = R
    T[:D, D] = t
    return T
