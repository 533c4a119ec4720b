"""Linearization shared by the Gauss-Newton methods, the covariance and the degeneracy analysis.

Perturbation convention (the same for the update, the Hessian and the returned covariance):
t = t_hat + dt, R = Exp(dtheta) R_hat, so for a source point p the transformed point y = R p + t moves by
dy = dt + dtheta x (R p) in 3D and dy = dt + dtheta * perp(R p) in 2D, with perp(v) = (-v_y, v_x).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from icpslam.geometry import se3
from icpslam.geometry.se2 import rot2

FloatArray = NDArray[np.float64]


def point_jacobians(rotated: FloatArray) -> FloatArray:
    """d(R p + t)/d(dt, dtheta) for each rotated source point R p: (K, D, dof)."""
    K, D = rotated.shape
    if D == 2:
        J = np.zeros((K, 2, 3))
        J[:, 0, 0] = 1.0
        J[:, 1, 1] = 1.0
        J[:, 0, 2] = -rotated[:, 1]
        J[:, 1, 2] = rotated[:, 0]
        return J
    J = np.zeros((K, 3, 6))
    J[:, 0, 0] = J[:, 1, 1] = J[:, 2, 2] = 1.0
    J[:, :, 3:] = -se3.hat(rotated)
    return J


def normal_jacobians(rotated: FloatArray, normals: FloatArray) -> FloatArray:
    """d(n^T (R p + t))/d(dt, dtheta): (K, dof) rows [n, (R p) x n] (3D) or [n, perp(R p) . n] (2D)."""
    if rotated.shape[1] == 2:
        return np.column_stack([normals, rotated[:, 0] * normals[:, 1] - rotated[:, 1] * normals[:, 0]])
    return np.column_stack([normals, np.cross(rotated, normals)])


def apply_increment(T: FloatArray, delta: FloatArray) -> FloatArray:
    """T with t += dt and R = Exp(dtheta) R: the update matching the perturbation convention."""
    D = T.shape[0] - 1
    out = T.copy()
    if D == 2:
        Rd = rot2(delta[2])
        out[:2, :2] = Rd @ T[:2, :2]
        out[:2, 2] = T[:2, 2] + delta[:2]
    else:
        Rd = se3.so3_exp(delta[3:])
        out[:3, :3] = Rd @ T[:3, :3]
        out[:3, 3] = T[:3, 3] + delta[:3]
    return out


def solve_normal_equations(H: FloatArray, b: FloatArray, rcond: float = 1e-12) -> FloatArray:
    """Minimum-norm solution of H x = b for a symmetric PSD H: weak directions are left unchanged."""
    evals, evecs = np.linalg.eigh(H)
    cutoff = rcond * max(float(evals[-1]), 0.0)
    inv = np.where(evals > cutoff, 1.0 / np.where(evals > cutoff, evals, 1.0), 0.0)
    return np.asarray(evecs @ (inv * (evecs.T @ b)))


def pose_delta(T_new: FloatArray, T_old: FloatArray) -> tuple[float, float]:
    """Translation (m) and rotation (rad) change between two transforms."""
    D = T_new.shape[0] - 1
    if D == 2:
        # Scalar arithmetic: called every iteration, where NumPy's per-call cost would dominate a 2D match.
        (a00, a01, ax), (a10, a11, ay), _ = T_new.tolist()
        (b00, b01, bx), _, _ = T_old.tolist()
        # R_new R_old^T = Rot(dtheta): its first column (cos, sin) from the first row of R_old.
        return math.hypot(ax - bx, ay - T_old[1, 2]), abs(math.atan2(a10 * b00 + a11 * b01, a00 * b00 + a01 * b01))
    dt = float(np.linalg.norm(T_new[:D, D] - T_old[:D, D]))
    R = T_new[:D, :D] @ T_old[:D, :D].T
    if D == 2:
        dr = abs(float(np.arctan2(R[1, 0], R[0, 0])))
    else:
        dr = float(se3.rotation_angle(R))
    return dt, dr
