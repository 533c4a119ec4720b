"""Localization in a saved map (the paper's second goal): track the robot by scan-to-map matching, recover from an
unknown start by a global search over the map's free space, and say when the match is lost.

- **Map**: a ``map_server`` map (PGM/PNG + YAML). Its occupied cells (cell centres) are the registration target;
  a likelihood field of them (:mod:`icpslam.slam2d.correlative`) serves the coarse searches.
- **Start**: with an initial pose, a correlative search in a window around it (``init_window_*``) and then ICP,
  so a start off by tens of centimetres and degrees converges; without one, global relocalization.
- **Tracking**: each scan's pose is predicted from odometry (or constant velocity) and refined by ICP (PLICP by
  default) against the map points within ``target_radius`` of the prediction. A match whose inlier fraction is
  below ``min_fitness``, or that fails, keeps the prediction and counts as weak.
- **Lost**: after ``lost_after`` weak scans in a row the robot is lost (logged), and from then on every
  ``relocalize_every``-th scan tries a global relocalization until one passes the gates.
- **Global relocalization**: branch and bound over every pose whose position lies in the map's free space and
  every heading (nodes whose translation cells hold no free cell are pruned), then ICP; accepted when the coarse
  score and the ICP inlier fraction pass ``relocalize_min_score`` / ``relocalize_min_fitness``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.laserscan import Laser2DLog, LaserScan
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.mapfiles import load_ros_map
from icpslam.registration import RegistrationConfig, register
from icpslam.slam2d.correlative import (
    CorrelativeConfig,
    LikelihoodGrid,
    correlative_match,
    likelihood_from_occupancy,
)
from icpslam.slam2d.frontend import MotionModel, motion_increment
from icpslam.slam2d.scan import ScanFilterConfig, scan_points

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

OCCUPIED, FREE = 100, 0


def default_localization_registration() -> RegistrationConfig:
    """PLICP against map points (unordered: the second point of a pair is the second nearest neighbour)."""
    return RegistrationConfig(
        method="point_to_line",
        ordered_target=False,
        max_correspondence_distance=0.3,
        max_iterations=30,
        max_segment_length=0.3,
        covariance="none",
    )


def default_global_search() -> CorrelativeConfig:
    return CorrelativeConfig(
        resolution=0.1, sigma=0.1, levels=6, max_points=60, max_point_range=10.0, min_angular_step=np.deg2rad(0.5)
    )


class LocalizationConfig(Config):
    """Localization in a saved map."""

    scan: ScanFilterConfig = cfield(ScanFilterConfig(), "Which returns are used")
    motion_model: MotionModel = cfield(
        "auto", "Prediction: odometry, constant_velocity, auto = odometry when the log has it"
    )
    registration: RegistrationConfig = cfield(default_localization_registration(), "Scan-to-map registration")
    target_radius: float = cfield(15.0, "Map points within this distance of the prediction are the target", "m", gt=0)
    min_fitness: float = cfield(
        0.5, "A match with a lower inlier fraction is weak (the prediction is kept)", "-", ge=0, le=1
    )
    lost_after: int = cfield(10, "This many weak scans in a row mean the robot is lost", "scans", ge=1)
    init_window_xy: float = cfield(1.0, "Search window around the initial pose (+-)", "m", gt=0)
    init_window_theta: float = cfield(
        np.deg2rad(20.0), "Angular search window around the initial pose (+-)", "rad", gt=0
    )
    local_search: CorrelativeConfig = cfield(CorrelativeConfig(), "Coarse search around the initial pose")
    relocalize: bool = cfield(True, "Try a global relocalization when lost (and when no initial pose is given)")
    relocalize_every: int = cfield(5, "While lost, try every this many scans", "scans", ge=1)
    global_search: CorrelativeConfig = cfield(default_global_search(), "Global relocalization search")
    relocalize_min_score: float = cfield(0.5, "Global search: least mean likelihood", "-", ge=0, le=1)
    relocalize_min_fitness: float = cfield(0.7, "Global search: least ICP inlier fraction", "-", ge=0, le=1)


@dataclass(frozen=True, eq=False)
class MapModel:
    """A loaded map as localization uses it: occupied points, free mask, likelihood fields."""

    points: FloatArray
    """(M, 2) centres of the occupied cells (map frame)."""
    free: BoolArray
    """Free cells (rows = y), on the map's own lattice."""
    origin: FloatArray
    """(x, y) of the lower-left corner of cell (0, 0)."""
    resolution: float

    @classmethod
    def from_classes(cls, classes: NDArray[np.int8], origin: tuple[float, float, float], resolution: float) -> MapModel:
        occ = classes == OCCUPIED
        if not occ.any():
            raise InputError("the map has no occupied cell: nothing to localize against")
        if abs(origin[2]) > 1e-12:
            raise InputError(f"map origin yaw {origin[2]} is not supported (only axis-aligned maps)")
        rows, cols = np.nonzero(occ)
        o = np.array(origin[:2], dtype=float)
        pts = np.column_stack([o[0] + (cols + 0.5) * resolution, o[1] + (rows + 0.5) * resolution])
        return cls(pts, classes == FREE, o, float(resolution))

    @classmethod
    def load(cls, yaml_path: str | Path) -> MapModel:
        """Load a map_server YAML (+ its image); a missing image raises DataNotFoundError."""

        m = load_ros_map(yaml_path)
        return cls.from_classes(m.classes, m.origin, m.resolution)

    def rasterize(self, resolution: float) -> tuple[BoolArray, BoolArray, FloatArray]:
        """(occupied, free, origin) on a lattice of ``resolution`` covering the map (a cell is occupied / free
        when any map cell centre in it is)."""
        ny, nx = self.free.shape
        extent = np.array([nx, ny]) * self.resolution
        shape = (int(np.ceil(extent[1] / resolution)) + 1, int(np.ceil(extent[0] / resolution)) + 1)
        occ = np.zeros(shape, dtype=bool)
        ij = np.floor((self.points - self.origin) / resolution).astype(np.int64)
        occ[ij[:, 1], ij[:, 0]] = True
        free = np.zeros(shape, dtype=bool)
        rows, cols = np.nonzero(self.free)
        fx = np.floor((cols + 0.5) * self.resolution / resolution).astype(np.int64)
        fy = np.floor((rows + 0.5) * self.resolution / resolution).astype(np.int64)
        free[fy, fx] = True
        return occ, free, self.origin.copy()


