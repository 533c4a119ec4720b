"""SO(3) / SE(3): rotations and rigid motions as 3x3 / 4x4 matrices, batched over leading dimensions.

Convention: ``T_a_b`` maps points from frame b into frame a. Twists are ordered (v, omega): translation first,
rotation second (the same order as the 6x6 covariances icpslam returns). Quaternions are (w, x, y, z) unless a
function says otherwise.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.geometry.se2 import compose as compose  # a product of matrices: the same in any dimension

FloatArray = NDArray[np.float64]
# Below this angle (rad) the terms with a true cancellation, (t - sin t) / t^3 and the inverse Jacobian's
# 1/t^2 - (1 + cos t) / (2 t sin t), switch to their Taylor series (truncation < 1e-21 there).
_SERIES = 0.02


def _sinc_terms(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """A = sin(t) / t and B = (1 - cos t) / t^2, the latter as 2 sin^2(t/2) / t^2: no cancellation at any t
    (1 - cos t is exactly 0 in floating point at t = 1e-8)."""
    zero = theta < 1e-150
    ts = np.where(zero, 1.0, theta)
    A = np.where(zero, 1.0, np.sin(ts) / ts)
    h = np.sin(ts / 2.0) / ts
    B = np.where(zero, 0.5, 2.0 * h * h)
    return A, B


def hat(w: ArrayLike) -> FloatArray:
    """Skew-symmetric matrix [w]_x of a 3-vector (or (N, 3) batch)."""
    v = np.asarray(w, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def so3_exp(w: ArrayLike) -> FloatArray:
    """Rodrigues' formula: rotation vector (rad) -> rotation matrix."""
    v = np.asarray(w, dtype=float)
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    K = hat(v)
    A, B = _sinc_terms(theta)
    return np.eye(3) + A * K + B * (K @ K)


def so3_log(R: ArrayLike) -> FloatArray:
    """Rotation matrix -> rotation vector (rad), robust near 0 and near pi (via the quaternion)."""
    q = matrix_to_quat(R)
    w = q[..., 0]
    xyz = q[..., 1:]
    # Keep w >= 0 so the angle is in [0, pi].
    sign = np.where(w < 0, -1.0, 1.0)[..., None]
    w = np.abs(w)
    xyz = xyz * sign
    n = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    small = n < 1e-12
    ns = np.where(small, 1.0, n)
    # Near 0: angle/n -> 2/w (first-order series of 2*atan(n/w)/n).
    scale = np.where(small, 2.0 / np.where(w == 0, 1.0, w), angle / ns)
    return xyz * scale[..., None]


def _left_jacobian(w: FloatArray) -> FloatArray:
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    _, B = _sinc_terms(theta)
    small = theta < _SERIES
    ts = np.where(small, 1.0, theta)
    t2 = theta**2
    C = np.where(small, 1.0 / 6.0 - t2 / 120.0 + t2**2 / 5040.0 - t2**3 / 362880.0, (ts - np.sin(ts)) / ts**3)
    return np.eye(3) + B * K + C * (K @ K)


def _left_jacobian_inv(w: FloatArray) -> FloatArray:
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    K = hat(w)
    small = theta < _SERIES  # the closed form subtracts two ~1/t^2 terms
    ts = np.where(small, 1.0, theta)
    D = np.where(
        small,
        1.0 / 12.0 + theta**2 / 720.0 + theta**4 / 30240.0 + theta**6 / 1209600.0,
        (1.0 / ts**2) - (1.0 + np.cos(ts)) / (2.0 * ts * np.sin(np.where(small, 1.0, ts))),
    )
    return np.eye(3) - 0.5 * K + D * (K @ K)


def exp(xi: ArrayLike) -> FloatArray:
    """se(3) -> SE(3); xi = (v, omega)."""
    v = np.asarray(xi, dtype=float)
    if v.shape[-1] != 6:
        raise InputError(f"se(3) twist must have 6 components (v, omega), got shape {v.shape}")
    w = v[..., 3:]
    T = np.zeros((*v.shape[:-1], 4, 4))
    T[..., :3, :3] = so3_exp(w)
    T[..., :3, 3] = np.einsum("...ij,...j->...i", _left_jacobian(w), v[..., :3])
    T[..., 3, 3] = 1.0
    return T


