"""Correlative scan matching with branch and bound: a global search over a window of poses, before ICP.

ICP converges only from a first guess inside its basin (a few tens of centimetres, a few degrees). After a long
loop the drift is larger, so loop closure (and global relocalization) first search a whole window of poses
exhaustively (Olson, "Real-time correlative scan matching", ICRA 2009), made fast with branch and bound over a
multi-resolution grid (Hess et al., "Real-time loop closure in 2D LIDAR SLAM", ICRA 2016, Sec. V):

- The target's points are rasterized on a grid of ``resolution`` and blurred into a likelihood field
  ``L = exp(-d^2 / (2 sigma^2))``, d the distance to the nearest target point (a Euclidean distance transform).
- A pose's score is the mean of ``L`` over the source points placed at that pose (0 outside the grid).
- Angles are searched in steps of ``resolution / r_max`` (the farthest source point then moves by one cell per
  step), translations in steps of one cell.
- ``G_h`` holds, at each cell, the maximum of ``L`` over the ``2^h x 2^h`` cells starting there. A node covering
  the translations ``[ix, ix + 2^h) x [iy, iy + 2^h)`` at one angle is bounded above by the mean of ``G_h`` at the
  points shifted by ``(ix, iy)``; the bound of a leaf (h = 0) is its score. Nodes whose bound is not above the best
  score found so far cannot contain a better pose and are pruned.

The search is depth-first (Hess et al. 2016, Algorithm 3), compiled with numba: the coarsest nodes of every
angle are scored and sorted, each node's four children are visited best bound first, and a node is pruned when its
bound does not exceed the best leaf found so far, so the first leaves reached give a real score to prune with. This
finds the exact maximum (``max_nodes`` bounds the work: a search that reaches it stops and reports it).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.fields import offsets_distance, stamp_max

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


class CorrelativeConfig(Config):
    """The coarse (correlative, branch-and-bound) search."""

    resolution: float = field(0.1, "Cell size of the likelihood grid (finest translation step)", "m", gt=0)
    sigma: float = field(0.1, "Spread of the likelihood field around target points", "m", gt=0)
    levels: int = field(5, "Branch-and-bound levels: the coarsest nodes span 2^(levels-1) cells", "levels", ge=1, le=12)
    max_points: int = field(100, "Source points used (evenly subsampled beyond this)", "points", ge=3)
    max_point_range: float = field(
        15.0, "Source points farther than this from the sensor are not used (sets the angular step)", "m", gt=0
    )
    min_angular_step: float = field(np.deg2rad(0.25), "Smallest angular step of the search", "rad", gt=0)
    max_nodes: int = field(
        2_000_000,
        "Most node bounds one search evaluates (a search that needs more stops there and reports truncated)",
        "nodes",
        ge=100,
    )


@dataclass(frozen=True, eq=False)
class LikelihoodGrid:
    """Likelihood field of a target and its max-pyramid: ``stack[h, iy, ix]`` (rows = y), float32."""

    origin: FloatArray
    """World (x, y) of the lower-left corner of cell (0, 0)."""
    resolution: float
    stack: NDArray[np.float32]
    """(levels, ny, nx): G_0 (the field) .. G_{levels-1}."""

    @property
    def levels(self) -> tuple[NDArray[np.float32], ...]:
        return tuple(self.stack)

    @property
    def shape(self) -> tuple[int, int]:
        _, ny, nx = self.stack.shape
        return int(ny), int(nx)


def likelihood_grid(
    points: FloatArray, resolution: float, sigma: float, levels: int, margin: float = 1.0
) -> LikelihoodGrid:
    """Rasterize target ``points`` (N, 2) and blur them into a likelihood field with a max-pyramid."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] == 0:
        raise InputError(f"likelihood grid needs (N, 2) target points, got shape {P.shape}")
    lo = P.min(0) - margin
    hi = P.max(0) + margin
    shape = (int(np.ceil((hi[1] - lo[1]) / resolution)) + 1, int(np.ceil((hi[0] - lo[0]) / resolution)) + 1)
    ij = np.floor((P - lo) / resolution).astype(np.int64)
    occ = np.zeros(shape, dtype=bool)
    occ[ij[:, 1], ij[:, 0]] = True
    return likelihood_from_occupancy(occ, lo, resolution, sigma, levels)