@dataclass
class LocalizationResult:
    stamps: FloatArray
    poses: FloatArray
    """(N, 3) T_map_base per scan (NaN before the first fix when there was no initial pose)."""
    status: list[str]
    """initialized, tracking, weak, lost, relocalized, unlocalized (no fix yet), standstill."""
    fitness: FloatArray
    log: list[str] = field(default_factory=list)
    seconds: float = 0.0

    def metrics(self, truth: FloatArray | None = None) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for s in self.status:
            counts[s] = counts.get(s, 0) + 1
        m: dict[str, Any] = {f"scans_{k}": v for k, v in sorted(counts.items())}
        m["scans"] = len(self.status)
        m["time_s"] = self.seconds
        m["scans_per_s"] = len(self.status) / self.seconds if self.seconds > 0 else float("nan")
        if truth is not None:
            ok = np.all(np.isfinite(self.poses), axis=1) & np.all(np.isfinite(truth), axis=1)
            if ok.any():
                d = np.hypot(*(self.poses[ok, :2] - truth[ok, :2]).T)
                a = np.degrees(np.abs(se2.wrap_angle(self.poses[ok, 2] - truth[ok, 2])))
                m.update(
                    position_error_mean_m=float(d.mean()),
                    position_error_rmse_m=float(np.sqrt((d**2).mean())),
                    position_error_max_m=float(d.max()),
                    heading_error_mean_deg=float(a.mean()),
                    heading_error_max_deg=float(a.max()),
                )
        return m


