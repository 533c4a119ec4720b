"""Point-to-plane ICP (Chen & Medioni 1992; MIM_SLAM Algorithm 1), Gauss-Newton on the linearized rotation.

Residual r_i = n_i^T (R p_i + t - q_i) with n_i the PCA normal of the target at q_i; one Gauss-Newton step per
iteration solves (sum w J^T J) delta = -sum w J^T r with J_i = [n_i, (R p_i) x n_i] (2D: [n_i, perp(R p_i).n_i]).
"""

from __future__ import annotations

import numpy as np

from icpslam.registration import compiled as nb
from icpslam.registration.base import FloatArray, IcpMethod, SourceSupport
from icpslam.registration.correspondences import Matches, TargetModel, nearest
from icpslam.registration.linearize import apply_increment, normal_jacobians, solve_normal_equations


class PointToPlane(IcpMethod):
    name = "point_to_plane"

    def prepare(self, model: TargetModel, source: FloatArray, support: SourceSupport | None = None) -> None:
        # Only checks that the target can have normals: they are computed where pairs need them.
        model.normals_at(np.empty(0, dtype=np.intp))

    def associate(self, model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
        m = nearest(model, src_w, max_dist)
        m.n = model.normals_at(m.tgt)
        return m

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        assert m.n is not None
        if self.compiled:
            return nb.plane_residuals(src_w, m.src, m.q, m.n)
        return np.einsum("kd,kd->k", m.n, src_w[m.src] - m.q)

    def _linear(
        self, source: FloatArray, src_w: FloatArray, m: Matches, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        assert m.n is not None
        D = source.shape[1]
        rotated = source[m.src] @ T[:D, :D].T
        return normal_jacobians(rotated, m.n), self.residuals(m, src_w)

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        if self.compiled:
            assert m.n is not None
            H, g = nb.plane_system(source, T, m.src, m.q, m.n, w, self.threads)
            return apply_increment(T, solve_normal_equations(H, g))
        J, r = self._linear(source, src_w, m, T)
        Jw = J * w[:, None]
        delta = solve_normal_equations(Jw.T @ J, -(Jw.T @ r))
        return apply_increment(T, delta)

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        J, r = self._linear(source, src_w, m, T)
        return (J * w[:, None]).T @ J, r * np.sqrt(w)