def likelihood_from_occupancy(
    occupied: NDArray[np.bool_], origin: FloatArray, resolution: float, sigma: float, levels: int
) -> LikelihoodGrid:
    """Likelihood field and max-pyramid from an occupancy mask (rows = y) with its lower-left ``origin``.

    The field is padded with zeros, ``2^(levels-1)`` cells on the low sides and one cell on the high sides, so
    that a lookup clipped into the grid reads 0 for a window entirely outside the data and an upper bound for a
    window that overlaps it (the branch-and-bound search relies on this).
    """
    if not occupied.any():
        raise InputError("likelihood grid: no occupied cell")
    # L of the distance d to the nearest occupied cell, 0 from 4 sigma on: the kernel L(d) stamped around every
    # occupied cell, max-combined (icpslam.mapping.fields: the same values as a distance transform, faster here).
    R = int(np.ceil(4 * sigma / resolution))
    d = offsets_distance(R, resolution)
    kernel = np.exp(-0.5 * (np.minimum(d, 4 * sigma) / sigma) ** 2).astype(np.float32)
    kernel[d >= 4 * sigma] = 0.0
    L = stamp_max(np.ascontiguousarray(occupied, dtype=np.bool_), kernel)
    pyr = max_pyramid(L, levels)
    o = np.asarray(origin, dtype=float) - (1 << (levels - 1)) * resolution
    return LikelihoodGrid(o, float(resolution), np.stack(pyr))


def max_pyramid(base: NDArray[Any], levels: int) -> list[NDArray[Any]]:
    """``levels`` grids G_0 .. G_{levels-1} of ``base`` (a float field, or a bool mask: max is then any), padded
    with zeros, ``2^(levels-1)`` cells on the low sides and one cell on the high sides; G_h(i, j) is the
    maximum of ``base`` over the 2^h x 2^h cells from (i, j) up."""
    pad = 1 << (levels - 1)
    P = np.zeros((base.shape[0] + pad + 1, base.shape[1] + pad + 1), dtype=base.dtype)
    P[pad : pad + base.shape[0], pad : pad + base.shape[1]] = base
    pyr = [P]
    for h in range(1, levels):
        s = 1 << (h - 1)
        prev = pyr[-1]
        g = prev.copy()
        # G_h(i, j) = max of G_{h-1} at (i, j), (i + s, j), (i, j + s), (i + s, j + s): windows of 2^h cells.
        g[:-s, :] = np.maximum(g[:-s, :], prev[s:, :])
        g2 = g.copy()
        g2[:, :-s] = np.maximum(g[:, :-s], g[:, s:])
        pyr.append(g2)
    return pyr


@dataclass(frozen=True)
class CorrelativeResult:
    """Best pose of the window search and its score (mean likelihood of the source points, 0..1)."""

    pose: FloatArray
    score: float
    nodes_evaluated: int
    angles: int
    truncated: bool
    """A level exceeded max_nodes and kept only its best-bounded nodes."""


def _subsample(points: FloatArray, max_points: int, max_range: float) -> FloatArray:
    P = points[np.hypot(points[:, 0], points[:, 1]) <= max_range]
    if P.shape[0] > max_points:
        idx = np.linspace(0, P.shape[0] - 1, max_points).round().astype(np.int64)
        P = P[idx]
    return P


def score_poses(grid: LikelihoodGrid, source: FloatArray, poses: FloatArray) -> FloatArray:
    """Mean likelihood of ``source`` (N, 2) at each of ``poses`` (M, 3): the exact score, for checks and tests."""
    P = np.ascontiguousarray(np.asarray(poses, dtype=float).reshape(-1, 3))
    S = np.ascontiguousarray(np.asarray(source, dtype=float).reshape(-1, 2))
    return _score_poses(grid.stack[0], float(grid.origin[0]), float(grid.origin[1]), grid.resolution, S, P)


@njit(cache=True)
def _score_poses(
    L: NDArray[np.float32], ox: float, oy: float, res: float, source: FloatArray, poses: FloatArray
) -> FloatArray:
    ny, nx = L.shape
    out = np.empty(poses.shape[0])
    n = source.shape[0]
    for m in range(poses.shape[0]):
        c, s = np.cos(poses[m, 2]), np.sin(poses[m, 2])
        total = 0.0
        for i in range(n):
            x = c * source[i, 0] - s * source[i, 1] + poses[m, 0]
            y = s * source[i, 0] + c * source[i, 1] + poses[m, 1]
            ix = int(np.floor((x - ox) / res))
            iy = int(np.floor((y - oy) / res))
            if 0 <= ix < nx and 0 <= iy < ny:
                total += L[iy, ix]
        out[m] = total / n if n else 0.0
    return out


