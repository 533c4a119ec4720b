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

import math

import numpy as np

from icpslam.registration import compiled as nb
from icpslam.registration.base import FloatArray, IcpMethod
from icpslam.registration.correspondences import Matches, TargetModel
from icpslam.registration.linearize import normal_jacobians

_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])


def _sym2_eig(a: float, b: float, c: float) -> tuple[float, float, float, float]:
    """Closed-form eigen-decomposition of the symmetric 2x2 [[a, b], [b, c]]: (s0 <= s1, unit eigenvector of s0).

    Scalar arithmetic: these 2x2 problems run every iteration, where LAPACK's call overhead dominates.
    """
    mid = 0.5 * (a + c)
    rad = math.hypot(0.5 * (a - c), b)
    # The eigenvector of the larger eigenvalue is at angle phi = atan2(2b, a - c) / 2; s0's is perpendicular.
    phi = 0.5 * math.atan2(2.0 * b, a - c)
    return mid - rad, mid + rad, -math.sin(phi), math.cos(phi)


def _pinv_sym2(a: float, b: float, c: float, rcond: float = 1e-12) -> tuple[float, float, float]:
    """Pseudo-inverse (entries xx, xy, yy) of the symmetric 2x2 [[a, b], [b, c]], eigenvalues below rcond * the
    largest |eigenvalue| treated as zero."""
    s0, s1, v0x, v0y = _sym2_eig(a, b, c)
    cutoff = rcond * max(abs(s0), abs(s1), 1e-300)
    i0 = 1.0 / s0 if abs(s0) > cutoff else 0.0
    i1 = 1.0 / s1 if abs(s1) > cutoff else 0.0
    # V diag(i0, i1) V^T with V = [v0, v1], v1 = (v0y, -v0x).
    return (
        i0 * v0x * v0x + i1 * v0y * v0y,
        (i0 - i1) * v0x * v0y,
        i0 * v0y * v0y + i1 * v0x * v0x,
    )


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
    (m00, m01, m02, m03, g0), (_, m11, m12, m13, g1), (_, _, m22, m23, g2), (_, _, _, m33, g3) = Mg[:4].tolist()
    i00, i01, i11 = _pinv_sym2(m00, m01, m11)
    s0, s1, _, _ = _sym2_eig(m00, m01, m11)
    determined = s0 > 1e-10 * max(s1, 1e-300)
    # t*(r) = M11^-1 (g1 - M12 r); substituting gives r^T S r - 2 h^T r + const, with
    # S = M22 - M12^T M11^-1 M12 and h = g2 - M12^T M11^-1 g1 (M11 = [[m00, m01], [m01, m11]], M12 = [[m02, m03],
    # [m12, m13]]). K = M11^-1 M12, k = M11^-1 g1.
    k00, k01 = i00 * m02 + i01 * m12, i00 * m03 + i01 * m13
    k10, k11 = i01 * m02 + i11 * m12, i01 * m03 + i11 * m13
    kg0, kg1 = i00 * g0 + i01 * g1, i01 * g0 + i11 * g1
    Sa = m22 - (m02 * k00 + m12 * k10)
    Sb = m23 - (m02 * k01 + m12 * k11)
    Sc = m33 - (m03 * k01 + m13 * k11)
    h0 = g2 - (m02 * kg0 + m12 * kg1)
    h1 = g3 - (m03 * kg0 + m13 * kg1)
    theta = _minimize_on_circle(Sa, Sb, Sc, h0, h1)
    cr, sr = math.cos(theta), math.sin(theta)
    u0, u1 = g0 - (m02 * cr + m03 * sr), g1 - (m12 * cr + m13 * sr)
    tx, ty = i00 * u0 + i01 * u1, i01 * u0 + i11 * u1
    T = np.array([[cr, -sr, tx], [sr, cr, ty], [0.0, 0.0, 1.0]])
    return T, bool(determined)


def _circle_cost(a: float, b: float, c: float, h0: float, h1: float, theta: float) -> float:
    """r^T S r - 2 h^T r at r = (cos theta, sin theta), S = [[a, b], [b, c]]."""
    x, y = math.cos(theta), math.sin(theta)
    return a * x * x + 2.0 * b * x * y + c * y * y - 2.0 * (h0 * x + h1 * y)


