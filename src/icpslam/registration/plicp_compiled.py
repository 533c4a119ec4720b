"""The PLICP iteration for an ordered 2D target, compiled with numba: the front end's and loop closure's inner loop.

This is the iteration of :func:`icpslam.registration.icp._iterate` with :class:`~icpslam.registration.point_to_line.
PointToLine` and ``ordered_target=True`` (Censi 2008: closest target point, the closer of its neighbouring beams as
the line's second point, the closed-form minimizer of eq 8 from :func:`~icpslam.registration.point_to_line.
solve_point_to_line`), step for step and with the same stopping rules, in compiled code: the NumPy version spends
most of its time in the overhead of small array operations (about 1.7 ms per iteration for a 180-point scan on a
700-point submap, against some 20 us here). The nearest target point is found exactly (strictly within the
correspondence distance) on a uniform grid of that cell size instead of a KD-tree; everything after the iteration
(fitness, degeneracy, covariance) stays in :func:`~icpslam.registration.icp._finish`.

``register`` picks this path by itself when the configuration allows it (see :func:`supported`); the tests check
that both paths give the same registrations. Compiled functions are cached on disk (``cache=True``): the compile
cost is paid once per machine, later imports load the machine code.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.typing import NDArray

from icpslam.registration.config import RegistrationConfig

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

KERNELS = {"none": 0, "huber": 1, "cauchy": 2, "geman_mcclure": 3, "tukey": 4}
"""Kernel names (see :mod:`icpslam.registration.kernels`) and their codes here."""

# Status codes returned by run(): the order of the names in STATUS.
STATUS = ("converged", "max_iterations", "too_few_correspondences", "diverged")
_CONVERGED, _MAX_ITERATIONS, _TOO_FEW, _DIVERGED = 0, 1, 2, 3
# Why the iteration stopped, for the message: tolerance, repeated set, too few pairs, zero weights, non-finite.
REASONS = ("step below tolerance", "correspondence set repeated", "too few pairs", "zero weights", "non-finite")


def supported(config: RegistrationConfig, dim: int) -> bool:
    """Whether ``config`` on ``dim``-D clouds is the iteration compiled here (else the NumPy path runs)."""
    return (
        config.compiled
        and dim == 2
        and config.method == "point_to_line"
        and config.ordered_target
        and not config.pyramid_voxel_sizes
        and not config.reject_duplicates
        and config.trim_fraction >= 1.0
        and config.kernel in KERNELS
    )


@njit(cache=True)
def _bbox(P: FloatArray) -> tuple[float, float, float, float]:
    """(x min, y min, x max, y max) of (N, 2) points, N >= 1."""
    x0, y0 = P[0, 0], P[0, 1]
    x1, y1 = x0, y0
    for i in range(P.shape[0]):
        x0 = min(x0, P[i, 0])
        y0 = min(y0, P[i, 1])
        x1 = max(x1, P[i, 0])
        y1 = max(y1, P[i, 1])
    return x0, y0, x1, y1


@njit(cache=True)
def build_grid(P: FloatArray, cell: float) -> tuple[float, float, int, int, IntArray, IntArray]:
    """Bucket the target points on a uniform grid of ``cell``: (x0, y0, nx, ny, start, items); the points of cell
    (ix, iy) are ``items[start[iy * nx + ix] : start[iy * nx + ix + 1]]``, in row order."""
    m = P.shape[0]
    x0, y0, x1, y1 = _bbox(P)
    nx = int((x1 - x0) / cell) + 1
    ny = int((y1 - y0) / cell) + 1
    key = np.empty(m, dtype=np.int64)
    count = np.zeros(nx * ny + 1, dtype=np.int64)
    for i in range(m):
        ix = min(int((P[i, 0] - x0) / cell), nx - 1)
        iy = min(int((P[i, 1] - y0) / cell), ny - 1)
        key[i] = iy * nx + ix
        count[key[i] + 1] += 1
    start = np.cumsum(count)
    fill = start[:-1].copy()
    items = np.empty(m, dtype=np.int64)
    for i in range(m):
        items[fill[key[i]]] = i
        fill[key[i]] += 1
    return x0, y0, nx, ny, start, items


# Rows are searched a little beyond the correspondence distance (as correspondences._NearestCache does), so that a
# row with no target point in reach stays known as such while it moves by less than the slack.
SEARCH_SLACK = 1.1


@njit(cache=True)
def _nearest_two(
    px: float, py: float, P: FloatArray, x0: float, y0: float, nx: int, ny: int, cell: float,
    start: IntArray, items: IntArray, bound2: float,
) -> tuple[int, float, float]:  # fmt: skip
    """Index and squared distance of the nearest target point strictly within sqrt(bound2), and the squared
    distance of the second nearest (bound2 when there is none); (-1, inf, bound2) for no point. The grid's
    ``cell`` is at least sqrt(bound2), so the 3 x 3 cells around the query hold every candidate. Ties go to the
    lower index."""
    fx = (px - x0) / cell
    fy = (py - y0) / cell
    if fx < -1.0 or fy < -1.0 or fx >= nx + 1.0 or fy >= ny + 1.0:
        return -1, np.inf, bound2
    cx = int(np.floor(fx))
    cy = int(np.floor(fy))
    best = -1
    d1 = bound2
    d2nd = bound2
    for iy in range(max(cy - 1, 0), min(cy + 2, ny)):
        for ix in range(max(cx - 1, 0), min(cx + 2, nx)):
            k = iy * nx + ix
            for s in range(start[k], start[k + 1]):
                j = items[s]
                dx = px - P[j, 0]
                dy = py - P[j, 1]
                d2 = dx * dx + dy * dy
                if d2 < d1 or (d2 == d1 and best >= 0 and j < best):
                    d2nd = d1
                    best = j
                    d1 = d2
                elif d2 < d2nd:
                    d2nd = d2
    if best < 0:
        return -1, np.inf, bound2
    return best, d1, d2nd


@njit(cache=True)
def associate(
    source: FloatArray, T: FloatArray, P: FloatArray, fwd_normal: FloatArray, fwd_length: FloatArray,
    grid: tuple[float, float, int, int, IntArray, IntArray], max_dist: float, max_seg: float, cache: FloatArray,
    cache_idx: IntArray, src_idx: IntArray, j1: IntArray, j2: IntArray, dist: FloatArray, normal: FloatArray,
    resid: FloatArray,
) -> int:  # fmt: skip
    """PLICP pairs of ``source`` at ``T`` (3x3) on the ordered target ``P`` (bucketed by :func:`build_grid` with
    cells of ``SEARCH_SLACK * max_dist``), written into the output arrays (the accepted pairs first, in source
    order); returns their number (see ``PointToLine.associate``).

    The nearest target point of each row is cached as ``correspondences._NearestCache`` does: ``cache`` (N, 4)
    holds the row's position at its last search, the square of how far (times two) it may move with that answer
    still exact (negative: search again) and the rounding margin; ``cache_idx`` (N,) the answer (-1: none within
    the slack).
    """
    x0, y0, nx, ny, start, items = grid
    n_t = P.shape[0]
    c, s_, tx = T[0, 0], T[0, 1], T[0, 2]
    s2, c2, ty = T[1, 0], T[1, 1], T[1, 2]
    max_d2 = max_dist * max_dist
    bound = SEARCH_SLACK * max_dist
    k = 0
    for i in range(source.shape[0]):
        qx = source[i, 0] * c + source[i, 1] * s_ + tx
        qy = source[i, 0] * s2 + source[i, 1] * c2 + ty
        mx = qx - cache[i, 0]
        my = qy - cache[i, 1]
        if 4.0 * (mx * mx + my * my) >= cache[i, 2]:
            jn, d1, d2nd = _nearest_two(qx, qy, P, x0, y0, nx, ny, bound, start, items, bound * bound)
            limit = math.sqrt(d2nd) - math.sqrt(d1) if jn >= 0 else 2.0 * (bound - max_dist)
            limit -= 2.0 * cache[i, 3]
            cache[i, 0] = qx
            cache[i, 1] = qy
            cache[i, 2] = limit * limit if limit > 0 else -1.0
            cache_idx[i] = jn
        j = cache_idx[i]
        if j < 0:
            continue
        dx = qx - P[j, 0]
        dy = qy - P[j, 1]
        d2 = dx * dx + dy * dy
        if not d2 < max_d2:
            continue
        lo = max(j - 1, 0)
        hi = min(j + 1, n_t - 1)
        d_lo = math.sqrt((P[lo, 0] - qx) ** 2 + (P[lo, 1] - qy) ** 2)
        d_hi = math.sqrt((P[hi, 0] - qx) ** 2 + (P[hi, 1] - qy) ** 2)
        jj = lo if (lo != j and (d_lo <= d_hi or hi == j)) else hi
        if jj == j:
            continue
        first = min(j, jj)
        length = fwd_length[first]
        if not (length > 0 and length <= max_seg):
            continue
        sign = -1.0 if jj < j else 1.0
        nxv = sign * fwd_normal[first, 0]
        nyv = sign * fwd_normal[first, 1]
        src_idx[k] = i
        j1[k] = j
        j2[k] = jj
        dist[k] = math.sqrt(d2)
        normal[k, 0] = nxv
        normal[k, 1] = nyv
        resid[k] = nxv * dx + nyv * dy
        k += 1
    return k


@njit(cache=True)
def _weights(kernel: int, r: FloatArray, n: int, scale: float, w: FloatArray) -> None:
    for i in range(n):
        a = abs(r[i])
        if kernel == 0:
            w[i] = 1.0
        elif kernel == 1:
            w[i] = 1.0 if a <= scale else scale / max(a, 1e-300)
        elif kernel == 2:
            w[i] = 1.0 / (1.0 + (a / scale) ** 2)
        elif kernel == 3:
            w[i] = 1.0 / (1.0 + (a / scale) ** 2) ** 2
        else:
            w[i] = (1.0 - (a / scale) ** 2) ** 2 if a < scale else 0.0


@njit(cache=True)
def _sym2_eig(a: float, b: float, c: float) -> tuple[float, float, float, float]:
    """Closed-form eigen-decomposition of the symmetric 2x2 [[a, b], [b, c]]: (s0 <= s1, unit eigenvector of s0)
    (scalar arithmetic: these 2x2 problems run every iteration)."""
    mid = 0.5 * (a + c)
    rad = math.hypot(0.5 * (a - c), b)
    phi = 0.5 * math.atan2(2.0 * b, a - c)
    return mid - rad, mid + rad, -math.sin(phi), math.cos(phi)


@njit(cache=True)
def _pinv_sym2(a: float, b: float, c: float) -> tuple[float, float, float]:
    """Pseudo-inverse (entries xx, xy, yy) of the symmetric 2x2 [[a, b], [b, c]], eigenvalues below 1e-12 times
    the largest |eigenvalue| treated as zero."""
    s0, s1, v0x, v0y = _sym2_eig(a, b, c)
    cutoff = 1e-12 * max(abs(s0), abs(s1), 1e-300)
    i0 = 1.0 / s0 if abs(s0) > cutoff else 0.0
    i1 = 1.0 / s1 if abs(s1) > cutoff else 0.0
    return i0 * v0x * v0x + i1 * v0y * v0y, (i0 - i1) * v0x * v0y, i0 * v0y * v0y + i1 * v0x * v0x


@njit(cache=True)
def _circle_cost(a: float, b: float, c: float, h0: float, h1: float, theta: float) -> float:
    """r^T S r - 2 h^T r at r = (cos theta, sin theta), S = [[a, b], [b, c]]."""
    x, y = math.cos(theta), math.sin(theta)
    return a * x * x + 2.0 * b * x * y + c * y * y - 2.0 * (h0 * x + h1 * y)


@njit(cache=True)
def _minimize_on_circle(a: float, b: float, c: float, h0: float, h1: float) -> float:
    """argmin over theta of r^T S r - 2 h^T r, r = (cos theta, sin theta), S = [[a, b], [b, c]] (Censi's appendix).

    The Lagrange condition (S - lambda I) r = h with |r| = 1 is a quartic in lambda, solved as the eigenvalues of its
    companion matrix; each real root gives a candidate r, and the eigen-directions of S cover the hard case (h
    orthogonal to the smallest eigenvector). The best candidate is polished by Newton steps on f(theta) = const +
    ha cos 2t + b sin 2t - 2 h0 cos t - 2 h1 sin t (f' and f'' in closed form).
    """
    s0, s1, v0x, v0y = _sym2_eig(a, b, c)
    hp0 = v0x * h0 + v0y * h1
    hp1 = v0y * h0 - v0x * h1
    e0, e1 = hp0 * hp0, hp1 * hp1
    p1 = -2.0 * (s0 + s1)
    p2 = s0 * s0 + s1 * s1 + 4.0 * s0 * s1 - e0 - e1
    p3 = -2.0 * s0 * s1 * (s0 + s1) + 2.0 * (e0 * s1 + e1 * s0)
    p4 = s0 * s0 * s1 * s1 - e0 * s1 * s1 - e1 * s0 * s0
    scale = max(abs(s1), abs(s0), abs(hp0), abs(hp1), 1e-300)
    best = math.nan
    best_cost = math.inf
    if math.isfinite(p1) and math.isfinite(p2) and math.isfinite(p3) and math.isfinite(p4):
        comp = np.zeros((4, 4))
        comp[0, 0], comp[0, 1], comp[0, 2], comp[0, 3] = -p1, -p2, -p3, -p4
        comp[1, 0] = 1.0
        comp[2, 1] = 1.0
        comp[3, 2] = 1.0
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
    for th in (math.atan2(v0y, v0x), math.atan2(-v0y, -v0x)):
        cost = _circle_cost(a, b, c, h0, h1, th)
        if cost < best_cost:
            best, best_cost = th, cost
    theta = best
    ha = 0.5 * (a - c)
    for _ in range(3):
        c1, sn1 = math.cos(theta), math.sin(theta)
        c2, sn2 = math.cos(2 * theta), math.sin(2 * theta)
        d1 = -2 * ha * sn2 + 2 * b * c2 + 2 * h0 * sn1 - 2 * h1 * c1
        d2 = -4 * ha * c2 - 4 * b * sn2 + 2 * h0 * c1 + 2 * h1 * sn1
        if d2 <= 0:
            break
        step = d1 / d2
        theta -= step
        if abs(step) < 1e-15:
            break
    return theta


@njit(cache=True)
def _solve(
    source: FloatArray, P: FloatArray, src_idx: IntArray, j1: IntArray, normal: FloatArray, w: FloatArray, n: int
) -> FloatArray:
    """The closed-form minimizer of sum w (n^T (R p + t - q))^2 (``point_to_line.solve_point_to_line``)."""
    M = np.zeros((4, 5))
    a = np.empty(5)
    for k in range(n):
        p0, p1 = source[src_idx[k], 0], source[src_idx[k], 1]
        q0, q1 = P[j1[k], 0], P[j1[k], 1]
        n0, n1 = normal[k, 0], normal[k, 1]
        a[0], a[1] = n0, n1
        a[2] = n0 * p0 + n1 * p1
        a[3] = n1 * p0 - n0 * p1
        a[4] = n0 * q0 + n1 * q1
        wk = w[k]
        for r in range(4):
            war = wk * a[r]
            for col in range(r, 5):
                M[r, col] += war * a[col]
    return closed_form_pose(M)


@njit(cache=True)
def closed_form_pose(M: FloatArray) -> FloatArray:
    """The minimizing transform (3x3) from M (4 x 5, upper triangle used): M[:, :4] = sum w a a^T and
    M[:, 4] = sum w a b, with a_i = [n_x, n_y, n . p, n x p], b_i = n . q, so that n^T (R p + t) = a_i .
    (t_x, t_y, cos, sin).

    t*(r) = M11^-1 (g1 - M12 r); substituting it gives r^T S r - 2 h^T r + const, with S = M22 - M12^T M11^-1 M12
    and h = g2 - M12^T M11^-1 g1 (M11 = [[m00, m01], [m01, m11]], M12 = [[m02, m03], [m12, m13]]), minimized on the
    unit circle (:func:`_minimize_on_circle`). K = M11^-1 M12, k = M11^-1 g1.
    """
    m00, m01, m02, m03, g0 = M[0, 0], M[0, 1], M[0, 2], M[0, 3], M[0, 4]
    m11, m12, m13, g1 = M[1, 1], M[1, 2], M[1, 3], M[1, 4]
    m22, m23, g2 = M[2, 2], M[2, 3], M[2, 4]
    m33, g3 = M[3, 3], M[3, 4]
    i00, i01, i11 = _pinv_sym2(m00, m01, m11)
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
    return T


@njit(cache=True)
def _set_hash(src_idx: IntArray, j1: IntArray, j2: IntArray, n: int) -> np.uint64:
    """FNV-1a over the pairs: the identity of a correspondence set."""
    h = np.uint64(14695981039346656037)
    prime = np.uint64(1099511628211)
    h ^= np.uint64(n)
    h *= prime
    for k in range(n):
        for v in (src_idx[k], j1[k], j2[k]):
            h ^= np.uint64(v)
            h *= prime
    return h


@njit(cache=True)
def run(
    source: FloatArray, P: FloatArray, fwd_normal: FloatArray, fwd_length: FloatArray, T0: FloatArray,
    max_dist: float, max_seg: float, kernel: int, kernel_scale: float, max_iterations: int,
    translation_tolerance: float, rotation_tolerance: float, min_correspondences: int, use_repeat: bool,
) -> tuple[
    FloatArray, int, int, int, int, int, IntArray, IntArray, IntArray, FloatArray, FloatArray, FloatArray
]:  # fmt: skip
    """The ICP loop from ``T0``; returns (T, iterations, status, reason, period, pairs, ...): ``period`` of a
    repeated correspondence set, ``pairs`` the number of pairs of the association at the final T and then its
    arrays (source rows, target rows, second target rows, distances, normals, residuals), first ``pairs`` rows
    valid."""
    n = source.shape[0]
    grid = build_grid(P, SEARCH_SLACK * max_dist)
    # Far above the rounding error of the distances, far below any useful distance (as _NearestCache).
    scale = max(np.abs(P).max(), np.abs(source).max() + abs(T0[0, 2]) + abs(T0[1, 2]), 1.0)
    cache = np.empty((n, 4))
    cache[:, 0] = 0.0
    cache[:, 1] = 0.0
    cache[:, 2] = -1.0
    cache[:, 3] = 1e-10 * scale
    cache_idx = np.full(n, -1, dtype=np.int64)
    src_idx = np.empty(n, dtype=np.int64)
    j1 = np.empty(n, dtype=np.int64)
    j2 = np.empty(n, dtype=np.int64)
    dist = np.empty(n)
    normal = np.empty((n, 2))
    resid = np.empty(n)
    w = np.empty(n)
    seen = np.empty(max_iterations, dtype=np.uint64)
    T = T0.copy()
    status, reason, iterations = _MAX_ITERATIONS, 0, max_iterations
    period = 0
    for it in range(1, max_iterations + 1):
        k = associate(
            source, T, P, fwd_normal, fwd_length, grid, max_dist, max_seg, cache, cache_idx, src_idx, j1, j2, dist,
            normal, resid,
        )  # fmt: skip
        if k < min_correspondences:
            status, reason, iterations = _TOO_FEW, 2, it - 1
            break
        if use_repeat:
            key = _set_hash(src_idx, j1, j2, k)
            period = 0
            for q in range(it - 1):
                if seen[q] == key:
                    period = it - (q + 1)
            if period > 0:
                status, reason, iterations = _CONVERGED, 1, it - 1
                break
            seen[it - 1] = key
        _weights(kernel, resid, k, kernel_scale, w)
        positive = False
        for q in range(k):
            if w[q] > 0:
                positive = True
        if not positive:
            status, reason, iterations = _TOO_FEW, 3, it - 1
            break
        T_new = _solve(source, P, src_idx, j1, normal, w, k)
        if not np.all(np.isfinite(T_new)):
            status, reason, iterations = _DIVERGED, 4, it
            break
        dt = math.hypot(T_new[0, 2] - T[0, 2], T_new[1, 2] - T[1, 2])
        r10 = T_new[1, 0] * T[0, 0] + T_new[1, 1] * T[0, 1]
        r00 = T_new[0, 0] * T[0, 0] + T_new[0, 1] * T[0, 1]
        dr = abs(math.atan2(r10, r00))
        T = T_new
        if dt < translation_tolerance and dr < rotation_tolerance:
            status, reason, iterations = _CONVERGED, 0, it
            break
    k = associate(
        source, T, P, fwd_normal, fwd_length, grid, max_dist, max_seg, cache, cache_idx, src_idx, j1, j2, dist,
        normal, resid,
    )  # fmt: skip
    return T, iterations, status, reason, period, k, src_idx, j1, j2, dist, normal, resid


@njit(cache=True)
def knn_normals(P: FloatArray, rows: IntArray, k: int) -> FloatArray:
    """PCA normals (smallest-eigenvalue eigenvector of the covariance of the ``k`` nearest target points, the point
    itself included) of the target points ``rows``: ``TargetModel.normals_at`` with an exact grid search instead of
    the KD-tree (only ties between equidistant neighbours may be broken differently)."""
    n = P.shape[0]
    kk = min(k, n)
    x0, y0, x1, y1 = _bbox(P)
    extent = max(x1 - x0, y1 - y0, 1e-9)
    # About four cells per point over the bounding box (rings of cells are searched outwards until the k-th
    # neighbour is closer than the unsearched cells), at least 1/4096 of the extent.
    cell = max(math.sqrt((x1 - x0 + 1e-9) * (y1 - y0 + 1e-9) / (4.0 * n)), extent / 4096.0)
    gx0, gy0, nx, ny, start, items = build_grid(P, cell)
    out = np.empty((rows.shape[0], 2))
    best_d = np.empty(kk)
    best_i = np.empty(kk, dtype=np.int64)
    for q in range(rows.shape[0]):
        j0 = rows[q]
        px, py = P[j0, 0], P[j0, 1]
        cx = min(int((px - gx0) / cell), nx - 1)
        cy = min(int((py - gy0) / cell), ny - 1)
        count = 0
        r = 0
        while True:
            for iy in range(cy - r, cy + r + 1):
                if iy < 0 or iy >= ny:
                    continue
                ring_row = iy == cy - r or iy == cy + r
                step = 1 if ring_row else 2 * r
                ix = cx - r
                while ix <= cx + r:
                    if 0 <= ix < nx:
                        c = iy * nx + ix
                        for s in range(start[c], start[c + 1]):
                            j = items[s]
                            d2 = (P[j, 0] - px) ** 2 + (P[j, 1] - py) ** 2
                            if count < kk:
                                pos = count
                                count += 1
                            elif d2 < best_d[kk - 1]:
                                pos = kk - 1
                            else:
                                continue
                            while pos > 0 and best_d[pos - 1] > d2:
                                best_d[pos] = best_d[pos - 1]
                                best_i[pos] = best_i[pos - 1]
                                pos -= 1
                            best_d[pos] = d2
                            best_i[pos] = j
                    if step == 0:
                        break
                    ix += step
            reach = r * cell
            if (count >= kk and best_d[kk - 1] <= reach * reach) or (r > nx and r > ny):
                break
            r += 1
        mx = 0.0
        my = 0.0
        for t in range(kk):
            mx += P[best_i[t], 0]
            my += P[best_i[t], 1]
        mx /= kk
        my /= kk
        a = 0.0
        b = 0.0
        c2 = 0.0
        for t in range(kk):
            dx = P[best_i[t], 0] - mx
            dy = P[best_i[t], 1] - my
            a += dx * dx
            b += dx * dy
            c2 += dy * dy
        _, _, vx, vy = _sym2_eig(a / kk, b / kk, c2 / kk)
        out[q, 0] = vx
        out[q, 1] = vy
    return out


@njit(cache=True)
def summary(
    source: FloatArray, T: FloatArray, src_idx: IntArray, normal: FloatArray, resid: FloatArray, pca: FloatArray,
    kernel: int, kernel_scale: float,
) -> tuple[FloatArray, float, float, FloatArray, FloatArray, FloatArray]:  # fmt: skip
    """The pieces ``icp._summarize`` needs at the solution, from the pairs (source rows, line normals, residuals)
    and the target's PCA normals at the matched rows: (kernel weights, their sum, sum w r^2, the point-to-line
    Hessian sum w J^T J with J = [n, perp(R p) . n] and the whitened residuals r sqrt(w)
    (``PointToLine.information``), the normalized point-to-plane Hessian of the degeneracy analysis
    (``degeneracy.analyse``: rotations about the pairs' centroid, scaled by their RMS radius))."""
    k = src_idx.shape[0]
    w = np.empty(k)
    _weights(kernel, resid, k, kernel_scale, w)
    c, s_, tx = T[0, 0], T[0, 1], T[0, 2]
    s2, c2, ty = T[1, 0], T[1, 1], T[1, 2]
    H = np.zeros((3, 3))
    rw = np.empty(k)
    sum_w = 0.0
    sum_wr2 = 0.0
    px = np.empty(k)
    py = np.empty(k)
    for i in range(k):
        x, y = source[src_idx[i], 0], source[src_idx[i], 1]
        rx = x * c + y * s_
        ry = x * s2 + y * c2
        px[i] = rx + tx
        py[i] = ry + ty
        n0, n1 = normal[i, 0], normal[i, 1]
        j = (n0, n1, rx * n1 - ry * n0)
        for a in range(3):
            for b in range(3):
                H[a, b] += w[i] * j[a] * j[b]
        rw[i] = resid[i] * math.sqrt(w[i])
        sum_w += w[i]
        sum_wr2 += w[i] * resid[i] * resid[i]
    H_deg = np.zeros((3, 3))
    if k > 0:
        mx = px.sum() / k
        my = py.sum() / k
        ss = 0.0
        for i in range(k):
            ss += (px[i] - mx) ** 2 + (py[i] - my) ** 2
        L = max(math.sqrt(ss / k), 1e-9)
        for i in range(k):
            n0, n1 = pca[i, 0], pca[i, 1]
            j = (n0, n1, ((px[i] - mx) * n1 - (py[i] - my) * n0) / L)
            for a in range(3):
                for b in range(3):
                    H_deg[a, b] += j[a] * j[b]
    return w, sum_w, sum_wr2, H, rw, H_deg
