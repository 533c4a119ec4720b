"""MIM_SLAM's front end: levels 1 and 2 of the multi-level ICP (Wang, Zhao, Chen 2018, Sec. 3.2), one step each.

- :meth:`FrontEnd.predict`: the motion since the previous frame, constant velocity T_{k-1,k} = T_{k-2}^-1 T_{k-1}
  (or an odometry / IMU prior's), and the twist that deskews the sweep (:func:`deskew_twist`);
- :meth:`FrontEnd.deskew`: the scan's kept points (from :func:`icpslam.spatial.preprocess.preprocess_scan`)
  deskewed with that twist, and the coarser subset that is registered;
- :meth:`FrontEnd.level1`: **level 1**, scan-to-scan (Algorithm 1, point-to-plane ICP) from the prediction;
- :meth:`FrontEnd.level2`: **level 2**, the result refined against the local map of the recent keyframes;
- :meth:`FrontEnd.update`: planar projection, the adaptive thresholds, the kept cloud deskewed with the estimate;
- :meth:`FrontEnd.advance`: the state moved to the frame's pose (Sec. 3.2: T_k = T_{k-1} T_{k-1,k}).

Every step returns a small frozen result; all that carries over from frame to frame is in :class:`FrontEndState`.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from icpslam.geometry import se3
from icpslam.registration import (
    AdaptiveThreshold,
    Registration,
    RegistrationConfig,
    SourceSupport,
    Status,
    TargetCache,
    register,
)
from icpslam.registration.continuous import MotionPrior, SweepRegistration, register_sweep
from icpslam.registration.correspondences import TargetModel
from icpslam.registration.degeneracy import AXIS_NAMES
from icpslam.registration.icp import METHODS
from icpslam.registration.judge import MatchJudge, Verdict, surface_fit
from icpslam.registration.result import USABLE
from icpslam.slam3d.config import MimSlamConfig
from icpslam.slam3d.keyframes import KeyframeStore
from icpslam.slam3d.loop_closure import target_to_tangent_covariance
from icpslam.slam3d.recovery import GlobalFeatures, Hypothesis, RecoveryResult, ground_rows, recover
from icpslam.spatial import voxel_indices, voxel_rows
from icpslam.spatial.deskew import MOTION_MODELS, MotionModel, convert_twist, deskew, motion_exp, twist_from_poses
from icpslam.spatial.preprocess import PreprocessedScan, segment_ground_patches

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

# The world frame is the LiDAR frame of the first processed scan.
T_WORLD_FIRST = np.eye(4)
T_WORLD_FIRST.flags.writeable = False
MIN_BLIND_POINTS = 100
"""Fewest points above the ground for a blind level-1 match on them alone."""
HORIZONTAL = frozenset(("x", "y", "yaw"))
"""The axes the ground leaves to the structure above it (:meth:`FrontEnd._horizontal_above_ground`)."""
HORIZONTAL_INDEX = tuple(AXIS_NAMES[3].index(a) for a in ("x", "y", "yaw"))
"""x, y and yaw in a registration covariance over (dt, dtheta), in the degeneracy test's axis order."""


def window_twist(
    history: Sequence[tuple[float, FloatArray]], T_end: FloatArray, stamp_end: float, window: int,
    model: MotionModel = "screw",
) -> FloatArray | None:  # fmt: skip
    """The constant twist (v, omega per second) that moves the pose ``window`` frames before (``stamp_end``,
    ``T_end``) to it under ``model`` (:func:`twist_from_poses`; the screw's is xi = log(T_0^-1 T_end) / (t_end -
    t_0)), with (t_0, T_0) the ``window``-th newest entry of ``history`` (time order, newest last; the oldest when
    there are fewer). None when ``history`` is empty or not earlier than ``stamp_end``."""
    if not history:
        return None
    stamp0, T0 = history[max(0, len(history) - window)]
    if not stamp_end > stamp0:
        return None
    return twist_from_poses(T0, T_end, stamp_end - stamp0, model)


_MOTION_AVERAGING = 0.2
"""``sweep_motion: auto``: the weight of the newest frame in each model's running error (about five frames)."""


def extrapolation_error(recent: Sequence[tuple[float, FloatArray]], model: MotionModel) -> float | None:
    """How far (m) the newest pose of ``recent`` ((stamp, T_world_lidar), newest last) lies from the pose that
    ``model`` extrapolates from the two before it: the motion between those two, as a twist per second
    (:func:`~icpslam.spatial.deskew.twist_from_poses`), carried on over the newest gap
    (:func:`~icpslam.spatial.deskew.motion_exp`). A car's velocity turns with its heading (the screw predicts it);
    a sensor that swings on a straight path keeps its velocity in the world (decoupled). None without three poses
    or with a gap that is not positive."""
    if len(recent) < 3:
        return None
    (t0, T_a), (t1, T_b), (t2, T_c) = recent[-3], recent[-2], recent[-1]
    if not (t1 > t0 and t2 > t1):
        return None
    twist = twist_from_poses(T_a, T_b, t1 - t0, model)
    T_pred = T_b @ motion_exp((t2 - t1) * twist, model)
    return float(np.linalg.norm(T_pred[:3, 3] - T_c[:3, 3]))


def constant_velocity(recent: Sequence[tuple[float, FloatArray]], stamp: float) -> FloatArray:
    """The constant-velocity prediction T_{k-1,k} from the last two frames (stamp, T_world_lidar) of ``recent``,
    scaled to the real gap: the last motion V = T_{k-2}^-1 T_{k-1} over dt_prev, repeated for dt = stamp - t_{k-1}
    as exp(log(V) dt / dt_prev) (the same body twist). Irregular keyframe streams, dropped frames and slow sensors
    then get the motion of their own gap; identity with fewer than two frames."""
    if len(recent) < 2:
        return np.eye(4)
    (t0, T0), (t1, T1) = recent[-2], recent[-1]
    V = orthonormalize(se3.inverse(T0) @ T1)
    dt_prev, dt = t1 - t0, stamp - t1
    if not (dt_prev > 0 and dt > 0):
        return V
    ratio = dt / dt_prev
    return V if ratio == 1.0 else orthonormalize(se3.exp(se3.log(V) * ratio))


