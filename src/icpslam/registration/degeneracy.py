"""Degeneracy: which motions the matched geometry does not constrain.

Whatever the method, the constraint a pair puts on the pose is best seen through the target's surface normal
(a point sliding along a wall does not change its point-to-plane residual). At the solution we build the
point-to-plane Hessian with PCA normals, rotations taken about the centroid of the pairs and scaled by the RMS
radius L so that all axes are in metres, and report each eigen-direction whose eigenvalue is below
``threshold`` times the largest (Zhang, Kaess & Singh, "On degeneracy of optimization-based state estimation
problems", ICRA 2016, use the same eigen-analysis).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.registration import compiled as nb
from icpslam.registration.linearize import normal_jacobians

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
AXIS_NAMES = {2: ("x", "y", "theta"), 3: ("x", "y", "z", "roll", "pitch", "yaw")}


@dataclass(frozen=True)
class Degeneracy:
    axes: tuple[str, ...]
    directions: FloatArray  # (n_degenerate, dof) unit eigenvectors in normalized (t, L * dtheta) coordinates
    eigenvalues: FloatArray  # all eigenvalues, ascending, divided by the largest

    @property
    def degenerate(self) -> bool:
        return len(self.axes) > 0


def analyse(
    points_w: FloatArray, normals: FloatArray, threshold: float, rows: IntArray | None = None, compiled: bool = False
) -> Degeneracy:
    """Eigen-analysis of the normalized point-to-plane Hessian of matched points ``points_w`` (target frame; with
    ``rows``: the points ``points_w[rows]``), one target normal per point. ``compiled``: the Hessian by
    :func:`compiled.degeneracy_hessian` in 3D (pair by pair: 1 ms less than NumPy's products on KITTI's 4,000
    pairs; equal to rounding)."""
    D = points_w.shape[1]
    dof = 3 if D == 2 else 6
    K = points_w.shape[0] if rows is None else rows.size
    if K == 0:
        return Degeneracy(AXIS_NAMES[D], np.eye(dof), np.zeros(dof))
    if compiled and D == 3:
        idx = np.arange(K) if rows is None else np.ascontiguousarray(rows, dtype=np.intp)
        H = nb.degeneracy_hessian(np.ascontiguousarray(points_w), idx, np.ascontiguousarray(normals))
    else:
        P = points_w if rows is None else points_w[rows]
        c = P.mean(0)
        rel = P - c
        L = max(float(np.sqrt((rel**2).sum(1).mean())), 1e-9)
        J = normal_jacobians(rel, normals)
        J[:, D:] /= L
        H = J.T @ J
    evals, evecs = np.linalg.eigh(H)
    top = max(float(evals[-1]), 1e-300)
    rel_evals = np.maximum(evals, 0.0) / top
    weak = np.flatnonzero(rel_evals < threshold)
    names = []
    for k in weak:
        v = evecs[:, k]
        names.append(AXIS_NAMES[D][int(np.argmax(np.abs(v)))])
    # Several weak directions may share a dominant axis: keep each name once, in axis order.
    uniq = tuple(n for n in AXIS_NAMES[D] if n in names)
    return Degeneracy(uniq, evecs[:, weak].T.copy(), rel_evals)
