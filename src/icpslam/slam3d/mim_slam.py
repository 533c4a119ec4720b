"""MIM_SLAM: multi-level ICP LiDAR SLAM for large, sparse scenes (Wang, Zhao, Chen, Appl. Sci. 8(12) 2432, 2018).

:meth:`MimSlam.process` runs one scan through the levels, each step one call with a typed result:

0. **Preprocess** (:func:`icpslam.spatial.preprocess.preprocess_scan`, shared with every LiDAR user): non-finite
   points dropped, cropped to [min_range, max_range], one point kept per ``map_voxel`` with its per-point time
   (recorded, or estimated from the azimuth with ``deskew="azimuth"``).
1. **Predict** (:mod:`icpslam.slam3d.frontend`): constant velocity T_{k-1,k} = T_{k-2}^-1 T_{k-1}, or an odometry
   / IMU prior's relative motion; the kept points deskewed with the twist it implies, and the coarser
   ``source_voxel`` subset that is registered (KISS-ICP's double downsampling).
2. **Level 1, scan-to-scan** (Algorithm 1, point-to-plane ICP): the scan against the previous one from the
   prediction; the pose T_k = T_{k-1} T_{k-1,k} (Sec. 3.2).
3. **Level 2, scan-to-keyframe**: the result refined against the local map of the most recent keyframes
   (:mod:`icpslam.slam3d.keyframes`), the source deskewed again with level 1's motion.
4. **Keyframe**: after ``keyframe_distance`` m or ``keyframe_angle_deg`` of motion; it keeps its cloud, its pose
   and its registration covariance (Sec. 3.3), and enters the back end's pose graph (:mod:`icpslam.slam3d.backend`)
   with its odometry edge (and, with a prior, the prior's edge: ``prior_factor``).
5. **Level 3, area-neighbour loop search** (Algorithm 2, :mod:`icpslam.slam3d.loop_closure`) at each new keyframe,
   on an incremental pose graph (Sec. 3.1; ISAM2 through :class:`icpslam.posegraph.optimizer.IncrementalOptimizer`)
   whose loop edges carry a robust kernel. After an accepted closure the front end is moved by the correction of
   the current keyframe, and the local map is rebuilt from the optimized keyframes.

``levels`` selects how much runs (:attr:`MimSlamConfig.steps`, the one place that reads it): 1 is the paper's
"standard ICP" baseline (scan-to-scan odometry only), 2 adds the keyframe map (odometry without loop closure), 3 is
the full system. Frames that cannot be used (no points left, stamps out of order) are skipped, logged and counted;
a registration that fails keeps the prediction (counted).

The world frame is the LiDAR frame of the first processed scan. The trajectory of every processed frame is kept
relative to its reference keyframe, so the final trajectory follows the optimized keyframes.
"""

from __future__ import annotations

import dataclasses
import math
import resource
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.lidar import LidarScan
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.posegraph.graph import PoseGraph
from icpslam.registration import Status
from icpslam.registration.judge import REASONS, Verdict
from icpslam.slam3d.backend import BackEnd
from icpslam.slam3d.config import MimSlamConfig, default_optimizer_config
from icpslam.slam3d.frontend import FrontEnd, LevelEstimate, Prediction, Source
from icpslam.slam3d.keyframes import Keyframe3D, KeyframeStore, keyframe_needed
from icpslam.slam3d.loop_closure import LoopCandidate3D
from icpslam.slam3d.recovery import RECOVERY_KINDS, recovery_kind
from icpslam.spatial import voxel_downsample
from icpslam.spatial.deskew import MOTION_MODELS
from icpslam.spatial.preprocess import PreprocessedScan, preprocess_scan

__all__ = [
    "FrameResult",
    "MimSlam",
    "MimSlamConfig",
    "MimSlamResult",
    "OdometryPrior",
    "default_optimizer_config",
    "run_mim_slam",
]

FloatArray = NDArray[np.float64]
LogFn = Callable[[str], None]