def deskew_twist(
    history: Sequence[tuple[float, FloatArray]], T_end: FloatArray, stamp_end: float, tilt_window: int,
    model: MotionModel = "screw",
) -> FloatArray | None:  # fmt: skip
    """The twist that deskews the sweep ending the window: speed and yaw rate from the last frame's motion, roll
    and pitch rates (omega_x, omega_y) averaged over ``tilt_window`` frames (:func:`window_twist`).

    Each registered relative motion carries its own error (about a centimetre and 0.1 mrad per frame on the
    simulated sequences), which a one-frame twist divides by 0.1 s. Over ``tilt_window`` frames the errors add up
    to less than ``tilt_window`` times that (independent ones grow as its square root) while the time grows
    ``tilt_window`` times. The average lags a rate that changes, which is why only the tilt rates, which follow
    the terrain slowly, are averaged: at a street corner the yaw rate changes within a few frames. The mixed
    twist is exact to first order (the rates are small over one sweep)."""
    last = window_twist(history, T_end, stamp_end, 1, model)
    if last is None or tilt_window <= 1:
        return last
    mean = window_twist(history, T_end, stamp_end, tilt_window, model)
    assert mean is not None  # the window's oldest frame is no later than the last one
    out = last.copy()
    out[3:5] = mean[3:5]
    return out


def orthonormalize(T: FloatArray) -> FloatArray:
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


def planar(T: FloatArray, T_ref: FloatArray) -> FloatArray:
    """T with the z, roll and pitch of T_ref (relative to T_ref's frame only yaw and x, y remain)."""
    D = se3.inverse(T_ref) @ T
    yaw = math.atan2(D[1, 0], D[0, 0])
    P = np.eye(4)
    P[:2, :2] = [[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]]
    P[:2, 3] = D[:2, 3]
    return T_ref @ P


def horizontal_chi2(T_from: FloatArray, T_to: FloatArray, covariance: FloatArray | None) -> float:
    """The squared Mahalanobis distance of ``T_to``'s x, y and yaw from ``T_from``'s under ``covariance``, a
    registration covariance over (dt, dtheta) in the target frame (t = t^ + dt, R = Exp(dtheta) R^, the convention
    of :func:`~icpslam.slam3d.loop_closure.target_to_tangent_covariance`); NaN when it is missing, not finite or
    singular in those axes."""
    if covariance is None or not np.all(np.isfinite(covariance)):
        return float("nan")
    dt = T_to[:3, 3] - T_from[:3, 3]
    dtheta = se3.so3_log(T_to[:3, :3] @ T_from[:3, :3].T)
    d = np.array([dt[0], dt[1], dtheta[2]])
    C = np.asarray(covariance, dtype=float)[np.ix_(HORIZONTAL_INDEX, HORIZONTAL_INDEX)]
    try:
        return float(d @ np.linalg.solve(C, d))
    except np.linalg.LinAlgError:
        return float("nan")


def body_covariance(cov: FloatArray | None, T_world_body: FloatArray) -> FloatArray | None:
    """A registration covariance over (dt, dtheta) in the world (target) frame as the body-frame right
    perturbation of the pose (:func:`~icpslam.slam3d.loop_closure.target_to_tangent_covariance`); None when it
    is missing or not finite."""
    if cov is None or not np.all(np.isfinite(cov)):
        return None
    return target_to_tangent_covariance(cov, T_world_body)


def deskewed(
    P: FloatArray, times: FloatArray | None, twist: FloatArray | None, model: MotionModel = "screw",
    rate: tuple[FloatArray, float] | None = None,
) -> FloatArray:  # fmt: skip
    """``P`` in the sensor frame at the stamp under ``twist`` (changing at ``rate`` when given) and the motion
    ``model`` (unchanged without times or twist)."""
    if times is None or twist is None or P.shape[0] == 0:
        return P
    return deskew(P, times, twist, reference="stamp", rate=rate, model=model)


def _model(cache: TargetCache, target: FloatArray, cfg: RegistrationConfig) -> TargetModel:
    """The full-resolution target model (tree, normals) ``cache`` holds after a registration onto ``target`` (built
    if it has none, as after a registration that stopped before building it)."""
    return cache.current_model(target, cfg, METHODS[cfg.method](cfg))


@dataclass(frozen=True)
class Prediction:
    """Predict: the motion T_{k-1,k} since the previous frame and what it implies."""

    T_last_current: FloatArray
    """Constant velocity (the previous frame's motion) or the prior's relative motion; identity on the first frame."""
    T_world_predicted: FloatArray | None
    """T_{k-1} T_{k-1,k}: the prediction of the pose (None on the first frame)."""
    twist: FloatArray | None
    """The body twist (per second) that deskews this sweep; None when there is no motion estimate yet."""
    dt_s: float = float("nan")
    """Time since the previous frame."""
    dt_prev_s: float | None = None
    """The gap before that, over which the constant velocity was measured (None without it)."""
    from_prior: bool = False
    """The motion is an odometry / IMU prior's."""

    @property
    def blind(self) -> bool:
        """No measured velocity (the first motion, or after a re-anchor) and no prior: the prediction is no motion."""
        return self.dt_prev_s is None and not self.from_prior


@dataclass(frozen=True)
class Source:
    """The scan ready for registration: its kept points deskewed with the prediction's twist, and the subset
    registered (one per ``source_voxel``: KISS-ICP's double downsampling, a dense target and a sparse source)."""

    points: FloatArray
    """One point per ``map_voxel`` as measured (the preprocessing's output: deskewed again later)."""
    times: FloatArray | None
    cloud: FloatArray
    """``points`` deskewed with the prediction's twist (``points`` themselves when it cannot be)."""
    index: IntArray
    """Rows of ``cloud`` that are registered."""
    deskewed: bool

    @property
    def registered(self) -> FloatArray:
        return self.cloud[self.index]

    @cached_property
    def time_span(self) -> float:
        """Span (s) of the registered points' times; 0 without times (asked by levels 1 and 2 alike)."""
        if self.times is None or self.index.size == 0:
            return 0.0
        return float(np.ptp(self.times[self.index]))


@dataclass(frozen=True)
class LevelEstimate:
    """The outcome of level 1 or 2: the pose estimate after it and what the registration said."""

    status: Status
    usable: bool
    """The registration gave the estimate (else the level kept the one it started from)."""
    T_world_lidar: FloatArray
    covariance: FloatArray | None
    """6x6 body-frame covariance of the registration (right perturbation)."""
    fitness_score: float
    """Algorithm 1's fitness score: the mean squared distance of the pairs (m^2)."""
    threshold_m: float
    """The correspondence distance used (Algorithm 1, line 5)."""
    verdict: Verdict | None = None
    """The judgement of the match (:mod:`icpslam.registration.judge`); None when it was not judged."""
    registration: Registration | None = None
    recovery: RecoveryResult | None = None
    """The wide-basin search that gave this estimate (:mod:`icpslam.slam3d.recovery`), if one ran."""
    lost: bool = False
    """No match passed: the estimate is the prediction and the pipeline re-anchors."""
    twist: FloatArray | None = None
    """The sweep's own twist (v, omega per second) when the level estimated it (``continuous_time``)."""
    twist_rate: tuple[FloatArray, float] | None = None
    """(alpha, t_c): the twist's linear change over the sweep when the level estimated it so (``ct_twist_rate``)."""
    split: bool = False
    """x, y and yaw came from the points above the ground (:meth:`FrontEnd._horizontal_above_ground`)."""

    @property
    def accepted(self) -> bool:
        """The registration gave the estimate and the judge accepted it."""
        return self.usable and (self.verdict is None or self.verdict.accepted)


