"""Compiled kernels of the ICP iteration (numba, cached to disk): what the profile of the NumPy path named.

The NumPy implementation in the method modules stays the reference (``RegistrationConfig.backend = "numpy"``);
these kernels compute the same quantities in loops over the pairs, without the temporaries and library calls:

* ``NearestCache``: an exact nearest-neighbour cache like ``correspondences._NearestCache``, with a weaker condition
  for keeping an answer: each row keeps its ``NEAREST_CANDIDATES`` nearest target points from its last search, and
  its nearest candidate, measured again, is still the answer while it is closer than the next candidate and than
  every other point can have come (the last candidate's distance minus the move); the others are searched again
  in the compiled tree, update and answer fused per row;
* ``plicp_associate``: PLICP's ordered-scan pairing (the closer neighbouring beam, the segment checks);
* ``solve_point_to_line``: Censi's exact PLICP step (moments, elimination of t, the Lagrange quartic, Newton polish);
* ``plane_system`` / ``gicp_system``: the Gauss-Newton normal equations H, b of point-to-plane and GICP (with
  GICP's per-pair combined covariance and its inverse) accumulated pair by pair.

Sums over pairs are taken in fixed blocks of ``BLOCK`` pairs, each block summed in order and the block sums added in
order: the parallel driver (one block per task) and the serial one give the same bits whatever the thread count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit, prange
from numpy.typing import NDArray

from icpslam.spatial.fastkd import (
    MIN_PARALLEL_ROWS,
    PRANGE_ONLY,
    ROW_BLOCK,
    FastKDTree,
    _normals_at,
    _normals_block,
    _unknown_rows,
    knn_into,
    n_blocks,
    parallel_rows,
    query_scratch,
)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

BLOCK = 256  # pairs per partial sum of a linear system
NEAREST_CANDIDATES = 3  # nearest target points kept per row by the nearest-neighbour cache


# ------------------------------------------------------------------------------------------ nearest-neighbour cache


@njit(cache=True)
def _nearest_block(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, points: FloatArray, Q: FloatArray, blk: int,
    anchor: FloatArray, idx: IntArray, limits: FloatArray, max_dist: float, bound: float, margin: float, fresh: bool,
    out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    """The rows of block blk (fastkd.ROW_BLOCK rows): answer from the cached candidates where that is provably the
    tree's answer, search again (the candidates offered first) where it may not be. ``idx`` holds the
    ``idx.shape[1]`` nearest target points per row at its anchor (tree order, -1 for none); ``limits`` per row
    (far, free2): far, a lower bound on the distance from the anchor of every other target point, and free2, the
    square of twice the move that keeps the first candidate the nearest without measuring the others (the gap to
    the second, as ``correspondences._NearestCache``; -1: none)."""
    D = Q.shape[1]
    C = idx.shape[1]
    stack, stack_lb, stack_off, d2, j = query_scratch(C)
    for r in range(blk * ROW_BLOCK, min((blk + 1) * ROW_BLOCK, Q.shape[0])):
        best = -1
        best_s = np.inf
        known = False
        if not fresh:
            moved2 = 0.0
            for d in range(D):
                e = Q[r, d] - anchor[r, d]
                moved2 += e * e
            known = 4.0 * moved2 < limits[r, 1]
        if known:
            best = idx[r, 0]
            if best >= 0:
                best_s = 0.0
                for d in range(D):
                    e = Q[r, d] - pts[best, d]
                    best_s += e * e
        elif not fresh:
            # Every other target point is now at least far - delta away (triangle inequality); the nearest
            # candidate (its distance computed now) is the nearest point if it is closer than that and than the
            # next candidate, both with a rounding margin (strict: no ties).
            reach = limits[r, 0] - math.sqrt(moved2) - 2.0 * margin
            second = np.inf
            for c in range(C):
                i = idx[r, c]
                if i < 0:
                    break
                s = 0.0
                for d in range(D):
                    e = Q[r, d] - pts[i, d]
                    s += e * e
                if s < best_s:
                    second, best_s, best = best_s, s, i
                elif s < second:
                    second = s
            if best >= 0:
                dist = math.sqrt(best_s)
                known = dist < reach and dist < math.sqrt(second) - 2.0 * margin
            # No candidate within max_dist and every other point beyond it: a miss, whichever is nearest.
            if not known and reach > max_dist and (best < 0 or best_s >= max_dist * max_dist):
                known = True
        if not known:
            seed0 = -1 if fresh else idx[r, 0]
            seed1 = -1 if fresh or C < 2 else idx[r, 1]
            seed2 = -1 if fresh or C < 3 else idx[r, 2]
            knn_into(pts, nodes, cut, Q[r, 0], Q[r, 1], Q[r, 2] if D == 3 else 0.0, C, bound * bound, stack,
                     stack_lb, stack_off, d2, j, seed0, seed1, seed2)  # fmt: skip
            for c in range(C):
                idx[r, c] = j[c]
            far = math.sqrt(d2[C - 1]) if j[C - 1] >= 0 else bound
            if j[0] >= 0:
                limit = (math.sqrt(d2[1]) if C > 1 and j[1] >= 0 else far) - math.sqrt(d2[0]) - 2.0 * margin
            else:
                limit = 2.0 * (bound - max_dist - 2.0 * margin)
            limits[r, 0] = far
            limits[r, 1] = limit * limit if limit > 0.0 else -1.0
            for d in range(D):
                anchor[r, d] = Q[r, d]
            best = j[0]
            best_s = np.inf
            if best >= 0:
                best_s = 0.0
                for d in range(D):
                    e = Q[r, d] - pts[best, d]
                    best_s += e * e
        out_d[r] = np.inf
        out_i[r] = -1
        if best >= 0 and best_s < max_dist * max_dist:
            out_d[r] = math.sqrt(best_s)
            out_i[r] = perm[best]


@njit(cache=True)
def _nearest_serial(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, points: FloatArray, Q: FloatArray,
    anchor: FloatArray, idx: IntArray, limits: FloatArray, max_dist: float, bound: float, margin: float, fresh: bool,
    out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    for blk in range(n_blocks(Q.shape[0])):
        _nearest_block(pts, perm, nodes, cut, points, Q, blk, anchor, idx, limits, max_dist, bound, margin, fresh,
                       out_d, out_i)  # fmt: skip


@njit(cache=True, parallel=True)
def _nearest_parallel(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, points: FloatArray, Q: FloatArray,
    anchor: FloatArray, idx: IntArray, limits: FloatArray, max_dist: float, bound: float, margin: float, fresh: bool,
    out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    for blk in prange(n_blocks(Q.shape[0])):
        _nearest_block(pts, perm, nodes, cut, points, Q, blk, anchor, idx, limits, max_dist, bound, margin, fresh,
                       out_d, out_i)  # fmt: skip


@dataclass
class NearestCache:
    """Per query row, from its last tree search at ``anchor`` (within ``bound`` = slack * ``max_dist``): its
    ``candidates`` nearest target points ``idx`` (in the tree's order, -1: none within the bound) and ``limits``: a
    lower bound on the anchor's distance to every other target point (the last candidate's distance, or ``bound``)
    and the squared move that needs no measuring (see ``_nearest_block``). A row
    keeps its nearest candidate while that is provably the nearest point (see ``_nearest_block``); the others are
    searched again."""

    max_dist: float
    bound: float
    margin: float
    anchor: FloatArray
    idx: IntArray
    limits: FloatArray

    @classmethod
    def empty(
        cls, tree: FastKDTree, Q: FloatArray, max_dist: float, slack: float, candidates: int = NEAREST_CANDIDATES
    ) -> NearestCache:
        # Far above the rounding error of the distances (~1e-16 * scale), far below any useful distance.
        scale = max(float(np.abs(tree.points).max()), float(np.abs(Q).max()) if Q.size else 0.0, 1.0)
        n = Q.shape[0]
        return cls(max_dist, max_dist * slack, 1e-10 * scale, np.empty_like(Q),
                   np.empty((n, candidates), np.intp), np.empty((n, 2)))  # fmt: skip

    def query(self, tree: FastKDTree, Q: FloatArray, fresh: bool, n_threads: int) -> tuple[FloatArray, IntArray]:
        """Distances (inf = none) and indices (-1 = none) of the nearest target point within ``max_dist``."""
        out_d = np.empty(Q.shape[0])
        out_i = np.empty(Q.shape[0], dtype=np.intp)
        run = _nearest_parallel if parallel_rows(Q.shape[0], n_threads) else _nearest_serial
        run(*tree.arrays, tree.points, Q, self.anchor, self.idx, self.limits, self.max_dist, self.bound, self.margin,
            fresh, out_d, out_i)  # fmt: skip
        return out_d, out_i


@njit(cache=True)
def transform_points(P: FloatArray, T: FloatArray) -> FloatArray:
    """R p + t of each row of P for the homogeneous T: ``P @ R.T + t`` in one pass, without BLAS's call overhead
    on a 3-wide product."""
    n, D = P.shape
    out = np.empty((n, D))
    if D == 3:
        # Written out for 3D (the generic loops below cost 8 ns a point, this 1-2 ns): the same sums in the same
        # order, so the same bits.
        r00, r01, r02, t0 = T[0, 0], T[0, 1], T[0, 2], T[0, 3]
        r10, r11, r12, t1 = T[1, 0], T[1, 1], T[1, 2], T[1, 3]
        r20, r21, r22, t2 = T[2, 0], T[2, 1], T[2, 2], T[2, 3]
        for i in range(n):
            x, y, z = P[i, 0], P[i, 1], P[i, 2]
            out[i, 0] = ((t0 + r00 * x) + r01 * y) + r02 * z
            out[i, 1] = ((t1 + r10 * x) + r11 * y) + r12 * z
            out[i, 2] = ((t2 + r20 * x) + r21 * y) + r22 * z
        return out
    for i in range(n):
        for a in range(D):
            s = T[a, D]
            for b in range(D):
                s += T[a, b] * P[i, b]
            out[i, a] = s
    return out


@njit(cache=True)
def pairs_from_nearest(
    points: FloatArray, d: FloatArray, i: IntArray
) -> tuple[IntArray, IntArray, FloatArray, FloatArray]:  # fmt: skip
    """The rows with a nearest target point (i >= 0): (source rows, target rows, distances, target points)."""
    n, D = i.size, points.shape[1]
    K = 0
    for r in range(n):
        if i[r] >= 0:
            K += 1
    src, tgt, dist, q = np.empty(K, np.intp), np.empty(K, np.intp), np.empty(K), np.empty((K, D))
    K = 0
    for r in range(n):
        j = i[r]
        if j >= 0:
            src[K], tgt[K], dist[K] = r, j, d[r]
            if D == 3:  # written out: a loop over D costs several times the copy (as in transform_points)
                q[K, 0], q[K, 1], q[K, 2] = points[j, 0], points[j, 1], points[j, 2]
            else:
                for c in range(D):
                    q[K, c] = points[j, c]
            K += 1
    return src, tgt, dist, q


@njit(cache=True)
def plane_residuals(src_w: FloatArray, src: IntArray, q: FloatArray, n: FloatArray) -> FloatArray:
    """n_k . (src_w[src_k] - q_k) per pair: the point-to-line / point-to-plane residual."""
    r = np.empty(src.size)
    D = q.shape[1]
    for k in range(src.size):
        s = 0.0
        for c in range(D):
            s += n[k, c] * (src_w[src[k], c] - q[k, c])
        r[k] = s
    return r


@njit(cache=True)
def point_moments(
    source: FloatArray, src: IntArray, q: FloatArray, w: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, float]:  # fmt: skip
    """Point-to-point's closed-form inputs (``alignment.rigid_align``'s eqs 3-5, pair by pair): the weighted centroids
    of the paired source rows and target points, the cross-covariance sum w x' p'^T of the centred pairs (weights
    normalized to sum 1) and the weight total."""
    K, D = src.size, source.shape[1]
    total = 0.0
    mu_p, mu_x = np.zeros(D), np.zeros(D)
    for k in range(K):
        wk = w[k]
        total += wk
        for a in range(D):
            mu_p[a] += wk * source[src[k], a]
            mu_x[a] += wk * q[k, a]
    mu_p /= total
    mu_x /= total
    W = np.zeros((D, D))
    for k in range(K):
        for a in range(D):
            xa = (q[k, a] - mu_x[a]) * w[k]
            for b in range(D):
                W[a, b] += xa * (source[src[k], b] - mu_p[b])
    W /= total
    return mu_p, mu_x, W, total


@njit(cache=True)
def degeneracy_hessian(points_w: FloatArray, rows: IntArray, normals: FloatArray) -> FloatArray:
    """``degeneracy.analyse``'s normalized point-to-plane Hessian in 3D, pair by pair: sum J^T J over the pairs k
    (points ``points_w[rows[k]]``, target normals ``normals[k]``) with J = [n, (p - c) x n / L], c the pairs' centroid
    and L their RMS distance from it (at least 1e-9). Serial: a few thousand pairs take tens of microseconds, below
    the cost of a parallel region."""
    K = rows.size
    c0 = c1 = c2 = 0.0
    for k in range(K):
        i = rows[k]
        c0 += points_w[i, 0]
        c1 += points_w[i, 1]
        c2 += points_w[i, 2]
    c0, c1, c2 = c0 / K, c1 / K, c2 / K
    r2 = 0.0
    for k in range(K):
        i = rows[k]
        e0, e1, e2 = points_w[i, 0] - c0, points_w[i, 1] - c1, points_w[i, 2] - c2
        r2 += e0 * e0 + e1 * e1 + e2 * e2
    inv_L = 1.0 / max(math.sqrt(r2 / K), 1e-9)
    H = np.zeros((6, 6))
    J = np.empty(6)
    for k in range(K):
        i = rows[k]
        e0, e1, e2 = points_w[i, 0] - c0, points_w[i, 1] - c1, points_w[i, 2] - c2
        n0, n1, n2 = normals[k, 0], normals[k, 1], normals[k, 2]
        J[0], J[1], J[2] = n0, n1, n2
        J[3], J[4], J[5] = (e1 * n2 - e2 * n1) * inv_L, (e2 * n0 - e0 * n2) * inv_L, (e0 * n1 - e1 * n0) * inv_L
        for a in range(6):
            for b in range(a, 6):
                H[a, b] += J[a] * J[b]
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H


# ----------------------------------------------------------------------------------------------------------- PLICP


@njit(cache=True)
def plicp_associate(
    P: FloatArray, fwd_normal: FloatArray, fwd_length: FloatArray, src_w: FloatArray, d: FloatArray, j: IntArray,
    max_segment: float,
) -> tuple[IntArray, IntArray, IntArray, FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """Ordered-scan PLICP pairs from each row's nearest target beam j (-1: none): the second point is the closer of
    the neighbouring beams j +- 1 (at either end the only one), the pair is kept when that segment has a length in
    (0, max_segment]; its normal is the forward segment's of min(j, j2), negated when j2 < j.
    Returns (src, j1, j2, dist, q, normals) as ``PointToLine.associate`` does."""
    n, n_t = src_w.shape[0], P.shape[0]
    src, j1, j2 = np.empty(n, np.intp), np.empty(n, np.intp), np.empty(n, np.intp)
    dist, q, nrm = np.empty(n), np.empty((n, 2)), np.empty((n, 2))
    K = 0
    for r in range(n):
        a = j[r]
        if a < 0:
            continue
        lo, hi = max(a - 1, 0), min(a + 1, n_t - 1)
        x, y = src_w[r, 0], src_w[r, 1]
        d_lo = math.sqrt((P[lo, 0] - x) ** 2 + (P[lo, 1] - y) ** 2)
        d_hi = math.sqrt((P[hi, 0] - x) ** 2 + (P[hi, 1] - y) ** 2)
        b = lo if (lo != a) and ((d_lo <= d_hi) or (hi == a)) else hi
        if b == a:
            continue
        first = min(a, b)
        length = fwd_length[first]
        if not (length > 0.0 and length <= max_segment):
            continue
        sign = -1.0 if b < a else 1.0
        src[K], j1[K], j2[K], dist[K] = r, a, b, d[r]
        q[K, 0], q[K, 1] = P[a, 0], P[a, 1]
        nrm[K, 0], nrm[K, 1] = sign * fwd_normal[first, 0], sign * fwd_normal[first, 1]
        K += 1
    return src[:K], j1[:K], j2[:K], dist[:K], q[:K], nrm[:K]


@njit(cache=True, inline="always")
def _sym2_eig(a: float, b: float, c: float) -> tuple[float, float, float, float]:
    """Eigen-decomposition of [[a, b], [b, c]]: (s0 <= s1, unit eigenvector of s0), as point_to_line._sym2_eig."""
    mid = 0.5 * (a + c)
    rad = math.hypot(0.5 * (a - c), b)
    phi = 0.5 * math.atan2(2.0 * b, a - c)
    return mid - rad, mid + rad, -math.sin(phi), math.cos(phi)


@njit(cache=True, inline="always")
def _circle_cost(a: float, b: float, c: float, h0: float, h1: float, theta: float) -> float:
    x, y = math.cos(theta), math.sin(theta)
    return a * x * x + 2.0 * b * x * y + c * y * y - 2.0 * (h0 * x + h1 * y)


@njit(cache=True)
def _minimize_on_circle(a: float, b: float, c: float, h0: float, h1: float) -> float:
    """argmin over theta of r^T S r - 2 h^T r on the unit circle (point_to_line._minimize_on_circle, compiled)."""
    s0, s1, v0x, v0y = _sym2_eig(a, b, c)
    hp0 = v0x * h0 + v0y * h1
    hp1 = v0y * h0 - v0x * h1
    e0, e1 = hp0 * hp0, hp1 * hp1
    p1 = -2.0 * (s0 + s1)
    p2 = s0 * s0 + s1 * s1 + 4.0 * s0 * s1 - e0 - e1
    p3 = -2.0 * s0 * s1 * (s0 + s1) + 2.0 * (e0 * s1 + e1 * s0)
    p4 = s0 * s0 * s1 * s1 - e0 * s1 * s1 - e1 * s0 * s0
    scale = max(abs(s1), abs(s0), abs(hp0), abs(hp1), 1e-300)
    best = math.atan2(v0y, v0x)
    best_cost = _circle_cost(a, b, c, h0, h1, best)
    other = math.atan2(-v0y, -v0x)
    cost = _circle_cost(a, b, c, h0, h1, other)
    if cost < best_cost:
        best, best_cost = other, cost
    if math.isfinite(p1) and math.isfinite(p2) and math.isfinite(p3) and math.isfinite(p4):
        comp = np.zeros((4, 4))
        comp[0, 0], comp[0, 1], comp[0, 2], comp[0, 3] = -p1, -p2, -p3, -p4
        comp[1, 0] = comp[2, 1] = comp[3, 2] = 1.0
        for lam in np.linalg.eigvals(comp.astype(np.complex128)):
            if abs(lam.imag) > 1e-6 * scale:
                continue
            lr = lam.real
            d0, d1 = s0 - lr, s1 - lr
            if abs(d0) < 1e-14 * scale or abs(d1) < 1e-14 * scale:
                continue
            rp0, rp1 = hp0 / d0, hp1 / d1
            rx, ry = v0x * rp0 + v0y * rp1, v0y * rp0 - v0x * rp1
            if rx != 0.0 or ry != 0.0:
                th = math.atan2(ry, rx)
                cost = _circle_cost(a, b, c, h0, h1, th)
                if cost < best_cost:
                    best, best_cost = th, cost
    # Newton steps on f(theta) = r^T S r - 2 h^T r.
    ha = 0.5 * (a - c)
    theta = best
    for _ in range(3):
        c1, sn1 = math.cos(theta), math.sin(theta)
        c2, sn2 = math.cos(2 * theta), math.sin(2 * theta)
        g1 = -2 * ha * sn2 + 2 * b * c2 + 2 * h0 * sn1 - 2 * h1 * c1
        g2 = -4 * ha * c2 - 4 * b * sn2 + 2 * h0 * c1 + 2 * h1 * sn1
        if g2 <= 0:
            break
        step = g1 / g2
        theta -= step
        if abs(step) < 1e-15:
            break
    return theta


@njit(cache=True)
def solve_point_to_line(
    source: FloatArray, src: IntArray, q: FloatArray, n: FloatArray, w: FloatArray
) -> tuple[FloatArray, bool]:
    """Exact minimiser of sum w (n^T (R p + t - q))^2 over (t, theta) with p = source[src]: the compiled
    ``point_to_line.solve_point_to_line`` (same derivation, moments summed pair by pair)."""
    m00 = m01 = m02 = m03 = m11 = m12 = m13 = m22 = m23 = m33 = 0.0
    g0 = g1 = g2 = g3 = 0.0
    for k in range(src.size):
        px, py = source[src[k], 0], source[src[k], 1]
        nx, ny = n[k, 0], n[k, 1]
        a0, a1, a2, a3 = nx, ny, nx * px + ny * py, ny * px - nx * py
        bk = nx * q[k, 0] + ny * q[k, 1]
        wk = w[k]
        m00 += wk * a0 * a0
        m01 += wk * a0 * a1
        m02 += wk * a0 * a2
        m03 += wk * a0 * a3
        m11 += wk * a1 * a1
        m12 += wk * a1 * a2
        m13 += wk * a1 * a3
        m22 += wk * a2 * a2
        m23 += wk * a2 * a3
        m33 += wk * a3 * a3
        g0 += wk * a0 * bk
        g1 += wk * a1 * bk
        g2 += wk * a2 * bk
        g3 += wk * a3 * bk
    s0, s1, v0x, v0y = _sym2_eig(m00, m01, m11)
    cutoff = 1e-12 * max(abs(s0), abs(s1), 1e-300)
    i0 = 1.0 / s0 if abs(s0) > cutoff else 0.0
    i1 = 1.0 / s1 if abs(s1) > cutoff else 0.0
    i00 = i0 * v0x * v0x + i1 * v0y * v0y
    i01 = (i0 - i1) * v0x * v0y
    i11 = i0 * v0y * v0y + i1 * v0x * v0x
    determined = s0 > 1e-10 * max(s1, 1e-300)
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
    T = np.eye(3)
    T[0, 0], T[0, 1], T[0, 2] = cr, -sr, i00 * u0 + i01 * u1
    T[1, 0], T[1, 1], T[1, 2] = sr, cr, i01 * u0 + i11 * u1
    return T, determined


# ----------------------------------------------------------------- PLICP on an ordered 2D target: the whole loop

# The 2D pipeline's front end and loop closure register a 180-beam scan onto a few-hundred-point ordered submap
# some 15,000 times per log: there the Python around the kernels above (one nearest pass, one pairing, one step per
# iteration, ~10 iterations) costs more than the kernels. ``plicp_loop`` runs ``icp._iterate``'s loop for that
# case in compiled code, on the same kernels in the same order (nearest cache, ``plicp_associate``,
# ``plane_residuals``, ``solve_point_to_line``) with the same stopping rules.

PLICP_LOOP_STATUS = ("converged", "max_iterations", "too_few_correspondences", "diverged")
"""The ``icp.Status`` values of ``plicp_loop``'s status codes 0..3."""
KERNEL_CODES = {"none": 0, "huber": 1, "cauchy": 2, "geman_mcclure": 3, "tukey": 4}
"""``kernels.kernel_weights``' names and their codes in ``plicp_loop``."""


