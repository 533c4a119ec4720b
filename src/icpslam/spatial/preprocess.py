"""LiDAR scan preprocessing: non-finite removal, range and box crops, ground / non-ground split, and the
standard chain (deskew, crop, ground split, voxel downsampling, normals) with the time of each step.

Ground segmentation methods (all return a boolean mask, True = ground):

- ``plane``: one plane for the whole scan by RANSAC over the lowest points, constrained to normals within
  ``max_slope`` of vertical, refined by least squares (PCA) on its inliers. Good on flat roads.
- ``patches``: the same robust fit per cell of a polar grid (concentric rings x sectors, in the spirit of
  Patchwork's zones): each cell's lowest points seed a PCA plane that is refitted twice on its inliers and
  accepted only if it is near-horizontal; handles non-flat roads and hills.
- ``rings``: per beam column, walking outwards ring by ring (ring 0 = lowest beam): a point is ground when the
  slope from the last ground point of its azimuth bin is below ``max_slope`` and the step below ``max_step``.
  Needs ``ring``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import InputError
from icpslam.spatial.deskew import azimuth_times, deskew, reference_time
from icpslam.spatial.normals import estimate_normals
from icpslam.spatial.voxel import voxel_indices

if TYPE_CHECKING:
    from icpslam.datasets.lidar import LidarScan

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
GroundMethod = Literal["none", "plane", "patches", "rings"]


def finite_mask(points: ArrayLike) -> BoolArray:
    """True for points whose coordinates are all finite."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] == 0:
        return np.all(np.isfinite(P), axis=1)
    # Column by column: NumPy's reduction along the short axis of an (N, 3) array is ten times slower.
    ok = np.isfinite(P[:, 0])
    for d in range(1, P.shape[1]):
        ok &= np.isfinite(P[:, d])
    return ok


def crop_range(points: ArrayLike, min_range: float = 0.0, max_range: float = np.inf) -> BoolArray:
    """True for points whose distance to the sensor lies in [min_range, max_range] (m)."""
    P = np.asarray(points, dtype=float)
    if min_range < 0 or max_range <= min_range:
        raise InputError(f"range crop needs 0 <= min_range < max_range, got {min_range}, {max_range}")
    r2 = np.einsum("ij,ij->i", P, P)
    return (r2 >= min_range * min_range) & (r2 <= max_range * max_range)


def crop_box(points: ArrayLike, lo: ArrayLike, hi: ArrayLike, inside: bool = True) -> BoolArray:
    """True for points inside the axis-aligned box [lo, hi] (or outside it with ``inside=False``: e.g. to remove
    the vehicle's own body)."""
    P = np.asarray(points, dtype=float)
    m = np.all((P >= np.asarray(lo, float)) & (P <= np.asarray(hi, float)), axis=1)
    return m if inside else ~m


def _pca_plane(P: FloatArray) -> tuple[FloatArray, float]:
    """Least-squares plane n.p + d = 0 (n up) through points (PCA: normal = smallest-variance direction)."""
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    n = vt[-1]
    if n[2] < 0:
        n = -n
    return n, float(-n @ c)


