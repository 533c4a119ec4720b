"""A calibrated covariance for fusing the rendezvous estimate with the map alignment, from the particles.

Why the plain fusion fails: the covariance of a map alignment computed from the landmark covariances
(:func:`~icpslam.multirobot.alignment.point_to_point_covariance` and friends) treats the landmarks as independent,
but the error of a FastSLAM map relative to its start frame is mostly one common drift (the robot's early heading
and position errors carried into every landmark), which averages out over landmarks in that formula and not in
reality. And the rendezvous estimate is not independent of the maps either: robot a's pose error at the
rendezvous shares that drift. Information-weighted fusion of the two as independent estimates therefore trusts
the map alignment far too much and double-counts the common part.

The particles carry both effects. Particle i of robot a is one sample of (pose, map) from a's posterior, so
replacing a's weighted map and pose by particle i's gives one joint sample of the two estimates' errors:

    s_i = ( J_a (x_a,i - x_a),  P(B, A_i) - P(B, A) )                                        (6,)

where ``J_a`` is the rendezvous Jacobian with respect to a's pose (eqs 10-12), ``P(B, A)`` the closed-form rigid
alignment (eq 13) of B's matched landmarks onto A's, and ``A_i`` particle i's means of the same landmarks. The
same for robot b. The joint covariance of (rendezvous, map alignment) errors is

    C = sum_i w_i s_i s_i^T  (robot a)  +  sum_j w_j s_j s_j^T  (robot b)
        + blockdiag( J diag(P_a,in, P_b,in, measurement noise) J^T ,  C_ind(within-particle landmark covs) )

(the last block: what each particle is still unsure of, its own Gaussians, taken as independent). The
point-to-point sensitivity stands for every method's: the drift is close to rigid, and every method recovers a
rigid motion of the landmarks the same way. The two estimates are then combined by the best linear unbiased
combination of two correlated estimates (Bar-Shalom and Campo 1986):

    K = (C_rr - C_rm) (C_rr + C_mm - C_rm - C_mr)^-1,   x = x_r + K (x_m - x_r),
    C_x = C_rr - K (C_rr - C_rm)^T.

Whether this is calibrated is measured, not assumed: the study records the normalised estimation error squared
(NEES, e^T C^-1 e, chi-square with 3 dof when calibrated: mean 3, median 2.37) of every method over its trials.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.filter import FastSLAM
from icpslam.geometry import se2
from icpslam.multirobot.alignment import MapAlignment, point_to_point_covariance
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.multirobot.rendezvous import RendezvousMeasurement, rendezvous_jacobian

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class ParticleSample:
    """One filter's particles at a step, as the calibrated covariance needs them (known association).

    weights (N,) normalised; poses (N, 3); pose_cov_within (3, 3) = sum_i w_i P_i; ids (C,) landmark ids held by
    any particle (sorted); lm_mean (N, C, 2); lm_exists (N, C); lm_cov_within (C, 2, 2) = the weighted mean of the
    particles' own covariances of each landmark (over the particles holding it)."""

    weights: FloatArray
    poses: FloatArray
    pose_cov_within: FloatArray
    ids: IntArray
    lm_mean: FloatArray
    lm_exists: NDArray[np.bool_]
    lm_cov_within: FloatArray

    @classmethod
    def of(cls, fs: FastSLAM) -> ParticleSample | None:
        """The sample of a filter's current particles; None with unknown association (no common landmark ids)."""
        if not fs.known:
            return None
        P = fs.particles
        w = P.weights()
        cols = np.flatnonzero(P.lm_exists.any(axis=0)).astype(np.intp)
        ex = P.lm_exists[:, cols]
        W = w[:, None] * ex
        W = W / np.maximum(W.sum(axis=0, keepdims=True), 1e-300)
        cov = np.einsum("nl,nlij->lij", W, np.where(ex[..., None, None], P.lm_cov[:, cols], 0.0))
        return cls(
            w.copy(), P.poses.copy(), np.einsum("n,nij->ij", w, P.pose_cov), cols, P.lm_mean[:, cols].copy(), ex, cov
        )

    def columns(self, ids: IntArray) -> IntArray:
        j = np.searchsorted(self.ids, ids)
        if np.any(j >= self.ids.size) or np.any(self.ids[np.minimum(j, self.ids.size - 1)] != ids):
            raise InputError("the particle sample does not hold every landmark of the map")
        return j.astype(np.intp)


def procrustes(P: FloatArray, Q: FloatArray) -> FloatArray:
    """Closed-form 2D rigid alignment (eq 13) of point sets P onto Q, broadcast over leading axes:
    (..., L, 2) x (..., L, 2) -> (..., 3) as (t_x, t_y, theta) with Q ~ R P + t."""
    pc, qc = P.mean(axis=-2, keepdims=True), Q.mean(axis=-2, keepdims=True)
    p, q = P - pc, Q - qc
    cross = (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]).sum(axis=-1)
    dot = (p[..., 0] * q[..., 0] + p[..., 1] * q[..., 1]).sum(axis=-1)
    th = np.arctan2(cross, dot)
    c, s = np.cos(th), np.sin(th)
    pc, qc = pc[..., 0, :], qc[..., 0, :]
    tx = qc[..., 0] - (c * pc[..., 0] - s * pc[..., 1])
    ty = qc[..., 1] - (s * pc[..., 0] + c * pc[..., 1])
    return np.stack([tx, ty, th], axis=-1)


def _weighted_cov(w: FloatArray, S: FloatArray) -> FloatArray:
    d = S - w @ S
    return (d * w[:, None]).T @ d


def _sample_block(sample: ParticleSample, cols: IntArray, fallback: FloatArray) -> FloatArray:
    """(N, M, 2): each particle's means of the landmarks ``cols``; the weighted mean where it does not hold one."""
    X = sample.lm_mean[:, cols]
    return np.where(sample.lm_exists[:, cols, None], X, fallback[None])