@njit(cache=True)
def _kernel_weights(kernel: int, r: FloatArray, k: float) -> FloatArray:
    """``kernels.kernel_weights`` of the kernel with code ``kernel`` (:data:`KERNEL_CODES`), pair by pair."""
    w = np.empty(r.size)
    for i in range(r.size):
        a = abs(r[i])
        if kernel == 0:
            w[i] = 1.0
        elif kernel == 1:
            w[i] = 1.0 if a <= k else k / max(a, 1e-300)
        elif kernel == 2:
            w[i] = 1.0 / (1.0 + (a / k) ** 2)
        elif kernel == 3:
            w[i] = 1.0 / (1.0 + (a / k) ** 2) ** 2
        else:
            w[i] = (1.0 - (a / k) ** 2) ** 2 if a < k else 0.0
    return w


@njit(cache=True)
def _pairs_hash(src: IntArray, j1: IntArray, j2: IntArray) -> np.uint64:
    """FNV-1a over the pairs: the identity of a correspondence set (``Matches.key`` for the repeat rule)."""
    prime = np.uint64(1099511628211)
    h = (np.uint64(14695981039346656037) ^ np.uint64(src.size)) * prime
    for k in range(src.size):
        h = (h ^ np.uint64(src[k])) * prime
        h = (h ^ np.uint64(j1[k])) * prime
        h = (h ^ np.uint64(j2[k])) * prime
    return h