MIN_POINTS = 10
"""A frame with fewer usable points after the range crop is skipped."""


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
    verdict1: Verdict | None = None
    verdict2: Verdict | None = None
    """The judgements of levels 1 and 2 (:mod:`icpslam.registration.judge`)."""
    recovered: str = ""
    """The hypothesis of the wide-basin search that gave the pose (empty: none ran or none passed)."""
    lost: bool = False
    """No match passed: the pose is the prediction and the map re-anchored at this frame."""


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
    judgement: dict[str, int]
    """Rejected matches by level and reason (``rejected_level1_overlap``, ...), recoveries by how
    (``recovered_by_yaw``, ...), ``frames_recovered``, ``frames_lost``."""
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
        out.update({k: int(v) for k, v in self.judgement.items()})
        for name, v in ms.items():
            out[f"{name}_median_ms"] = float(np.median(v))
            out[f"{name}_mean_ms"] = float(np.mean(v))
        if "total" in ms and ms["total"].size:
            out["frames_per_s"] = float(1e3 / np.mean(ms["total"]))
        if self.poses.shape[0] > 1:
            steps = np.linalg.norm(np.diff(self.poses[:, :3, 3], axis=0), axis=1)
            out["path_length_m"] = float(steps.sum())
        return out


def _peak_rss_mb() -> float:
    ru = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return ru / 2**20 if sys.platform == "darwin" else ru / 1024.0


@dataclass
class Track:
    """Every processed frame: stamp, input index, the front end's pose (never corrected later) and the pose
    relative to its reference keyframe, so that the final trajectory follows the optimized keyframes."""

    stamps: list[float] = field(default_factory=list)
    indices: list[int] = field(default_factory=list)
    odometry: list[FloatArray] = field(default_factory=list)
    reference: list[int] = field(default_factory=list)
    T_kf_frame: list[FloatArray] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.stamps)

    def add(self, stamp: float, index: int, T_world_lidar: FloatArray, ref: Keyframe3D) -> None:
        self.reference.append(ref.id)
        self.T_kf_frame.append(se3.inverse(ref.T_world_kf) @ T_world_lidar)
        self.stamps.append(stamp)
        self.indices.append(index)
        self.odometry.append(T_world_lidar.copy())

    def poses(self, T_world_kf: FloatArray) -> FloatArray:
        """(N, 4, 4) T_world_lidar of every frame from the keyframe poses ``T_world_kf`` (K, 4, 4)."""
        return T_world_kf[np.asarray(self.reference)] @ np.asarray(self.T_kf_frame)


class _Clock:
    """Milliseconds per step of one frame."""

    def __init__(self) -> None:
        self.start = self.mark = time.perf_counter()
        self.ms: dict[str, float] = {}

    def lap(self, step: str | None = None) -> None:
        """Time since the last lap, recorded as ``step`` (or not, when None)."""
        now = time.perf_counter()
        if step is not None:
            self.ms[step] = (now - self.mark) * 1e3
        self.mark = now

    def total(self) -> dict[str, float]:
        self.ms["total"] = (time.perf_counter() - self.start) * 1e3
        return self.ms