def _minimize_on_circle(a: float, b: float, c: float, h0: float, h1: float) -> float:
    """argmin over theta of r^T S r - 2 h^T r, r = (cos theta, sin theta), S = [[a, b], [b, c]], via the
    Lagrange quartic."""
    s0, s1, v0x, v0y = _sym2_eig(a, b, c)  # s0 <= s1; eigenvectors v0 = (v0x, v0y), v1 = (v0y, -v0x)
    hp0 = v0x * h0 + v0y * h1
    hp1 = v0y * h0 - v0x * h1
    # (l - s0)^2 (l - s1)^2 - hp0^2 (l - s1)^2 - hp1^2 (l - s0)^2 = 0, coefficients from l^4 down.
    e0, e1 = hp0 * hp0, hp1 * hp1
    poly = (
        1.0,
        -2.0 * (s0 + s1),
        s0 * s0 + s1 * s1 + 4.0 * s0 * s1 - e0 - e1,
        -2.0 * s0 * s1 * (s0 + s1) + 2.0 * (e0 * s1 + e1 * s0),
        s0 * s0 * s1 * s1 - e0 * s1 * s1 - e1 * s0 * s0,
    )
    candidates: list[float] = []
    scale = max(abs(s1), abs(s0), abs(hp0), abs(hp1), 1e-300)
    if all(math.isfinite(x) for x in poly):
        # Roots as the eigenvalues of the companion matrix (what numpy.roots does, without its overhead).
        comp = np.zeros((4, 4))
        comp[0, :] = [-x for x in poly[1:]]
        comp[1, 0] = comp[2, 1] = comp[3, 2] = 1.0
        for lam in np.linalg.eigvals(comp).tolist():
            if abs(lam.imag) > 1e-6 * scale:
                continue
            lr = lam.real
            d0, d1 = s0 - lr, s1 - lr
            if abs(d0) < 1e-14 * scale or abs(d1) < 1e-14 * scale:
                continue
            rp0, rp1 = hp0 / d0, hp1 / d1
            rx, ry = v0x * rp0 + v0y * rp1, v0y * rp0 - v0x * rp1
            if rx != 0.0 or ry != 0.0:
                candidates.append(math.atan2(ry, rx))
    # The hard case (h orthogonal to the smallest eigenvector) or round-off: add the eigen-directions.
    candidates += [math.atan2(v0y, v0x), math.atan2(-v0y, -v0x)]
    best = min(candidates, key=lambda th: _circle_cost(a, b, c, h0, h1, th))
    return _polish(a, b, c, h0, h1, best)


def _polish(a: float, b: float, c: float, h0: float, h1: float, theta: float) -> float:
    """Newton steps on f(theta) = r^T S r - 2 h^T r (f' and f'' in closed form)."""
    ha = 0.5 * (a - c)
    for _ in range(3):
        c1, s1 = math.cos(theta), math.sin(theta)
        c2, s2 = math.cos(2 * theta), math.sin(2 * theta)
        # f = const + ha cos 2t + b sin 2t - 2 h0 cos t - 2 h1 sin t
        d1 = -2 * ha * s2 + 2 * b * c2 + 2 * h0 * s1 - 2 * h1 * c1
        d2 = -4 * ha * c2 - 4 * b * s2 + 2 * h0 * c1 + 2 * h1 * s1
        if d2 <= 0:
            break
        step = d1 / d2
        theta -= step
        if abs(step) < 1e-15:
            break
    return theta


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
        if self.config.ordered_target and self.compiled:
            d, j = model.query_nearest(src_w, max_dist)
            fwd_normal, fwd_length = model.forward_segments
            src, j1, j2, dist, q, normals = nb.plicp_associate(
                P, fwd_normal, fwd_length, src_w, d, j, self.config.max_segment_length
            )
            return Matches(src=src, tgt=j1, dist=dist, q=q, n=normals, tgt2=j2)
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
        if self.compiled:
            return nb.plane_residuals(src_w, m.src, m.q, m.n)
        return np.einsum("kd,kd->k", m.n, src_w[m.src] - m.q)

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        assert m.n is not None
        if self.compiled:
            T_c, _ = nb.solve_point_to_line(source, m.src, m.q, m.n, w)
            return T_c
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