@njit(cache=True)
def plicp_loop(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, P: FloatArray, fwd_normal: FloatArray,
    fwd_length: FloatArray, source: FloatArray, T0: FloatArray, max_dist: float, slack: float, max_segment: float,
    kernel: int, kernel_scale: float, max_iterations: int, translation_tolerance: float, rotation_tolerance: float,
    min_correspondences: int, use_repeat: bool,
) -> tuple[FloatArray, int, int, int, int, int]:  # fmt: skip
    """``icp._iterate`` for PLICP on the ordered 2D target ``P`` (its tree arrays first, then its forward segments,
    ``TargetModel.forward_segments``) from ``T0`` (3x3): (T, iterations, status code, reason, period, pairs of the
    last association). ``reason``: 0 step below tolerance or the iteration limit, 1 a repeated correspondence set
    (``period`` iterations apart), 2 too few pairs, 3 every weight 0, 4 a non-finite step; it picks ``_iterate``'s
    message."""
    n = source.shape[0]
    src_w = np.empty((n, 2))
    anchor = np.empty((n, 2))
    idx = np.empty((n, NEAREST_CANDIDATES), np.intp)
    limits = np.empty((n, 2))
    out_d = np.empty(n)
    out_i = np.empty(n, np.intp)
    seen = np.empty(max_iterations, np.uint64)
    # The cache's rounding margin as NearestCache.empty sets it at the first query.
    scale = 1.0
    for i in range(P.shape[0]):
        scale = max(scale, abs(P[i, 0]), abs(P[i, 1]))
    T = T0.copy()
    for it in range(1, max_iterations + 1):
        c, s, tx, ty = T[0, 0], T[1, 0], T[0, 2], T[1, 2]
        for i in range(n):
            x, y = source[i, 0], source[i, 1]
            src_w[i, 0] = c * x - s * y + tx
            src_w[i, 1] = s * x + c * y + ty
            if it == 1:
                scale = max(scale, abs(src_w[i, 0]), abs(src_w[i, 1]))
        _nearest_serial(pts, perm, nodes, cut, P, src_w, anchor, idx, limits, max_dist, max_dist * slack,
                        1e-10 * scale, it == 1, out_d, out_i)  # fmt: skip
        src, j1, j2, _, q, nrm = plicp_associate(P, fwd_normal, fwd_length, src_w, out_d, out_i, max_segment)
        if src.size < min_correspondences:
            return T, it - 1, 2, 2, 0, src.size
        if use_repeat:
            key = _pairs_hash(src, j1, j2)
            for prev in range(it - 1):
                if seen[prev] == key:
                    return T, it - 1, 0, 1, it - (prev + 1), src.size
            seen[it - 1] = key
        w = _kernel_weights(kernel, plane_residuals(src_w, src, q, nrm), kernel_scale)
        if kernel != 0 and not np.any(w > 0):
            return T, it - 1, 2, 3, 0, src.size
        T_new, _ = solve_point_to_line(source, src, q, nrm, w)
        if not np.all(np.isfinite(T_new)):
            return T, it, 3, 4, 0, src.size
        # linearize.pose_delta in 2D
        dt = math.hypot(T_new[0, 2] - T[0, 2], T_new[1, 2] - T[1, 2])
        cos_d = T_new[0, 0] * T[0, 0] + T_new[0, 1] * T[0, 1]
        dr = abs(math.atan2(T_new[1, 0] * T[0, 0] + T_new[1, 1] * T[0, 1], cos_d))
        T = T_new
        if dt < translation_tolerance and dr < rotation_tolerance:
            return T, it, 0, 0, 0, src.size
    return T, max_iterations, 1, 0, 0, 0


