"""MIM_SLAM: multi-level ICP LiDAR SLAM for large, sparse scenes (Wang, Zhao, Chen, Appl. Sci. 8(12) 2432, 2018).

Per scan (:meth:`MimSlam.process`):

0. Preprocessing: non-finite points dropped, deskewed with the constant-velocity twist when the scan has per-point
   times (or with times estimated from the azimuth, ``deskew="azimuth"``), cropped to [min_range, max_range],
   voxel-downsampled twice: a ``map_voxel`` cloud kept for the next scan and the keyframes, and a coarser
   ``source_voxel`` cloud that is registered (KISS-ICP's double downsampling).
1. **Level 1, scan-to-scan** (Algorithm 1, point-to-plane ICP): the scan against the previous one, from the
   constant-velocity prediction T_prev_cur = T_{k-2}^-1 T_{k-1} (or an odometry / IMU prior's relative motion,
   which with level 3 is also a pose-graph edge between keyframes: ``prior_factor``).
2. **Level 2, scan-to-keyframe**: the result refined against the local map of the most recent keyframes
   (:mod:`icpslam.slam3d.keyframes`). A new keyframe is made after ``keyframe_distance`` m or
   ``keyframe_angle_deg`` of motion and keeps its cloud, its pose and its registration covariance.
3. **Level 3, area-neighbour loop closure** (Algorithm 2, :mod:`icpslam.slam3d.loop_closure`) at each new
   keyframe, on an incremental pose graph (ISAM2 through :class:`icpslam.posegraph.optimizer.IncrementalOptimizer`)
   whose loop edges carry a robust kernel. After an accepted closure the front end is moved by the correction of
   the current keyframe, and the local map is rebuilt from the optimized keyframes.

``levels`` selects how much runs: 1 is the paper's "standard ICP" baseline (scan-to-scan odometry only), 2 adds the
keyframe map (odometry without loop closure), 3 is the full system. Frames that cannot be used (no points left,
stamps out of order) are skipped, logged and counted; a registration that fails keeps the prediction (counted).

The world frame is the LiDAR frame of the first processed scan. The trajectory of every processed frame is kept
relative to its reference keyframe, so the final trajectory follows the optimized keyframes.
"""

from __future__ import annotations

import math
import resource
import sys
import time
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.lidar import LidarScan
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.posegraph.graph import Edge, EdgeKind, Node, PoseGraph, Prior, from_matrix, to_matrix
from icpslam.posegraph.optimizer import IncrementalOptimizer, OptimizerConfig
from icpslam.registration import AdaptiveThreshold, Registration, RegistrationConfig, Status, TargetCache, register
from icpslam.registration.config import Kernel
from icpslam.slam3d.keyframes import Keyframe3D, KeyframeStore, keyframe_needed
from icpslam.slam3d.loop_closure import (
    LoopCandidate3D,
    LoopClosure3DConfig,
    correction_limit,
    find_candidates,
    floored_information,
    loop_information,
    search_radius,
    verify_candidate,
)
from icpslam.spatial import voxel_downsample, voxel_indices
from icpslam.spatial.deskew import azimuth_times, deskew, twist_from_poses
from icpslam.spatial.preprocess import crop_range, finite_mask

FloatArray = NDArray[np.float64]
LogFn = Callable[[str], None]
DeskewMode = Literal["auto", "off", "azimuth"]