@dataclass(frozen=True)
class RefinedCloud:
    """The kept cloud that level 2's fine refinement deskewed (``twist``; None: the cloud as deskewed before, or
    without times) and the compiled model (tree, the PCA normals of the refined rows) its GICP source normals came
    from. When the frame keeps that same cloud, :meth:`FrontEnd.update` reuses it and hands the model to the next
    frame's level 1, whose target it is: no second deskew, tree or those normals."""

    points: FloatArray
    """The frame's kept points as measured (:attr:`Source.points`, the same array)."""
    twist: FloatArray | None
    cloud: FloatArray
    model: TargetModel | None


@dataclass
class FrontEndState:
    """All that the front end carries from frame to frame."""

    recent: deque[tuple[float, FloatArray]]
    """(stamp, T_world_lidar) of the last ``deskew_tilt_window + 1`` accepted frames, newest last: the previous
    pose, the constant-velocity prediction and the deskew twist's baseline."""
    level1_threshold: AdaptiveThreshold
    level2_threshold: AdaptiveThreshold
    """One adaptive threshold per level: level 1 absorbs the motion model's errors, level 2 only level 1's."""
    scores: deque[float] = field(default_factory=lambda: deque(maxlen=50))
    """Recent fitness scores: the baseline of the loop gate (:func:`~icpslam.slam3d.loop_closure.fitness_gate`)."""
    target: FloatArray | None = None
    """Level 1's target: the previous frame's kept cloud."""
    first_raw: tuple[FloatArray, FloatArray | None] | None = None
    """The first frame's points and times, until the second frame's motion estimate deskews it."""
    path_m: float = 0.0
    covariance_since_keyframe: FloatArray = field(default_factory=lambda: np.zeros((6, 6)))
    map_targets: TargetCache = field(default_factory=TargetCache)
    """Level 2's local map only changes with a new keyframe or a pose update: its tree and normals are reused."""
    scan_targets: TargetCache = field(default_factory=lambda: TargetCache(copy_target=False))
    """Level 1's target model, kept after the registration for the judge's overlap test."""
    judge1: MatchJudge = field(default_factory=MatchJudge)
    judge2: MatchJudge = field(default_factory=MatchJudge)
    """One judge per level: each learns the overlap, residual and spreads of its own accepted matches."""
    search_targets: TargetCache = field(default_factory=TargetCache)
    search_features: GlobalFeatures = field(default_factory=GlobalFeatures)
    """The recovery search's target models and the local map's FPFH (kept while the map is unchanged)."""
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    """The recovery's RANSAC draws (seeded from ``recovery.seed``)."""
    refine_rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(0))
    """The draws of level 2's fine refinement (seeded from ``level2_refine_seed``)."""
    sweep_twist: FloatArray | None = None
    """The previous sweep's own twist (``continuous_time``), None when it was not estimated."""
    refined: RefinedCloud | None = None
    """This frame's kept cloud as level 2's fine refinement deskewed it, with its model (until :meth:`update`)."""
    motion: MotionModel = "screw"
    """The motion model in use (``sweep_motion: auto`` chooses it; else the configured one)."""
    motion_errors: dict[str, float] = field(default_factory=dict)
    """auto: each model's extrapolation error (:func:`extrapolation_error`), averaged over the recent frames (m)."""
    motion_samples: int = 0
    """auto: how many frames' errors are in ``motion_errors``."""
    motion_frames: Counter[str] = field(default_factory=Counter)
    """Frames registered under each motion model."""

    @property
    def last(self) -> tuple[float, FloatArray] | None:
        """(stamp, pose) of the previous accepted frame."""
        return self.recent[-1] if self.recent else None