class Localizer:
    """Scan-to-map tracking with lost detection and global relocalization (one per run)."""

    def __init__(self, map_model: MapModel, config: LocalizationConfig | None = None) -> None:
        self.map = map_model
        self.config = cfg = config or LocalizationConfig()
        self._local = self._field(cfg.local_search)
        self._global: tuple[LikelihoodGrid, BoolArray, FloatArray] | None = None
        self.pose: FloatArray | None = None
        self._last_odom: FloatArray | None = None
        self._last_stamp: float | None = None
        self.reset()

    def _field(self, cc: CorrelativeConfig) -> LikelihoodGrid:
        occ, _, origin = self.map.rasterize(cc.resolution)
        return likelihood_from_occupancy(occ, origin, cc.resolution, cc.sigma, cc.levels)

    def _global_field(self) -> tuple[LikelihoodGrid, BoolArray, FloatArray]:
        if self._global is None:
            cc = self.config.global_search
            occ, free, origin = self.map.rasterize(cc.resolution)
            grid = likelihood_from_occupancy(occ, origin, cc.resolution, cc.sigma, cc.levels)
            self._global = (grid, free, origin)
        return self._global

    def reset(self) -> None:
        """Forget the pose (the next :meth:`step` starts again from its ``initial`` pose, or globally): a new
        initial pose given while running, as RViz's "2D Pose Estimate" sends it."""
        self.pose = None
        self._last_odom = None
        self._last_stamp = None
        self._last_delta = np.zeros(3)
        self._last_dt = 0.0
        self.weak = 0
        self.lost = False
        self._since_try = 0

    # ---------------------------------------------------------------- matching
    def _target(self, pose: FloatArray) -> FloatArray:
        R = self.config.target_radius
        P = self.map.points
        near = (np.abs(P[:, 0] - pose[0]) <= R) & (np.abs(P[:, 1] - pose[1]) <= R)
        return P[near]

    def refine(self, points: FloatArray, guess: FloatArray) -> tuple[FloatArray, float, bool]:
        """ICP of the scan against the map from ``guess``: (pose, inlier fraction, converged)."""
        target = self._target(guess)
        if target.shape[0] < self.config.registration.min_correspondences:
            return guess, 0.0, False
        res = register(points, target, init=se2.from_xytheta(guess), config=self.config.registration)
        ok = res.status.value in ("converged", "max_iterations", "degenerate")
        return se2.to_xytheta(res.T_target_source), float(res.fitness if ok else 0.0), res.converged

    def initialize(self, points: FloatArray, initial: FloatArray) -> tuple[FloatArray, float]:
        """Coarse search around ``initial`` then ICP: the starting pose and its inlier fraction."""
        cfg = self.config
        c = correlative_match(self._local, points, initial, cfg.init_window_xy, cfg.init_window_theta, cfg.local_search)
        pose, fit, _ = self.refine(points, c.pose if c.score > 0 else initial)
        return pose, fit

    def relocalize(self, points: FloatArray) -> tuple[FloatArray, float, float]:
        """Global search over the free space: (pose, coarse score, ICP inlier fraction)."""
        cfg = self.config
        grid, free, origin = self._global_field()
        cc = cfg.global_search
        ny, nx = free.shape
        centre = np.array([origin[0] + nx * cc.resolution / 2, origin[1] + ny * cc.resolution / 2, 0.0])
        half = max(nx, ny) * cc.resolution / 2
        c = correlative_match(
            grid, points, centre, half, np.pi, cc, min_score=0.5 * cfg.relocalize_min_score, allowed=(free, origin)
        )
        if c.score <= 0:
            return c.pose, 0.0, 0.0
        pose, fit, _ = self.refine(points, c.pose)
        return pose, c.score, fit

    # ---------------------------------------------------------------- per scan
    def _predict(self, odom: FloatArray | None, stamp: float) -> FloatArray:
        assert self.pose is not None
        dt = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        delta, _ = motion_increment(
            self.config.motion_model, self._last_odom, odom, self._last_delta, self._last_dt, dt
        )
        return se2.compose_one(self.pose, delta)

    def _remember(self, pose: FloatArray, odom: FloatArray | None, stamp: float) -> None:
        if self.pose is not None:
            self._last_delta = se2.relative_one(self.pose, pose)
            self._last_dt = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        self.pose = pose
        self._last_odom = None if odom is None else np.asarray(odom, dtype=float).copy()
        self._last_stamp = stamp

    def step(
        self, scan: LaserScan, index: int, initial: FloatArray | None = None
    ) -> tuple[FloatArray, str, float, str]:
        """Localize one scan: (pose (NaN when unknown), status, inlier fraction, log line or '')."""
        cfg = self.config
        sp = scan_points(scan, index, cfg.scan)
        pts = sp.points
        odom = scan.odom_pose
        nan = np.full(3, np.nan)
        if self.pose is None:
            if pts.shape[0] < cfg.scan.min_points:
                return nan, "unlocalized", 0.0, f"scan {index}: {pts.shape[0]} usable returns, cannot start"
            if initial is not None:
                pose, fit = self.initialize(pts, np.asarray(initial, dtype=float))
                self._remember(pose, odom, sp.stamp)
                msg = f"scan {index}: initialized at {np.round(pose, 3).tolist()} (fitness {fit:.2f})"
                return pose, "initialized", fit, msg
            if not cfg.relocalize:
                return nan, "unlocalized", 0.0, ""
            return self._try_relocalize(pts, odom, sp.stamp, index, first=True)
        pred = self._predict(odom, sp.stamp)
        if self.lost and cfg.relocalize:
            self._since_try += 1
            if self._since_try >= cfg.relocalize_every:
                self._since_try = 0
                pose, status, fit, msg = self._try_relocalize(pts, odom, sp.stamp, index, first=False)
                if status == "relocalized":
                    return pose, status, fit, msg
            self._remember(pred, odom, sp.stamp)
            return pred, "lost", 0.0, ""
        if pts.shape[0] < cfg.scan.min_points:
            pose, fit = pred, 0.0
        else:
            pose, fit, _ = self.refine(pts, pred)
        msg = ""
        if fit < cfg.min_fitness:
            self.weak += 1
            pose = pred
            status = "weak"
            if self.weak >= cfg.lost_after and not self.lost:
                self.lost = True
                self._since_try = 0
                status = "lost"
                msg = (
                    f"scan {index} (t={sp.stamp:.3f}): match lost ({self.weak} weak scans in a row, fitness {fit:.2f})"
                )
        else:
            self.weak = 0
            status = "tracking"
        self._remember(pose, odom, sp.stamp)
        return pose, status, fit, msg

    def _try_relocalize(
        self, pts: FloatArray, odom: FloatArray | None, stamp: float, index: int, first: bool
    ) -> tuple[FloatArray, str, float, str]:
        cfg = self.config
        pose, score, fit = self.relocalize(pts)
        if score >= cfg.relocalize_min_score and fit >= cfg.relocalize_min_fitness:
            self.pose = None
            self._remember(pose, odom, stamp)
            self.lost = False
            self.weak = 0
            return (
                pose,
                "relocalized",
                fit,
                (
                    f"scan {index}: global relocalization at {np.round(pose, 3).tolist()} (score {score:.2f}, "
                    f"fitness {fit:.2f})"
                ),
            )
        msg = f"scan {index}: global relocalization failed (score {score:.2f}, fitness {fit:.2f})"
        if first:
            return np.full(3, np.nan), "unlocalized", 0.0, msg
        return np.full(3, np.nan), "lost", 0.0, msg


