"""SE(2): planar rigid motions as 3x3 homogeneous matrices or (x, y, theta) vectors.

Convention: ``T_a_b`` maps points from frame b into frame a, ``p_a = T_a_b @ p_b``. The pose vector
(x, y, theta) is the pose of frame b in frame a. All functions accept a single item or a batch
(leading dimension N) where noted.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError

FloatArray = NDArray[np.float64]


def wrap_angle(theta: ArrayLike) -> FloatArray:
    """Wrap angles to [-pi, pi)."""
    a = np.asarray(theta, dtype=float)
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def rot2(theta: ArrayLike) -> FloatArray:
    """2x2 rotation matrix (or (N, 2, 2) batch) of angle theta (rad)."""
    t = np.asarray(theta, dtype=float)
    c, s = np.cos(t), np.sin(t)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def from_xytheta(pose: ArrayLike) -> FloatArray:
    """(x, y, theta) -> 3x3 matrix; (N, 3) -> (N, 3, 3)."""
    p = np.asarray(pose, dtype=float)
    if p.shape[-1] != 3:
        raise InputError(f"SE(2) pose must have 3 components (x, y, theta), got shape {p.shape}")
    if p.ndim == 1:  # one pose: the same values as the batch path below, without its temporaries
        c, s = np.cos(p[2]), np.sin(p[2])
        return np.array([[c, -s, p[0]], [s, c, p[1]], [0.0, 0.0, 1.0]])
    T = np.zeros((*p.shape[:-1], 3, 3))
    T[..., :2, :2] = rot2(p[..., 2])
    T[..., 0, 2] = p[..., 0]
    T[..., 1, 2] = p[..., 1]
    T[..., 2, 2] = 1.0
    return T


def to_se3(poses: ArrayLike) -> FloatArray:
    """(N, 3) planar poses (x, y, theta) -> (N, 4, 4) homogeneous transforms (z = 0, rotation about z)."""
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    T = np.tile(np.eye(4), (P.shape[0], 1, 1))
    c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = P[:, 0], P[:, 1]
    return T


def to_xytheta(T: ArrayLike) -> FloatArray:
    """3x3 matrix -> (x, y, theta); (N, 3, 3) -> (N, 3)."""
    M = np.asarray(T, dtype=float)
    if M.shape[-2:] != (3, 3):
        raise InputError(f"SE(2) matrix must be 3x3, got shape {M.shape}")
    theta = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return np.stack([M[..., 0, 2], M[..., 1, 2], theta], -1)


def inverse(T: ArrayLike) -> FloatArray:
    """Inverse of a 3x3 rigid transform (or batch), using R^T rather than a general inverse."""
    M = np.asarray(T, dtype=float)
    R = M[..., :2, :2]
    t = M[..., :2, 2]
    Rt = np.swapaxes(R, -1, -2)
    out = np.zeros_like(M)
    out[..., :2, :2] = Rt
    out[..., :2, 2] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 2, 2] = 1.0
    return out


def compose(*Ts: ArrayLike) -> FloatArray:
    """T1 @ T2 @ ... (matrices, broadcasting over batches)."""
    out = np.asarray(Ts[0], dtype=float)
    for T in Ts[1:]:
        out = out @ np.asarray(T, dtype=float)
    return out


def compose_poses(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Pose composition a (+) b on (x, y, theta) vectors."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    return np.stack([x, y, wrap_angle(pa[..., 2] + pb[..., 2])], -1)


def relative_pose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a^-1 (+) b: pose of b in the frame of a, on (x, y, theta) vectors."""
    return to_xytheta(inverse(from_xytheta(a)) @ from_xytheta(b))


