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

The search runs level by level (all live nodes of a level at once, vectorized): first a greedy descent along the
best child gives a real score to prune with, then every level keeps only the nodes whose bound beats the best
leaf found so far. This finds the same maximum as depth-first branch and bound (up to ``max_nodes``: a level
that would exceed it keeps its best-bounded nodes, which is then reported).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from icpslam.config import Config, field
from icpslam.errors import InputError
from icpslam.geometry import se2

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
    max_nodes: int = field(400_000, "Most nodes kept per branch-and-bound level (memory bound)", "nodes", ge=100)


@dataclass(frozen=True, eq=False)
class LikelihoodGrid:
    """Likelihood field of a target and its max-pyramid: ``levels[h][iy, ix]`` (rows = y), float32."""

    origin: FloatArray
    """World (x, y) of the lower-left corner of cell (0, 0)."""
    resolution: float
    levels: tuple[NDArray[np.float32], ...]

    @property
    def shape(self) -> tuple[int, int]:
        ny, nx = self.levels[0].shape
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
    # Distance from each cell to the nearest occupied one; beyond 4 sigma the likelihood is 0 anyway.
    d = ndimage.distance_transform_edt(~occupied) * resolution
    L = np.exp(-0.5 * (np.minimum(d, 4 * sigma) / sigma) ** 2).astype(np.float32)
    L[d >= 4 * sigma] = 0.0
    pyr = max_pyramid(L, levels)
    o = np.asarray(origin, dtype=float) - (1 << (levels - 1)) * resolution
    return LikelihoodGrid(o, float(resolution), tuple(pyr))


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
    T = se2.from_xytheta(np.asarray(poses, dtype=float).reshape(-1, 3))
    W = np.einsum("mij,nj->mni", T[:, :2, :2], source) + T[:, None, :2, 2]
    ij = np.floor((W - grid.origin) / grid.resolution).astype(np.int64)
    L = grid.levels[0]
    ny, nx = L.shape
    ok = (ij[..., 0] >= 0) & (ij[..., 0] < nx) & (ij[..., 1] >= 0) & (ij[..., 1] < ny)
    vals = np.where(ok, L[np.clip(ij[..., 1], 0, ny - 1), np.clip(ij[..., 0], 0, nx - 1)], 0.0)
    return np.asarray(vals.mean(axis=1), dtype=float)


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
    levels = min(len(grid.levels), config.levels)
    H = levels - 1
    # Base cell of every source point at every angle with the translation at the window's low corner.
    cs, sn = np.cos(thetas), np.sin(thetas)
    qx = cs[:, None] * src[None, :, 0] - sn[:, None] * src[None, :, 1] + c[0] - W * res
    qy = sn[:, None] * src[None, :, 0] + cs[:, None] * src[None, :, 1] + c[1] - W * res
    bx = np.floor((qx - grid.origin[0]) / res).astype(np.int64)
    by = np.floor((qy - grid.origin[1]) / res).astype(np.int64)
    ny, nx = grid.shape
    n_pts = src.shape[0]
    span = 2 * W + 1  # translations 0 .. 2W cells from the low corner
    evaluated = 0
    truncated = False

    flat = [g.ravel() for g in grid.levels]
    allow_flat: list[NDArray[np.bool_]] = []
    if allowed is not None:
        mask, m_origin = allowed
        pad = 1 << H
        apyr = max_pyramid(np.asarray(mask, dtype=bool), levels)
        any_ny, any_nx = apyr[0].shape
        allow_flat = [g.ravel() for g in apyr]
        # cell (in the padded mask) of the window's low-corner position
        fx0 = int(np.floor((c[0] - W * res - float(m_origin[0])) / res)) + pad
        fy0 = int(np.floor((c[1] - W * res - float(m_origin[1])) / res)) + pad

    def bound(h: int, a: IntArray, ox: IntArray, oy: IntArray) -> FloatArray:
        nonlocal evaluated
        evaluated += a.shape[0]
        G = flat[h]
        out = np.empty(a.shape[0], dtype=np.float64)
        chunk = max(1, 1_000_000 // n_pts)
        for s in range(0, a.shape[0], chunk):
            aa, xx, yy = a[s : s + chunk], ox[s : s + chunk], oy[s : s + chunk]
            # Clipped into the zero-padded grid (see likelihood_from_occupancy): 0 outside, a bound across edges.
            ix = np.clip(bx[aa] + xx[:, None], 0, nx - 1)
            iy = np.clip(by[aa] + yy[:, None], 0, ny - 1)
            out[s : s + chunk] = G[iy * nx + ix].sum(axis=1, dtype=np.float64) / n_pts
        if allow_flat:
            ax = np.clip(fx0 + ox, 0, any_nx - 1)
            ay = np.clip(fy0 + oy, 0, any_ny - 1)
            out[~allow_flat[h][ay * any_nx + ax]] = 0.0
        return out

    def children(h: int, a: IntArray, ox: IntArray, oy: IntArray) -> tuple[IntArray, IntArray, IntArray]:
        s = 1 << (h - 1)
        a4 = np.repeat(a, 4)
        ox4 = np.repeat(ox, 4) + np.tile(np.array([0, s, 0, s]), a.shape[0])
        oy4 = np.repeat(oy, 4) + np.tile(np.array([0, 0, s, s]), a.shape[0])
        keep = (ox4 < span) & (oy4 < span)
        return a4[keep], ox4[keep], oy4[keep]

    step = 1 << H
    starts = np.arange(0, span, step)
    A, X, Y = np.meshgrid(np.arange(thetas.shape[0]), starts, starts, indexing="ij")
    a, ox, oy = A.ravel(), X.ravel(), Y.ravel()
    b = bound(H, a, ox, oy)
    best = float(min_score)
    best_node: tuple[int, int, int] | None = None
    k = int(np.argmax(b))
    if H == 0:
        if b[k] > best:
            best, best_node = float(b[k]), (int(a[k]), int(ox[k]), int(oy[k]))
    elif b[k] > best:
        # Greedy descent along the best child: a real leaf score to prune with.
        ga, gx, gy = a[k : k + 1], ox[k : k + 1], oy[k : k + 1]
        gb = b[k : k + 1]
        for h in range(H, 0, -1):
            ga, gx, gy = children(h, ga, gx, gy)
            gb = bound(h - 1, ga, gx, gy)
            j = int(np.argmax(gb))
            ga, gx, gy, gb = ga[j : j + 1], gx[j : j + 1], gy[j : j + 1], gb[j : j + 1]
        if gb[0] > best:
            best, best_node = float(gb[0]), (int(ga[0]), int(gx[0]), int(gy[0]))
    # Level-synchronous branch and bound.
    live = b > best
    a, ox, oy, b = a[live], ox[live], oy[live], b[live]
    for h in range(H, 0, -1):
        if a.shape[0] == 0:
            break
        if a.shape[0] > config.max_nodes:
            truncated = True
            top = np.argsort(-b, kind="stable")[: config.max_nodes]
            a, ox, oy = a[top], ox[top], oy[top]
        a, ox, oy = children(h, a, ox, oy)
        b = bound(h - 1, a, ox, oy)
        if h - 1 == 0 and b.shape[0]:
            j = int(np.argmax(b))
            if b[j] > best:
                best, best_node = float(b[j]), (int(a[j]), int(ox[j]), int(oy[j]))
        live = b > best
        a, ox, oy, b = a[live], ox[live], oy[live], b[live]
    if best_node is None:
        return CorrelativeResult(c.copy(), 0.0, evaluated, thetas.shape[0], truncated)
    ai, xi, yi = best_node
    pose = np.array([c[0] + (xi - W) * res, c[1] + (yi - W) * res, float(se2.wrap_angle(thetas[ai]))])
    return CorrelativeResult(pose, best, evaluated, thetas.shape[0], truncated)