def correlative_match(
    grid: LikelihoodGrid,
    source: FloatArray,
    center: FloatArray,
    window_xy: float,
    window_theta: float,
    config: CorrelativeConfig,
    min_score: float = 0.0,
    allowed: tuple[NDArray[np.bool_], FloatArray] | None = None,
) -> CorrelativeResult:
    """Best pose within ``center`` +- (``window_xy``, ``window_xy``, ``window_theta``) of ``source`` on ``grid``.

    ``source`` are points in the frame whose pose in the grid's frame is searched; ``center`` (x, y, theta) is
    the window's centre. Nodes whose bound does not exceed ``min_score`` are pruned from the start; when nothing
    reaches it the result has score 0 and the centre pose. ``allowed`` = (mask, origin), a boolean grid (rows =
    y) of the grid's resolution with the lower-left corner of its cell (0, 0) at ``origin``: only positions in a
    True cell are searched (e.g. the free space of a map); a node whose translations cover no allowed cell is
    pruned (its allowed-pyramid entry is False).
    """
    src = _subsample(np.asarray(source, dtype=float), config.max_points, config.max_point_range)
    c = np.asarray(center, dtype=float)
    if src.shape[0] < 3:
        return CorrelativeResult(c.copy(), 0.0, 0, 0, False)
    res = grid.resolution
    r_max = max(float(np.hypot(src[:, 0], src[:, 1]).max()), res)
    dth = max(float(np.arccos(max(1.0 - res**2 / (2.0 * r_max**2), -1.0))), config.min_angular_step)
    n_th = int(np.ceil(window_theta / dth)) if window_theta > 0 else 0
    thetas = c[2] + dth * np.arange(-n_th, n_th + 1)
    W = int(np.ceil(window_xy / res))
    levels = min(grid.stack.shape[0], config.levels)
    H = levels - 1
    # Base cell of every source point at every angle with the translation at the window's low corner.
    cs, sn = np.cos(thetas), np.sin(thetas)
    qx = cs[:, None] * src[None, :, 0] - sn[:, None] * src[None, :, 1] + c[0] - W * res
    qy = sn[:, None] * src[None, :, 0] + cs[:, None] * src[None, :, 1] + c[1] - W * res
    bx = np.floor((qx - grid.origin[0]) / res).astype(np.int64)
    by = np.floor((qy - grid.origin[1]) / res).astype(np.int64)
    span = 2 * W + 1  # translations 0 .. 2W cells from the low corner
    if allowed is not None:
        mask, m_origin = allowed
        apyr = np.stack(max_pyramid(np.asarray(mask, dtype=bool), levels))
        pad = 1 << H
        # cell (in the padded mask) of the window's low-corner position
        fx0 = int(np.floor((c[0] - W * res - float(m_origin[0])) / res)) + pad
        fy0 = int(np.floor((c[1] - W * res - float(m_origin[1])) / res)) + pad
    else:
        apyr, fx0, fy0 = np.ones((levels, 1, 1), dtype=bool), 0, 0
    best, ai, xi, yi, evaluated, truncated = _branch_and_bound(
        grid.stack[:levels], bx, by, span, float(min_score), apyr, fx0, fy0, allowed is not None, config.max_nodes
    )
    if ai < 0:
        return CorrelativeResult(c.copy(), 0.0, evaluated, thetas.shape[0], truncated)
    pose = np.array([c[0] + (xi - W) * res, c[1] + (yi - W) * res, float(se2.wrap_angle(thetas[ai]))])
    return CorrelativeResult(pose, best, evaluated, thetas.shape[0], truncated)


