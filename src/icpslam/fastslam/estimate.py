"""The local map and pose the multi-robot paper uses (section III.A, eqs 5-8), and the best particle.

With normalised weights w_i (sum 1) the weight-averaged landmark j and robot pose are the moments of the
particle mixture:

    mu_j    = sum_i w_i mu_ij                                            (eq 5)
    Sigma_j = sum_i w_i [Sigma_ij + (mu_ij - mu_j)(mu_ij - mu_j)^T]      (eq 6)
    x       = sum_i w_i x_i   (heading: circular mean atan2(sum w sin, sum w cos))         (eq 7)
    P       = sum_i w_i [P_i + (x_i - x)(x_i - x)^T]  (heading differences wrapped)     (eq 8)

The spread terms (mu_ij - mu_j)(...)^T make Sigma the covariance of the mixture; ``include_spread=False`` gives
the plain weighted average of the particles' covariances. (The extracted paper text lost its equations; the
moment-matched mixture is the standard reading of "weighted average of the maps" and the one whose NEES is
consistent.)

Landmark correspondence between particles: with known association, slot j is landmark id j in every particle.
With unknown association each particle numbers its own landmarks, so the landmarks of the best (highest-weight)
particle are the reference and each particle contributes, for each reference landmark, its nearest landmark
within a Mahalanobis gate (particles without one are left out of that landmark's average).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.fastslam.particles import ParticleSet
from icpslam.geometry.se2 import wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class LocalMap:
    """A landmark map in the robot's local frame: ids (L,), means (L, 2) m, covariances (L, 2, 2) m^2.

    ``ids`` are landmark identities with known association, and slot numbers of the best particle otherwise."""

    ids: IntArray
    means: FloatArray
    covs: FloatArray

    def __len__(self) -> int:
        return int(self.ids.shape[0])


@dataclass(frozen=True)
class FastSLAMEstimate:
    """The paper's weighted local map and pose (eqs 5-8), the best particle, and the weight statistics."""

    pose: FloatArray  # (3,) x m, y m, theta rad in the local frame (eq 7)
    pose_cov: FloatArray  # (3, 3) (eq 8)
    map: LocalMap  # weighted (eqs 5-6)
    best_index: int
    best_pose: FloatArray
    best_pose_cov: FloatArray
    best_map: LocalMap
    n_eff: float


def weighted_pose(particles: ParticleSet, include_spread: bool = True) -> tuple[FloatArray, FloatArray]:
    """Weighted mean pose and covariance over particles (eqs 7-8)."""
    w = particles.weights()
    X = particles.poses
    mean = np.empty(3)
    mean[:2] = w @ X[:, :2]
    mean[2] = np.arctan2(w @ np.sin(X[:, 2]), w @ np.cos(X[:, 2]))
    cov = np.einsum("n,nij->ij", w, particles.pose_cov)
    if include_spread:
        d = X - mean
        d[:, 2] = wrap_angle(d[:, 2])
        cov = cov + (d * w[:, None]).T @ d
    return mean, 0.5 * (cov + cov.T)


def weighted_path(paths: FloatArray, weights: FloatArray) -> FloatArray:
    """Weighted mean of (N, K, 3) particle paths at every step -> (K, 3) (circular mean of the heading)."""
    out = np.empty(paths.shape[1:])
    out[:, 0] = weights @ paths[:, :, 0]
    out[:, 1] = weights @ paths[:, :, 1]
    out[:, 2] = np.arctan2(weights @ np.sin(paths[:, :, 2]), weights @ np.cos(paths[:, :, 2]))
    return out


def _mixture(w: FloatArray, mu: FloatArray, P: FloatArray, include_spread: bool) -> tuple[FloatArray, FloatArray]:
    """Per-landmark mixture moments: w (N, L) normalised over N per column, mu (N, L, 2), P (N, L, 2, 2)."""
    mean = np.einsum("nl,nli->li", w, mu)
    cov = np.einsum("nl,nlij->lij", w, P)
    if include_spread:
        d = mu - mean[None]
        cov = cov + np.einsum("nl,nli,nlj->lij", w, d, d)
    return mean, 0.5 * (cov + np.swapaxes(cov, -1, -2))


def particle_map(particles: ParticleSet, index: int) -> LocalMap:
    """The landmarks of one particle."""
    slots = np.flatnonzero(particles.lm_exists[index]).astype(np.intp)
    return LocalMap(slots, particles.lm_mean[index, slots].copy(), particles.lm_cov[index, slots].copy())


def weighted_map(particles: ParticleSet, known: bool, include_spread: bool = True, gate: float = 9.21) -> LocalMap:
    """Weighted local map (eqs 5-6); see the module docstring for the correspondence between particles."""
    w = particles.weights()
    if known:
        cols = np.flatnonzero(particles.lm_exists.any(axis=0)).astype(np.intp)
        ex = particles.lm_exists[:, cols]
        W = w[:, None] * ex
        W = W / np.maximum(W.sum(axis=0, keepdims=True), 1e-300)
        mu = np.where(ex[..., None], particles.lm_mean[:, cols], 0.0)
        P = np.where(ex[..., None, None], particles.lm_cov[:, cols], 0.0)
        mean, cov = _mixture(W, mu, P, include_spread)
        return LocalMap(cols, mean, cov)
    best = int(np.argmax(particles.log_w))
    ref = particle_map(particles, best)
    if len(ref) == 0:
        return ref
    # Nearest landmark of every particle to every reference landmark, gated by Mahalanobis distance^2.
    d = particles.lm_mean[:, None, :, :] - ref.means[None, :, None, :]  # (N, L, C, 2)
    S = ref.covs[None, :, None] + particles.lm_cov[:, None, :, :]
    det = S[..., 0, 0] * S[..., 1, 1] - S[..., 0, 1] * S[..., 1, 0]
    det = np.where(det > 0, det, 1.0)
    d2 = (
        S[..., 1, 1] * d[..., 0] ** 2 - 2 * S[..., 0, 1] * d[..., 0] * d[..., 1] + S[..., 0, 0] * d[..., 1] ** 2
    ) / det
    d2 = np.where(particles.lm_exists[:, None, :], d2, np.inf)
    j = d2.argmin(axis=2)  # (N, L)
    ok = np.take_along_axis(d2, j[..., None], axis=2)[..., 0] < gate
    rows = np.arange(particles.n)[:, None]
    mu = np.where(ok[..., None], particles.lm_mean[rows, j], 0.0)
    P = np.where(ok[..., None, None], particles.lm_cov[rows, j], 0.0)
    W = w[:, None] * ok
    W = W / np.maximum(W.sum(axis=0, keepdims=True), 1e-300)
    mean, cov = _mixture(W, mu, P, include_spread)
    return LocalMap(ref.ids, mean, cov)


def estimate(particles: ParticleSet, known: bool, include_spread: bool = True) -> FastSLAMEstimate:
    """Everything the multi-robot alignment needs from one robot's filter at one time."""
    pose, pose_cov = weighted_pose(particles, include_spread)
    best = int(np.argmax(particles.log_w))
    return FastSLAMEstimate(
        pose=pose,
        pose_cov=pose_cov,
        map=weighted_map(particles, known, include_spread),
        best_index=best,
        best_pose=particles.poses[best].copy(),
        best_pose_cov=particles.pose_cov[best].copy(),
        best_map=particle_map(particles, best),
        n_eff=particles.n_eff(),
    )