# ------------------------------------------------------------------------------------------------- linear systems


@njit(cache=True, inline="always")
def _plane_block(
    source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n: FloatArray, w: FloatArray,
    start: int, stop: int, out: FloatArray,
) -> None:  # fmt: skip
    """out[:, :dof] += sum w J^T J and out[:, dof] -= sum w J^T r over pairs start..stop, J = [n, (R p) x n]
    (2D: [n, perp(R p) . n]) and r = n . (R p + t - q)."""
    D = source.shape[1]
    dof = out.shape[0]
    if D == 3:
        # The 27 sums in locals (registers) rather than in ``out`` (memory): the same additions in the same order.
        h00, h01, h02, h03, h04, h05, g0 = out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4], out[0, 5], out[0, 6]
        h11, h12, h13, h14, h15, g1 = out[1, 1], out[1, 2], out[1, 3], out[1, 4], out[1, 5], out[1, 6]
        h22, h23, h24, h25, g2 = out[2, 2], out[2, 3], out[2, 4], out[2, 5], out[2, 6]
        h33, h34, h35, g3 = out[3, 3], out[3, 4], out[3, 5], out[3, 6]
        h44, h45, g4 = out[4, 4], out[4, 5], out[4, 6]
        h55, g5 = out[5, 5], out[5, 6]
        for k in range(start, stop):
            i = src[k]
            p0, p1, p2 = source[i, 0], source[i, 1], source[i, 2]
            y0 = T[0, 0] * p0 + T[0, 1] * p1 + T[0, 2] * p2
            y1 = T[1, 0] * p0 + T[1, 1] * p1 + T[1, 2] * p2
            y2 = T[2, 0] * p0 + T[2, 1] * p1 + T[2, 2] * p2
            n0, n1, n2 = n[k, 0], n[k, 1], n[k, 2]
            r = n0 * (y0 + T[0, 3] - q[k, 0]) + n1 * (y1 + T[1, 3] - q[k, 1]) + n2 * (y2 + T[2, 3] - q[k, 2])
            j0, j1, j2 = n0, n1, n2
            j3, j4, j5 = y1 * n2 - y2 * n1, y2 * n0 - y0 * n2, y0 * n1 - y1 * n0
            wk = w[k]
            wa = wk * j0
            h00 += wa * j0
            h01 += wa * j1
            h02 += wa * j2
            h03 += wa * j3
            h04 += wa * j4
            h05 += wa * j5
            g0 -= wa * r
            wa = wk * j1
            h11 += wa * j1
            h12 += wa * j2
            h13 += wa * j3
            h14 += wa * j4
            h15 += wa * j5
            g1 -= wa * r
            wa = wk * j2
            h22 += wa * j2
            h23 += wa * j3
            h24 += wa * j4
            h25 += wa * j5
            g2 -= wa * r
            wa = wk * j3
            h33 += wa * j3
            h34 += wa * j4
            h35 += wa * j5
            g3 -= wa * r
            wa = wk * j4
            h44 += wa * j4
            h45 += wa * j5
            g4 -= wa * r
            wa = wk * j5
            h55 += wa * j5
            g5 -= wa * r
        out[0, 0], out[0, 1], out[0, 2], out[0, 3], out[0, 4], out[0, 5], out[0, 6] = h00, h01, h02, h03, h04, h05, g0
        out[1, 1], out[1, 2], out[1, 3], out[1, 4], out[1, 5], out[1, 6] = h11, h12, h13, h14, h15, g1
        out[2, 2], out[2, 3], out[2, 4], out[2, 5], out[2, 6] = h22, h23, h24, h25, g2
        out[3, 3], out[3, 4], out[3, 5], out[3, 6] = h33, h34, h35, g3
        out[4, 4], out[4, 5], out[4, 6] = h44, h45, g4
        out[5, 5], out[5, 6] = h55, g5
        return
    J = np.empty(6)
    for k in range(start, stop):
        i = src[k]
        p0, p1 = source[i, 0], source[i, 1]
        y0 = T[0, 0] * p0 + T[0, 1] * p1
        y1 = T[1, 0] * p0 + T[1, 1] * p1
        n0, n1 = n[k, 0], n[k, 1]
        r = n0 * (y0 + T[0, 2] - q[k, 0]) + n1 * (y1 + T[1, 2] - q[k, 1])
        J[0], J[1], J[2] = n0, n1, y0 * n1 - y1 * n0
        wk = w[k]
        for a in range(dof):
            wa = wk * J[a]
            for b in range(a, dof):
                out[a, b] += wa * J[b]
            out[a, dof] -= wa * r