class MimSlamConfig(Config):
    """Front end (levels 1 and 2), keyframes and pose-graph options of the MIM_SLAM pipeline."""

    levels: int = cfield(
        3, "1: scan-to-scan only (standard ICP), 2: + scan-to-keyframe map, 3: + loop closure", ge=1, le=3
    )
    method: str = cfield("point_to_plane", "Registration method of levels 1 and 2 (Algorithm 1: point_to_plane)")
    min_range: float = cfield(1.5, "Drop points closer than this (the vehicle itself)", "m", ge=0)
    max_range: float = cfield(100.0, "Drop points farther than this", "m", gt=0)
    deskew: DeskewMode = cfield(
        "auto", "auto: deskew scans that carry per-point times; azimuth: estimate times from the azimuth; off"
    )
    sweep_period: float = cfield(0.1, "Sweep duration used with deskew='azimuth'", "s", gt=0)
    deskew_tilt_window: int = cfield(
        10,
        "Frames over which the deskew twist's roll and pitch rates (about the sensor's x and y axes) are averaged; "
        "speed and yaw rate always come from the last frame's motion. A ground vehicle's tilt rates follow the "
        "terrain: small and slow, so a one-frame estimate is mostly registration noise, and on hilly ground that "
        "noise builds up into vertical drift. 1 uses the last frame's motion for all six rates (KISS-ICP's deskew): "
        "set it for handheld or aerial sensors, whose tilt changes quickly",
        "frames",
        ge=1,
    )
    map_voxel: float = cfield(0.5, "Voxel of the clouds kept (previous scan, keyframes, local map)", "m", gt=0)
    source_voxel: float = cfield(1.5, "Voxel of the scan that is registered", "m", gt=0)
    initial_threshold: float = cfield(2.0, "Correspondence distance before the adaptive threshold has data", "m", gt=0)
    adaptive_threshold: bool = cfield(
        True,
        "KISS-ICP's adaptive correspondence distance (3 sigma of the past corrections), kept per level: level 1 "
        "against the prediction's errors, level 2 against level 1's",
    )
    min_threshold: float = cfield(0.3, "Lower bound of the adaptive correspondence distance", "m", gt=0)
    max_threshold: float = cfield(3.0, "Upper bound of the adaptive correspondence distance", "m", gt=0)
    fixed_threshold: float = cfield(1.0, "Correspondence distance when adaptive_threshold is off", "m", gt=0)
    kernel: Kernel = cfield(
        "geman_mcclure", "Robust kernel of levels 1 and 2 (IRLS), scale = kernel_factor x threshold"
    )
    kernel_factor: float = cfield(1.0 / 3.0, "Kernel scale as a fraction of the correspondence distance", "-", gt=0)
    max_iterations: int = cfield(30, "ICP iterations per level", "iterations", ge=1)
    translation_tolerance: float = cfield(1e-3, "ICP convergence: translation step", "m", gt=0)
    rotation_tolerance: float = cfield(1e-4, "ICP convergence: rotation step", "rad", gt=0)
    keyframe_distance: float = cfield(2.0, "New keyframe after this much translation", "m", gt=0)
    keyframe_angle_deg: float = cfield(10.0, "New keyframe after this much rotation", "deg", gt=0)
    local_map_keyframes: int = cfield(20, "Most recent keyframes merged into the level-2 local map", "keyframes", ge=1)
    local_map_voxel: float = cfield(0.5, "Voxel of the merged level-2 local map (>= map_voxel)", "m", gt=0)
    archive_voxel: float | None = cfield(
        0.75,
        "Keyframes out of the local map keep their cloud at this coarser voxel (loop closure and the global map use "
        "it): memory grows by a fixed amount per keyframe; None keeps full clouds",
        "m",
        gt=0,
    )
    odometry_sigma_translation: float = cfield(
        0.01, "Odometry edge translation std per metre travelled (added to the registration covariance)", "m/m", gt=0
    )
    odometry_sigma_rotation: float = cfield(2e-4, "Odometry edge rotation std per metre travelled", "rad/m", gt=0)
    odometry_sigma_min_translation: float = cfield(0.005, "Smallest odometry edge translation std", "m", gt=0)
    odometry_sigma_min_rotation: float = cfield(5e-4, "Smallest odometry edge rotation std", "rad", gt=0)
    covariance_scale: float = cfield(
        100.0, "Multiplier of the registration (Hessian) covariance in odometry edges", "-", gt=0
    )
    prior_factor: bool = cfield(
        True,
        "With an odometry / IMU prior and level 3: also add the prior's motion between consecutive keyframes as a "
        "pose-graph edge (besides level 1's initial guess), so that the graph fuses it with the LiDAR odometry",
    )
    prior_sigma_translation: float = cfield(
        0.02, "Prior edge translation std per metre travelled between keyframes (wheel odometry: 1-5 %)", "m/m", gt=0
    )
    prior_sigma_rotation: float = cfield(1e-3, "Prior edge rotation std per metre travelled", "rad/m", gt=0)
    prior_sigma_min_translation: float = cfield(0.01, "Smallest prior edge translation std", "m", gt=0)
    prior_sigma_min_rotation: float = cfield(1e-3, "Smallest prior edge rotation std", "rad", gt=0)
    loop_update_iterations: int = cfield(3, "ISAM2 updates after a loop edge is added", "updates", ge=1)
    planar: bool = cfield(
        False, "Ground robot: keep z, roll and pitch of every pose at those of the first (planar motion)"
    )
    workers: int = cfield(1, "Threads for nearest-neighbour queries (-1 = all cores)", "threads", ge=-1)

    def registration(self, max_distance: float) -> RegistrationConfig:
        return RegistrationConfig.create(
            method=self.method,
            max_correspondence_distance=max_distance,
            kernel=self.kernel,
            kernel_scale=self.kernel_factor * max_distance,
            max_iterations=self.max_iterations,
            translation_tolerance=self.translation_tolerance,
            rotation_tolerance=self.rotation_tolerance,
            workers=self.workers,
        )


@dataclass(frozen=True)
class FrameResult:
    """What happened to one input scan."""

    index: int
    stamp: float
    T_world_lidar: FloatArray
    skipped: str | None = None
    level1: str = ""
    level2: str = ""
    fitness_score: float = float("nan")
    keyframe: int | None = None
    loops: int = 0
    threshold_m: float = float("nan")
    time_ms: dict[str, float] = field(default_factory=dict)


@dataclass
class MimSlamResult:
    """The outcome of a run: trajectory of the processed frames, keyframes, pose graph, loop candidates, stats."""

    stamps: FloatArray
    frame_indices: NDArray[np.intp]
    poses: FloatArray
    """(N, 4, 4) T_world_lidar of every processed frame, after the last graph optimization."""
    poses_odometry: FloatArray
    """(N, 4, 4) the front end's estimate when each frame was processed (no later correction)."""
    keyframes: KeyframeStore
    graph: PoseGraph
    candidates: list[LoopCandidate3D]
    counts: dict[str, int]
    timing_ms: dict[str, FloatArray]
    log: list[str]
    peak_rss_mb: float

    @property
    def n_loops(self) -> int:
        return sum(1 for c in self.candidates if c.accepted)

    def global_map(self, voxel: float | None = None) -> FloatArray:
        """All keyframe clouds at their optimized poses, voxel-downsampled (``voxel`` default: the map voxel)."""
        v = self.keyframes.map_voxel if voxel is None else voxel
        if len(self.keyframes) == 0:
            return np.zeros((0, 3))
        # Merge in chunks so that the peak stays near the size of the result, not of all clouds stacked.
        out = np.zeros((0, 3))
        chunk = 50
        for start in range(0, len(self.keyframes), chunk):
            part = self.keyframes.merged(range(start, min(start + chunk, len(self.keyframes))), voxel=v)
            out = voxel_downsample(np.vstack([out, part]), v) if out.shape[0] else part
        return out

    def metrics(self) -> dict[str, Any]:
        ms = {k: v for k, v in self.timing_ms.items() if v.size}
        out: dict[str, Any] = {
            "frames_processed": int(self.poses.shape[0]),
            "keyframes": len(self.keyframes),
            "loop_candidates": len(self.candidates),
            "loop_closures": self.n_loops,
            "graph_edges": len(self.graph.edges),
            "peak_rss_mb": self.peak_rss_mb,
            "keyframe_memory_mb": self.keyframes.nbytes / 2**20,
        }
        for name, count in self.counts.items():
            out[f"count_{name}"] = int(count)
        for name, v in ms.items():
            out[f"{name}_median_ms"] = float(np.median(v))
            out[f"{name}_mean_ms"] = float(np.mean(v))
        if "total" in ms and ms["total"].size:
            out["frames_per_s"] = float(1e3 / np.mean(ms["total"]))
        if self.poses.shape[0] > 1:
            steps = np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)
            out["path_length_m"] = float(steps.sum())
        return out