class FrontEnd:
    """Levels 1 and 2 over a shared :class:`KeyframeStore` (the back end adds the keyframes)."""

    def __init__(self, config: MimSlamConfig, keyframes: KeyframeStore) -> None:
        self.config = config
        self.keyframes = keyframes
        self.state = FrontEndState(
            recent=deque(maxlen=config.deskew_tilt_window + 1),
            level1_threshold=AdaptiveThreshold(config.initial_threshold, max_range=config.max_range),
            level2_threshold=AdaptiveThreshold(config.initial_threshold, max_range=config.max_range),
            judge1=MatchJudge(config.judge),
            judge2=MatchJudge(config.judge),
            rng=np.random.default_rng(config.recovery.seed),
            refine_rng=np.random.default_rng(config.level2_refine_seed),
            motion="screw" if config.sweep_motion == "auto" else config.sweep_motion,
        )

    def predict(self, stamp: float, T_prior_last_current: FloatArray | None) -> Prediction:
        """Constant velocity over the real gap (:func:`constant_velocity`), or the prior's motion, which wins where
        it is given; the deskew twist from the prior's motion over the elapsed time or from the recent frames
        (:func:`deskew_twist`)."""
        s, last = self.state, self.state.last
        V = constant_velocity(s.recent, stamp)
        if T_prior_last_current is not None:
            V = orthonormalize(np.asarray(T_prior_last_current, dtype=float))
        if last is None:
            return Prediction(V, None, None)
        twist = None
        dt = stamp - last[0]
        dt_prev = last[0] - s.recent[-2][0] if len(s.recent) >= 2 else None
        if dt > 0 and T_prior_last_current is not None:
            twist = twist_from_poses(np.eye(4), V, dt, self.state.motion)
        elif s.sweep_twist is not None:
            # The previous sweep's own twist: one sweep closer to this one than the motion up to its stamp.
            twist = s.sweep_twist
        elif len(s.recent) >= 2:
            # The last frame's motion, its tilt rates averaged (deskew_twist), ending at the previous frame.
            twist = self._twist(last[1], last[0], ago=1)
        return Prediction(V, last[1] @ V, twist, dt, dt_prev, T_prior_last_current is not None)

    def deskew(self, pre: PreprocessedScan, prediction: Prediction) -> Source:
        """The kept points deskewed with the prediction's twist, and the registered subset."""
        cloud = self._deskewed(pre.points, pre.times, prediction.twist)
        index, _ = voxel_indices(cloud, self.config.source_voxel)
        done = pre.times is not None and prediction.twist is not None
        if done:
            # A prior's twist deskews the second scan: the first (the target) must then be deskewed too.
            self._deskew_first_keyframe(prediction.twist)
        return Source(pre.points, pre.times, cloud, index, done)

    def level1(self, source: Source, prediction: Prediction) -> LevelEstimate:
        """Level 1: Algorithm 1 of the source onto the previous frame's cloud from T_{k-1,k}; the pose
        T_k = T_{k-1} T_{k-1,k} (Sec. 3.2), or the prediction when the registration failed. Judged by the level's
        :class:`~icpslam.registration.judge.MatchJudge`."""
        last, target = self.state.last, self.state.target
        assert last is not None and target is not None and prediction.T_world_predicted is not None
        thr = self._threshold(self.state.level1_threshold)
        V = prediction.T_last_current
        cfg = self.config.registration(thr, level=1, blind=prediction.blind)
        points = self._blind_points(source) if prediction.blind else source.registered
        sweep_twist, rate, evidence_points = None, None, source.registered
        if self._continuous(source, 1, prediction) and prediction.twist is not None and not prediction.blind:
            ct = self._register_sweep(source, target, V, np.eye(4), prediction, prediction.twist, cfg,
                                      self.state.scan_targets)  # fmt: skip
            r, evidence_points, sweep_twist, rate = ct.registration, ct.points, ct.twist, ct.rate
        else:
            # GICP's source covariances over the kept cloud the registered points were drawn from (not blind: its
            # points above the ground are no rows of it).
            support = (
                SourceSupport(source.cloud, source.index) if cfg.method == "gicp" and not prediction.blind else None
            )
            r = register(
                points, target, init=V, config=cfg, target_cache=self.state.scan_targets, source_support=support
            )

        def judged(r: Registration) -> Verdict:
            ev = self.state.judge1.evidence(
                r, se3.transform_points(r.T_target_source, evidence_points),
                _model(self.state.scan_targets, target, cfg), dt=prediction.dt_s, dt_prev=prediction.dt_prev_s,
                T_motion=r.T_target_source, T_deviation=se3.inverse(V) @ r.T_target_source,
            )  # fmt: skip
            return self.state.judge1.judge(ev)

        verdict, whole = judged(r), r
        if verdict.accepted and not prediction.blind:
            r, verdict = self._horizontal_above_ground(r, verdict, evidence_points, target, cfg,
                                                       self.state.scan_targets, judged)  # fmt: skip
        usable = r.status in USABLE
        T = last[1] @ r.T_target_source if usable else prediction.T_world_predicted
        cov = body_covariance(r.covariance, r.T_target_source)
        return LevelEstimate(r.status, usable, T, cov, float(r.fitness_score), thr, verdict, r, twist=sweep_twist,
                             twist_rate=rate, split=r is not whole)  # fmt: skip

    def level2(self, stamp: float, source: Source, prediction: Prediction, level1: LevelEstimate) -> LevelEstimate:
        """Level 2: Algorithm 1 of the source onto the local map from level 1's pose (from the prediction when the
        judge rejected level 1); the starting estimate stays when the registration fails. Judged against the
        prediction and, when level 1 was accepted, for its agreement with level 1."""
        assert prediction.T_world_predicted is not None
        start = level1.T_world_lidar if level1.accepted else prediction.T_world_predicted
        points, cloud = source.registered, source.cloud
        twist = None if source.times is None else self._twist(start, stamp)
        thr = self._threshold(self.state.level2_threshold)
        cfg = self.config.registration(thr, level=2)
        if source.times is not None and twist is not None:
            # Level 1 measured this scan's motion: deskew the source again with it before level 2 (the
            # prediction's twist is wrong wherever the motion changes, e.g. entering a turn). GICP's source
            # covariances need the whole kept cloud deskewed alike (SourceSupport).
            if cfg.method == "gicp":
                cloud = self._deskewed(source.points, source.times, twist)
                points = cloud[source.index]
            else:
                points = self._deskewed(source.points[source.index], source.times[source.index], twist)
            self._deskew_first_keyframe(twist)
        local = self.keyframes.local_map()
        last = self.state.last
        assert last is not None
        sweep_twist, rate = None, None
        if self._continuous(source, 2, prediction) and twist is not None:
            # The sweep's twist estimated with its pose, tied to the previous pose by constant velocity; started
            # from level 1's estimate of it, or the previous sweep's, or the motion just measured.
            guess = next(g for g in (level1.twist if level1.accepted else None, self.state.sweep_twist, twist)
                         if g is not None)  # fmt: skip
            ct = self._register_sweep(source, local, start, last[1], prediction, guess, cfg, self.state.map_targets)
            r, points, sweep_twist, rate = ct.registration, ct.points, ct.twist, ct.rate
        else:
            support = SourceSupport(cloud, source.index) if cfg.method == "gicp" else None
            r = register(
                points, local, init=start, config=cfg, target_cache=self.state.map_targets, source_support=support
            )
        if r.status in USABLE and self.config.level2_refine_points > 0:
            refined = self._refine(source, local, r, sweep_twist if sweep_twist is not None else twist, thr)
            if refined is not None:
                r, points = refined
        # The levels' agreement is evidence only when level 1 fixed every direction (a degenerate one slides).
        agree_with_level1 = level1.accepted and level1.status is not Status.DEGENERATE
        T_predicted = prediction.T_world_predicted

        def judged(r: Registration) -> Verdict:
            ev = self.state.judge2.evidence(
                r, se3.transform_points(r.T_target_source, points), _model(self.state.map_targets, local, cfg),
                dt=prediction.dt_s, dt_prev=prediction.dt_prev_s, T_motion=se3.inverse(last[1]) @ r.T_target_source,
                T_deviation=se3.inverse(T_predicted) @ r.T_target_source,
                T_disagreement=se3.inverse(level1.T_world_lidar) @ r.T_target_source if agree_with_level1 else None,
            )  # fmt: skip
            return self.state.judge2.judge(ev)

        verdict, whole = judged(r), r
        if verdict.accepted and r.status in USABLE:
            kf = self.keyframes
            single = len(kf) - kf.anchor <= 1
            split = self.config.degenerate_above_ground or (single and self.config.single_keyframe_above_ground)
            r, verdict = self._horizontal_above_ground(
                r, verdict, points, local, cfg, self.state.map_targets, judged, enabled=split
            )
        if r.status in USABLE:
            T = r.T_target_source
            out = LevelEstimate(
                r.status,
                True,
                T,
                body_covariance(r.covariance, T),
                float(r.fitness_score),
                thr,
                twist=sweep_twist,
                twist_rate=rate,
            )
        else:
            out = LevelEstimate(r.status, False, start, level1.covariance, level1.fitness_score, thr)
        out = dataclasses.replace(out, verdict=verdict, registration=r, split=r is not whole)
        correction = se3.inverse(start) @ out.T_world_lidar
        self.state.level2_threshold.update(correction, prediction.T_last_current)
        return out

    def recover(
        self, stamp: float, source: Source, prediction: Prediction, level1: LevelEstimate, estimate: LevelEstimate
    ) -> LevelEstimate:
        """After a rejected match: the wide-basin search (:func:`icpslam.slam3d.recovery.recover`) against the local
        map (the previous scan at ``levels=1``) from the rejected answers, the prediction, the previous pose, the yaw
        turns and a global FPFH + RANSAC start; the best that the level's judge accepts in ``recover`` mode. None
        passing: the prediction, marked ``lost``."""
        s = self.state
        last = s.last
        assert last is not None and prediction.T_world_predicted is not None
        # The first motion searched blind: the first scan (the map) is still as the sensor swept it, or deskewed
        # with a level's motion the search doubts. Both sweeps raw are distorted alike (the same velocity over each),
        # so the search matches them raw; the winner's motion then deskews both (update).
        raw = (
            self.config.recovery.raw_first_motion and prediction.blind and self.config.steps.scan_to_map
            and s.first_raw is not None and s.first_raw[1] is not None
        )  # fmt: skip
        if raw:
            self._raw_first_keyframe()
        key: object
        if self.config.steps.scan_to_map:
            target, key = self.keyframes.local_map(), ("map", self.keyframes.version)
            frame, judge = np.eye(4), s.judge2
            answers = [
                (n, e.T_world_lidar, e.registration, e.twist, e.twist_rate)
                for n, e in (("level1", level1), ("level2", estimate))
            ]
        else:
            assert s.target is not None
            target, key = s.target, ("scan", id(s.target))
            frame, judge = last[1], s.judge1
            answers = [
                ("level1", se3.inverse(last[1]) @ level1.T_world_lidar, level1.registration, level1.twist,
                 level1.twist_rate)
            ]  # fmt: skip
        # Poses of the search are T_target_lidar: the world (local map) or the previous scan's frame.
        T_prev = se3.inverse(frame) @ last[1]
        T_pred = se3.inverse(frame) @ prediction.T_world_predicted

        search_cfg = self.config.recovery.registration()

        def judged(r: Registration, T: FloatArray, points: FloatArray) -> Verdict:
            ev = judge.evidence(
                r, se3.transform_points(T, points), _model(s.search_targets, target, search_cfg),
                dt=prediction.dt_s, dt_prev=prediction.dt_prev_s, T_motion=se3.inverse(T_prev) @ T,
                T_deviation=se3.inverse(T_pred) @ T,
            )  # fmt: skip
            return judge.judge(ev, mode="recover")

        def fit_cost(T: FloatArray, points: FloatArray) -> float:
            return self._fit_cost(T, points, target, judge)

        def moved(T: FloatArray) -> FloatArray:
            """The kept points deskewed with the motion of the hypothesis T (T_target_lidar), as level 2 deskews
            its start."""
            return self._deskewed(source.points, source.times, self._twist(frame @ T, stamp))

        deskew = moved if source.times is not None and self.config.recovery.deskew_hypotheses and not raw else None

        def own(twist: FloatArray | None, rate: tuple[FloatArray, float] | None) -> FloatArray | None:
            """A level answer's scan as it registered it: deskewed with the sweep twist it estimated (continuous
            time; and the twist's rate, with ``ct_twist_rate``), else as deskew places any hypothesis."""
            if deskew is None or twist is None:
                return None
            return self._deskewed(source.points, source.times, twist, rate)

        # Nothing rejected (a search for want of a velocity): the final level's answer stands unless beaten.
        standing = None
        if level1.accepted and estimate.accepted:
            standing = "level2" if self.config.steps.scan_to_map else "level1"
        given = [(n, T, r, own(w, a)) for n, T, r, w, a in answers if r is not None]
        result = recover(
            source.cloud, target, target_key=key, answers=given,
            T_predicted=T_pred, T_previous=T_prev, judge=judged, config=self.config.recovery, cache=s.search_targets,
            features=s.search_features, rng=s.rng, good_cost=judge.typical_cost(), fit_cost=fit_cost, deskew=deskew,
            standing=standing, restart_answers=raw, workers=self.config.workers,
        )  # fmt: skip
        best = result.best
        if best is None:
            return LevelEstimate(
                estimate.status, False, prediction.T_world_predicted, None, float("nan"), estimate.threshold_m,
                estimate.verdict, estimate.registration, result, lost=True,
            )  # fmt: skip
        if raw:
            return self._rerun_level2(stamp, source, prediction, level1, estimate, best, result)
        if best.label in ("level1", "level2"):
            # The search confirmed a level's own answer: that estimate as the level made it (its sweep twist deskews
            # the kept cloud), with the level's verdict when it had accepted it (the judges learn from their own
            # evidence), the search's when it had been rejected.
            e = level1 if best.label == "level1" else estimate
            kept = e.verdict if e.verdict is not None and e.verdict.accepted else best.verdict
            return dataclasses.replace(e, usable=True, verdict=kept, recovery=result)
        T_best, r, verdict = best.T_target_source, best.registration, best.verdict
        # The search ends on its coarse voxel: finish with the level's own registration (its points and pair
        # gate) from the winner, kept when the judge still accepts it and it fits no worse (coarse to fine).
        level = 2 if self.config.steps.scan_to_map else 1
        thr = self._threshold(s.level2_threshold if level == 2 else s.level1_threshold)
        cfg = self.config.registration(thr, level=level)
        cache = s.map_targets if level == 2 else s.scan_targets
        cloud = source.cloud if deskew is None else deskew(T_best)  # deskewed as the winner was judged
        fine = register(cloud[source.index], target, init=T_best, config=cfg, target_cache=cache)
        if fine.status in USABLE:
            src = cloud[voxel_rows(source.cloud, self.config.recovery.voxel, "closest")]
            v = judged(fine, fine.T_target_source, src)
            if v.accepted and v.evidence.fit_cost <= best.cost + self.config.recovery.tie_cost:
                T_best, r, verdict = fine.T_target_source, fine, v
        T = frame @ T_best
        return LevelEstimate(
            r.status, True, T, body_covariance(r.covariance, T), float(r.fitness_score), thr, verdict, r, result,
        )  # fmt: skip

    def reanchor(self) -> None:
        """After a lost frame: forget the motion (the next prediction is no motion) and let the local map start
        again from the frame's keyframe (:meth:`KeyframeStore.reanchor`, called by the pipeline with it)."""
        s = self.state
        last = s.last
        s.recent = deque([] if last is None else [last], maxlen=s.recent.maxlen)

    def update(
        self, stamp: float, source: Source, prediction: Prediction, level1: LevelEstimate, estimate: LevelEstimate
    ) -> tuple[FloatArray, FloatArray]:
        """The frame's pose (planar when asked) and its kept cloud, deskewed with the motion just estimated; level
        1's adaptive threshold learns from the correction of the prediction (KISS-ICP's model update), each level's
        judge from the matches it accepted (a recovered frame teaches the judge of the level it replaced)."""
        s = self.state
        T = estimate.T_world_lidar
        if self.config.planar:
            T = planar(T, T_WORLD_FIRST)
        assert prediction.T_world_predicted is not None
        if not estimate.lost:
            measured = level1 if level1.accepted else estimate
            correction = se3.inverse(prediction.T_world_predicted) @ measured.T_world_lidar
            s.level1_threshold.update(correction, prediction.T_last_current)
        if level1.accepted and level1.verdict is not None:
            s.judge1.learn(level1.verdict.evidence)
        final_judge = s.judge2 if self.config.steps.scan_to_map else s.judge1
        if estimate is not level1 and estimate.accepted and estimate.verdict is not None:
            final_judge.learn(estimate.verdict.evidence)
        cloud = source.cloud
        if source.times is not None:
            # The motion just estimated ends at this scan: the previous scan and the keyframes then carry the
            # registration's estimate rather than the prediction's, which keeps the deskew of the next scans from
            # feeding back on itself. That motion is the previous sweep's (sweeps are stamped at their start): it
            # deskews the first scan; this sweep's own twist, when the level estimated it, deskews this one.
            post = self._twist(T, stamp)
            self._deskew_first_keyframe(post)
            rate = None
            if estimate.twist is not None:
                post, rate = estimate.twist, estimate.twist_rate
            if post is not None:
                cloud = self._kept_cloud(source, post, rate)
        refined, s.refined = s.refined, None
        if (
            refined is not None and refined.model is not None
            and refined.points is source.points and refined.cloud is cloud
        ):  # fmt: skip
            s.scan_targets.adopt(refined.model)
        s.sweep_twist = estimate.twist
        s.first_raw = None
        if math.isfinite(estimate.fitness_score):
            s.scores.append(estimate.fitness_score)
        return T, cloud

    def start(self, source: Source) -> FloatArray:
        """The first frame: the world frame; its raw points wait for the second frame's motion to deskew them."""
        self.state.first_raw = (source.points, source.times)
        return T_WORLD_FIRST.copy()

    def advance(self, stamp: float, T: FloatArray, cloud: FloatArray, covariance: FloatArray | None) -> FloatArray:
        """Move the state to the frame's pose (returned, orthonormalized); ``cloud`` is the next level 1's target."""
        s = self.state
        T = orthonormalize(T)
        if s.last is not None:
            s.path_m += float(np.linalg.norm((se3.inverse(s.last[1]) @ T)[:3, 3]))
        if covariance is not None:
            s.covariance_since_keyframe += covariance
        s.recent.append((stamp, T))
        s.target = cloud
        s.motion_frames[s.motion] += 1
        if self.config.sweep_motion == "auto":
            self._choose_motion()
        return T

    def _choose_motion(self) -> None:
        """``sweep_motion: auto``: average each model's extrapolation error of the newest pose and switch to the
        other model when its average falls under ``sweep_motion_margin`` times the current one's (hysteresis: on
        a straight drive the two agree and the model stays)."""
        s = self.state
        errors = {m: extrapolation_error(s.recent, m) for m in MOTION_MODELS}
        if any(e is None for e in errors.values()):
            return
        s.motion_samples += 1
        # The mean of the first samples, then a running average of about 1 / _MOTION_AVERAGING frames; no switch
        # before that many samples (the first frames' errors are as much noise as motion).
        w = max(_MOTION_AVERAGING, 1.0 / s.motion_samples)
        for model, e in errors.items():
            assert e is not None
            s.motion_errors[model] = (
                e if s.motion_samples == 1 else s.motion_errors[model] + w * (e - s.motion_errors[model])
            )
        other: MotionModel = "decoupled" if s.motion == "screw" else "screw"
        if s.motion_samples * _MOTION_AVERAGING >= 1.0:
            if s.motion_errors[other] < self.config.sweep_motion_margin * s.motion_errors[s.motion]:
                if s.sweep_twist is not None:
                    # The next sweep's guess and its twist's rate start from this sweep's twist: carry it over
                    # into the new model's parametrization (the same motion over a sweep), not as numbers.
                    s.sweep_twist = convert_twist(s.sweep_twist, self.config.sweep_period, s.motion, other)
                s.motion = other

    def take_covariance(self) -> FloatArray:
        """The registration covariances summed since the last keyframe (for its odometry edge), reset to zero."""
        cov = self.state.covariance_since_keyframe
        self.state.covariance_since_keyframe = np.zeros((6, 6))
        return cov

    def correct(self, C: FloatArray) -> None:
        """A loop closure moved the current keyframe by ``C`` (world frame): move the recent frames with it."""
        s = self.state
        s.recent = deque(((t, C @ T) for t, T in s.recent), maxlen=s.recent.maxlen)

    def pose(self) -> FloatArray:
        """The current pose estimate (identity before the first frame)."""
        last = self.state.last
        return np.eye(4) if last is None else last[1].copy()

    # ------------------------------------------------------------------------------------------- helpers
    def _continuous(self, source: Source, level: int, prediction: Prediction) -> bool:
        """Whether level ``level`` estimates the sweep's twist with its pose (``continuous_time``; per-point times;
        nearby sweeps: the time since the previous frame at most ``ct_max_gap_sweeps`` sweep durations, a
        sweep lasting ``sweep_period`` or its points' time span when longer)."""
        mode = self.config.continuous_time
        if source.times is None or not (mode == "both" or (mode == "level2" and level == 2)):
            return False
        # The twist leans on its constant-velocity tie to the previous pose (one sweep hardly tells its speed).
        # Across frames several sweeps apart that tie is loose, and measured it did worse than the rigid deskew:
        # every third simulated sweep (0.3 s apart, 0.1 s sweeps), ATE 0.0178 against 0.0122 m (tests/
        # test_mimslam.py's sequence) and 0.116 against 0.085 m (docs/quickstart-3d.md's); on every second sweep
        # it still did better (the same world, 60 frames at levels 1+2: 0.0105 against 0.0122 m; the demo's 3D
        # run 0.0453 against 0.0604 m), hence the default of 2.5 sweeps.
        # The unit is the sensor's sweep period: the points' time span is shorter for a sensor that keeps a sector
        # of its turn (the 70 deg cone preset: a fifth of it, so its consecutive sweeps looked like gaps) and half
        # for times centred on the stamp (deskew='azimuth'); a span longer than sweep_period is a slower sensor's.
        sweep = max(self.config.sweep_period, source.time_span)
        gap = prediction.dt_s
        return not (math.isfinite(gap) and gap > self.config.ct_max_gap_sweeps * sweep)

    def _register_sweep(
        self, source: Source, target: FloatArray, init: FloatArray, T_previous: FloatArray, prediction: Prediction,
        guess: FloatArray, cfg: RegistrationConfig, cache: TargetCache,
    ) -> SweepRegistration:  # fmt: skip
        """The registered points onto ``target`` in continuous time (:func:`register_sweep`) from ``init`` and the
        twist ``guess``, tied by constant velocity to ``T_previous`` (the previous pose in the target's frame)."""
        assert source.times is not None
        times = source.times[source.index]
        c = self.config
        prior = MotionPrior.from_acceleration(
            T_previous, prediction.dt_s, float(np.max(times, initial=0.0)), c.ct_acceleration,
            math.radians(c.ct_angular_acceleration), self.state.motion,
        )  # fmt: skip
        previous = self.state.sweep_twist if c.ct_twist_rate and not prediction.blind else None
        return register_sweep(
            source.points[source.index], times, target, init, guess, prior, cfg, c.ct_point_sigma, target_cache=cache,
            previous_twist=previous,
        )  # fmt: skip

    def _refine(
        self, source: Source, local: FloatArray, coarse: Registration, twist: FloatArray | None, threshold: float
    ) -> tuple[Registration, FloatArray] | None:
        """Level 2's fine refinement (``level2_refine_points``): plane-to-plane GICP (Segal et al. 2009) of up to
        that many of the scan's kept points, a random subset drawn with the state's seeded generator, onto the local
        map from level 2's pose, with level 2's correspondence distance; the points deskewed with the level's final
        twist (the sweep's own under continuous time), their covariances over the whole kept cloud. Level 2
        registers one point per ``source_voxel`` so that it stays cheap on dense scans; on real KITTI frames the
        frame-to-frame error then stays above small_gicp's, which registers every 0.25 m voxel with GICP (the
        measurements are in benchmarks/results/kitti_fine.md). Returns the registration and the points, or None
        when it failed (level 2's result stays)."""
        cloud = (
            source.cloud
            if twist is None or source.times is None
            else self._deskewed(source.points, source.times, twist)
        )
        rows = np.arange(cloud.shape[0])
        n = self.config.level2_refine_points
        if rows.size > n:
            rows = np.sort(self.state.refine_rng.choice(rows.size, size=n, replace=False))
        cfg = self.config.registration(threshold, level=2).replace(method="gicp")
        points = cloud[rows]
        # The cloud's model (tree, normals) outlives the refinement: the cloud is the next frame's level-1 target.
        model = METHODS[cfg.method](cfg).target_model(cloud) if cfg.backend == "numba" else None
        self.state.refined = RefinedCloud(source.points, None if source.times is None else twist, cloud, model)
        r = register(
            points, local, init=coarse.T_target_source, config=cfg, target_cache=self.state.map_targets,
            source_support=SourceSupport(cloud, rows, model),
        )  # fmt: skip
        return (r, points) if r.status in USABLE else None

    def _horizontal_above_ground(
        self, r: Registration, verdict: Verdict, points: FloatArray, target: FloatArray, cfg: RegistrationConfig,
        cache: TargetCache, judged: Callable[[Registration], Verdict], enabled: bool | None = None,
    ) -> tuple[Registration, Verdict]:  # fmt: skip
        """A degenerate match's x, y and yaw from the points above the ground alone (``degenerate_above_ground``),
        its z, roll and pitch kept: LeGO-LOAM's two-step optimization (Shan & Englot, IROS 2018, Sec. III-D: the
        ground fixes z, roll, pitch, the other features x, y, yaw). A spinning sensor's ground rings move with it,
        so the rings of a sparse scan pair with the target's rings at the same range: a ground point's PCA normal
        over a ring's nearly collinear neighbours tilts towards the sensor, and that pulls the horizontal motion
        towards none. Where little else constrains it (the weak axes of a degenerate match) this held the first
        0.60 m step of a sparse scene at 0.43-0.47 m even when started from the truth (drop20 seed 3); the points
        above the ground alone, from the same start, came within 2 cm. ``points`` are the registered points as
        the registration saw them (deskewed), ``r`` the level's accepted answer and ``verdict`` its judgement,
        ``judged`` the level's judge; returns the answer and its judgement, unchanged when it is not degenerate in x,
        y or yaw, when fewer than MIN_BLIND_POINTS of the points are above the ground, or when the
        second registration fails or does not fix one of the weak x, y, yaw more."""
        if enabled is None:
            enabled = self.config.degenerate_above_ground
        if not (enabled and r.status is Status.DEGENERATE):
            return r, verdict
        weak = HORIZONTAL & set(r.degenerate_axes)
        if not weak:
            return r, verdict
        above = points[~segment_ground_patches(points)]
        if above.shape[0] < MIN_BLIND_POINTS:
            return r, verdict
        if cfg.method == "gicp":  # GICP's source covariances want the whole cloud: point-to-plane on the subset
            cfg = cfg.replace(method="point_to_plane")
        step = register(above, target, init=r.T_target_source, config=cfg, target_cache=cache)
        # The structure above the ground must fix a horizontal axis the whole scan left weak: there the weakness
        # was relative, the ground's z, roll and pitch outweighing the rest. Where it leaves the same axes weak
        # (a narrow view: the 70 deg cone's scans are half above the ground), it says no more than the scan.
        if step.status not in USABLE or not HORIZONTAL & set(step.degenerate_axes) < weak:
            return r, verdict
        split = dataclasses.replace(r, T_target_source=planar(step.T_target_source, r.T_target_source))
        # The degeneracy test is relative (the weakest eigenvalue against the largest), and where the ground is most
        # of the scan (85 % of the 2 km sparse sequence's registered points) it calls nearly every match degenerate
        # in x and y though the structure fixes them to millimetres. The whole scan then gives the better answer
        # (seven times the points); the split only replaces it when the points above the ground reject it: x, y,
        # yaw beyond their own uncertainty (the chi-square gate, 3 degrees of freedom). Splitting every such match
        # made that sequence's step error 6.4 -> 7.4 mm RMS, its ATE 0.0228 -> 0.0239 m; there the split's change
        # is noise (chi-square median 1.0-1.5), where the ground's rings pull (drop20 seed 3) it is 31 (level 1).
        chi2 = horizontal_chi2(r.T_target_source, split.T_target_source, step.covariance)
        if not chi2 > self.config.degenerate_split_chi2:
            return r, verdict
        # Only an accepted match is split, and the split is judged as the match was (a match that started from a
        # wrong prediction can converge above the ground to a wrong minimum near it: a 60 deg turn did).
        checked = judged(split)
        return (split, checked) if checked.accepted else (r, verdict)

    def _blind_points(self, source: Source) -> FloatArray:
        """The registered points of a blind level-1 match: those above the ground (``blind_without_ground``), or
        all of them when fewer than a tenth of them (or than MIN_BLIND_POINTS) are left (a scan of mostly ground
        has nothing else to match)."""
        points = source.registered
        if not self.config.blind_without_ground:
            return points
        above = points[~segment_ground_patches(points)]
        return above if above.shape[0] >= max(MIN_BLIND_POINTS, points.shape[0] // 10) else points

    def _deskewed(
        self, P: FloatArray, times: FloatArray | None, twist: FloatArray | None,
        rate: tuple[FloatArray, float] | None = None,
    ) -> FloatArray:  # fmt: skip
        """:func:`deskewed` under the motion model in use (``sweep_motion``)."""
        return deskewed(P, times, twist, self.state.motion, rate)

    def _kept_cloud(
        self, source: Source, twist: FloatArray, rate: tuple[FloatArray, float] | None = None
    ) -> FloatArray:
        """The kept points deskewed with ``twist`` (changing over the sweep at ``rate``): the fine refinement's
        cloud when it used that very twist."""
        refined = self.state.refined
        if (
            rate is None and refined is not None and refined.points is source.points and refined.twist is not None
            and np.array_equal(refined.twist, twist)
        ):  # fmt: skip
            return refined.cloud
        return self._deskewed(source.points, source.times, twist, rate)

    def _threshold(self, adaptive: AdaptiveThreshold) -> float:
        cfg = self.config
        if not cfg.adaptive_threshold:
            return cfg.fixed_threshold
        return min(max(adaptive.threshold(), cfg.min_threshold), cfg.max_threshold)

    def _twist(self, T_end: FloatArray, stamp_end: float, ago: int = 0) -> FloatArray | None:
        """:func:`deskew_twist` over the recent frames; ``ago`` = 1 when the frame ending the window is the newest
        of them already (the prediction, before this scan is registered)."""
        hist = list(self.state.recent)
        return deskew_twist(
            hist[: len(hist) - ago], T_end, stamp_end, self.config.deskew_tilt_window, self.state.motion
        )

    def _rerun_level2(
        self,
        stamp: float,
        source: Source,
        prediction: Prediction,
        level1: LevelEstimate,
        estimate: LevelEstimate,
        best: Hypothesis,
        result: RecoveryResult,
    ) -> LevelEstimate:
        """The first motion's blind search chose ``best`` on the raw sweeps: level 2 runs again from it (the first
        scan deskewed with the motion it implies, the sweep's twist estimated with its pose), and of that answer and
        level 2's own the one that fits better in the state it leaves (:meth:`_final_rank`) is kept."""
        # The search's poses are T_world_lidar here (its target is the local map).
        seed = dataclasses.replace(
            level1, status=best.registration.status, usable=True, T_world_lidar=best.T_target_source,
            verdict=best.verdict, registration=best.registration, twist=None, twist_rate=None,
        )  # fmt: skip
        again = self.level2(stamp, source, prediction, seed)
        named = [
            (n, e) for n, e in (("level 2's own", estimate), (f"level 2 again from {best.label}", again)) if e.accepted
        ]
        if not named:
            named = [(best.label, seed)]
        ranks = [self._final_rank(stamp, source, e) for _, e in named]
        k = int(np.argmin(ranks))  # a tie keeps level 2's own answer
        name, chosen = named[k]
        self._deskew_first_keyframe(self._twist(chosen.T_world_lidar, stamp))
        verdict = chosen.verdict if chosen.verdict is not None and chosen.verdict.accepted else best.verdict
        note = (
            "kept "
            + name
            + " (fit above the ground, first scan deskewed alike: "
            + ", ".join(f"{n} {r:.3f}" for (n, _), r in zip(named, ranks, strict=True))
            + ")"
        )
        return dataclasses.replace(
            chosen, usable=True, verdict=verdict, recovery=dataclasses.replace(result, note=note)
        )

    def _final_rank(self, stamp: float, source: Source, e: LevelEstimate) -> float:
        """The fit cost, over the points above the ground, of level estimate ``e`` in the state it leaves: the first
        scan deskewed with the motion ``e`` implies, this sweep with ``e``'s own twist (else that motion)."""
        rc = self.config.recovery
        twist = self._twist(e.T_world_lidar, stamp)
        self._deskew_first_keyframe(twist)
        local = self.keyframes.local_map()
        cloud = self._deskewed(
            source.points,
            source.times,
            e.twist if e.twist is not None else twist,
            e.twist_rate if e.twist is not None else None,
        )
        pts = cloud[voxel_rows(cloud, rc.voxel, "closest")]
        ground = ground_rows(pts, rc)
        if ground is not None:
            pts = pts[~ground]
        return self._fit_cost(e.T_world_lidar, pts, local, self.state.judge2)

    def _fit_cost(self, T: FloatArray, points: FloatArray, target: FloatArray, judge: MatchJudge) -> float:
        """The search's ranking cost: the fit (:attr:`icpslam.registration.judge.Fit.cost`) of ``points`` at
        ``T`` on ``target``'s surfaces (its model in the search's cache), at ``judge``'s distances."""
        model = _model(self.state.search_targets, target, self.config.recovery.registration())
        jc = judge.config
        return surface_fit(se3.transform_points(T, points), model, jc.overlap_distance, jc.consensus_distance).cost

    def _raw_first_keyframe(self) -> None:
        """The first scan back as the sensor swept it (undoing a deskew with a level's motion)."""
        assert self.state.first_raw is not None
        self._set_first_keyframe(self.state.first_raw[0])

    def _set_first_keyframe(self, cloud: FloatArray) -> None:
        """The first scan's cloud, as level 1's target (while it is still the previous one) and keyframe 0."""
        self.state.target = cloud
        self.keyframes[0].cloud = cloud.astype(np.float32)
        self.keyframes.touch()

    def _deskew_first_keyframe(self, twist: FloatArray | None) -> None:
        """The first scan had no motion estimate to deskew with: use the second scan's (constant velocity)."""
        s = self.state
        if s.first_raw is None or twist is None:
            return
        P0, t0 = s.first_raw
        if t0 is not None:
            self._set_first_keyframe(self._deskewed(P0, t0, twist))