def fit_ground_plane(
    points: ArrayLike,
    rng: np.random.Generator,
    distance: float = 0.2,
    max_slope_deg: float = 15.0,
    iterations: int = 100,
    candidate_fraction: float = 0.3,
) -> tuple[FloatArray, float, BoolArray]:
    """Robust ground plane (n, d) with n.p + d = 0, n.z > 0, and its inlier mask over all points.

    RANSAC draws 3 of the lowest ``candidate_fraction`` of points (by z) per hypothesis, rejects planes steeper
    than ``max_slope_deg``, scores by inlier count (|n.p + d| < ``distance``), and refits the best by PCA.
    """
    P = np.asarray(points, dtype=float)
    if P.shape[0] < 3:
        raise InputError(f"a ground plane needs at least 3 points, got {P.shape[0]}")
    z_cut = np.quantile(P[:, 2], candidate_fraction)
    C = P[P[:, 2] <= z_cut]
    if C.shape[0] < 3:
        C = P
    cos_max = math.cos(math.radians(max_slope_deg))
    idx = rng.integers(0, C.shape[0], (iterations, 3))
    a, b, c = C[idx[:, 0]], C[idx[:, 1]], C[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    good = norm > 1e-9
    n = np.where(good[:, None], n / np.where(good, norm, 1.0)[:, None], 0.0)
    n *= np.where(n[:, 2] < 0, -1.0, 1.0)[:, None]
    good &= n[:, 2] >= cos_max
    if not np.any(good):
        raise InputError("no near-horizontal plane among the lowest points: cannot fit a ground plane")
    n, a = n[good], a[good]
    d = -np.einsum("ij,ij->i", n, a)
    # Score every hypothesis on a subsample of the candidates (enough to rank them).
    S = C[rng.integers(0, C.shape[0], min(C.shape[0], 4000))]
    score = (np.abs(S @ n.T + d[None, :]) < distance).sum(axis=0)
    best = int(np.argmax(score))
    n0, d0 = n[best], float(d[best])
    inl = np.abs(P @ n0 + d0) < distance
    for _ in range(2):
        if inl.sum() < 3:
            break
        n0, d0 = _pca_plane(P[inl])
        inl = np.abs(P @ n0 + d0) < distance
    return n0, d0, inl


def _grouped_planes(P: FloatArray, cell: NDArray[np.intp], use: BoolArray, n_cells: int) -> tuple[FloatArray, ...]:
    """PCA plane of the ``use`` points of every cell at once: (normals (C, 3), offsets (C,), counts (C,))."""
    c = cell[use]
    Q = P[use]
    cnt = np.bincount(c, minlength=n_cells).astype(float)
    safe = np.maximum(cnt, 1.0)
    mean = np.stack([np.bincount(c, Q[:, k], n_cells) for k in range(3)], 1) / safe[:, None]
    D = Q - mean[c]
    cov = np.empty((n_cells, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            v = np.bincount(c, D[:, i] * D[:, j], n_cells) / safe
            cov[:, i, j] = v
            cov[:, j, i] = v
    _, vecs = np.linalg.eigh(cov)
    nrm = vecs[:, :, 0]
    nrm *= np.where(nrm[:, 2] < 0, -1.0, 1.0)[:, None]
    d = -np.einsum("ij,ij->i", nrm, mean)
    return nrm, d, cnt


def segment_ground_patches(
    points: ArrayLike,
    distance: float = 0.2,
    max_slope_deg: float = 15.0,
    radial_edges: ArrayLike = (0.0, 6.0, 12.0, 20.0, 32.0, 50.0, 80.0, 1e9),
    sectors: int = 24,
    seed_height: float = 0.3,
    min_points: int = 8,
) -> BoolArray:
    """Ground mask by robust plane fits in the cells of a polar grid (see the module docstring)."""
    P = np.asarray(points, dtype=float)
    n = P.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    edges = np.asarray(radial_edges, dtype=float)
    r = np.hypot(P[:, 0], P[:, 1])
    ring = np.clip(np.searchsorted(edges, r, side="right") - 1, 0, edges.size - 2)
    sector = np.minimum(((np.arctan2(P[:, 1], P[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(np.intp), sectors - 1)
    cell = ring * sectors + sector
    n_cells = (edges.size - 1) * sectors
    # Seeds: points within seed_height of a low quantile of each cell (robust to a few low outliers).
    order = np.lexsort((P[:, 2], cell))
    cs = cell[order]
    starts = np.searchsorted(cs, np.arange(n_cells), side="left")
    ends = np.searchsorted(cs, np.arange(n_cells), side="right")
    cnt = ends - starts
    q_idx = np.minimum(starts + (cnt * 0.05).astype(np.intp), np.maximum(ends - 1, 0))
    z_low = np.where(cnt > 0, P[order, 2][np.minimum(q_idx, n - 1)], np.inf)
    use = P[:, 2] <= z_low[cell] + seed_height
    cos_max = math.cos(math.radians(max_slope_deg))
    nrm, d, c_cnt = _grouped_planes(P, cell, use, n_cells)
    for _ in range(2):
        res = np.abs(np.einsum("ij,ij->i", P, nrm[cell]) + d[cell])
        use = res < distance
        nrm, d, c_cnt = _grouped_planes(P, cell, use, n_cells)
    ok_cell = (c_cnt >= min_points) & (nrm[:, 2] >= cos_max)
    res = np.abs(np.einsum("ij,ij->i", P, nrm[cell]) + d[cell])
    return ok_cell[cell] & (res < distance)


def segment_ground_rings(
    points: ArrayLike,
    ring: ArrayLike,
    sensor_height: float | None = None,
    max_slope_deg: float = 12.0,
    max_step: float = 0.3,
    azimuth_bins: int = 720,
) -> BoolArray:
    """Ground mask by walking each azimuth bin outwards ring by ring (see the module docstring).

    ``sensor_height`` (m above the ground) seeds each bin with the ground point under the sensor; by default it is
    estimated from the lowest ring's median height.
    """
    P = np.asarray(points, dtype=float)
    rg = np.asarray(ring).reshape(-1).astype(np.intp)
    if rg.shape[0] != P.shape[0]:
        raise InputError(f"rings: {P.shape[0]} points but {rg.shape[0]} ring indices")
    n = P.shape[0]
    if n == 0:
        return np.zeros(0, dtype=bool)
    r = np.hypot(P[:, 0], P[:, 1])
    b = np.minimum(((np.arctan2(P[:, 1], P[:, 0]) + np.pi) / (2 * np.pi) * azimuth_bins).astype(np.intp),
                   azimuth_bins - 1)  # fmt: skip
    rings = np.unique(rg)
    if sensor_height is None:
        low = rg == rings[0]
        sensor_height = float(-np.median(P[low, 2]))
    last_r = np.zeros(azimuth_bins)
    last_z = np.full(azimuth_bins, -float(sensor_height))
    tan_max = math.tan(math.radians(max_slope_deg))
    ground = np.zeros(n, dtype=bool)
    order = np.argsort(rg, kind="stable")
    bounds = np.searchsorted(rg[order], rings, side="left").tolist() + [n]
    for k in range(rings.size):
        idx = order[bounds[k] : bounds[k + 1]]
        bb = b[idx]
        dr = r[idx] - last_r[bb]
        dz = P[idx, 2] - last_z[bb]
        g = (dr > 0.05) & (np.abs(dz) <= np.maximum(tan_max * dr, 0.05)) & (np.abs(dz) <= max_step + tan_max * dr)
        ground[idx] = g
        gi = idx[g]
        # Several ground points of one ring may share a bin: keep the farthest as the bin's last ground.
        o = np.argsort(r[gi])
        last_r[b[gi[o]]] = r[gi[o]]
        last_z[b[gi[o]]] = P[gi[o], 2]
    return ground


def segment_ground(
    points: ArrayLike,
    method: GroundMethod = "patches",
    *,
    ring: ArrayLike | None = None,
    rng: np.random.Generator | None = None,
    distance: float = 0.2,
    max_slope_deg: float = 15.0,
    sensor_height: float | None = None,
) -> BoolArray:
    """Ground mask by ``method`` (``plane``, ``patches``, ``rings``; ``none`` = no ground)."""
    P = np.asarray(points, dtype=float)
    if method == "none":
        return np.zeros(P.shape[0], dtype=bool)
    if method == "plane":
        if rng is None:
            raise InputError("ground method 'plane' (RANSAC) needs a numpy Generator: rng=")
        return fit_ground_plane(P, rng, distance=distance, max_slope_deg=max_slope_deg)[2]
    if method == "patches":
        return segment_ground_patches(P, distance=distance, max_slope_deg=max_slope_deg)
    if method == "rings":
        if ring is None:
            raise InputError("ground method 'rings' needs per-point ring indices (this cloud has none)")
        return segment_ground_rings(P, ring, sensor_height=sensor_height, max_slope_deg=max_slope_deg)
    raise InputError(f"unknown ground method {method!r}: none, plane, patches or rings")


# ---------------------------------------------------------------------------------------------- the chain


PointTimes = Literal["scan", "auto", "azimuth", "none"]


class PreprocessConfig(Config):
    """The preprocessing chain applied to every scan before registration."""

    deskew: bool = cfield(True, "Motion-compensate with the given twist (error if the scan has no per-point time)")
    deskew_reference: Literal["stamp", "start", "middle", "end"] = cfield(
        "start", "Instant of the sweep the deskewed points refer to"
    )
    point_times: PointTimes = cfield(
        "scan",
        "Per-point times, kept with the points (PreprocessedScan.times) and used to deskew: scan = as recorded (none "
        "when the scan has none or one of its finite points has a non-finite time); auto = as recorded, else "
        "estimated from the azimuth when the reader marks the scan a raw spinning sweep (LidarScan."
        "raw_spinning_sweep: KITTI's .bin scans), else none; azimuth = as recorded, else "
        "estimated from each point's azimuth for a sensor spinning once per sweep_period, 0 when it faces forward "
        "(where KITTI's stamps are taken); none = ignored",
    )
    sweep_period: float = cfield(0.1, "Sweep duration of the azimuth time estimate", "s", gt=0)
    min_range: float = cfield(1.5, "Drop points closer than this (the vehicle itself)", "m", ge=0)
    max_range: float = cfield(100.0, "Drop points farther than this", "m", gt=0)
    ground: GroundMethod = cfield("patches", "Ground / non-ground split: none, plane, patches or rings")
    ground_distance: float = cfield(0.2, "Max distance of a ground point to its fitted plane", "m", gt=0)
    ground_max_slope_deg: float = cfield(15.0, "Steepest plane still called ground", "deg", gt=0, lt=90)
    voxel_size: float = cfield(0.5, "Voxel size of the downsampling (0 = keep every point)", "m", ge=0)
    normals_k: int = cfield(0, "Neighbours for PCA normals on the downsampled cloud (0 = no normals)", "points", ge=0)


@dataclass(frozen=True)
class PreprocessedScan:
    """Result of :func:`preprocess_scan`: arrays aligned row by row; ``index`` points into the input scan."""

    points: FloatArray
    ground: BoolArray
    index: NDArray[np.intp]
    intensity: FloatArray | None
    normals: FloatArray | None
    normals_valid: BoolArray | None
    times: FloatArray | None = None
    """Per-point times (s, on the scan's clock: relative to its stamp) per ``point_times``; None without any."""
    timing_ms: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


def estimates_point_times(scan: LidarScan, point_times: PointTimes) -> bool:
    """Whether ``point_times`` estimates the times of a scan that records none from its points' azimuths (the one
    rule: :func:`per_point_times` applies it, the run's log reports it)."""
    return point_times == "azimuth" or (point_times == "auto" and scan.raw_spinning_sweep)


def per_point_times(
    scan: LidarScan, finite: BoolArray, points: FloatArray, config: PreprocessConfig
) -> FloatArray | None:
    """The times of the scan's points where ``finite`` is True (whose coordinates are ``points``) per
    ``config.point_times``."""
    if config.point_times == "none":
        return None
    times = None if scan.times is None else np.asarray(scan.times, dtype=float)[finite]
    if times is not None and not np.all(np.isfinite(times)):
        times = None
    if times is None and estimates_point_times(scan, config.point_times) and points.shape[0]:
        # Relative to the middle of the sweep: KITTI's stamps are taken when the sensor faces forward.
        times = azimuth_times(points, config.sweep_period) - 0.5 * config.sweep_period
    return times


def _first_per_voxel(P: FloatArray, ground: BoolArray, voxel: float) -> NDArray[np.intp]:
    """Index of the first point of every voxel, ground and non-ground downsampled apart (no voxel mixes the two
    labels), in input order."""
    if not ground.any() or ground.all():
        return voxel_indices(P, voxel)[0]
    parts = (np.flatnonzero(ground), np.flatnonzero(~ground))
    return np.sort(np.concatenate([part[voxel_indices(P[part], voxel)[0]] for part in parts]))


def preprocess_scan(
    scan: LidarScan,
    config: PreprocessConfig | None = None,
    twist: ArrayLike | None = None,
    rng: np.random.Generator | None = None,
) -> PreprocessedScan:
    """Drop non-finite points, deskew (when ``config.deskew`` and a ``twist`` is given), crop, split ground,
    downsample, estimate normals; the per-point times of the points kept come along (``times``).

    ``twist`` is the body-frame velocity (v, omega) for deskewing, e.g. from
    :func:`icpslam.spatial.deskew.twist_from_poses`; None (first frame, or a caller that deskews the kept points
    itself, as MIM_SLAM does with each new motion estimate) skips deskewing and says so in
    ``counts["deskewed"] = 0``. A scan without per-point times raises when deskewing is requested.
    """

    cfg = config or PreprocessConfig()
    timing: dict[str, float] = {}
    counts: dict[str, int] = {"input": len(scan)}
    t0 = time.perf_counter()
    P = np.asarray(scan.points, dtype=float)
    keep = finite_mask(P)
    counts["nonfinite"] = int(keep.size - np.count_nonzero(keep))
    idx = np.flatnonzero(keep)
    # compress(): a boolean row selection of an (N, 3) array, four times faster than P[mask].
    P = P.compress(keep, axis=0)
    times = per_point_times(scan, keep, P, cfg)
    t1 = time.perf_counter()
    timing["finite_ms"] = (t1 - t0) * 1e3
    counts["deskewed"] = 0
    if cfg.deskew and twist is not None:
        if times is None:
            raise InputError(
                f"{scan.source or 'scan'}: deskewing requested but the scan has no per-point times "
                "(set PreprocessConfig(deskew=False) to process it as is, or point_times='azimuth' to estimate them)"
            )
        P = deskew(P, times, twist, reference_time(times if scan.times is None else scan.times, cfg.deskew_reference))
        counts["deskewed"] = 1
    t2 = time.perf_counter()
    timing["deskew_ms"] = (t2 - t1) * 1e3
    m = crop_range(P, cfg.min_range, cfg.max_range)
    P, idx = P.compress(m, axis=0), idx[m]
    times = None if times is None else times[m]
    counts["cropped"] = int(P.shape[0])
    t3 = time.perf_counter()
    timing["crop_ms"] = (t3 - t2) * 1e3
    ring = None if scan.ring is None or cfg.ground != "rings" else scan.ring[idx]
    if rng is None and cfg.ground == "plane":
        rng = np.random.default_rng(0)
    ground = segment_ground(
        P, cfg.ground, ring=ring, rng=rng, distance=cfg.ground_distance, max_slope_deg=cfg.ground_max_slope_deg
    )
    t4 = time.perf_counter()
    timing["ground_ms"] = (t4 - t3) * 1e3
    if cfg.voxel_size > 0 and P.shape[0]:
        keep_i = _first_per_voxel(P, ground, cfg.voxel_size)
        P, idx, ground = P[keep_i], idx[keep_i], ground[keep_i]
        times = None if times is None else times[keep_i]
    counts["downsampled"] = int(P.shape[0])
    counts["ground"] = int(np.count_nonzero(ground))
    t5 = time.perf_counter()
    timing["voxel_ms"] = (t5 - t4) * 1e3
    normals = valid = None
    if cfg.normals_k > 0 and P.shape[0] >= 3:
        normals, valid = estimate_normals(P, k=cfg.normals_k)
    t6 = time.perf_counter()
    timing["normals_ms"] = (t6 - t5) * 1e3
    timing["total_ms"] = (t6 - t0) * 1e3
    return PreprocessedScan(
        points=P,
        ground=ground,
        index=idx,
        intensity=None if scan.intensity is None else scan.intensity[idx],
        normals=normals,
        normals_valid=valid,
        times=times,
        timing_ms=timing,
        counts=counts,
    )