# Dynamic Covariance Scaling on loop edges with Phi = 1000 (on the loop's chi^2): a loop whose residual is within
# about sqrt(1000) ~ 32 of its own sigmas keeps most of its weight, so a true closure after meters of drift (the
# 5 cm loop sigma floor makes that tens of sigmas) still pulls the trajectory; a false one tens of metres off is
# scaled down. A Cauchy or DCS kernel at the usual widths (3.55 sigma, Phi = 1) ignores true loops once the drift
# exceeds a few loop sigmas (tests/test_mimslam_units.py::test_loop_edge_removes_heading_drift).
DEFAULT_LOOP_KERNEL = "dcs"
DEFAULT_LOOP_KERNEL_WIDTH = 1000.0


def default_optimizer_config() -> OptimizerConfig:
    """The pose-graph options MIM_SLAM uses unless told otherwise (DCS on loop edges, see above)."""
    return OptimizerConfig(robust=DEFAULT_LOOP_KERNEL, robust_width=DEFAULT_LOOP_KERNEL_WIDTH)


def _peak_rss_mb() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return ru / 2**20 if sys.platform == "darwin" else ru / 1024.0


def _per_metre_sigmas(Z: FloatArray, sigma_t: float, sigma_r: float, min_t: float, min_r: float) -> tuple[float, float]:
    """Translation and rotation stds (m, rad) of a keyframe-to-keyframe motion ``Z``: per metre travelled,
    floored (the drift model of the odometry and of the prior edges)."""
    d = float(np.linalg.norm(Z[:3, 3]))
    return max(sigma_t * d, min_t), max(sigma_r * d, min_r)


def _body_covariance(cov: FloatArray | None, T_world_body: FloatArray) -> FloatArray | None:
    """A registration covariance over (dt, dtheta) in the world (target) frame as the body-frame right
    perturbation of the pose: xi = blockdiag(R^T, R^T) (dt, dtheta)."""
    if cov is None or not np.all(np.isfinite(cov)):
        return None
    R = T_world_body[:3, :3]
    J = np.zeros((6, 6))
    J[:3, :3] = R.T
    J[3:, 3:] = R.T
    C = J @ cov @ J.T
    return 0.5 * (C + C.T)