def log(T: ArrayLike) -> FloatArray:
    """SE(3) -> se(3) as (v, omega)."""
    M = np.asarray(T, dtype=float)
    w = so3_log(M[..., :3, :3])
    v = np.einsum("...ij,...j->...i", _left_jacobian_inv(w), M[..., :3, 3])
    return np.concatenate([v, w], -1)


def from_rt(R: ArrayLike, t: ArrayLike) -> FloatArray:
    """(R, t) -> 4x4 (batched)."""
    Rm = np.asarray(R, dtype=float)
    tv = np.asarray(t, dtype=float)
    T = np.zeros((*Rm.shape[:-2], 4, 4))
    T[..., :3, :3] = Rm
    T[..., :3, 3] = tv
    T[..., 3, 3] = 1.0
    return T


def to_rt(T: ArrayLike) -> tuple[FloatArray, FloatArray]:
    M = np.asarray(T, dtype=float)
    return M[..., :3, :3].copy(), M[..., :3, 3].copy()


def inverse(T: ArrayLike) -> FloatArray:
    """Inverse of a rigid 4x4 transform (or batch) using R^T."""
    M = np.asarray(T, dtype=float)
    Rt = np.swapaxes(M[..., :3, :3], -1, -2)
    out = np.zeros_like(M)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, M[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T: ArrayLike, points: ArrayLike) -> FloatArray:
    """Apply a 4x4 transform to (N, 3) points."""
    M = np.asarray(T, dtype=float)
    P = np.asarray(points, dtype=float)
    return P @ M[:3, :3].T + M[:3, 3]


