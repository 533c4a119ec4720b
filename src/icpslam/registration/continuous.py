"""Continuous-time point-to-plane registration of one sweep: its pose at the stamp and its twist over the sweep.

A spinning LiDAR measures point i at time t_i after the sweep's stamp, in the sensor frame of that instant. Rigid
registration needs the sweep deskewed first, with a twist guessed from the motion *before* the sweep; where the
motion changes (a sensor turning back and forth) that guess bends the sweep, and the registration fits the bent
cloud. Here the sweep's own motion is estimated with its pose, as in CT-ICP (Dellenbach et al., "CT-ICP: Real-time
Elastic LiDAR Odometry with Loop Closure", ICRA 2022), which estimates a begin and an end pose per sweep and places
each point by the interpolation at its time. This module uses the equivalent parametrization of a begin pose
T_b = T_world_lidar(stamp) and a constant body twist xi (v, omega per second) over the sweep:

    y_i = T_b exp(t_i xi) p_i          (the end pose is T_b exp(t_end xi))

and minimizes, by Gauss-Newton with the target's point-to-plane residuals r_i = n_i^T (y_i - q_i) under the
robust kernel's IRLS weights w_i,

    sum_i w_i r_i^2 / sigma_r^2  +  (xi - xi_0)^T diag(sigma_xi)^-2 (xi - xi_0),

the second term being a prior on the twist (a constant-velocity model: the motion measured before the sweep, with
the spread an acceleration gives over the time since it). The prior keeps the twist defined where the sweep's
geometry does not fix it (a rate that distorts nothing visible, e.g. a speed along a corridor).

Linearization (first order in t_i xi, which is a few degrees over a sweep): with q_i = exp(t_i xi) p_i and the
pose perturbed as in :mod:`icpslam.registration.linearize` (t += dt, R = Exp(dtheta) R), and the twist as
exp(t_i (xi + dxi)) ~ exp(t_i dxi) exp(t_i xi),

    dr_i/d(dt, dtheta) = [n_i, (R q_i) x n_i]          dr_i/d(dv, domega) = t_i [m_i, q_i x m_i],  m_i = R^T n_i.

With ``MotionPrior.model = "decoupled"`` (:mod:`icpslam.spatial.deskew`) a point is y_i = T_b (Exp(t_i omega) p_i +
t_i v) and the rotation's lever in the twist's Jacobian is the rotated point, q_i - t_i v. With ``previous_twist``
the twist changes linearly over the sweep, from the previous sweep's at its middle to xi at this sweep's middle t_c:
the displacement is s_i xi + const with s_i = t_i + (t_i^2 / 2 - t_c t_i) / dt, which replaces t_i above.

The residuals are evaluated exactly at every iterate, so the approximation only shapes the steps. The result is
reported as a rigid :class:`~icpslam.registration.result.Registration` of the sweep deskewed with the final twist
(fitness, covariance of the pose given the twist, degeneracy), so every consumer of a rigid match can judge it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.registration.config import RegistrationConfig
from icpslam.registration.icp import TargetCache, _as_cloud, _as_init, _failed, _finish, _LevelResult, pairs
from icpslam.registration.kernels import kernel_weights
from icpslam.registration.linearize import apply_increment, normal_jacobians, pose_delta, solve_normal_equations
from icpslam.registration.point_to_plane import PointToPlane
from icpslam.registration.result import Registration, Status
from icpslam.spatial.deskew import MotionModel, deskew

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class MotionPrior:
    """The constant-velocity prior of a sweep: the twist that carries the previous frame's pose T_p (its stamp
    ``dt_s`` before this sweep's) to this sweep's begin pose T_b is the sweep's twist, up to what an acceleration
    changes in between:

        e = log(T_p^-1 T_b) / dt - xi ~ N(0, diag(sigma)^2).

    Its mean moves with T_b, so the well-measured poses carry the speed while the sweep's own distortion (which
    fixes the rotation rate far better than the speed) can correct it (CT-ICP's location and velocity
    consistency terms in one)."""

    T_previous: FloatArray
    """The previous frame's pose, in the target's frame."""
    dt_s: float
    """Time from the previous frame's stamp to this sweep's (> 0)."""
    sigma: FloatArray
    """Standard deviations of the six components of e (m/s, rad/s), all > 0."""
    model: MotionModel = "screw"
    """How the twist moves the sensor (:mod:`icpslam.spatial.deskew`): with ``"decoupled"`` the log is the straight
    line's, e = (R_b^T (p_b - p_p), Log(R_p^T R_b)) / dt - xi."""

    @staticmethod
    def from_acceleration(
        T_previous: ArrayLike, dt_s: float, span_s: float, acceleration: float, angular_acceleration: float,
        model: MotionModel = "screw",
    ) -> MotionPrior:  # fmt: skip
        """Under accelerations of the given spread (m/s^2, rad/s^2): the twist over the gap is the rate at its
        middle, the sweep's at the sweep's middle, (dt + span) / 2 later, so sigma = acceleration x that."""
        elapsed = max(0.5 * (float(dt_s) + float(span_s)), 1e-3)
        sigma = np.array([acceleration] * 3 + [angular_acceleration] * 3, dtype=float) * elapsed
        return MotionPrior(np.asarray(T_previous, dtype=float), float(dt_s), sigma, model)

    def linearize(self, T_b: FloatArray, xi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """e and its Jacobians with respect to the begin pose's perturbation (dt, dtheta) and to xi. The pose's is
        blockdiag(R_p^T, R_p^T) / dt, exact to first order in the relative motion (the log's own Jacobian, which
        differs from the identity by half the relative rotation, is left out: it only shapes the steps). Under
        ``"decoupled"`` the velocity's row is [R_b^T, R_b^T [p_b - p_p]_x] / dt (R_b^T turns with the pose)."""
        if self.model == "decoupled":
            # e_v = R_b^T (p_b - p_p) / dt - v: the straight line's velocity in this sweep's frame.
            x = T_b[:3, 3] - self.T_previous[:3, 3]
            Rb = T_b[:3, :3]
            e = np.concatenate([Rb.T @ x, se3.so3_log(self.T_previous[:3, :3].T @ Rb)]) / self.dt_s - xi
            J_pose = np.zeros((6, 6))
            J_pose[:3, :3] = Rb.T / self.dt_s
            J_pose[:3, 3:] = Rb.T @ se3.hat(x) / self.dt_s
            J_pose[3:, 3:] = self.T_previous[:3, :3].T / self.dt_s
            return e, J_pose, -np.eye(6)
        e = se3.log(se3.inverse(self.T_previous) @ T_b) / self.dt_s - xi
        Rt = self.T_previous[:3, :3].T / self.dt_s
        J_pose = np.zeros((6, 6))
        J_pose[:3, :3] = Rt
        J_pose[3:, 3:] = Rt
        return e, J_pose, -np.eye(6)


@dataclass(frozen=True)
class SweepRegistration:
    """The continuous-time estimate of one sweep."""

    registration: Registration
    """The rigid registration of ``points`` (the sweep deskewed with ``twist``) at the begin pose."""
    twist: FloatArray
    """The sweep's body twist (v, omega per second)."""
    points: FloatArray
    """The source points in the sensor frame at the stamp (deskewed with ``twist``)."""
    rate: tuple[FloatArray, float] | None = None
    """(alpha, t_c) when the twist changed linearly over the sweep (``previous_twist``), else None."""


def register_sweep(
    source: ArrayLike,
    times: ArrayLike,
    target: ArrayLike,
    init: ArrayLike,
    twist: ArrayLike,
    prior: MotionPrior,
    config: RegistrationConfig,
    point_sigma: float,
    target_cache: TargetCache | None = None,
    previous_twist: ArrayLike | None = None,
) -> SweepRegistration:
    """Register the sweep ``source`` (N, 3), measured at ``times`` (N, s after the stamp) in the sensor frame of
    each instant, onto ``target``: the pose T_target_lidar at the stamp and the sweep's twist, jointly (see the
    module's docstring). ``init`` and ``twist`` are the first guesses of the pose and the twist, ``prior`` the
    constant-velocity prior tying them to the previous frame, ``point_sigma`` (m) the point-to-plane residual's
    standard deviation, which weighs the points against the prior. Uses ``config``'s correspondence distance,
    kernel, iterations and tolerances (point-to-plane whatever ``config.method``; no pyramid)."""
    P = _as_cloud(source, "source")
    t = np.asarray(times, dtype=float).reshape(-1)
    if P.shape[1] != 3:
        raise InputError(f"a sweep is registered in 3D, got {P.shape[1]}D points")
    if t.shape[0] != P.shape[0] or not np.all(np.isfinite(t)):
        raise InputError(f"register_sweep: {P.shape[0]} points need as many finite times, got {t.shape[0]}")
    if not point_sigma > 0 or prior.sigma.shape != (6,) or not np.all(prior.sigma > 0) or not prior.dt_s > 0:
        raise InputError("register_sweep: point_sigma, the prior's six sigmas and its dt must be > 0")
    prev = None if previous_twist is None else np.asarray(previous_twist, dtype=float).reshape(-1)
    if prev is not None and (prev.shape != (6,) or not np.all(np.isfinite(prev))):
        raise InputError(f"register_sweep: previous_twist must be 6 finite numbers (v, omega), got {prev}")
    tgt = _as_cloud(target, "target")
    T = _as_init(init, 3)
    xi = np.asarray(twist, dtype=float).reshape(6).copy()
    cfg = config.replace(method="point_to_plane")
    impl = PointToPlane(cfg)
    if min(P.shape[0], tgt.shape[0]) < cfg.min_correspondences:
        reg = _failed(T, Status.TOO_FEW_CORRESPONDENCES, "too few points", cfg.method)
        return SweepRegistration(reg, xi, deskew(P, t, xi, reference="stamp", model=prior.model))
    cache = target_cache or TargetCache(copy_target=False)
    tgt = cache.bind(tgt, cfg)
    model = cache.model(tgt, None, impl)
    impl.prepare(model, P)
    info_prior = 1.0 / prior.sigma**2
    span = float(np.max(np.abs(t))) if t.size else 0.0
    max_dist = cfg.max_correspondence_distance
    # The twist changing linearly from the previous sweep's (at its middle, prior.dt_s before this one's) to xi at
    # this sweep's middle t_c: alpha = (xi - xi_prev) / dt, so a point's displacement is s_i xi + const with
    # s_i = t_i + (t_i^2 / 2 - t_c t_i) / dt.
    t_c = 0.5 * (float(np.min(t)) + float(np.max(t))) if t.size else 0.0

    def rate_of(xi: FloatArray) -> tuple[FloatArray, float] | None:
        return None if prev is None else ((xi - prev) / prior.dt_s, t_c)

    s_t = t if prev is None else t + (0.5 * t**2 - t_c * t) / prior.dt_s
    for it in range(1, cfg.max_iterations + 1):
        q = deskew(P, t, xi, reference="stamp", rate=rate_of(xi), model=prior.model)
        # Each point's translation (decoupled: s_i v - c_i v_prev, the linear part of its displacement).
        q_shift = None
        if prior.model == "decoupled":
            q_shift = s_t[:, None] * xi[None, :3]
            if prev is not None:
                q_shift = q_shift - ((0.5 * t**2 - t_c * t) / prior.dt_s)[:, None] * prev[None, :3]
        y = q @ T[:3, :3].T + T[:3, 3]
        m, r = pairs(impl, model, y, max_dist)
        if len(m) < cfg.min_correspondences:
            msg = f"{len(m)} pairs within {max_dist:g} m at iteration {it}, need {cfg.min_correspondences}"
            res = _LevelResult(T, it - 1, Status.TOO_FEW_CORRESPONDENCES, msg)
            break
        w = kernel_weights(cfg.kernel, r, cfg.kernel_scale) / point_sigma**2
        assert m.n is not None
        qi, ti = q[m.src], s_t[m.src]
        J_pose = normal_jacobians(qi @ T[:3, :3].T, m.n)
        # Decoupled, a point is Exp(D_omega) p + D_v: the rotation's lever is the point less its displacement.
        lever = qi if q_shift is None else qi - q_shift[m.src]
        J_twist = ti[:, None] * normal_jacobians(lever, m.n @ T[:3, :3])
        J = np.hstack([J_pose, J_twist])
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        e, Je_pose, Je_twist = prior.linearize(T, xi)
        Je = np.hstack([Je_pose, Je_twist]) * np.sqrt(info_prior)[:, None]
        H += Je.T @ Je
        g += Je.T @ (np.sqrt(info_prior) * e)
        delta = solve_normal_equations(H, -g)
        T_new = apply_increment(T, delta[:6])
        xi_new = xi + delta[6:]
        if not (np.all(np.isfinite(T_new)) and np.all(np.isfinite(xi_new))):
            res = _LevelResult(T, it, Status.DIVERGED, "the step produced a non-finite transform or twist")
            break
        dt, dr = pose_delta(T_new, T)
        # The twist's step as the end pose's: its change moves the sweep's last point by span x step.
        dv, dw = span * float(np.linalg.norm(delta[6:9])), span * float(np.linalg.norm(delta[9:]))
        T, xi = T_new, xi_new
        tol_t, tol_r = cfg.translation_tolerance, cfg.rotation_tolerance
        if dt < tol_t and dr < tol_r and dv < tol_t and dw < tol_r:
            res = _LevelResult(T, it, Status.CONVERGED, "step below tolerance")
            break
    else:
        res = _LevelResult(T, cfg.max_iterations, Status.MAX_ITERATIONS, f"no convergence in {cfg.max_iterations}")
    q = deskew(P, t, xi, reference="stamp", rate=rate_of(xi), model=prior.model)
    return SweepRegistration(_finish(impl, q, model, res, (res.iterations,)), xi, q, rate_of(xi))