def run_localization(
    log: Laser2DLog,
    map_model: MapModel,
    config: LocalizationConfig | None = None,
    initial: FloatArray | None = None,
    progress: Callable[[int], None] | None = None,
    observer: Callable[[int, LaserScan, FloatArray, str], None] | None = None,
) -> LocalizationResult:
    """Localize every scan of ``log`` in ``map_model`` (from ``initial`` (x, y, theta), or globally);
    ``observer(index, scan, pose, status)`` after each scan (the ``--viz`` hook)."""

    if len(log.scans) == 0:
        raise InputError(f"{log.report.path}: the log has no scans")
    loc = Localizer(map_model, config)
    poses = np.full((len(log.scans), 3), np.nan)
    status: list[str] = []
    fitness = np.zeros(len(log.scans))
    lines: list[str] = []
    t0 = time.perf_counter()
    for i, scan in enumerate(log.scans):
        pose, st, fit, msg = loc.step(scan, i, initial if i == 0 else None)
        if st == "lost" and np.all(np.isnan(pose)) and loc.pose is not None:
            pose = loc.pose
        poses[i] = pose
        status.append(st)
        fitness[i] = fit
        if msg:
            lines.append(msg)
        if observer is not None:
            observer(i, scan, pose, st)
        if progress is not None:
            progress(i + 1)
    return LocalizationResult(log.stamps, poses, status, fitness, lines, time.perf_counter() - t0)
