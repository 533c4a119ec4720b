"""Uncertainty of a registration.

* ``hessian_covariance``: sigma^2 H^-1, with H the Gauss-Newton Hessian of the method's cost at the solution and
  sigma^2 the residual variance (sum w r^2 / (m - dof)). Standard, cheap, but blind to the noise of the target.
* ``censi_covariance``: Censi's closed form (A. Censi, "An accurate closed-form estimate of ICP's covariance",
  ICRA 2007, eq 5): cov(x) = (d2J/dx2)^-1 (d2J/dz dx) cov(z) (d2J/dz dx)^T (d2J/dx2)^-1, where z are all the
  measurements (source points, and the two target points of each segment) and J the point-to-line cost. Target
  points shared by several pairs are accumulated once, as the formula requires.

Both are over (dt, dtheta) in the target frame (see :mod:`icpslam.registration.linearize`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpslam.registration.correspondences import Matches

FloatArray = NDArray[np.float64]
_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])


def _sym_inv(H: FloatArray) -> FloatArray:
    evals, evecs = np.linalg.eigh(H)
    if evals[0] <= 1e-14 * max(evals[-1], 1e-300):
        # Unobservable direction: report an (honestly) huge variance instead of a fake small one.
        evals = np.maximum(evals, 1e-14 * max(evals[-1], 1e-300))
    return np.asarray((evecs / evals) @ evecs.T)


def hessian_covariance(H: FloatArray, whitened_residuals: FloatArray, dof: int) -> FloatArray:
    m = whitened_residuals.size
    sigma2 = float(whitened_residuals @ whitened_residuals) / max(m - dof, 1)
    return sigma2 * _sym_inv(H)


def _p2l_gradient(t: FloatArray, c: float, s: float, p: FloatArray, q1: FloatArray, q2: FloatArray) -> FloatArray:
    """d/dx of e^2 for e = n^T (R p + t - q1), x = (t_x, t_y, theta): (K, 3)."""
    u = q2 - q1
    n = (u @ _PERP.T) / np.linalg.norm(u, axis=1)[:, None]
    Rp = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    e = np.einsum("kd,kd->k", n, Rp + t - q1)
    de = np.column_stack([n, n[:, 1] * Rp[:, 0] - n[:, 0] * Rp[:, 1]])
    return 2.0 * e[:, None] * de


def censi_covariance(
    T: FloatArray,
    source: FloatArray,
    target: FloatArray,
    m: Matches,
    noise_std: float | None,
    noise_model: str = "isotropic",
) -> FloatArray:
    """Censi's closed-form covariance of 2D point-to-line ICP at the solution ``T`` for the pairs ``m``."""
    assert m.tgt2 is not None
    t = T[:2, 2]
    theta = float(np.arctan2(T[1, 0], T[0, 0]))
    c, s = np.cos(theta), np.sin(theta)
    p, q1, q2 = source[m.src], target[m.tgt], target[m.tgt2]
    K = p.shape[0]
    # d2J/dx2 (analytic): 2 (de de^T + e d2e) with d2e/dtheta2 = -n . R p.
    u = q2 - q1
    n = (u @ _PERP.T) / np.linalg.norm(u, axis=1)[:, None]
    Rp = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]])
    e = np.einsum("kd,kd->k", n, Rp + t - q1)
    de = np.column_stack([n, n[:, 1] * Rp[:, 0] - n[:, 0] * Rp[:, 1]])
    H = 2.0 * de.T @ de
    H[2, 2] += 2.0 * float(e @ (-np.einsum("kd,kd->k", n, Rp)))
    # d2J/dx dz per pair, by central differences of the analytic gradient over the 6 measurement coordinates.
    scale = max(float(np.abs(np.concatenate([p, q1, q2])).max()), 1.0)
    h = 1e-6 * scale
    B = np.empty((K, 3, 6))
    for j in range(6):
        dz = np.zeros((K, 2))
        dz[:, j % 2] = h
        args_p = [p, q1, q2]
        args_m = [p, q1, q2]
        args_p[j // 2] = args_p[j // 2] + dz
        args_m[j // 2] = args_m[j // 2] - dz
        B[:, :, j] = (_p2l_gradient(t, c, s, *args_p) - _p2l_gradient(t, c, s, *args_m)) / (2 * h)
    if noise_model == "range":
        # Each point moves along its own beam: p = rho * dir, so dz = dir * d rho.
        def _dirs(P: FloatArray) -> FloatArray:
            return P / np.maximum(np.linalg.norm(P, axis=1), 1e-12)[:, None]

        Bp = np.einsum("kij,kj->ki", B[:, :, 0:2], _dirs(p))[:, :, None]
        Bq1 = np.einsum("kij,kj->ki", B[:, :, 2:4], _dirs(q1))[:, :, None]
        Bq2 = np.einsum("kij,kj->ki", B[:, :, 4:6], _dirs(q2))[:, :, None]
        dim_z = 1
    else:
        Bp, Bq1, Bq2 = B[:, :, 0:2], B[:, :, 2:4], B[:, :, 4:6]
        dim_z = 2
    # Target points shared by several pairs: sum their columns before squaring.
    Bt = np.zeros((target.shape[0], 3, dim_z))
    np.add.at(Bt, m.tgt, Bq1)
    np.add.at(Bt, m.tgt2, Bq2)
    BBt = np.einsum("kiz,kjz->ij", Bp, Bp) + np.einsum("kiz,kjz->ij", Bt, Bt)
    if noise_std is None:
        # Estimate sigma^2 from the residuals: E[e_i^2] = sigma^2 * |de_i/dz|^2 under the noise model.
        de_dz = _residual_sensitivity(T, p, q1, q2, n, noise_model)
        sigma2 = float(e @ e) / max(float(de_dz.sum()) * (K - 3) / K, 1e-300)
    else:
        sigma2 = noise_std**2
    Hinv = _sym_inv(H)
    return np.asarray(sigma2 * Hinv @ BBt @ Hinv)


def _residual_sensitivity(
    T: FloatArray, p: FloatArray, q1: FloatArray, q2: FloatArray, n: FloatArray, noise_model: str
) -> FloatArray:
    """|de/dz|^2 per pair (sum over the measurement coordinates under the noise model)."""
    R = T[:2, :2]
    y = p @ R.T + T[:2, 2]
    u = q2 - q1
    L = np.linalg.norm(u, axis=1)
    uh = u / L[:, None]
    d = y - q1
    # dn/du = (PERP - n uh^T) / L, so de/du = d^T dn/du.
    de_du = (d @ _PERP - np.einsum("kd,kd->k", d, n)[:, None] * uh) / L[:, None]
    de_dp = n @ R
    de_dq1 = -n - de_du
    de_dq2 = de_du
    if noise_model == "range":

        def _proj(g: FloatArray, P: FloatArray) -> FloatArray:
            return np.einsum("kd,kd->k", g, P / np.linalg.norm(P, axis=1)[:, None]) ** 2

        return _proj(de_dp, p) + _proj(de_dq1, q1) + _proj(de_dq2, q2)
    return np.asarray((de_dp**2).sum(1) + (de_dq1**2).sum(1) + (de_dq2**2).sum(1))
