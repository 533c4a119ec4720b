"""Generalized ICP, plane-to-plane (Segal, Haehnel & Thrun, RSS 2009).

Each point carries the covariance of its neighbourhood, regularized to a plane: eigenvalues replaced by
(epsilon, 1[, 1]) (Segal eq 2 / Sec. III-B). A pair's residual d = q - (R p + t) is weighted by
M = (C_q + R C_p R^T)^-1 (Segal eq 2), and one Gauss-Newton step solves (sum J^T M J) delta = sum J^T M d with
J = d(R p + t)/d(dt, dtheta).
"""

from __future__ import annotations

import numpy as np

from icpslam.registration.base import FloatArray, IcpMethod
from icpslam.registration.correspondences import Matches, TargetModel
from icpslam.registration.linearize import apply_increment, point_jacobians, solve_normal_equations
from icpslam.spatial.normals import estimate_covariances


def regularize_plane(cov: FloatArray, epsilon: float) -> FloatArray:
    """Replace each covariance's eigenvalues by (epsilon, 1, ..): a unit disc with thickness epsilon."""
    _, evecs = np.linalg.eigh(cov)
    D = cov.shape[-1]
    vals = np.ones(D)
    vals[0] = epsilon
    return np.einsum("nij,j,nkj->nik", evecs, vals, evecs)


class Gicp(IcpMethod):
    name = "gicp"

    def prepare(self, model: TargetModel, source: FloatArray) -> None:
        eps = self.config.gicp_epsilon
        self._C_tgt = regularize_plane(model.covariances, eps)
        cov_src, _ = estimate_covariances(source, k=self.config.normal_neighbors, workers=self.config.workers)
        self._C_src = regularize_plane(cov_src, eps)

    def _mahalanobis(self, m: Matches, T: FloatArray) -> FloatArray:
        D = T.shape[0] - 1
        R = T[:D, :D]
        C = self._C_tgt[m.tgt] + np.einsum("ij,kjl,ml->kim", R, self._C_src[m.src], R)
        return np.asarray(np.linalg.inv(C))

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        return m.dist

    def _linear(
        self, source: FloatArray, src_w: FloatArray, m: Matches, T: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        D = source.shape[1]
        rotated = source[m.src] @ T[:D, :D].T
        return point_jacobians(rotated), m.q - src_w[m.src], self._mahalanobis(m, T)

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        J, d, M = self._linear(source, src_w, m, T)
        MJ = np.einsum("kij,kjl->kil", M, J)
        H = np.einsum("k,kdi,kdj->ij", w, J, MJ)
        b = np.einsum("k,kdi,kd->i", w, MJ, d)
        return apply_increment(T, solve_normal_equations(H, b))

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        J, d, M = self._linear(source, src_w, m, T)
        MJ = np.einsum("kij,kjl->kil", M, J)
        H = np.einsum("k,kdi,kdj->ij", w, J, MJ)
        # Whitened residual norms sqrt(d^T M d), one per pair.
        r = np.sqrt(np.maximum(np.einsum("kd,kde,ke->k", d, M, d), 0.0))
        return H, r * np.sqrt(w)