class MimSlam:
    """The incremental pipeline: feed scans in time order with :meth:`process`, then call :meth:`result`.

    The front end (:class:`~icpslam.slam3d.frontend.FrontEnd`: levels 1 and 2, its state in one object) and the
    back end (:class:`~icpslam.slam3d.backend.BackEnd`: keyframes, pose graph, solver, loop search) share the
    keyframe store; this class runs the steps in order and keeps the per-frame record, counts and timings."""

    def __init__(self, config: MimSlamConfig | None = None, *, log: LogFn | None = None) -> None:
        self.config = config or MimSlamConfig()
        self.steps = self.config.steps
        self._preprocess = self.config.preprocess()
        self._log_fn = log
        self._log: list[str] = []
        self.back = BackEnd(self.config, self.log)
        self.front = FrontEnd(self.config, self.back.keyframes)
        self.track = Track()
        self.counts: dict[str, int] = {
            "input_frames": 0,
            "skipped_empty": 0,
            "skipped_out_of_order": 0,
            "nonfinite_points": 0,
            "level1_failures": 0,
            "level2_failures": 0,
            "degenerate": 0,
            "degenerate_split": 0,
            "deskewed": 0,
        }
        self.judgement: dict[str, int] = {"frames_recovered": 0, "frames_lost": 0, "frames_searched_blind": 0}
        """Rejections by level and reason, recoveries by how, lost frames (flat keys of metrics.json)."""
        for level in (1, 2):
            for reason in REASONS:
                self.judgement[f"rejected_level{level}_{reason}"] = 0
        for kind in RECOVERY_KINDS:
            self.judgement[f"recovered_by_{kind}"] = 0
        self._timing: dict[str, list[float]] = {
            k: [] for k in ("preprocess", "level1", "level2", "recovery", "keyframe", "loop", "total")
        }

    @property
    def keyframes(self) -> KeyframeStore:
        return self.back.keyframes

    @property
    def candidates(self) -> list[LoopCandidate3D]:
        return self.back.candidates

    def log(self, line: str) -> None:
        self._log.append(line)
        if self._log_fn is not None:
            self._log_fn(line)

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
        clock, front = _Clock(), self.front
        self.counts["input_frames"] += 1
        if not self._in_order(scan):
            return FrameResult(scan.index, scan.stamp, front.pose(), skipped="out_of_order")
        pre = self._preprocessed(scan)  # finite, within [min_range, max_range], one point per map_voxel
        if pre is None:
            return FrameResult(scan.index, scan.stamp, front.pose(), skipped="empty")
        prediction = front.predict(scan.stamp, T_prior_prev_cur)  # T_{k-1,k}: constant velocity or the prior
        source = front.deskew(pre, prediction)  # deskewed with the predicted twist; the source_voxel subset
        self.counts["deskewed"] += source.deskewed
        clock.lap("preprocess")
        if front.state.last is None:
            return self._first_frame(scan, source, T_odom_lidar, clock)
        level1 = front.level1(source, prediction)  # Algorithm 1 scan-to-scan: T_k = T_{k-1} T_{k-1,k} (Sec. 3.2)
        clock.lap("level1")
        level2 = None
        if self.steps.scan_to_map:
            level2 = front.level2(scan.stamp, source, prediction, level1)  # Algorithm 1 onto the local map
            clock.lap("level2")
        estimate = level1 if level2 is None else level2
        # A rejected match is never kept: searched again. Without a measured velocity (the first motion, or after a
        # re-anchor) and no prior, the prediction is no motion at all and the local match started blind: searched too.
        rc = self.config.recovery
        blind = prediction.blind and rc.enabled and rc.search_without_velocity
        # A rejected level 1 makes level 2 suspect as well: level 2 then started from the same prediction that
        # misled level 1, so its agreement with it is no evidence. The search decides, level 2's answer among its
        # hypotheses.
        if not estimate.accepted or not level1.accepted or blind:
            estimate = self._recover(scan, source, prediction, level1, estimate)
            clock.lap("recovery")
        self._count(scan, level1, level2, estimate)
        if prediction.blind and estimate.accepted and estimate.status is Status.DEGENERATE:
            # The first motion (or the first after a re-anchor) fixes the velocity every later prediction scales; a
            # degenerate match leaves it unchecked along its weak axes (the gates cannot see a wrong speed there).
            axes = ", ".join(estimate.registration.degenerate_axes) if estimate.registration is not None else "?"
            self.log(
                f"frame {scan.index}: the first motion's match is degenerate along {axes}: the velocity it starts "
                "is unchecked along them"
            )
        T, cloud = front.update(scan.stamp, source, prediction, level1, estimate)  # thresholds, re-deskew
        kf = self._accept(scan, T, cloud, estimate.covariance, estimate.fitness_score, T_odom_lidar,
                          lost=estimate.lost, dt=prediction.dt_s)  # keyframe  # fmt: skip
        clock.lap()
        loops = self._loop_search(kf) if kf is not None and self.steps.loop_search else 0  # Algorithm 2
        clock.lap("loop")
        return self._frame_result(scan, (level1, level2), estimate, kf, loops, clock)

    def _in_order(self, scan: LidarScan) -> bool:
        """False (counted, logged) for a scan whose stamp is not after the previous accepted one."""
        last = self.front.state.last
        if last is None or scan.stamp > last[0]:
            return True
        self.counts["skipped_out_of_order"] += 1
        self.log(f"frame {scan.index}: stamp {scan.stamp:.6f} s is not after the previous {last[0]:.6f} s: skipped")
        return False

    def _preprocessed(self, scan: LidarScan) -> PreprocessedScan | None:
        """Step 0, the shared preprocessing; None (counted, logged) when too few points are left."""
        pre = preprocess_scan(scan, self._preprocess)
        self.counts["nonfinite_points"] += pre.counts["nonfinite"]
        if pre.counts["cropped"] >= MIN_POINTS:
            return pre
        self.counts["skipped_empty"] += 1
        self.log(f"frame {scan.index}: {pre.counts['cropped']} usable points after filtering: skipped")
        return None

    def _first_frame(self, scan: LidarScan, source: Source, T_odom: FloatArray | None, clock: _Clock) -> FrameResult:
        """The first usable scan defines the world frame and is the first keyframe."""
        T = self.front.start(source)
        self._accept(scan, T, source.cloud, None, float("nan"), T_odom, force_keyframe=True)
        timing = clock.total()
        self._record_timing(timing)
        return FrameResult(scan.index, scan.stamp, T, keyframe=0, time_ms=timing)

    def _recover(
        self, scan: LidarScan, source: Source, prediction: Prediction, level1: LevelEstimate, estimate: LevelEstimate
    ) -> LevelEstimate:
        """The wide-basin search after a rejected match (:mod:`icpslam.slam3d.recovery`), logged; without it (or
        when nothing passes) the frame is lost: the prediction, and the pipeline re-anchors."""
        assert prediction.T_world_predicted is not None
        if self.config.recovery.enabled:
            out = self.front.recover(scan.stamp, source, prediction, level1, estimate)
        else:
            out = dataclasses.replace(estimate, usable=False, T_world_lidar=prediction.T_world_predicted, lost=True)
        rec = out.recovery
        tried = "" if rec is None else f" ({rec.time_ms:.0f} ms: {rec.describe()})"
        if out.lost:
            self.log(f"frame {scan.index}: LOST: no hypothesis passed the judge{tried}; the map re-anchors here")
        elif rec is not None and rec.best is not None:
            ev = rec.best.verdict.evidence
            self.log(
                f"frame {scan.index}: recovered by {rec.best.label} (overlap {ev.overlap:.2f}, consensus "
                f"{ev.consensus:.2f}, residual "
                f"{ev.residual_m:.3f} m, motion {ev.motion_m:.2f} m / {ev.motion_deg:.1f} deg){tried}"
            )
        return out

    def _count(
        self, scan: LidarScan, level1: LevelEstimate, level2: LevelEstimate | None, estimate: LevelEstimate
    ) -> None:
        """Every rejection by level and reason (logged with the frame), the recoveries by how, the lost frames; the
        degenerate registrations that gave the pose."""
        for level, e in ((1, level1), (2, level2)):
            v = None if e is None else e.verdict
            if v is None or v.accepted:
                continue
            self.counts[f"level{level}_failures"] += 1
            for reason in v.reasons:
                key = f"rejected_level{level}_{reason}"
                self.judgement[key] = self.judgement.get(key, 0) + 1
            self.log(f"frame {scan.index}: level {level} rejected: {v.describe()}")
        rec = estimate.recovery
        rejected = any(e is not None and e.verdict is not None and not e.verdict.accepted for e in (level1, level2))
        if rec is not None and not rejected:
            self.judgement["frames_searched_blind"] += 1  # no rejection: searched for want of a velocity
        elif rec is not None and rec.best is not None and not estimate.lost:
            self.judgement["frames_recovered"] += 1
            kind = recovery_kind(rec.best.label)
            self.judgement[f"recovered_by_{kind}"] = self.judgement.get(f"recovered_by_{kind}", 0) + 1
        if estimate.lost:
            self.judgement["frames_lost"] += 1
        if estimate.status is Status.DEGENERATE and estimate.accepted:
            self.counts["degenerate"] += 1
        # Matches whose x, y and yaw came from the points above the ground (degenerate_above_ground).
        self.counts["degenerate_split"] += sum(e is not None and e.split for e in (level1, level2))

    def _accept(
        self,
        scan: LidarScan,
        T: FloatArray,
        cloud: FloatArray,
        covariance: FloatArray | None,
        score: float,
        T_odom: FloatArray | None,
        force_keyframe: bool = False,
        lost: bool = False,
        dt: float = float("nan"),
    ) -> Keyframe3D | None:
        """Advance the front end to the frame's pose; the keyframe step: a new keyframe when due (or forced),
        handed to the back end's graph. A ``lost`` frame (no match passed, its pose is the prediction) is made a
        keyframe whose odometry edge has only the platform's motion limits over ``dt`` as its stds, and the map
        and the motion model start again from it (re-anchoring)."""
        cfg = self.config
        motion = self.front.state.motion
        T = self.front.advance(scan.stamp, T, cloud, covariance)
        if (now := self.front.state.motion) != motion:
            errors = ", ".join(f"{m} {e * 100:.1f} cm" for m, e in self.front.state.motion_errors.items())
            self.log(f"frame {scan.index}: motion model {motion} -> {now} (extrapolation errors {errors})")
        kf: Keyframe3D | None = None
        if (
            lost
            or force_keyframe
            or keyframe_needed(
                self.keyframes.last.T_world_kf, T, cfg.keyframe_distance, math.radians(cfg.keyframe_angle_deg)
            )
        ):
            t0 = time.perf_counter()
            kf = Keyframe3D(
                id=len(self.keyframes),
                frame=len(self.track),
                stamp=scan.stamp,
                cloud=cloud.astype(np.float32),
                T_world_kf=T.copy(),
                path_m=self.front.state.path_m,
                covariance=covariance,
                fitness_score=score,
                T_odom_kf=None if T_odom is None else np.asarray(T_odom, dtype=float).copy(),
            )
            lost_sigmas = None
            if lost:
                j = cfg.judge
                gap = dt if math.isfinite(dt) and dt > 0 else 1.0
                lost_sigmas = (max(1.0, j.max_speed * gap), min(math.pi, math.radians(j.max_rotation_rate) * gap))
            self.back.add_keyframe(kf, self.front.take_covariance(), lost_sigmas)
            if lost:
                self.keyframes.reanchor()
                self.front.reanchor()
            self._timing["keyframe"].append((time.perf_counter() - t0) * 1e3)
        self.track.add(scan.stamp, scan.index, T, self.keyframes.last)
        return kf

    def _loop_search(self, kf: Keyframe3D) -> int:
        """Level 3 for a new keyframe: Algorithm 2; an accepted closure re-optimizes the graph and moves the front
        end with the current keyframe. Returns the number of loops closed (0 or 1)."""
        scores = self.front.state.scores
        search = self.back.search_loop(kf, float(np.median(scores)) if scores else None)
        if search.accepted is None:
            return 0
        self.front.correct(self.back.close_loop(kf, search.accepted))
        return 1

    def _frame_result(
        self,
        scan: LidarScan,
        levels: tuple[LevelEstimate, LevelEstimate | None],
        estimate: LevelEstimate,
        kf: Keyframe3D | None,
        loops: int,
        clock: _Clock,
    ) -> FrameResult:
        timing = clock.total()
        self._record_timing(timing)
        level1, level2 = levels
        rec = estimate.recovery
        return FrameResult(
            scan.index,
            scan.stamp,
            self.front.pose(),
            level1=level1.status.value,
            level2="" if level2 is None else level2.status.value,
            fitness_score=estimate.fitness_score,
            keyframe=None if kf is None else kf.id,
            loops=loops,
            threshold_m=level1.threshold_m,
            time_ms=timing,
            verdict1=level1.verdict,
            verdict2=None if level2 is None else level2.verdict,
            recovered="" if rec is None or rec.best is None or estimate.lost else rec.best.label,
            lost=estimate.lost,
        )

    def _record_timing(self, timing: dict[str, float]) -> None:
        for k, v in timing.items():
            self._timing.setdefault(k, []).append(v)

    # ------------------------------------------------------------------------------------------ output
    def result(self) -> MimSlamResult:
        """The trajectory of all processed frames from the final keyframe poses, and the run's statistics."""
        if not len(self.track):
            raise InputError(
                f"no usable frame among {self.counts['input_frames']} input frames "
                f"({self.counts['skipped_empty']} empty, {self.counts['skipped_out_of_order']} out of order)"
            )
        graph = self.back.finish()
        poses = self.track.poses(self.keyframes.poses())
        if len(self.keyframes) < 2:
            self.log("only one keyframe: no pose graph to optimize")
        return MimSlamResult(
            stamps=np.asarray(self.track.stamps),
            frame_indices=np.asarray(self.track.indices, dtype=np.intp),
            poses=poses,
            poses_odometry=np.asarray(self.track.odometry),
            keyframes=self.keyframes,
            graph=graph,
            candidates=list(self.candidates),
            counts=dict(self.counts)
            | (
                # sweep_motion auto: the frames it registered under each model (metrics count_motion_*_frames)
                {f"motion_{m}_frames": int(self.front.state.motion_frames[m]) for m in MOTION_MODELS}
                if self.config.sweep_motion == "auto"
                else {}
            ),
            judgement=dict(self.judgement),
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
    *,
    log: LogFn | None = None,
    progress: Callable[[FrameResult], None] | None = None,
    prior: OdometryPrior | None = None,
) -> MimSlamResult:
    """Run the pipeline over ``scans`` (in time order) and return the result; ``prior`` gives each scan's initial
    guess from an odometry / IMU trajectory (relative to the last processed scan) and, with ``prior_factor``, the
    prior edges between keyframes."""
    slam = MimSlam(config, log=log)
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