def _orthonormalize(T: FloatArray) -> FloatArray:
    """T with its rotation block projected back onto SO(3) (products of many poses drift off it)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.array(T, dtype=float)
    out[:3, :3] = R
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


def _planar(T: FloatArray, T_ref: FloatArray) -> FloatArray:
    """T with the z, roll and pitch of T_ref (relative to T_ref's frame only yaw and x, y remain)."""
    D = se3.inverse(T_ref) @ T
    yaw = math.atan2(D[1, 0], D[0, 0])
    P = np.eye(4)
    P[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    P[:2, 3] = D[:2, 3]
    return T_ref @ P


def window_twist(
    history: Sequence[tuple[float, FloatArray]], T_end: FloatArray, stamp_end: float, window: int
) -> FloatArray | None:
    """The constant body twist (v, omega per second) that moves the pose ``window`` frames before (``stamp_end``,
    ``T_end``) to it: xi = log(T_0^-1 T_end) / (t_end - t_0), with (t_0, T_0) the ``window``-th newest entry of
    ``history`` (time order, newest last; the oldest when there are fewer). None when ``history`` is empty or
    not earlier than ``stamp_end``."""
    if not history:
        return None
    stamp0, T0 = history[max(0, len(history) - window)]
    if not stamp_end > stamp0:
        return None
    return twist_from_poses(T0, T_end, stamp_end - stamp0)


def deskew_twist(
    history: Sequence[tuple[float, FloatArray]], T_end: FloatArray, stamp_end: float, tilt_window: int
) -> FloatArray | None:
    """The twist that deskews the sweep ending the window: speed and yaw rate from the last frame's motion, roll
    and pitch rates (omega_x, omega_y) averaged over ``tilt_window`` frames (:func:`window_twist`).

    Each registered relative motion carries its own error (about a centimetre and 0.1 mrad per frame on the
    simulated sequences), which a one-frame twist divides by 0.1 s. Over ``tilt_window`` frames the errors add up
    to less than ``tilt_window`` times that (independent ones grow as its square root) while the time grows
    ``tilt_window`` times. The average lags a rate that changes, which is why only the tilt rates, which follow
    the terrain slowly, are averaged: at a street corner the yaw rate changes within a few frames. The mixed
    twist is exact to first order (the rates are small over one sweep)."""
    last = window_twist(history, T_end, stamp_end, 1)
    if last is None or tilt_window <= 1:
        return last
    mean = window_twist(history, T_end, stamp_end, tilt_window)
    assert mean is not None  # the window's oldest frame is no later than the last one
    out = last.copy()
    out[3:5] = mean[3:5]
    return out


class MimSlam:
    """The incremental pipeline: feed scans in time order with :meth:`process`, then call :meth:`result`."""

    def __init__(
        self,
        config: MimSlamConfig | None = None,
        loop_config: LoopClosure3DConfig | None = None,
        optimizer_config: OptimizerConfig | None = None,
        log: LogFn | None = None,
    ) -> None:
        self.config = config or MimSlamConfig()
        self.loop_config = loop_config or LoopClosure3DConfig()
        self.optimizer_config = optimizer_config or default_optimizer_config()
        if self.config.min_range >= self.config.max_range:
            raise InputError(f"min_range {self.config.min_range} m must be below max_range {self.config.max_range} m")
        self._log_fn = log
        self._log: list[str] = []
        cfg = self.config
        self.keyframes = KeyframeStore(
            cfg.map_voxel,
            cfg.local_map_keyframes,
            max(cfg.local_map_voxel, cfg.map_voxel),
            archive_voxel=cfg.archive_voxel,
            # The query submap of a loop search reaches back submap_keyframes: keep those at full resolution too.
            archive_after=cfg.local_map_keyframes + self.loop_config.submap_keyframes + 1,
        )
        self.optimizer = IncrementalOptimizer(3, self.optimizer_config)
        # One adaptive threshold per level: level 1 absorbs the motion model's errors, level 2 only level 1's.
        self.adaptive = AdaptiveThreshold(self.config.initial_threshold, max_range=self.config.max_range)
        self.adaptive2 = AdaptiveThreshold(self.config.initial_threshold, max_range=self.config.max_range)
        self.candidates: list[LoopCandidate3D] = []
        # Recent front-end fitness scores: the baseline of the loop gate (loop_closure3d.fitness_gate).
        self._scores: deque[float] = deque(maxlen=50)
        self.counts: dict[str, int] = {
            "input_frames": 0,
            "skipped_empty": 0,
            "skipped_out_of_order": 0,
            "nonfinite_points": 0,
            "level1_failures": 0,
            "level2_failures": 0,
            "degenerate": 0,
            "deskewed": 0,
        }
        self._timing: dict[str, list[float]] = {
            k: [] for k in ("preprocess", "level1", "level2", "keyframe", "loop", "total")
        }
        # Per processed frame: reference keyframe, pose relative to it, stamp, input index, odometry pose.
        self._ref_kf: list[int] = []
        self._T_kf_frame: list[FloatArray] = []
        self._stamps: list[float] = []
        self._indices: list[int] = []
        self._odometry: list[FloatArray] = []
        # Front-end state.
        self._T_prev: FloatArray | None = None
        self._prev_cloud: FloatArray | None = None
        self._prev_stamp: float | None = None
        self._T_first: FloatArray | None = None
        self._first_raw: tuple[FloatArray, FloatArray | None] | None = None
        # (stamp, pose) of the last deskew_tilt_window + 1 accepted frames, newest last (the newest is _T_prev): the
        # constant-velocity prediction and the deskew twist's baseline.
        self._recent: deque[tuple[float, FloatArray]] = deque(maxlen=cfg.deskew_tilt_window + 1)
        self._path_m = 0.0
        self._drift_var = 0.0
        self._cooldown = 0
        self._odo_cov_since_kf = np.zeros((6, 6))
        self._chain: list[Node | Edge | Prior] = []
        self._map_targets = TargetCache()

    # ------------------------------------------------------------------------------------------- helpers
    def log(self, line: str) -> None:
        self._log.append(line)
        if self._log_fn is not None:
            self._log_fn(line)

    def _register(
        self,
        source: FloatArray,
        target: FloatArray,
        init: FloatArray,
        max_dist: float,
        cache: TargetCache | None = None,
    ) -> Registration:
        return register(source, target, init=init, config=self.config.registration(max_dist), target_cache=cache)

    def _threshold(self, adaptive: AdaptiveThreshold) -> float:
        if not self.config.adaptive_threshold:
            return self.config.fixed_threshold
        return min(max(adaptive.threshold(), self.config.min_threshold), self.config.max_threshold)

    def _prepare(self, scan: LidarScan) -> tuple[FloatArray, FloatArray | None]:
        """Finite points within [min_range, max_range] of one scan, with their times (None when unknown or
        deskewing is off)."""
        P = np.asarray(scan.points, dtype=float)
        ok = finite_mask(P) if P.shape[0] else np.zeros(0, dtype=bool)
        self.counts["nonfinite_points"] += int(ok.size - np.count_nonzero(ok))
        times = None if scan.times is None or self.config.deskew == "off" else np.asarray(scan.times, float)[ok]
        # compress(): a boolean row selection of an (N, 3) array, four times faster than P[mask].
        P = P.compress(ok, axis=0)
        if times is not None and not np.all(np.isfinite(times)):
            times = None
        if times is None and self.config.deskew == "azimuth" and P.shape[0]:
            # Relative to the middle of the sweep (KITTI's stamps are taken when the sensor faces forward).
            times = azimuth_times(P, self.config.sweep_period) - 0.5 * self.config.sweep_period
        if P.shape[0]:
            keep = crop_range(P, self.config.min_range, self.config.max_range)
            P = P.compress(keep, axis=0)
            times = None if times is None else times[keep]
        return P, times

    def _deskewed(self, P: FloatArray, times: FloatArray | None, twist: FloatArray | None) -> FloatArray:
        """``P`` in the sensor frame at the stamp under a constant twist (unchanged without times or twist)."""
        if times is None or twist is None or P.shape[0] == 0:
            return P
        return deskew(P, times, twist, reference="stamp")

    # ----------------------------------------------------------------------------------------- per frame
    def process(
        self,
        scan: LidarScan,
        T_prior_prev_cur: FloatArray | None = None,
        *,
        T_odom_lidar: FloatArray | None = None,
    ) -> FrameResult:
        """Process one scan. ``T_prior_prev_cur``: relative motion from an odometry / IMU prior since the previous
        processed scan (replaces the constant-velocity prediction). ``T_odom_lidar``: the prior's pose of this scan,
        kept with a keyframe made from it for the prior edges of the graph (``prior_factor``)."""
        cfg = self.config
        t0 = time.perf_counter()
        self.counts["input_frames"] += 1
        if self._prev_stamp is not None and not scan.stamp > self._prev_stamp:
            self.counts["skipped_out_of_order"] += 1
            self.log(
                f"frame {scan.index}: stamp {scan.stamp:.6f} s is not after the previous {self._prev_stamp:.6f} s: "
                "skipped"
            )
            return FrameResult(scan.index, scan.stamp, self._current_pose(), skipped="out_of_order")
        # Constant velocity: the last relative motion, per second for the deskew twist.
        V = np.eye(4)
        twist = None
        if self._T_prev is not None and len(self._recent) >= 2:
            V = se3.inverse(self._recent[-2][1]) @ self._T_prev
        if T_prior_prev_cur is not None:
            V = np.asarray(T_prior_prev_cur, dtype=float)
        V = _orthonormalize(V)
        if self._T_prev is not None and self._prev_stamp is not None:
            dt = scan.stamp - self._prev_stamp
            if dt > 0 and T_prior_prev_cur is not None:
                twist = twist_from_poses(np.eye(4), V, dt)
            elif len(self._recent) >= 2:
                # The last frame's motion, its tilt rates averaged (deskew_twist), ending at the previous frame.
                twist = self._window_twist(self._T_prev, self._prev_stamp, ago=1)
        P, times = self._prepare(scan)
        if P.shape[0] < 10:
            self.counts["skipped_empty"] += 1
            self.log(f"frame {scan.index}: {P.shape[0]} usable points after filtering: skipped")
            return FrameResult(scan.index, scan.stamp, self._current_pose(), skipped="empty")
        # The points kept (one per map voxel) with their times, so that they can be deskewed again once this
        # scan's own motion is estimated.
        first, _ = voxel_indices(P, cfg.map_voxel)
        P = P[first]
        times = None if times is None else times[first]
        cloud = self._deskewed(P, times, twist)
        if times is not None and twist is not None:
            self.counts["deskewed"] += 1
        sidx, _ = voxel_indices(cloud, cfg.source_voxel)
        source = cloud[sidx]
        if twist is not None and times is not None:
            # A prior's twist deskews the second scan: the first (the target) must then be deskewed too.
            self._deskew_first_keyframe(twist)
        t1 = time.perf_counter()
        timing = {"preprocess": (t1 - t0) * 1e3}

        if self._T_prev is None:
            T = np.eye(4)
            self._T_first = T
            self._first_raw = (P, times)
            self._accept_frame(scan, T, cloud, None, float("nan"), force_keyframe=True, T_odom=T_odom_lidar)
            self._prev_cloud = cloud
            self._prev_stamp = scan.stamp
            timing["total"] = (time.perf_counter() - t0) * 1e3
            self._record_timing(timing)
            return FrameResult(scan.index, scan.stamp, T, keyframe=0, time_ms=timing)

        T_pred = self._T_prev @ V
        thr = self._threshold(self.adaptive)
        # ---- level 1: scan-to-scan from the prediction
        assert self._prev_cloud is not None
        r1 = self._register(source, self._prev_cloud, V, thr)
        t2 = time.perf_counter()
        timing["level1"] = (t2 - t1) * 1e3
        level1 = r1.status.value
        if r1.status in (Status.CONVERGED, Status.MAX_ITERATIONS, Status.DEGENERATE):
            T = self._T_prev @ r1.T_target_source
        else:
            self.counts["level1_failures"] += 1
            T = T_pred
        T_l1 = T
        if r1.status is Status.DEGENERATE and cfg.levels == 1:
            self.counts["degenerate"] += 1
        cov = _body_covariance(r1.covariance, r1.T_target_source)
        score = float(r1.fitness_score)
        level2 = ""
        # ---- level 2: scan-to-keyframe map
        if cfg.levels >= 2:
            twist1 = None if times is None else self._window_twist(T_l1, scan.stamp)
            if times is not None and twist1 is not None:
                # Level 1 measured this scan's motion: deskew the source again with it before level 2 (the
                # prediction's twist is wrong wherever the motion changes, e.g. entering a turn).
                source = self._deskewed(P[sidx], times[sidx], twist1)
                self._deskew_first_keyframe(twist1)
            local = self.keyframes.local_map()
            thr2 = self._threshold(self.adaptive2)
            # The local map only changes with a new keyframe or a pose update: its tree and normals are reused.
            r2 = self._register(source, local, T_l1, thr2, self._map_targets)
            timing["level2"] = (time.perf_counter() - t2) * 1e3
            level2 = r2.status.value
            if r2.status in (Status.CONVERGED, Status.MAX_ITERATIONS, Status.DEGENERATE):
                T = r2.T_target_source
                cov = _body_covariance(r2.covariance, T)
                score = float(r2.fitness_score)
                if r2.status is Status.DEGENERATE:
                    self.counts["degenerate"] += 1
            else:
                self.counts["level2_failures"] += 1
            self.adaptive2.update(se3.inverse(T_l1) @ T, V)
        if cfg.planar and self._T_first is not None:
            T = _planar(T, self._T_first)
        self.adaptive.update(se3.inverse(T_pred) @ T_l1, V)
        if times is not None:
            # Deskew the kept cloud again with the motion just estimated (it ends at this scan): the previous scan
            # and the keyframes then carry the registration's estimate rather than the prediction's, which keeps
            # the deskew of the next scans from feeding back on itself.
            post = self._window_twist(T, scan.stamp)
            if post is not None:
                cloud = self._deskewed(P, times, post)
                self._deskew_first_keyframe(post)
        self._first_raw = None
        if math.isfinite(score):
            self._scores.append(score)
        kf = self._accept_frame(scan, T, cloud, cov, score, T_odom=T_odom_lidar)
        self._prev_cloud = cloud
        self._prev_stamp = scan.stamp
        loops = 0
        t3 = time.perf_counter()
        if kf is not None and cfg.levels >= 3 and self.loop_config.enabled:
            loops = self._loop_closure(kf)
        timing["loop"] = (time.perf_counter() - t3) * 1e3
        timing["total"] = (time.perf_counter() - t0) * 1e3
        self._record_timing(timing)
        return FrameResult(
            scan.index,
            scan.stamp,
            self._current_pose(),
            level1=level1,
            level2=level2,
            fitness_score=score,
            keyframe=None if kf is None else kf.id,
            loops=loops,
            threshold_m=thr,
            time_ms=timing,
        )

    def _window_twist(self, T_end: FloatArray, stamp_end: float, ago: int = 0) -> FloatArray | None:
        """:func:`deskew_twist` over the front end's recent frames; ``ago`` = 1 when the frame ending the window is
        the newest of them already (the prediction, before this scan is registered)."""
        hist = list(self._recent)
        return deskew_twist(hist[: len(hist) - ago], T_end, stamp_end, self.config.deskew_tilt_window)

    def _record_timing(self, timing: dict[str, float]) -> None:
        for k, v in timing.items():
            self._timing.setdefault(k, []).append(v)

    def _current_pose(self) -> FloatArray:
        return np.eye(4) if self._T_prev is None else self._T_prev.copy()

    def _accept_frame(
        self,
        scan: LidarScan,
        T: FloatArray,
        cloud: FloatArray,
        cov_body: FloatArray | None,
        score: float,
        force_keyframe: bool = False,
        T_odom: FloatArray | None = None,
    ) -> Keyframe3D | None:
        """Advance the front-end state with the frame's pose; make a keyframe when it is due."""
        cfg = self.config
        T = _orthonormalize(T)
        if self._T_prev is not None:
            step = float(np.linalg.norm((se3.inverse(self._T_prev) @ T)[:3, 3]))
            self._path_m += step
        if cov_body is not None:
            self._odo_cov_since_kf += cov_body
        self._T_prev = T
        self._recent.append((scan.stamp, T))
        kf: Keyframe3D | None = None
        if force_keyframe or keyframe_needed(
            self.keyframes.last.T_world_kf, T, cfg.keyframe_distance, math.radians(cfg.keyframe_angle_deg)
        ):
            kf = self._add_keyframe(scan, T, cloud, cov_body, score, T_odom)
        ref = self.keyframes.last
        self._ref_kf.append(ref.id)
        self._T_kf_frame.append(se3.inverse(ref.T_world_kf) @ T)
        self._stamps.append(scan.stamp)
        self._indices.append(scan.index)
        self._odometry.append(T.copy())
        return kf

    def _add_keyframe(
        self,
        scan: LidarScan,
        T: FloatArray,
        cloud: FloatArray,
        cov_body: FloatArray | None,
        score: float,
        T_odom: FloatArray | None = None,
    ) -> Keyframe3D:
        cfg = self.config
        t0 = time.perf_counter()
        kid = len(self.keyframes)
        kf = Keyframe3D(
            id=kid,
            frame=len(self._stamps),
            stamp=scan.stamp,
            cloud=cloud.astype(np.float32),
            T_world_kf=T.copy(),
            path_m=self._path_m,
            covariance=cov_body,
            fitness_score=score,
            T_odom_kf=None if T_odom is None else np.asarray(T_odom, dtype=float).copy(),
        )
        # The keyframe graph: solved incrementally with level 3; without it kept as the odometry chain (written out
        # as the run's pose graph, nothing to optimize).
        node = Node(kid, from_matrix(T), stamp=scan.stamp, payload=kid)
        if kid == 0:
            items: list[Node | Edge | Prior] = [node, Prior(0, from_matrix(T), np.eye(6) * 1e6)]
        else:
            prev = self.keyframes.last
            Z = se3.inverse(prev.T_world_kf) @ T
            s_t, s_r = _per_metre_sigmas(
                Z, cfg.odometry_sigma_translation, cfg.odometry_sigma_rotation,
                cfg.odometry_sigma_min_translation, cfg.odometry_sigma_min_rotation,
            )  # fmt: skip
            info = floored_information(self._odo_cov_since_kf, cfg.covariance_scale, s_t, s_r)
            items = [node, Edge(prev.id, kid, from_matrix(Z), info, EdgeKind.ODOMETRY)]
            fused = info
            prior_edge = self._prior_edge(prev, kf)
            if prior_edge is not None:
                items.append(prior_edge)
                fused = info + prior_edge.information
            # The drift the loop search allows for: the variance of the fused keyframe-to-keyframe motion.
            self._drift_var += float(np.trace(np.linalg.inv(fused)[:3, :3]))
        if cfg.levels >= 3:
            self.optimizer.add(items)
            self.optimizer.update()
        else:
            self._chain.extend(items)
        self._odo_cov_since_kf = np.zeros((6, 6))
        self.keyframes.add(kf)
        self._timing["keyframe"].append((time.perf_counter() - t0) * 1e3)
        return kf

    def _prior_edge(self, prev: Keyframe3D, kf: Keyframe3D) -> Edge | None:
        """The odometry / IMU prior's motion between keyframes ``prev`` and ``kf`` as a second odometry edge, with a
        diagonal information from the prior's per-metre stds; None without a prior pose for both or at levels < 3
        (nothing to fuse it in)."""
        cfg = self.config
        if not cfg.prior_factor or cfg.levels < 3 or prev.T_odom_kf is None or kf.T_odom_kf is None:
            return None
        Zp = _orthonormalize(se3.inverse(prev.T_odom_kf) @ kf.T_odom_kf)
        s_t, s_r = _per_metre_sigmas(
            Zp, cfg.prior_sigma_translation, cfg.prior_sigma_rotation,
            cfg.prior_sigma_min_translation, cfg.prior_sigma_min_rotation,
        )  # fmt: skip
        info = np.diag([s_t**-2] * 3 + [s_r**-2] * 3)
        return Edge(prev.id, kf.id, from_matrix(Zp), info, EdgeKind.ODOMETRY)

    def _deskew_first_keyframe(self, twist: FloatArray) -> None:
        """The first scan had no motion estimate to deskew with: use the second scan's (constant velocity)."""
        if self._first_raw is None:
            return
        P0, t0 = self._first_raw
        if t0 is not None:
            # While the first scan is still the previous one it is also level 1's target.
            self._prev_cloud = self._deskewed(P0, t0, twist)
            self.keyframes[0].cloud = self._prev_cloud.astype(np.float32)
            self.keyframes.touch()

    # ---------------------------------------------------------------------------------------- level 3
    def _loop_closure(self, kf: Keyframe3D) -> int:
        """Algorithm 2 for the new keyframe ``kf``: search, verify, add the first accepted edge, re-optimize."""
        lc = self.loop_config
        if self._cooldown > 0:
            self._cooldown -= 1
            return 0
        radius = search_radius(lc, self._drift_var)
        ids, dists = find_candidates(
            self.keyframes.positions(), self.keyframes.path(), kf.id, radius, lc.min_path_separation
        )
        if ids.size == 0:
            return 0
        store = self.keyframes
        n = len(store)
        q_ids = range(max(0, kf.id - lc.submap_keyframes), kf.id + 1)
        source = store.merged(q_ids, frame=kf.T_world_kf)
        source = voxel_downsample(source, self.config.source_voxel) if source.shape[0] else source
        reg = lc.registration()
        tried: list[int] = []
        for cand, dist in zip(ids.tolist(), dists.tolist(), strict=True):
            # Skip candidates adjacent to one already tried: their submaps overlap almost entirely.
            if any(abs(cand - t) <= lc.submap_keyframes for t in tried):
                continue
            if len(tried) >= lc.max_candidates:
                break
            tried.append(cand)
            ck = store[cand]
            around = range(max(0, cand - lc.submap_keyframes), min(n, cand + lc.submap_keyframes + 1))
            c_ids = [k for k in around if store[k].path_m <= kf.path_m - lc.min_path_separation]
            target = store.merged(c_ids, frame=ck.T_world_kf)
            T_init = se3.inverse(ck.T_world_kf) @ kf.T_world_kf
            res = verify_candidate(
                source, target, T_init, lc, query=kf.id, candidate=cand, distance_m=dist, radius_m=radius,
                registration=reg, reference_fitness=float(np.median(self._scores)) if self._scores else None,
                max_correction_m=correction_limit(lc, self._drift_var),
            )  # fmt: skip
            self.candidates.append(res)
            self.log(
                f"loop candidate kf {kf.id} -> kf {cand}: distance {dist:.2f} m (radius {radius:.2f} m), "
                f"{res.status}, fitness score {res.fitness_score:.4f} m^2, overlap {res.overlap:.2f}, correction "
                f"{res.correction_m:.3f} m / {res.correction_deg:.3f} deg: "
                f"{'ACCEPTED' if res.accepted else 'rejected'} ({res.reason})"
            )
            if res.accepted:
                self._close_loop(kf, res)
                return 1
        return 0

    def _close_loop(self, kf: Keyframe3D, cand: LoopCandidate3D) -> None:
        info = loop_information(cand, self.loop_config)
        self.optimizer.add_edge(cand.candidate, kf.id, from_matrix(cand.T_i_j), info, kind=EdgeKind.LOOP)
        self.optimizer.update(self.config.loop_update_iterations, full_backsubstitution=True)
        poses = {k: to_matrix(v) for k, v in self.optimizer.estimate.items()}
        T_before = kf.T_world_kf.copy()
        self.keyframes.set_poses(poses)
        # Move the front end with the correction of the current keyframe (it is the reference of the last frame).
        C = kf.T_world_kf @ se3.inverse(T_before)
        assert self._T_prev is not None
        self._T_prev = C @ self._T_prev
        self._recent = deque(((t, C @ T) for t, T in self._recent), maxlen=self._recent.maxlen)
        self._drift_var = 0.0
        self._cooldown = self.loop_config.cooldown_keyframes
        self.log(
            f"loop closed kf {cand.candidate} -> kf {kf.id}: current keyframe moved by "
            f"{float(np.linalg.norm(C[:3, 3])):.3f} m, {math.degrees(float(se3.rotation_angle(C[:3, :3]))):.3f} deg"
        )

    # ------------------------------------------------------------------------------------------ output
    def result(self) -> MimSlamResult:
        """The trajectory of all processed frames from the final keyframe poses, and the run's statistics."""
        if not self._stamps:
            raise InputError(
                f"no usable frame among {self.counts['input_frames']} input frames "
                f"({self.counts['skipped_empty']} empty, {self.counts['skipped_out_of_order']} out of order)"
            )
        if self.config.levels >= 3 and len(self.keyframes) > 1:
            # One last update with a full back-substitution: ISAM2 skips small ones (its wildfire threshold).
            self.optimizer.update(1, full_backsubstitution=True)
            est = self.optimizer.estimate
            self.keyframes.set_poses({k: to_matrix(v) for k, v in est.items()})
        kf_poses = self.keyframes.poses()
        ref = np.asarray(self._ref_kf)
        rel = np.asarray(self._T_kf_frame)
        poses = kf_poses[ref] @ rel
        if self.config.levels >= 3:
            graph = self.optimizer.current_graph()
        else:
            graph = PoseGraph(3)
            for item in self._chain:
                if isinstance(item, Node):
                    graph.insert_node(item)
                elif isinstance(item, Edge):
                    graph.insert_edge(item)
                else:
                    graph.add_prior(item.node, item.pose, item.information)
        if len(self.keyframes) < 2:
            self.log("only one keyframe: no pose graph to optimize")
        return MimSlamResult(
            stamps=np.asarray(self._stamps),
            frame_indices=np.asarray(self._indices, dtype=np.intp),
            poses=poses,
            poses_odometry=np.asarray(self._odometry),
            keyframes=self.keyframes,
            graph=graph,
            candidates=list(self.candidates),
            counts=dict(self.counts),
            timing_ms={k: np.asarray(v) for k, v in self._timing.items()},
            log=list(self._log),
            peak_rss_mb=_peak_rss_mb(),
        )


@dataclass(frozen=True)
class OdometryPrior:
    """An odometry / IMU trajectory of the LiDAR, T_odom_lidar in any fixed frame ``odom``, used as the initial guess
    of level 1 (its relative motion between consecutive processed scans replaces the constant-velocity model) and,
    with level 3 and ``MimSlamConfig.prior_factor``, as a pose-graph edge between consecutive keyframes.

    With ``stamps`` (a TUM file) the pose of a scan is interpolated at its stamp on the SE(3) geodesic, and a scan
    outside the prior's time span gets none (the constant-velocity model then applies); without stamps (a KITTI
    file) pose k belongs to the scan of input index k."""

    poses: FloatArray
    stamps: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4) or self.poses.shape[0] == 0:
            raise InputError(f"odometry prior: poses must be (N >= 1, 4, 4), got shape {self.poses.shape}")
        if self.stamps is not None and (
            self.stamps.shape != (self.poses.shape[0],) or np.any(np.diff(self.stamps) <= 0)
        ):
            raise InputError("odometry prior: stamps must be one per pose and strictly increasing")

    def pose_at(self, stamp: float, index: int) -> FloatArray | None:
        """T_odom_lidar of the scan (stamp in s, input index), or None when the prior does not cover it."""
        if self.stamps is None:
            return self.poses[index] if 0 <= index < self.poses.shape[0] else None
        t = self.stamps
        if not t[0] <= stamp <= t[-1]:
            return None
        k = int(np.searchsorted(t, stamp, side="right")) - 1
        if k >= t.size - 1:
            return self.poses[-1]
        return se3.interpolate(self.poses[k], self.poses[k + 1], float((stamp - t[k]) / (t[k + 1] - t[k])))


def run_mim_slam(
    scans: Iterable[LidarScan],
    config: MimSlamConfig | None = None,
    loop_config: LoopClosure3DConfig | None = None,
    optimizer_config: OptimizerConfig | None = None,
    *,
    log: LogFn | None = None,
    progress: Callable[[FrameResult], None] | None = None,
    prior: OdometryPrior | None = None,
) -> MimSlamResult:
    """Run the pipeline over ``scans`` (in time order) and return the result; ``prior`` gives each scan's initial
    guess from an odometry / IMU trajectory (relative to the last processed scan) and, with ``prior_factor``, the
    prior edges between keyframes."""
    slam = MimSlam(config, loop_config, optimizer_config, log=log)
    T_odom_last: FloatArray | None = None
    for scan in scans:
        T_odom = None if prior is None else prior.pose_at(scan.stamp, scan.index)
        rel = None if T_odom is None or T_odom_last is None else se3.inverse(T_odom_last) @ T_odom
        fr = slam.process(scan, rel, T_odom_lidar=T_odom)
        if fr.skipped is None:
            T_odom_last = T_odom
        if progress is not None:
            progress(fr)
    return slam.result()