@njit(cache=True)
def _bound(
    G: NDArray[np.float32], bx: IntArray, by: IntArray, a: int, ox: int, oy: int,
    apyr: NDArray[np.bool_], h: int, fx0: int, fy0: int, use_allowed: bool,
) -> float:  # fmt: skip
    """Mean of ``G`` (level h of the pyramid) at the points of angle ``a`` shifted by (ox, oy) cells, clipped into
    the zero-padded grid (0 outside, a bound across edges); 0 when the node covers no allowed position."""
    if use_allowed:
        any_ny, any_nx = apyr.shape[1], apyr.shape[2]
        ax = min(max(fx0 + ox, 0), any_nx - 1)
        ay = min(max(fy0 + oy, 0), any_ny - 1)
        if not apyr[h, ay, ax]:
            return 0.0
    ny, nx = G.shape
    total = 0.0
    n = bx.shape[1]
    for p in range(n):
        ix = min(max(bx[a, p] + ox, 0), nx - 1)
        iy = min(max(by[a, p] + oy, 0), ny - 1)
        total += G[iy, ix]
    return total / n


@njit(cache=True)
def _branch_and_bound(
    stack: NDArray[np.float32], bx: IntArray, by: IntArray, span: int, min_score: float,
    apyr: NDArray[np.bool_], fx0: int, fy0: int, use_allowed: bool, max_nodes: int,
) -> tuple[float, int, int, int, int, bool]:  # fmt: skip
    """Depth-first branch and bound (Hess et al. 2016, Algorithm 3): nodes (angle, translation block of 2^h x 2^h
    cells) are visited best bound first and pruned when their bound does not exceed the best leaf so far.
    Returns (best score, angle index, x, y of the best leaf (-1 when none beats min_score), bounds evaluated,
    truncated)."""
    H = stack.shape[0] - 1
    n_th = bx.shape[0]
    step = 1 << H
    n_side = (span + step - 1) // step
    n_top = n_th * n_side * n_side
    top_b = np.empty(n_top)
    top_a = np.empty(n_top, dtype=np.int64)
    top_x = np.empty(n_top, dtype=np.int64)
    top_y = np.empty(n_top, dtype=np.int64)
    k = 0
    for a in range(n_th):
        for ix in range(n_side):
            for iy in range(n_side):
                top_a[k], top_x[k], top_y[k] = a, ix * step, iy * step
                top_b[k] = _bound(stack[H], bx, by, a, ix * step, iy * step, apyr, H, fx0, fy0, use_allowed)
                k += 1
    evaluated = n_top
    order = np.argsort(top_b, kind="mergesort")  # ascending: the best is pushed last, popped first
    cap = n_top + 4 * (H + 1) + 4
    st_h = np.empty(cap, dtype=np.int64)
    st_a = np.empty(cap, dtype=np.int64)
    st_x = np.empty(cap, dtype=np.int64)
    st_y = np.empty(cap, dtype=np.int64)
    st_b = np.empty(cap)
    top = 0
    for q in range(n_top):
        i = order[q]
        if top_b[i] > min_score:
            st_h[top], st_a[top], st_x[top], st_y[top], st_b[top] = H, top_a[i], top_x[i], top_y[i], top_b[i]
            top += 1
    best = min_score
    ba, bxi, byi = -1, -1, -1
    truncated = False
    cb = np.empty(4)
    cx = np.empty(4, dtype=np.int64)
    cy = np.empty(4, dtype=np.int64)
    while top > 0:
        top -= 1
        h, a, ox, oy, b = st_h[top], st_a[top], st_x[top], st_y[top], st_b[top]
        if b <= best:
            continue
        if h == 0:
            best, ba, bxi, byi = b, a, ox, oy
            continue
        if evaluated >= max_nodes:
            truncated = True
            break
        s = 1 << (h - 1)
        m = 0
        for dx, dy in ((0, 0), (s, 0), (0, s), (s, s)):
            x, y = ox + dx, oy + dy
            if x < span and y < span:
                cb[m] = _bound(stack[h - 1], bx, by, a, x, y, apyr, h - 1, fx0, fy0, use_allowed)
                cx[m], cy[m] = x, y
                m += 1
        evaluated += m
        # push in ascending bound order (insertion sort of at most 4): the best child is explored first
        for i in range(1, m):
            j = i
            while j > 0 and cb[j - 1] > cb[j]:
                cb[j - 1], cb[j] = cb[j], cb[j - 1]
                cx[j - 1], cx[j] = cx[j], cx[j - 1]
                cy[j - 1], cy[j] = cy[j], cy[j - 1]
                j -= 1
        for i in range(m):
            if cb[i] > best:
                st_h[top], st_a[top], st_x[top], st_y[top], st_b[top] = h - 1, a, cx[i], cy[i], cb[i]
                top += 1
    return best, ba, bxi, byi, evaluated, truncated