def joint_covariance(
    prior: AlignmentEstimate,
    measurement: RendezvousMeasurement,
    pose_a: FloatArray,
    pose_b: FloatArray,
    map_a: LocalMap,
    map_b: LocalMap,
    alignment: MapAlignment,
    sample_a: ParticleSample,
    sample_b: ParticleSample,
) -> FloatArray:
    """(6, 6) covariance of the errors of (rendezvous estimate, map alignment), see the module docstring."""
    if alignment.matched is None or alignment.map_estimate is None:
        raise InputError("joint_covariance needs a map alignment that updated the estimate")
    ib, ja = alignment.matched
    A = np.asarray(map_a.means, dtype=float)[ja]
    B = np.asarray(map_b.means, dtype=float)[ib]
    ids_a, ids_b = np.asarray(map_a.ids)[ja], np.asarray(map_b.ids)[ib]
    ca, cb = sample_a.columns(ids_a), sample_b.columns(ids_b)
    J = rendezvous_jacobian(pose_a, pose_b, measurement)
    base = procrustes(B, A)
    C = np.zeros((6, 6))
    for sample, cols, pose, Jr, side in ((sample_a, ca, pose_a, J[:, :3], "a"), (sample_b, cb, pose_b, J[:, 3:6], "b")):
        if side == "a":
            dm = procrustes(B[None], _sample_block(sample, cols, A)) - base
        else:
            dm = procrustes(_sample_block(sample, cols, B), A[None]) - base
        dm[:, 2] = se2.wrap_angle(dm[:, 2])
        dp = sample.poses - pose
        dp[:, 2] = se2.wrap_angle(dp[:, 2])
        C += _weighted_cov(sample.weights, np.hstack([dp @ Jr.T, dm]))
    m = measurement
    S = np.zeros((10, 10))
    S[:3, :3] = sample_a.pose_cov_within
    S[3:6, 3:6] = sample_b.pose_cov_within
    S[6:, 6:] = np.diag([m.sigma_r_ab**2, m.sigma_phi_ab**2, m.sigma_r_ba**2, m.sigma_phi_ba**2])
    C[:3, :3] += J @ S @ J.T
    ind = point_to_point_covariance(alignment.map_estimate.T, B, sample_b.lm_cov_within[cb], sample_a.lm_cov_within[ca])
    if ind is not None:
        C[3:, 3:] += ind
    return 0.5 * (C + C.T)


def blue_gain(C: FloatArray) -> FloatArray:
    """K (3, 3) of x = x_r + K (x_m - x_r), the best linear unbiased combination of two estimates whose errors
    have the joint covariance C (6, 6): K = (C_rr - C_rm) (C_rr + C_mm - C_rm - C_mr)^-1."""
    Crr, Cmm, Crm = C[:3, :3], C[3:, 3:], C[:3, 3:]
    D = Crr + Cmm - Crm - Crm.T
    return np.asarray((Crr - Crm) @ np.linalg.pinv(0.5 * (D + D.T), hermitian=True))


def fuse_correlated(x_r: FloatArray, x_m: FloatArray, C: FloatArray) -> AlignmentEstimate:
    """Best linear unbiased combination of two correlated estimates with joint error covariance C (6, 6)."""
    Crr, Crm = C[:3, :3], C[:3, 3:]
    K = blue_gain(C)
    d = np.asarray(x_m, dtype=float) - np.asarray(x_r, dtype=float)
    d[2] = float(se2.wrap_angle(d[2]))
    x = np.asarray(x_r, dtype=float) + K @ d
    x[2] = float(se2.wrap_angle(x[2]))
    cov = Crr - K @ (Crr - Crm).T
    return AlignmentEstimate(x, 0.5 * (cov + cov.T))


def calibrated_fusion(
    prior: AlignmentEstimate, alignment: MapAlignment, C: FloatArray
) -> tuple[AlignmentEstimate, AlignmentEstimate]:
    """(fused estimate, map alignment with its calibrated covariance C[3:, 3:]) from the joint covariance C of
    :func:`joint_covariance`; the prior twice when the map did not update the estimate."""
    if not alignment.updated or alignment.map_estimate is None:
        return prior, prior
    fused = fuse_correlated(prior.x, alignment.map_estimate.x, C)
    return fused, AlignmentEstimate(alignment.map_estimate.x, C[3:, 3:])


def cross_validated_fusion(err_r: FloatArray, err_m: FloatArray, folds: int = 2) -> FloatArray:
    """Errors of the fusion x_r + K (x_m - x_r) with K from the *other* trials' errors (k-fold by trial index).

    ``err_r``, ``err_m`` (n, 3): the errors of the rendezvous estimate and of the map alignment in n independent
    trials. The joint covariance of the training trials is their second moment (about zero, so a common bias
    counts as error); this is the best any fixed linear fusion can do with a covariance known from Monte Carlo,
    and the fold keeps the trials it is scored on out of its estimate."""
    er, em = np.asarray(err_r, dtype=float), np.asarray(err_m, dtype=float)
    if er.shape != em.shape or er.ndim != 2 or er.shape[1] != 3:
        raise InputError(f"error arrays must both be (n, 3), got {er.shape} and {em.shape}")
    n = er.shape[0]
    out = np.full_like(er, np.nan)
    fold = np.arange(n) % folds
    for f in range(folds):
        train, test = fold != f, fold == f
        if train.sum() < 7 or not test.any():
            continue
        E = np.hstack([er[train], em[train]])
        K = blue_gain(E.T @ E / E.shape[0])
        out[test] = er[test] + (em[test] - er[test]) @ K.T
    return out