@njit(cache=True, inline="always")
def _gicp_block(
    source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n_src: FloatArray, n_tgt: FloatArray,
    w: FloatArray, eps: float, start: int, stop: int, out: FloatArray, r_out: FloatArray,
) -> None:  # fmt: skip
    """GICP (Segal eq 2): out[:, :dof] += sum w J^T M J, out[:, dof] += sum w J^T M d over pairs start..stop, with
    d = q - (R p + t), J = d(R p + t)/d(dt, dtheta) and M = (C_q + R C_p R^T)^-1, each C the plane-regularized
    covariance I - (1 - eps) n n^T of its point (eigenvalues (eps, 1, 1) about the PCA normal n, as
    gicp.regularize_plane); r_out[k] = sqrt(d^T M d)."""
    D = source.shape[1]
    dof = out.shape[0]
    f = 1.0 - eps
    if D == 3:
        # In scalars, J = [I, -hat(y)] written out: each sum is the dense products' (the 2D code below) over the
        # non-zero terms of J in the dense order (the skipped terms are exact zeros, the others exact units):
        # the same bits in fewer operations.
        for k in range(start, stop):
            i = src[k]
            p0, p1, p2 = source[i, 0], source[i, 1], source[i, 2]
            s0, s1, s2 = n_src[i, 0], n_src[i, 1], n_src[i, 2]
            y0 = T[0, 0] * p0 + T[0, 1] * p1 + T[0, 2] * p2
            rn0 = T[0, 0] * s0 + T[0, 1] * s1 + T[0, 2] * s2
            dv0 = q[k, 0] - (y0 + T[0, 3])
            y1 = T[1, 0] * p0 + T[1, 1] * p1 + T[1, 2] * p2
            rn1 = T[1, 0] * s0 + T[1, 1] * s1 + T[1, 2] * s2
            dv1 = q[k, 1] - (y1 + T[1, 3])
            y2 = T[2, 0] * p0 + T[2, 1] * p1 + T[2, 2] * p2
            rn2 = T[2, 0] * s0 + T[2, 1] * s1 + T[2, 2] * s2
            dv2 = q[k, 2] - (y2 + T[2, 3])
            nt0, nt1, nt2 = n_tgt[k, 0], n_tgt[k, 1], n_tgt[k, 2]
            # C = C_q + R C_p R^T = 2 I - f (n_q n_q^T + (R n_p)(R n_p)^T); M = C^-1 by cofactors (SPD, eig >= 2 eps).
            c00 = 2.0 - f * (nt0 * nt0 + rn0 * rn0)
            c01 = -f * (nt0 * nt1 + rn0 * rn1)
            c02 = -f * (nt0 * nt2 + rn0 * rn2)
            c11 = 2.0 - f * (nt1 * nt1 + rn1 * rn1)
            c12 = -f * (nt1 * nt2 + rn1 * rn2)
            c22 = 2.0 - f * (nt2 * nt2 + rn2 * rn2)
            A_ = c11 * c22 - c12 * c12
            B_ = c02 * c12 - c01 * c22
            C_ = c01 * c12 - c02 * c11
            det = c00 * A_ + c01 * B_ + c02 * C_
            m00, m01, m02 = A_ / det, B_ / det, C_ / det
            m11, m12 = (c00 * c22 - c02 * c02) / det, (c01 * c02 - c00 * c12) / det
            m22 = (c00 * c11 - c01 * c01) / det
            m2 = dv0 * m00 * dv0
            m2 += dv0 * m01 * dv1
            m2 += dv0 * m02 * dv2
            m2 += dv1 * m01 * dv0
            m2 += dv1 * m11 * dv1
            m2 += dv1 * m12 * dv2
            m2 += dv2 * m02 * dv0
            m2 += dv2 * m12 * dv1
            m2 += dv2 * m22 * dv2
            r_out[k] = math.sqrt(max(m2, 0.0))
            wk = w[k]
            mj03 = m01 * -y2 + m02 * y1
            mj04 = m00 * y2 + m02 * -y0
            mj05 = m00 * -y1 + m01 * y0
            mj13 = m11 * -y2 + m12 * y1
            mj14 = m01 * y2 + m12 * -y0
            mj15 = m01 * -y1 + m11 * y0
            mj23 = m12 * -y2 + m22 * y1
            mj24 = m02 * y2 + m22 * -y0
            mj25 = m02 * -y1 + m12 * y0
            out[0, 6] += wk * (m00 * dv0 + m01 * dv1 + m02 * dv2)
            out[0, 0] += wk * m00
            out[1, 6] += wk * (m01 * dv0 + m11 * dv1 + m12 * dv2)
            out[0, 1] += wk * m01
            out[1, 1] += wk * m11
            out[2, 6] += wk * (m02 * dv0 + m12 * dv1 + m22 * dv2)
            out[0, 2] += wk * m02
            out[1, 2] += wk * m12
            out[2, 2] += wk * m22
            out[3, 6] += wk * (mj03 * dv0 + mj13 * dv1 + mj23 * dv2)
            out[0, 3] += wk * mj03
            out[1, 3] += wk * mj13
            out[2, 3] += wk * mj23
            out[3, 3] += wk * (-y2 * mj13 + y1 * mj23)
            out[4, 6] += wk * (mj04 * dv0 + mj14 * dv1 + mj24 * dv2)
            out[0, 4] += wk * mj04
            out[1, 4] += wk * mj14
            out[2, 4] += wk * mj24
            out[3, 4] += wk * (-y2 * mj14 + y1 * mj24)
            out[4, 4] += wk * (y2 * mj04 + -y0 * mj24)
            out[5, 6] += wk * (mj05 * dv0 + mj15 * dv1 + mj25 * dv2)
            out[0, 5] += wk * mj05
            out[1, 5] += wk * mj15
            out[2, 5] += wk * mj25
            out[3, 5] += wk * (-y2 * mj15 + y1 * mj25)
            out[4, 5] += wk * (y2 * mj05 + -y0 * mj25)
            out[5, 5] += wk * (-y1 * mj05 + y0 * mj15)
        return
    J = np.zeros((2, 3))
    MJ = np.empty((2, 3))
    M = np.empty((2, 2))
    y = np.empty(2)
    dv = np.empty(2)
    rn = np.empty(2)
    for k in range(start, stop):
        i = src[k]
        for a in range(2):
            s = 0.0
            t = 0.0
            for b in range(2):
                s += T[a, b] * source[i, b]
                t += T[a, b] * n_src[i, b]
            y[a] = s
            rn[a] = t
            dv[a] = q[k, a] - (s + T[a, 2])
        nt = n_tgt[k]
        c00 = 2.0 - f * (nt[0] * nt[0] + rn[0] * rn[0])
        c01 = -f * (nt[0] * nt[1] + rn[0] * rn[1])
        c11 = 2.0 - f * (nt[1] * nt[1] + rn[1] * rn[1])
        det = c00 * c11 - c01 * c01
        M[0, 0], M[1, 1], M[0, 1], M[1, 0] = c11 / det, c00 / det, -c01 / det, -c01 / det
        J[0, 0] = J[1, 1] = 1.0
        J[0, 2], J[1, 2] = -y[1], y[0]
        m2 = 0.0
        for a in range(2):
            for c in range(2):
                m2 += dv[a] * M[a, c] * dv[c]
        r_out[k] = math.sqrt(max(m2, 0.0))
        wk = w[k]
        for a in range(2):
            for b in range(dof):
                s = 0.0
                for c in range(2):
                    s += M[a, c] * J[c, b]
                MJ[a, b] = s
        for a in range(dof):
            for b in range(a, dof):
                s = 0.0
                for c in range(2):
                    s += J[c, a] * MJ[c, b]
                out[a, b] += wk * s
            s = 0.0
            for c in range(2):
                s += MJ[c, a] * dv[c]
            out[a, dof] += wk * s


