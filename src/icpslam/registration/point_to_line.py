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

_PERP = np.array([[0.0, -1.0], [1.0, 0.0]])


def _pinv_sym(A: FloatArray, rcond: float = 1e-12) -> FloatArray:
    evals, evecs = np.linalg.eigh(A)
    cutoff = rcond * max(float(np.abs(evals).max()), 1e-300)
    inv = np.where(np.abs(evals) > cutoff, 1.0 / np.where(np.abs(evals) > cutoff, evals, 1.0), 0.0)
    return np.asarray((evecs * inv) @ evecs.T)


def solve_point_to_line(
    p: FloatArray, q: FloatArray, n: FloatArray, w: FloatArray | None = None
) -> tuple[FloatArray, bool]:
    """Exact minimiser of sum w (n^T (R p + t - q))^2 over (t, theta): (3x3 transform, translation_determined).

    ``translation_determined`` is False when the normals do not span the plane (all lines parallel): then the
    translation along the lines is left at its minimum-norm value.
    """
    wv = np.ones(p.shape[0]) if w is None else w
    # a_i = [n_x, n_y, n . p, n x p] so that n^T (R p + t) = a_i . (t_x, t_y, cos, sin); b_i = n . q.
    A = np.empty((p.shape[0], 4))
    A[:, :2] = n
    A[:, 2] = n[:, 0] * p[:, 0] + n[:, 1] * p[:, 1]
    A[:, 3] = n[:, 1] * p[:, 0] - n[:, 0] * p[:, 1]
    b = np.einsum("kd,kd->k", n, q)
    Aw = A * wv[:, None]
    M = Aw.T @ A
    g = Aw.T @ b
    M11, M12, M22 = M[:2, :2], M[:2, 2:], M[2:, 2:]
    M11_inv = _pinv_sym(M11)
    ev11 = np.linalg.eigvalsh(M11)
    determined = bool(ev11[0] > 1e-10 * max(ev11[1], 1e-300))
    # t*(r) = M11^-1 (g1 - M12 r); substituting gives r^T S r - 2 h^T r + const.
    S = M22 - M12.T @ M11_inv @ M12
    h = g[2:] - M12.T @ M11_inv @ g[:2]
    theta = _minimize_on_circle(S, h)
    r = np.array([np.cos(theta), np.sin(theta)])
    t = M11_inv @ (g[:2] - M12 @ r)
    T = np.array([[r[0], -r[1], t[0]], [r[1], r[0], t[1]], [0.0, 0.0, 1.0]])
    return T, determined


def _circle_cost(S: FloatArray, h: FloatArray, theta: float) -> float:
    r = np.array([np.cos(theta), np.sin(theta)])
    return float(r @ S @ r - 2.0 * h @ r)


def _minimize_on_circle(S: FloatArray, h: FloatArray) -> float:
    """argmin over theta of r^T S r - 2 h^T r, r = (cos theta, sin theta), via the Lagrange quartic."""
    s, Q = np.linalg.eigh(S)  # ascending eigenvalues s1 <= s2
    hp = Q.T @ h
    # (s1 - l)^2 (s2 - l)^2 - hp1^2 (s2 - l)^2 - hp2^2 (s1 - l)^2 = 0
    p1 = np.array([1.0, -2 * s[0], s[0] ** 2])  # (l - s1)^2
    p2 = np.array([1.0, -2 * s[1], s[1] ** 2])
    poly = np.polymul(p1, p2)
    poly[2:] -= hp[0] ** 2 * p2 + hp[1] ** 2 * p1
    candidates: list[float] = []
    scale = max(abs(s[1]), abs(s[0]), float(np.abs(hp).max()), 1e-300)
    if np.all(np.isfinite(poly)):
        for lam in np.roots(poly):
            if abs(lam.imag) > 1e-6 * scale:
                continue
            lr = lam.real
            denom = s - lr
            if np.any(np.abs(denom) < 1e-14 * scale):
                continue
            rp = hp / denom
            r = Q @ rp
            nr = np.linalg.norm(r)
            if nr > 0:
                candidates.append(float(np.arctan2(r[1], r[0])))
    # The hard case (h orthogonal to the smallest eigenvector) or round-off: add the eigen-directions.
    v = Q[:, 0]
    candidates += [float(np.arctan2(v[1], v[0])), float(np.arctan2(-v[1], -v[0]))]
    best = min(candidates, key=lambda th: _circle_cost(S, h, th))
    return _polish(S, h, best)


def _polish(S: FloatArray, h: FloatArray, theta: float) -> float:
    """Newton steps on f(theta) = r^T S r - 2 h^T r (f' and f'' in closed form)."""
    a = 0.5 * (S[0, 0] - S[1, 1])
    c = S[0, 1]
    for _ in range(3):
        c1, s1 = np.cos(theta), np.sin(theta)
        c2, s2 = np.cos(2 * theta), np.sin(2 * theta)
        # f = const + a cos 2t + c sin 2t - 2 h1 cos t - 2 h2 sin t
        d1 = -2 * a * s2 + 2 * c * c2 + 2 * h[0] * s1 - 2 * h[1] * c1
        d2 = -4 * a * c2 - 4 * c * s2 + 2 * h[0] * c1 + 2 * h[1] * s1
        if d2 <= 0:
            break
        step = d1 / d2
        theta -= step
        if abs(step) < 1e-15:
            break
    return float(theta)


class PointToLine(IcpMethod):
    name = "point_to_line"
    closed_form = True
    dims = (2,)

    def associate(self, model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
        P = model.points
        n_t = P.shape[0]
        if self.config.ordered_target:
            d, j1 = model.tree.query(src_w, k=1, distance_upper_bound=max_dist, workers=model.workers)
            ok = j1 >= 0
            src = np.flatnonzero(ok)
            j1 = j1[ok]
            d = d[ok]
            y = src_w[src]
            lo = np.clip(j1 - 1, 0, n_t - 1)
            hi = np.clip(j1 + 1, 0, n_t - 1)
            d_lo = np.where(lo != j1, np.linalg.norm(P[lo] - y, axis=1), np.inf)
            d_hi = np.where(hi != j1, np.linalg.norm(P[hi] - y, axis=1), np.inf)
            j2 = np.where(d_lo <= d_hi, lo, hi)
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
