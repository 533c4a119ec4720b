"""Generalized ICP, plane-to-plane (Segal, Haehnel & Thrun, RSS 2009).

Each point carries the covariance of its neighbourhood, regularized to a plane: eigenvalues replaced by
(epsilon, 1[, 1]) (Segal eq 2 / Sec. III-B). A pair's residual d = q - (R p + t) is weighted by
M = (C_q + R C_p R^T)^-1 (Segal eq 2), and one Gauss-Newton step solves (sum J^T M J) delta = sum J^T M d with
J = d(R p + t)/d(dt, dtheta).
"""

from __future__ import annotations

import numpy as np

from icpslam.registration import compiled as nb
from icpslam.registration.base import FloatArray, IcpMethod, SourceSupport
from icpslam.registration.correspondences import Matches, TargetModel, nearest
from icpslam.registration.linearize import apply_increment, point_jacobians, solve_normal_equations
from icpslam.spatial.fastkd import FastKDTree
from icpslam.spatial.normals import estimate_covariances


def regularize_plane(cov: FloatArray, epsilon: float, evecs: FloatArray | None = None) -> FloatArray:
    """Replace each covariance's eigenvalues by (epsilon, 1, ..): a unit disc with thickness epsilon.

    ``evecs`` are the eigenvectors of ``cov`` (as numpy.linalg.eigh returns them) when already computed.
    """
    if evecs is None:
        _, evecs = np.linalg.eigh(cov)
    D = cov.shape[-1]
    vals = np.ones(D)
    vals[0] = epsilon
    # V diag(vals) V^T as a stacked matmul (3x faster than the equivalent three-operand einsum).
    return np.asarray((evecs * vals) @ np.swapaxes(evecs, -1, -2))


def _inv_sym(C: FloatArray) -> FloatArray:
    """Inverses of stacked symmetric positive-definite 2x2 / 3x3 matrices by cofactors.

    The GICP combined covariances have eigenvalues >= 2 epsilon, so the closed form is accurate (3.5e-14 relative
    to numpy.linalg.inv on 11k KITTI-like matrices) and it avoids LAPACK's per-matrix overhead (25x faster there).
    """
    if C.shape[-1] == 2:
        a, b, d = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
        det = a * d - b * b
        out = np.empty_like(C)
        out[:, 0, 0] = d / det
        out[:, 1, 1] = a / det
        out[:, 0, 1] = out[:, 1, 0] = -b / det
        return out
    a, b, c = C[:, 0, 0], C[:, 0, 1], C[:, 0, 2]
    d, e, f = C[:, 1, 1], C[:, 1, 2], C[:, 2, 2]
    A = d * f - e * e
    B = c * e - b * f
    Cc = b * e - c * d
    det = a * A + b * B + c * Cc
    out = np.empty_like(C)
    out[:, 0, 0] = A / det
    out[:, 0, 1] = out[:, 1, 0] = B / det
    out[:, 0, 2] = out[:, 2, 0] = Cc / det
    out[:, 1, 1] = (a * f - c * c) / det
    out[:, 1, 2] = out[:, 2, 1] = (b * c - a * e) / det
    out[:, 2, 2] = (a * d - b * b) / det
    return out


def _gauss_newton_system(J: FloatArray, MJ: FloatArray, d: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """H = sum_k w_k J_k^T M_k J_k and b = sum_k w_k (M_k J_k)^T d_k as two tall matrix products (BLAS)."""
    dof = J.shape[-1]
    wMJ = (MJ * w[:, None, None]).reshape(-1, dof)
    return J.reshape(-1, dof).T @ wMJ, wMJ.T @ d.reshape(-1)


class Gicp(IcpMethod):
    name = "gicp"

    def prepare(self, model: TargetModel, source: FloatArray, support: SourceSupport | None = None) -> None:
        # Each source point's covariance over its neighbours in the cloud it was drawn from (``support``), else
        # in the source itself.
        cloud = source if support is None else support.points
        rows = np.arange(source.shape[0]) if support is None else support.rows
        if self.compiled:
            # Plane-regularized covariances I - (1 - eps) n n^T from the PCA normals: the source's all at once, the
            # target's where pairs need them (TargetModel.normals_at); built inside the compiled system.
            model.normals_at(np.empty(0, dtype=np.intp))
            k = min(self.config.normal_neighbors, cloud.shape[0])
            if cloud.shape[0] < cloud.shape[1] or k < cloud.shape[1]:
                estimate_covariances(cloud, k=self.config.normal_neighbors)  # raises the reference's InputError
            own = support.model if support is not None else None
            if own is not None and min(own.normal_neighbors, cloud.shape[0]) == k:
                # The caller's model of the cloud: the same normals (tree.normals(rows, k)), kept for reuse.
                own.workers = self.threads
                self._n_src = own.normals_at(rows)
            else:
                self._n_src = FastKDTree(cloud, workers=self.threads).normals(rows, k, self.threads)
            return
        eps = self.config.gicp_epsilon
        # The target's eigen-decomposition is shared with its normals (degeneracy analysis).
        self._C_tgt = regularize_plane(model.covariances, eps, model.eigen[1])
        cov_src, _ = estimate_covariances(cloud, k=self.config.normal_neighbors, workers=self.config.workers, rows=rows)
        self._C_src = regularize_plane(cov_src, eps)

    @property
    def source_normals(self) -> FloatArray:
        """The compiled backend's source normals (one per source row) of the last :meth:`prepare`."""
        return self._n_src

    def _mahalanobis(self, m: Matches, T: FloatArray) -> FloatArray:
        D = T.shape[0] - 1
        R = T[:D, :D]
        # R C_p R^T: C_p R^T is one tall product over all stacked rows, then R (.) as a broadcast matmul.
        CRt = (self._C_src[m.src].reshape(-1, D) @ R.T).reshape(-1, D, D)
        return _inv_sym(self._C_tgt[m.tgt] + R @ CRt)

    def associate(self, model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
        m = nearest(model, src_w, max_dist)
        if self.compiled:
            m.n = model.normals_at(m.tgt)
        return m

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        return m.dist

    def _compiled_system(self, source: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> tuple[
        FloatArray, FloatArray, FloatArray
    ]:  # fmt: skip
        assert m.n is not None
        return nb.gicp_system(source, T, m.src, m.q, self._n_src, m.n, w, self.config.gicp_epsilon, self.threads)

    def _linear(
        self, source: FloatArray, src_w: FloatArray, m: Matches, T: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        D = source.shape[1]
        rotated = source[m.src] @ T[:D, :D].T
        return point_jacobians(rotated), m.q - src_w[m.src], self._mahalanobis(m, T)

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        if self.compiled:
            H, b, _ = self._compiled_system(source, m, w, T)
            return apply_increment(T, solve_normal_equations(H, b))
        J, d, M = self._linear(source, src_w, m, T)
        H, b = _gauss_newton_system(J, M @ J, d, w)
        return apply_increment(T, solve_normal_equations(H, b))

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        if self.compiled:
            H, _, r_c = self._compiled_system(source, m, w, T)
            return H, r_c * np.sqrt(w)
        J, d, M = self._linear(source, src_w, m, T)
        H, _ = _gauss_newton_system(J, M @ J, d, w)
        # Whitened residual norms sqrt(d^T M d), one per pair.
        r = np.sqrt(np.maximum(np.einsum("kd,kde,ke->k", d, M, d), 0.0))
        return H, r * np.sqrt(w)