def transform_points(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply a 3x3 transform to (N, 2) points."""
    M = np.asarray(T, dtype=float)
    P = np.asarray(points, dtype=float)
    return P @ M[:2, :2].T + M[:2, 2]


def _AB(w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """V = [[A, -B], [B, A]] of the SE(2) exponential: A = sin(w)/w, B = (1 - cos(w))/w.

    B is computed as 2 sin^2(w/2) / w: 1 - cos w cancels (it is exactly 0 in floating point at w = 1e-8).
    """
    zero = np.abs(w) < 1e-150
    ws = np.where(zero, 1.0, w)
    A = np.where(zero, 1.0, np.sin(ws) / ws)
    s = np.sin(ws / 2.0)
    B = np.where(zero, 0.0, 2.0 * s * s / ws)
    return A, B


def exp(xi: ArrayLike) -> FloatArray:
    """Exponential map se(2) -> SE(2); xi = (v_x, v_y, omega), batched over leading dims."""
    v = np.asarray(xi, dtype=float)
    w = v[..., 2]
    A, B = _AB(w)
    T = np.zeros((*v.shape[:-1], 3, 3))
    T[..., :2, :2] = rot2(w)
    T[..., 0, 2] = A * v[..., 0] - B * v[..., 1]
    T[..., 1, 2] = B * v[..., 0] + A * v[..., 1]
    T[..., 2, 2] = 1.0
    return T


def log(T: ArrayLike) -> FloatArray:
    """Logarithm SE(2) -> se(2) as (v_x, v_y, omega), omega in (-pi, pi]."""
    M = np.asarray(T, dtype=float)
    w = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    A, B = _AB(w)
    det = A**2 + B**2
    tx, ty = M[..., 0, 2], M[..., 1, 2]
    vx = (A * tx + B * ty) / det
    vy = (-B * tx + A * ty) / det
    return np.stack([vx, vy, w], -1)


def interpolate(a: ArrayLike, b: ArrayLike, alpha: float | ArrayLike) -> FloatArray:
    """Pose at fraction alpha between poses a and b (x, y, theta): linear in position, shortest arc in angle."""
    pa, pb = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    al = np.asarray(alpha, dtype=float)[..., None] if np.ndim(alpha) else float(alpha)  # type: ignore[arg-type]
    xy = pa[..., :2] + (pb[..., :2] - pa[..., :2]) * al
    dth = wrap_angle(pb[..., 2] - pa[..., 2])
    al_scalar = al[..., 0] if isinstance(al, np.ndarray) else al
    th = wrap_angle(pa[..., 2] + dth * al_scalar)
    return np.concatenate([xy, np.asarray(th)[..., None]], -1)


def adjoint(T: ArrayLike) -> FloatArray:
    """Adjoint of a 3x3 transform acting on twists (v_x, v_y, omega): Ad_T xi = log(T exp(xi) T^-1)."""
    M = np.asarray(T, dtype=float)
    Ad = np.zeros((3, 3))
    Ad[:2, :2] = M[:2, :2]
    Ad[0, 2] = M[1, 2]
    Ad[1, 2] = -M[0, 2]
    Ad[2, 2] = 1.0
    return Ad


# --- scalar helpers: one pose at a time, without 3x3 matrices (the 2D pipeline composes a handful of single
# poses per scan, where building matrices costs more than the arithmetic). Same results as compose_poses /
# relative_pose / wrap_angle to rounding.

_TWO_PI = 2.0 * math.pi


def wrap_float(theta: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (theta + math.pi) % _TWO_PI - math.pi


def relative_one(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a^-1 (+) b for two (x, y, theta) poses: the pose of b in the frame of a."""
    ax, ay, at = np.asarray(a, dtype=float).reshape(3).tolist()
    bx, by, bt = np.asarray(b, dtype=float).reshape(3).tolist()
    c, s = math.cos(at), math.sin(at)
    dx, dy = bx - ax, by - ay
    return np.array([c * dx + s * dy, -s * dx + c * dy, wrap_float(bt - at)])


def compose_one(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """a (+) b for two (x, y, theta) poses."""
    ax, ay, at = np.asarray(a, dtype=float).reshape(3).tolist()
    bx, by, bt = np.asarray(b, dtype=float).reshape(3).tolist()
    c, s = math.cos(at), math.sin(at)
    return np.array([ax + c * bx - s * by, ay + s * bx + c * by, wrap_float(at + bt)])