def adjoint(T: ArrayLike) -> FloatArray:
    """6x6 adjoint for twists ordered (v, omega): Ad = [[R, [t]_x R], [0, R]]."""
    M = np.asarray(T, dtype=float)
    R, t = M[:3, :3], M[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[:3, 3:] = hat(t) @ R
    Ad[3:, 3:] = R
    return Ad


def quat_to_matrix(q: ArrayLike) -> FloatArray:
    """Unit quaternion (w, x, y, z) -> rotation matrix; the quaternion is normalized first."""
    qa = np.asarray(q, dtype=float)
    n = np.linalg.norm(qa, axis=-1, keepdims=True)
    if np.any(n < 1e-12) or not np.all(np.isfinite(qa)):
        raise InputError("quaternion must be finite and non-zero")
    w, x, y, z = np.moveaxis(qa / n, -1, 0)
    R = np.empty((*qa.shape[:-1], 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def matrix_to_quat(R: ArrayLike) -> FloatArray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method, batched)."""
    M = np.asarray(R, dtype=float)
    batch = M.shape[:-2]
    M = M.reshape(-1, 3, 3)
    tr = np.trace(M, axis1=1, axis2=2)
    diag = np.stack([M[:, 0, 0], M[:, 1, 1], M[:, 2, 2]], -1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], -1), -1)
    q = np.empty((M.shape[0], 4))
    for k in range(4):
        idx = choice == k
        if not np.any(idx):
            continue
        m = M[idx]
        if k == 0:
            s = np.sqrt(1.0 + tr[idx]) * 2
            q[idx] = np.stack(
                [
                    0.25 * s,
                    (m[:, 2, 1] - m[:, 1, 2]) / s,
                    (m[:, 0, 2] - m[:, 2, 0]) / s,
                    (m[:, 1, 0] - m[:, 0, 1]) / s,
                ],
                -1,
            )
        else:
            i = k - 1
            j, l = (i + 1) % 3, (i + 2) % 3
            s = np.sqrt(1.0 + m[:, i, i] - m[:, j, j] - m[:, l, l]) * 2
            qi = np.empty((m.shape[0], 4))
            qi[:, 0] = (m[:, l, j] - m[:, j, l]) / s
            qi[:, 1 + i] = 0.25 * s
            qi[:, 1 + j] = (m[:, j, i] + m[:, i, j]) / s
            qi[:, 1 + l] = (m[:, l, i] + m[:, i, l]) / s
            q[idx] = qi
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return q.reshape(*batch, 4)


def rpy_to_matrix(roll: ArrayLike, pitch: ArrayLike, yaw: ArrayLike) -> FloatArray:
    """R = Rz(yaw) Ry(pitch) Rx(roll) (the ROS / relations-file convention)."""
    r, p, y = (np.asarray(a, dtype=float) for a in (roll, pitch, yaw))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((*np.broadcast(r, p, y).shape, 3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def matrix_to_rpy(R: ArrayLike) -> FloatArray:
    """Inverse of :func:`rpy_to_matrix`: (roll, pitch, yaw)."""
    M = np.asarray(R, dtype=float)
    roll = np.arctan2(M[..., 2, 1], M[..., 2, 2])
    pitch = np.arcsin(np.clip(-M[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(M[..., 1, 0], M[..., 0, 0])
    return np.stack([roll, pitch, yaw], -1)


def rotation_angle(R: ArrayLike) -> FloatArray:
    """Angle (rad) of a rotation matrix, in [0, pi]."""
    M = np.asarray(R, dtype=float)
    # atan2(sin, cos) rather than arccos(cos): arccos cannot resolve angles below ~1e-8 rad.
    c = (np.trace(M, axis1=-2, axis2=-1) - 1.0) / 2.0
    skew = np.stack([M[..., 2, 1] - M[..., 1, 2], M[..., 0, 2] - M[..., 2, 0], M[..., 1, 0] - M[..., 0, 1]], -1)
    s = np.linalg.norm(skew, axis=-1) / 2.0
    return np.arctan2(s, c)


def slerp(q0: ArrayLike, q1: ArrayLike, alpha: float) -> FloatArray:
    """Spherical linear interpolation between unit quaternions (w, x, y, z)."""
    a = np.asarray(q0, dtype=float) / np.linalg.norm(q0)
    b = np.asarray(q1, dtype=float) / np.linalg.norm(q1)
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        out = a + alpha * (b - a)
        return out / np.linalg.norm(out)
    th = np.arccos(d)
    return (np.sin((1 - alpha) * th) * a + np.sin(alpha * th) * b) / np.sin(th)


def interpolate(T0: ArrayLike, T1: ArrayLike, alpha: float) -> FloatArray:
    """Pose at fraction alpha from T0 to T1, on the geodesic T0 exp(alpha log(T0^-1 T1))."""
    A = np.asarray(T0, dtype=float)
    return A @ exp(alpha * log(inverse(A) @ np.asarray(T1, dtype=float)))


RIGID_TOLERANCE = 1e-3
"""Largest |R^T R - I| of a rotation block still taken as a rotation: the rounding of a file written with four
decimals or more stays far below it; a scaled, sheared, all-zero or garbled matrix does not."""


def rigidity_defects(T: ArrayLike, tol: float = RIGID_TOLERANCE) -> tuple[FloatArray, FloatArray, NDArray[np.bool_]]:
    """(|R^T R - I| max, det R, not rigid) of every homogeneous transform in ``T`` (..., d+1, d+1), d = 2 or 3.

    A transform is rigid when it is finite, its rotation block is orthonormal within ``tol`` with det +1 and its
    last row is (0, .., 0, 1)."""
    M = np.asarray(T, dtype=float)
    d = M.shape[-1] - 1
    finite = np.isfinite(M).all(axis=(-2, -1))
    M = np.where(np.isfinite(M), M, 0.0)  # the non-finite ones are flagged by `finite`; keep the algebra quiet
    R = M[..., :d, :d]
    ortho = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(d)).max(axis=(-2, -1))
    det = np.linalg.det(R)
    bottom = np.abs(M[..., d, :] - np.eye(d + 1)[d]).max(axis=-1)
    bad = ~finite | (ortho > tol) | (det <= 0) | (bottom > tol)
    return ortho, det, bad


def rigidity_problem(T: ArrayLike, tol: float = RIGID_TOLERANCE) -> str | None:
    """Why the transform ``T`` is not rigid (a phrase for an error message), or None when it is."""
    ortho, det, bad = rigidity_defects(T, tol)
    if not bool(bad):
        return None
    M = np.asarray(T, dtype=float)
    if not np.all(np.isfinite(M)):
        return "it holds NaN or inf"
    d = M.shape[-1] - 1
    if float(np.abs(M[d, :] - np.eye(d + 1)[d]).max()) > tol:
        return f"its last row is {M[d].tolist()}, not (0, .., 0, 1)"
    return f"its rotation block is not a rotation (|R^T R - I| = {float(ortho):.3g}, det R = {float(det):.3g})"