@njit(cache=True)
def _system_block(
    method: int, source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n_src: FloatArray,
    n_tgt: FloatArray, w: FloatArray, eps: float, blk: int, parts: FloatArray, r_out: FloatArray,
) -> None:  # fmt: skip
    """Block blk (pairs blk * BLOCK ..) of a linear system into parts[blk]: point-to-plane (``method`` 0, the pairs'
    target normals ``n_tgt``) or GICP (1, also the source normals ``n_src`` per source row and r_out).

    Not inlined, on purpose: numba's parfor pass hoists the loop-invariant reads of an inlined body (``T[0, 3]``,
    ...) out of a prange loop whatever branch of the body they sit in, so a prange over the inlined blocks read the
    3D branch's entries of a 2D system's 3x3 transform, past its end. A call is opaque to that pass."""
    start = blk * BLOCK
    stop = min(start + BLOCK, src.size)
    if method == 0:
        _plane_block(source, T, src, q, n_tgt, w, start, stop, parts[blk])
    else:
        _gicp_block(source, T, src, q, n_src, n_tgt, w, eps, start, stop, parts[blk], r_out)


@njit(cache=True)
def _system_serial(
    method: int, source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n_src: FloatArray,
    n_tgt: FloatArray, w: FloatArray, eps: float, parts: FloatArray, r_out: FloatArray,
) -> None:  # fmt: skip
    for blk in range(parts.shape[0]):
        _system_block(method, source, T, src, q, n_src, n_tgt, w, eps, blk, parts, r_out)


