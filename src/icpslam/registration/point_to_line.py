"""PLICP: point-to-line ICP in 2D (Censi, "An ICP variant using a point-to-line metric", ICRA 2008).

Correspondences: for each source point, its closest target point j1 and a second point j2 (the closer of the
neighbouring beams j1 +- 1 for an ordered scan, else the second nearest neighbour); the pair's line is the segment
j1-j2 with unit normal n. Each iteration minimises, in closed form and over the *absolute* pose,

    J(t, theta) = sum_i w_i (n_i^T (R(theta) p_i + t - q_i))^2                          (Censi eq 8)

Writing x = (t_x, t_y, cos theta, sin theta), each term is (a_i^T x - b_i)^2, so J = x^T M x - 2 g^T x + c with
the constraint x_3^2 + x_4^2 = 1. Eliminating t (it is linear given the rotation) leaves r^T S r - 2 h^T r on the
unit circle r = (cos, sin); its Lagrange condition (S - lambda I) r = h with ||r|| = 1 is a 4th-order polynomial in
lambda (Censi's appendix). The global minimiser is the real root below the smallest eigenvalue of S; two Newton
steps on dJ/dtheta then polish theta to machine precision.
"""

from __future__ import annotations

import numpy as np

from icpslam.registration.base import FloatArray, IcpMethod
from icpslam.registration.correspondences import Matches, TargetModel
from icpslam.registration.linearize import normal_jacobians

# The closed form's algebra (elimination of t, the minimizer on the circle) is the compiled one, shared with the
# compiled iteration (icpslam.registration.plicp_compiled).
from icpslam.registration.plicp_compiled import _sym2_eig, closed_form_pose

_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])


def solve_point_to_line(
    p: FloatArray, q: FloatArray, n: FloatArray, w: FloatArray | None = None
) -> tuple[FloatArray, bool]:
    """Exact minimiser of sum w (n^T (R p + t - q))^2 over (t, theta): (3x3 transform, translation_determined).

    ``translation_determined`` is False when the normals do not span the plane (all lines parallel): then the
    translation along the lines is left at its minimum-norm value.
    """
    # a_i = [n_x, n_y, n . p, n x p] so that n^T (R p + t) = a_i . (t_x, t_y, cos, sin); b_i = n . q.
    A = np.empty((p.shape[0], 5))
    A[:, :2] = n
    A[:, 2] = n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1]
    A[:, 3] = n[:, 1] * p[:, 0] - n[:, 0] * p[:, 1]
    A[:, 4] = n[:, 0] * q[:, 0] + n[:, 1] * q[:, 1]
    # One product gives M = sum w a a^T (4x4) and g = sum w a b (its last column).
    Mg = (A.T * w) @ A if w is not None else A.T @ A
    M = np.ascontiguousarray(Mg[:4])
    s0, s1, _, _ = _sym2_eig(float(M[0, 0]), float(M[0, 1]), float(M[1, 1]))
    determined = s0 > 1e-10 * max(s1, 1e-300)
    T = closed_form_pose(M)
    return T, bool(determined)


def _row_norms(v: FloatArray) -> FloatArray:
    """Euclidean norm of each row of an (N, 2) array (the same arithmetic as numpy.linalg.norm(axis=1))."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1])


class PointToLine(IcpMethod):
    name = "point_to_line"
    closed_form = True
    dims = (2,)

    def associate(self, model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
        P = model.points
        n_t = P.shape[0]
        if self.config.ordered_target:
            # Every row at once (rows without a nearest point, j = -1, are dropped at the end): fewer, larger
            # NumPy operations than selecting the matched rows first.
            d, j = model.query_nearest(src_w, max_dist)
            lo = np.maximum(j - 1, 0)
            hi = np.minimum(j + 1, n_t - 1)
            d_lo = _row_norms(P[lo] - src_w)
            d_hi = _row_norms(P[hi] - src_w)
            # The closer neighbouring beam; at either end of the scan the only one there is.
            j2 = np.where((lo != j) & ((d_lo <= d_hi) | (hi == j)), lo, hi)
            # The segment j-j2 joins neighbouring beams: its length and normal were computed once per target.
            fwd_normal, fwd_length = model.forward_segments
            first = np.minimum(j, j2)
            length = fwd_length[np.maximum(first, 0)]
            src = np.flatnonzero((j >= 0) & (j2 != j) & (length > 0) & (length <= self.config.max_segment_length))
            j1, j2 = j[src], j2[src]
            # Segment j1 -> j2 is the forward segment of j1 if j2 = j1 + 1, else minus that of j2.
            normals = fwd_normal[first[src]]
            normals[j2 < j1] *= -1.0
            return Matches(src=src, tgt=j1, dist=d[src], q=P[j1], n=normals, tgt2=j2)
        else:
            dd, jj = model.tree.query(src_w, k=2, distance_upper_bound=max_dist, workers=model.workers)
            ok = jj[:, 0] >= 0
            src = np.flatnonzero(ok)
            j1 = jj[ok, 0]
            d = dd[ok, 0]
            # The second neighbour need not be within max_dist: fall back to an unbounded query for misses.
            j2 = jj[ok, 1]
            miss = j2 < 0
            if np.any(miss):
                _, j2b = model.tree.query(src_w[src[miss]], k=2, workers=model.workers)
                j2[miss] = j2b[:, 1]
        seg = P[j2] - P[j1]
        length = np.linalg.norm(seg, axis=1)
        good = (j2 != j1) & (length > 0) & (length <= self.config.max_segment_length)
        seg, length = seg[good], length[good]
        normals = (seg @ _PERP.T) / length[:, None]
        src, j1, j2, d = src[good], j1[good], j2[good], d[good]
        return Matches(src=src, tgt=j1, dist=d, q=P[j1], n=normals, tgt2=j2)

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        assert m.n is not None
        return np.einsum("kd,kd->k", m.n, src_w[m.src] - m.q)

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        assert m.n is not None
        T_new, _ = solve_point_to_line(source[m.src], m.q, m.n, w)
        return T_new

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        assert m.n is not None
        rotated = source[m.src] @ T[:2, :2].T
        J = normal_jacobians(rotated, m.n)
        r = self.residuals(m, src_w)
        return (J * w[:, None]).T @ J, r * np.sqrt(w)
