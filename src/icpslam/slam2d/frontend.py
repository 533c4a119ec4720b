"""The 2D front end: predict each scan's pose, then match the scan against the local submap (paper eq 11).

Frames (the paper's Fig. 4): scan points are in ``base_link`` (the laser mounting pose already applied), the
estimate is ``T_map_base``, odometry gives ``T_odom_base``. The prediction composes the last estimate with the
odometry increment, ``T_map_base(k) ~ T_map_base(k-1) T_odom_base(k-1)^-1 T_odom_base(k)``, or, without
odometry, repeats the last motion scaled to the time step (constant velocity). Registration then minimizes the
point-to-line cost (PLICP, the default) or the point-to-point cost of eq 11 between the scan and the submap,
starting from the prediction; its result ``T_target_source`` is directly ``T_map_base``.

When the match cannot be trusted the prediction is used, and the log says why:

- ``degenerate`` (a corridor): the registration keeps its answer along the constrained directions and takes
  the prediction along the weak ones (the eigen-directions of the normalized Hessian that the registration
  reports, in (t, L dtheta) coordinates about the matched points' centroid);
- too few returns, too few pairs, divergence, an inlier fraction below ``min_fitness``, or a correction larger
  than ``max_correction_*``: the whole prediction.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.geometry import se2
from icpslam.registration import Registration, RegistrationConfig, Status, register
from icpslam.slam2d.submap import LocalSubmap

FloatArray = NDArray[np.float64]

MotionModel = Literal["auto", "odometry", "constant_velocity"]


def default_frontend_registration() -> RegistrationConfig:
    """PLICP against ordered submap rows (see :mod:`icpslam.slam2d.submap`), 0.3 m gate, a Cauchy kernel of
    5 cm (people, clutter and the submap's own spread are down-weighted), steps of 0.1 mm / 1e-4 rad count as
    converged, Hessian covariance."""
    return RegistrationConfig(
        method="point_to_line",
        ordered_target=True,
        max_correspondence_distance=0.3,
        max_iterations=30,
        max_segment_length=0.5,
        kernel="cauchy",
        kernel_scale=0.05,
        translation_tolerance=1e-4,
        rotation_tolerance=1e-4,
        covariance="hessian",
    )


class FrontendConfig(Config):
    """Prediction and scan-to-submap matching."""

    motion_model: MotionModel = field(
        "auto", "Prediction: odometry, constant_velocity (repeat the last motion), auto = odometry when the log has it"
    )
    registration: RegistrationConfig = field(
        default_frontend_registration(),
        "Scan-to-submap registration (method point_to_line = PLICP, or point_to_point; see docs/registration.md)",
    )
    target: Literal["submap", "previous_scan"] = field(
        "submap", "Match against the local submap of recent keyframes, or only the previous scan (the paper)"
    )
    submap_keyframes: int = field(4, "Keyframes in the local submap the scan is matched against", "keyframes", ge=1)
    submap_voxel: float = field(
        0.0,
        "Thinning of the local submap: older keyframes' points in a voxel a newer one covers are dropped",
        "m",
        ge=0,
    )
    standstill_distance: float = field(
        0.001,
        "Standing still: odometry moved less than this (and standstill_rotation) over this scan and the previous "
        "one; the scan keeps the prediction without matching (0 disables)",
        "m",
        ge=0,
    )
    standstill_rotation: float = field(np.deg2rad(0.1), "Rotation bound of the standstill test", "rad", ge=0)
    min_fitness: float = field(
        0.3, "Below this inlier fraction (paired points / scan points) the match is rejected", "-", ge=0, le=1
    )
    fuse_prediction: bool = field(
        True,
        "Fuse the match with the prediction by their covariances (the match alone where it is well constrained, "
        "the prediction along weakly constrained directions)",
    )
    fuse_rotation: bool = field(
        False,
        "Fuse the heading too; off: the prediction constrains x, y only (scan matching fixes headings far better "
        "than wheel odometry, and a poorly modelled odometry heading would bias it)",
    )
    match_covariance_scale: float = field(
        10.0, "Match covariance = scale * the registration's Hessian covariance (which is optimistic)", "-", gt=0
    )
    match_sigma_floor_xy: float = field(0.002, "Floor of the match's standard deviation in x and y", "m", gt=0)
    match_sigma_floor_theta: float = field(
        np.deg2rad(0.05), "Floor of the match's standard deviation in theta", "rad", gt=0
    )
    odometry_sigma_xy_per_m: float = field(0.1, "Odometry: x, y standard deviation per metre travelled", "m/m", ge=0)
    odometry_sigma_xy_floor: float = field(0.005, "Odometry: x, y standard deviation of any step", "m", gt=0)
    odometry_sigma_theta_per_rad: float = field(
        0.1, "Odometry: heading standard deviation per radian turned", "rad/rad", ge=0
    )
    odometry_sigma_theta_per_m: float = field(
        0.05, "Odometry: heading standard deviation per metre travelled", "rad/m", ge=0
    )
    odometry_sigma_theta_floor: float = field(
        np.deg2rad(0.25), "Odometry: heading standard deviation of any step", "rad", gt=0
    )
    velocity_sigma_xy: float = field(0.1, "Constant-velocity prediction: x, y standard deviation per scan", "m", gt=0)
    velocity_sigma_theta: float = field(
        np.deg2rad(5.0), "Constant-velocity prediction: heading standard deviation per scan", "rad", gt=0
    )
    max_correction_translation: float = field(
        0.5, "A match that moves the prediction farther than this is rejected", "m", gt=0
    )
    max_correction_rotation: float = field(
        np.deg2rad(20.0), "A match that turns the prediction by more than this is rejected", "rad", gt=0
    )


@dataclass(frozen=True)
class FrontendStep:
    """What the front end did with one scan."""

    pose: FloatArray
    """T_map_base (x, y, theta)."""
    predicted: FloatArray
    outcome: str
    """matched, degenerate, fallback or first."""
    reason: str = ""
    fitness: float = float("nan")
    iterations: int = 0
    degenerate_axes: tuple[str, ...] = ()
    covariance: FloatArray | None = None


def motion_increment(
    model: MotionModel,
    last_odom: FloatArray | None,
    odom: FloatArray | None,
    last_delta: FloatArray,
    last_dt: float,
    dt: float,
) -> tuple[FloatArray, bool]:
    """The motion since the last scan (x, y, theta in the last pose's frame) and whether odometry gave it.

    Odometry: ``T_odom_base(k-1)^-1 T_odom_base(k)``. Constant velocity (no odometry, or ``model`` says so): the
    last motion ``last_delta`` (taken over ``last_dt``) scaled on the SE(2) exponential to this step's ``dt``;
    repeated unscaled when either time step is not positive (stamps out of order, as in the Intel log).
    """
    if model != "constant_velocity" and odom is not None and last_odom is not None:
        return se2.relative_one(last_odom, odom), True
    if last_dt > 0 and dt > 0:
        return se2.to_xytheta(se2.exp(se2.log(se2.from_xytheta(last_delta)) * (dt / last_dt))), False
    return np.asarray(last_delta, dtype=float), False


def blend_degenerate(T_icp: FloatArray, T_pred: FloatArray, source: FloatArray, directions: FloatArray) -> FloatArray:
    """The registration's pose with the prediction substituted along the weak directions.

    ``directions`` (k, 3) are unit vectors in (t, L dtheta) coordinates about the centroid of the registered
    points (in the target frame), as :mod:`icpslam.registration.degeneracy` reports them. The perturbation that
    takes the ICP pose to the prediction is expressed in those coordinates, projected onto the weak directions,
    and applied to the ICP pose.
    """
    c_src = source.mean(0)
    rel = source - c_src
    L = max(float(np.sqrt((rel**2).sum(1).mean())), 1e-9)
    c_icp = T_icp[:2, :2] @ c_src + T_icp[:2, 2]
    c_pred = T_pred[:2, :2] @ c_src + T_pred[:2, 2]
    th_icp = np.arctan2(T_icp[1, 0], T_icp[0, 0])
    th_pred = np.arctan2(T_pred[1, 0], T_pred[0, 0])
    v = np.array([*(c_pred - c_icp), L * float(se2.wrap_angle(th_pred - th_icp))])
    D = np.asarray(directions, dtype=float).reshape(-1, 3)
    keep = D.T @ (D @ v)
    th = th_icp + keep[2] / L
    c_new = c_icp + keep[:2]
    R = se2.rot2(th)
    out = np.eye(3)
    out[:2, :2] = R
    out[:2, 2] = c_new - R @ c_src
    return out


class Frontend:
    """Stateful scan-to-submap tracker (one per run)."""

    def __init__(self, config: FrontendConfig) -> None:
        self.config = config
        self.submap = LocalSubmap(config.submap_keyframes, config.submap_voxel)
        self.pose: FloatArray | None = None
        self._last_odom: FloatArray | None = None
        self._last_stamp: float | None = None
        self._last_delta = np.zeros(3)
        self._last_dt = 0.0
        self._prev_scan: tuple[FloatArray, FloatArray] | None = None
        self._still_steps = 0
        self._pred_cov = np.eye(3)

    # ---- prediction
    def predict(self, odom: FloatArray | None, stamp: float) -> FloatArray:
        """The predicted T_map_base for a scan with odometry pose ``odom`` (or None) at ``stamp``."""
        assert self.pose is not None
        dt = stamp - self._last_stamp if self._last_stamp is not None else 0.0
        delta, use_odom = motion_increment(
            self.config.motion_model, self._last_odom, odom, self._last_delta, self._last_dt, dt
        )
        self._pred_cov = self._prediction_covariance(delta, use_odom)
        return se2.compose_one(self.pose, delta)

    def _prediction_covariance(self, delta: FloatArray, odometry: bool) -> FloatArray:
        """Covariance (map frame, x y theta) of the prediction's error, from the step's noise model."""
        cfg = self.config
        assert self.pose is not None
        d = float(np.hypot(delta[0], delta[1]))
        if odometry:
            sxy = cfg.odometry_sigma_xy_floor + cfg.odometry_sigma_xy_per_m * d
            sth = (
                cfg.odometry_sigma_theta_floor
                + cfg.odometry_sigma_theta_per_rad * abs(float(delta[2]))
                + cfg.odometry_sigma_theta_per_m * d
            )
        else:
            sxy, sth = cfg.velocity_sigma_xy, cfg.velocity_sigma_theta
        # isotropic in x, y: the rotation into the map frame leaves it unchanged
        return np.diag([sxy**2, sxy**2, sth**2])

    # ---- one scan
    def step(
        self,
        points: FloatArray,
        odom: FloatArray | None,
        stamp: float,
        keyframe_poses: Mapping[int, FloatArray],
        min_points: int,
    ) -> FrontendStep:
        """Estimate T_map_base of the scan ``points`` (base_link) and update the tracker's state."""
        if self.pose is None:
            self.pose = np.zeros(3) if odom is None else np.asarray(odom, dtype=float).copy()
            self._remember(self.pose, odom, stamp, np.zeros(3))
            if points.shape[0] >= min_points:
                self._prev_scan = (points, self.pose.copy())
            return FrontendStep(self.pose.copy(), self.pose.copy(), "first")
        pred = self.predict(odom, stamp)
        if self._standing_still(odom):
            step = FrontendStep(pred, pred, "standstill", "odometry reports no motion")
            self._remember(step.pose, odom, stamp, np.zeros(3))
            return step
        step = self._match(points, pred, keyframe_poses, min_points)
        self._remember(step.pose, odom, stamp, se2.relative_one(self.pose, step.pose))
        if self.config.target == "previous_scan" and points.shape[0] >= min_points:
            self._prev_scan = (points, step.pose.copy())
        return step

    def _standing_still(self, odom: FloatArray | None) -> bool:
        """Two consecutive odometry increments below the standstill bounds (one alone can be a frozen reading
        while moving)."""
        cfg = self.config
        if odom is None or self._last_odom is None or cfg.standstill_distance <= 0:
            self._still_steps = 0
            return False
        d = se2.relative_one(self._last_odom, odom)
        if np.hypot(d[0], d[1]) < cfg.standstill_distance and abs(d[2]) < cfg.standstill_rotation:
            self._still_steps += 1
        else:
            self._still_steps = 0
        return self._still_steps >= 2

    def _remember(self, pose: FloatArray, odom: FloatArray | None, stamp: float, delta: FloatArray) -> None:
        if self._last_stamp is not None:
            dt = stamp - self._last_stamp
            if dt > 0:
                self._last_dt = dt
                self._last_delta = delta
        self.pose = np.asarray(pose, dtype=float).copy()
        self._last_odom = None if odom is None else np.asarray(odom, dtype=float).copy()
        self._last_stamp = stamp

    def _match(
        self, points: FloatArray, pred: FloatArray, keyframe_poses: Mapping[int, FloatArray], min_points: int
    ) -> FrontendStep:
        cfg = self.config
        if points.shape[0] < min_points:
            return FrontendStep(pred, pred, "fallback", f"{points.shape[0]} usable returns (< {min_points})")
        if cfg.target == "previous_scan":
            if self._prev_scan is None:
                return FrontendStep(pred, pred, "fallback", "no previous scan")
            prev_pts, prev_pose = self._prev_scan
            T = se2.from_xytheta(prev_pose)
            target = prev_pts @ T[:2, :2].T + T[:2, 2]
        elif len(self.submap) == 0:
            return FrontendStep(pred, pred, "fallback", "empty submap")
        else:
            target = self.submap.points(keyframe_poses)
        T_pred = se2.from_xytheta(pred)
        res = register(points, target, init=T_pred, config=cfg.registration)
        return self._judge(res, points, T_pred, pred)

    def _judge(self, res: Registration, points: FloatArray, T_pred: FloatArray, pred: FloatArray) -> FrontendStep:
        cfg = self.config
        common = {"fitness": res.fitness, "iterations": res.iterations, "covariance": res.covariance}
        if res.status in (Status.TOO_FEW_CORRESPONDENCES, Status.DIVERGED):
            return FrontendStep(pred, pred, "fallback", f"registration {res.status.value}", **common)  # type: ignore[arg-type]
        if res.fitness < cfg.min_fitness:
            return FrontendStep(pred, pred, "fallback", f"fitness {res.fitness:.2f} < {cfg.min_fitness}", **common)  # type: ignore[arg-type]
        T = res.T_target_source
        outcome, reason = "matched", ""
        if res.status is Status.DEGENERATE and res.degenerate_directions is not None:
            T = blend_degenerate(T, T_pred, points, res.degenerate_directions)
            outcome = "degenerate"
            reason = f"weak along {','.join(res.degenerate_axes)}: prediction used there"
        elif res.status is Status.MAX_ITERATIONS:
            reason = "max iterations (accepted: fitness and correction within the gates)"
        pose = se2.to_xytheta(T)
        if cfg.fuse_prediction and res.covariance is not None and np.all(np.isfinite(res.covariance)):
            pose = self._fuse(pose, pred, res.covariance)
        corr = se2.relative_one(pred, pose)
        if np.hypot(corr[0], corr[1]) > cfg.max_correction_translation or abs(corr[2]) > cfg.max_correction_rotation:
            return FrontendStep(
                pred,
                pred,
                "fallback",
                f"correction {np.hypot(corr[0], corr[1]):.2f} m / {np.degrees(abs(corr[2])):.1f} deg beyond the gates",
                **common,  # type: ignore[arg-type]
            )
        return FrontendStep(pose, pred, outcome, reason, degenerate_axes=res.degenerate_axes, **common)  # type: ignore[arg-type]

    def _fuse(self, pose: FloatArray, pred: FloatArray, covariance: FloatArray) -> FloatArray:
        """Information-weighted mean of the match and the prediction (both map-frame (x, y, theta))."""
        cfg = self.config
        C = cfg.match_covariance_scale * 0.5 * (covariance + covariance.T)
        C = C + np.diag([cfg.match_sigma_floor_xy**2] * 2 + [cfg.match_sigma_floor_theta**2])
        d = np.asarray(pred - pose, dtype=float)
        d[2] = float(se2.wrap_angle(d[2]))
        if cfg.fuse_rotation:
            K = C @ np.linalg.inv(C + self._pred_cov)
            out = pose + K @ d
        else:
            # The prediction observes x, y only: the gain on its x, y (theta moves through its correlation).
            S = C[:2, :2] + self._pred_cov[:2, :2]
            K = C[:, :2] @ np.linalg.inv(S)
            out = pose + K @ d[:2]
        out[2] = float(se2.wrap_angle(out[2]))
        return np.asarray(out, dtype=float)

    def add_keyframe(self, kf_id: int, points: FloatArray) -> None:
        self.submap.add(kf_id, points)

    def correct(self, correction: FloatArray) -> None:
        """Apply a map-frame correction (3x3, new_map <- old_map) after the back end moved the map."""
        if self.pose is not None:
            self.pose = se2.to_xytheta(correction @ se2.from_xytheta(self.pose))
        if self._prev_scan is not None:
            pts, pose = self._prev_scan
            self._prev_scan = (pts, se2.to_xytheta(correction @ se2.from_xytheta(pose)))
        self.submap.invalidate()