@njit(cache=True, parallel=True)
def _system_parallel(
    method: int, source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n_src: FloatArray,
    n_tgt: FloatArray, w: FloatArray, eps: float, parts: FloatArray, r_out: FloatArray,
) -> None:  # fmt: skip
    for blk in prange(parts.shape[0]):
        _system_block(method, source, T, src, q, n_src, n_tgt, w, eps, blk, parts, r_out)


@njit(cache=True)
def _sum_blocks(parts: FloatArray) -> tuple[FloatArray, FloatArray]:
    """H (symmetric, from the upper triangles) and b from the block sums, added in block order."""
    dof = parts.shape[1]
    acc = np.zeros((dof, dof + 1))
    for blk in range(parts.shape[0]):
        for a in range(dof):
            for b in range(a, dof + 1):
                acc[a, b] += parts[blk, a, b]
    H = np.empty((dof, dof))
    for a in range(dof):
        for b in range(a, dof):
            H[a, b] = H[b, a] = acc[a, b]
    return H, acc[:, dof].copy()


def _parts(K: int, D: int) -> FloatArray:
    dof = 3 if D == 2 else 6
    return np.zeros((max((K + BLOCK - 1) // BLOCK, 1), dof, dof + 1))


def plane_system(
    source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n: FloatArray, w: FloatArray, n_threads: int
) -> tuple[FloatArray, FloatArray]:
    """Point-to-plane normal equations (H, g) = (sum w J^T J, -sum w J^T r): the step solves H delta = g."""
    parts = _parts(src.size, source.shape[1])
    run = _system_parallel if parallel_rows(src.size, n_threads) else _system_serial
    run(0, source, T, src, q, n, n, w, 0.0, parts, np.empty(0))
    return _sum_blocks(parts)


def gicp_system(
    source: FloatArray, T: FloatArray, src: IntArray, q: FloatArray, n_src: FloatArray, n_tgt: FloatArray,
    w: FloatArray, eps: float, n_threads: int,
) -> tuple[FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """GICP normal equations (H, b) = (sum w J^T M J, sum w J^T M d) and each pair's sqrt(d^T M d);
    ``n_src`` is indexed by source row, ``n_tgt`` by pair."""
    parts = _parts(src.size, source.shape[1])
    r = np.empty(src.size)
    run = _system_parallel if parallel_rows(src.size, n_threads) else _system_serial
    run(1, source, T, src, q, n_src, n_tgt, w, eps, parts, r)
    H, b = _sum_blocks(parts)
    return H, b, r


# ------------------------------------------------------ point-to-plane and GICP in 3D: the whole Gauss-Newton loop

# On KITTI-sized clouds (4,000 points, 6-8 iterations) the Python between the kernels above (transform, pairing,
# the 6x6 eigh, so3_exp, the pose change: some 20 calls per iteration) was 15-19 % of a registration and all of it
# serial. ``gauss_newton_loop`` runs ``icp._iterate``'s loop for these two methods in compiled code, on the same
# kernels (the nearest cache's blocks, ``pairs_from_nearest``, ``fastkd.normals_at``'s blocks, those of
# ``plane_system`` / ``gicp_system``) with the same parallel thresholds and the same stopping rules; its prange loops
# are its own (see ``fastkd.PRANGE_ONLY``).

LOOP_METHODS = {"point_to_plane": 0, "gicp": 1}
"""The methods ``gauss_newton_loop`` runs, and their codes there."""


@njit(cache=True)
def gauss_newton_step(H: FloatArray, g: FloatArray, T: FloatArray, rcond: float = 1e-12) -> FloatArray:
    """``linearize.apply_increment(T, linearize.solve_normal_equations(H, g, rcond))`` in 3D: the minimum-norm
    solution of H delta = g (eigen-directions below rcond times the largest left unchanged), then t += dt and
    R = Exp(dtheta) R (Rodrigues, with se3._sinc_terms' forms)."""
    evals, evecs = np.linalg.eigh(H)
    cutoff = rcond * max(evals[5], 0.0)
    delta = np.zeros(6)
    for c in range(6):
        if evals[c] > cutoff:
            s = 0.0
            for a in range(6):
                s += evecs[a, c] * g[a]
            s /= evals[c]
            for a in range(6):
                delta[a] += evecs[a, c] * s
    w0, w1, w2 = delta[3], delta[4], delta[5]
    theta = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if theta < 1e-150:
        A, B = 1.0, 0.5
    else:
        A = math.sin(theta) / theta
        h = math.sin(theta / 2.0) / theta
        B = 2.0 * h * h
    # Exp(w) = I + A [w]x + B [w]x^2, with [w]x^2 = w w^T - |w|^2 I.
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    KK = _product3(K, K, False)
    Rd = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            Rd[a, b] = (1.0 if a == b else 0.0) + A * K[a, b] + B * KK[a, b]
    out = np.eye(4)
    out[:3, :3] = _product3(Rd, T, False)
    for a in range(3):
        out[a, 3] = T[a, 3] + delta[a]
    return out


@njit(cache=True, inline="always")
def _product3(A: FloatArray, B: FloatArray, transpose: bool) -> FloatArray:
    """A[:3, :3] @ B[:3, :3] (B^T with ``transpose``), each entry summed in index order."""
    out = np.empty((3, 3))
    for a in range(3):
        for b in range(3):
            s = 0.0
            for c in range(3):
                s += A[a, c] * (B[b, c] if transpose else B[c, b])
            out[a, b] = s
    return out


@njit(cache=True)
def pose_delta_3d(T_new: FloatArray, T_old: FloatArray) -> tuple[float, float]:
    """``linearize.pose_delta`` in 3D: |t_new - t_old| and the angle of R_new R_old^T (atan2 of the skew part's
    norm and the trace's cosine, as se3.rotation_angle)."""
    e0, e1, e2 = T_new[0, 3] - T_old[0, 3], T_new[1, 3] - T_old[1, 3], T_new[2, 3] - T_old[2, 3]
    R = _product3(T_new, T_old, True)
    cos_d = (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0
    s0, s1, s2 = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    return math.sqrt(e0 * e0 + e1 * e1 + e2 * e2), math.atan2(math.sqrt(s0 * s0 + s1 * s1 + s2 * s2) / 2.0, cos_d)


@njit(cache=True, parallel=PRANGE_ONLY)
def gauss_newton_loop(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, P: FloatArray, known: NDArray[np.bool_],
    store: FloatArray, normal_neighbors: int, source: FloatArray, n_src: FloatArray, T0: FloatArray, method: int,
    eps: float, max_dist: float, bound: float, margin: float, anchor: FloatArray, idx: IntArray, limits: FloatArray,
    kernel: int, kernel_scale: float, max_iterations: int, translation_tolerance: float, rotation_tolerance: float,
    min_correspondences: int, parallel: bool,
) -> tuple[FloatArray, int, int, int, int]:  # fmt: skip
    """``icp._iterate`` for point-to-plane (``method`` 0) or GICP (1, source normals ``n_src`` per source row) on
    the 3D target ``P`` (its tree arrays first; ``known`` / ``store``: its lazily filled normals over
    ``normal_neighbors`` points, as ``fastkd.normals_at`` fills them) from ``T0``: (T, iterations, status code,
    reason, pairs of the last association), codes as :func:`plicp_loop`'s (no repeat rule: these are Gauss-Newton
    methods). The nearest cache (``anchor``, ``idx``, ``limits``, ``bound``, ``margin``: a ``NearestCache``'s
    arrays, filled here) is searched afresh at the first iteration. ``parallel``: threads allowed; each batch then
    runs its blocks in parallel from ``fastkd.MIN_PARALLEL_ROWS`` rows, as the kernels' Python wrappers decide (the
    same blocks either way: the same bits)."""
    n = source.shape[0]
    out_d = np.empty(n)
    out_i = np.empty(n, np.intp)
    T = T0.copy()
    for it in range(1, max_iterations + 1):
        src_w = transform_points(source, T)
        fresh = it == 1
        if parallel and n >= MIN_PARALLEL_ROWS:
            for blk in prange(n_blocks(n)):
                _nearest_block(pts, perm, nodes, cut, P, src_w, blk, anchor, idx, limits, max_dist, bound, margin,
                               fresh, out_d, out_i)  # fmt: skip
        else:
            for blk in range(n_blocks(n)):
                _nearest_block(pts, perm, nodes, cut, P, src_w, blk, anchor, idx, limits, max_dist, bound, margin,
                               fresh, out_d, out_i)  # fmt: skip
        src, tgt, dist, q = pairs_from_nearest(P, out_d, out_i)
        K = src.size
        if K < min_correspondences:
            return T, it - 1, 2, 2, K
        par = parallel and K >= MIN_PARALLEL_ROWS
        if par:  # fastkd.normals_at: the new rows first, in parallel when there are many
            new = _unknown_rows(tgt, known)
            if new.size:
                fresh_n = np.empty((new.size, 3))
                if new.size >= MIN_PARALLEL_ROWS:
                    for blk in prange(n_blocks(new.size)):
                        _normals_block(P, pts, nodes, cut, new, normal_neighbors, blk, fresh_n)
                else:
                    for blk in range(n_blocks(new.size)):
                        _normals_block(P, pts, nodes, cut, new, normal_neighbors, blk, fresh_n)
                for r in range(new.size):
                    for d in range(3):
                        store[new[r], d] = fresh_n[r, d]
        nrm = _normals_at(P, pts, nodes, cut, tgt, normal_neighbors, known, store)
        if kernel != 0:
            # The method's residuals (PointToPlane.residuals, Gicp.residuals) under the robust kernel.
            w = _kernel_weights(kernel, plane_residuals(src_w, src, q, nrm) if method == 0 else dist, kernel_scale)
            if not np.any(w > 0):
                return T, it - 1, 2, 3, K
        else:
            w = np.ones(K)
        n_parts = max((K + BLOCK - 1) // BLOCK, 1)
        parts = np.zeros((n_parts, 6, 7))
        r_out = np.empty(K)
        if par:
            for blk in prange(n_parts):
                _system_block(method, source, T, src, q, n_src, nrm, w, eps, blk, parts, r_out)
        else:
            for blk in range(n_parts):
                _system_block(method, source, T, src, q, n_src, nrm, w, eps, blk, parts, r_out)
        H, g = _sum_blocks(parts)
        T_new = gauss_newton_step(H, g, T)
        if not np.all(np.isfinite(T_new)):
            return T, it, 3, 4, K
        dt, dr = pose_delta_3d(T_new, T)
        T = T_new
        if dt < translation_tolerance and dr < rotation_tolerance:
            return T, it, 0, 0, K
    return T, max_iterations, 1, 0, 0


def warm_up(n_threads: int = 2) -> None:
    """Compile (or load from the cache) every kernel here and in ``spatial.fastkd``, 2D and 3D, serial and
    parallel, so that the first registration does not pay it."""
    from icpslam.spatial import fastkd  # lazy: only to warm its kernels too

    fastkd.warm_up(n_threads)
    rng = np.random.default_rng(0)
    threads = (1, max(2, n_threads))
    for D in (2, 3):
        K = MIN_PARALLEL_ROWS
        P = rng.normal(size=(K, D))
        tree = FastKDTree(P)
        cache = NearestCache.empty(tree, P, 1.0, 1.1)
        src = np.arange(K)
        nrm = np.tile(np.eye(D)[-1], (K, 1))
        for t in threads:
            cache.query(tree, P, True, t)
            plane_system(P, np.eye(D + 1), src, P, nrm, np.ones(K), t)
            gicp_system(P, np.eye(D + 1), src, P, nrm, nrm, np.ones(K), 1e-3, t)
        if D == 3:  # the whole 3D loop (one compilation covers both methods, serial and parallel)
            nn = NearestCache.empty(tree, P, 1.0, 1.1)
            gauss_newton_loop(*tree.arrays, P, np.zeros(K, np.bool_), np.zeros_like(P), 10, P, nrm, np.eye(4), 0, 1e-3,
                              1.0, nn.bound, nn.margin, nn.anchor, nn.idx, nn.limits, 1, 0.1, 2, 1e-6,
                              1e-6, 6, True)  # fmt: skip
            # Its steps too, for direct callers: loaded with the loop from the cache, they are not loaded for Python.
            pose_delta_3d(gauss_newton_step(np.eye(6), np.zeros(6), np.eye(4)), np.eye(4))
    P2 = np.column_stack([np.cos(np.linspace(0, 3, 50)), np.sin(np.linspace(0, 3, 50))])
    seg = P2[1:] - P2[:-1]
    length = np.sqrt((seg**2).sum(1))
    m = plicp_associate(P2, np.column_stack([-seg[:, 1], seg[:, 0]]) / length[:, None], length, P2,
                        np.zeros(50), np.arange(50), 1.0)  # fmt: skip
    solve_point_to_line(P2, m[0], m[4], m[5], np.ones(m[0].size))
    normal, length = np.column_stack([-seg[:, 1], seg[:, 0]]) / length[:, None], length
    plicp_loop(*FastKDTree(P2).arrays, P2, normal, length, P2, np.eye(3), 0.3, 1.1, 1.0, 2, 0.05, 5, 1e-6, 1e-6, 10,
               True)  # fmt: skip
