"""FastSLAM 1.0 and 2.0 over arrays of particles (no Python loop over particles).

Prediction (:meth:`FastSLAM.predict`, a block of K control steps at once):

- 1.0: every particle draws its own noisy controls u + N(0, Q) for every step and is moved by the motion model;
- 2.0 (Bailey's scheme): every particle moves its pose with the given controls and carries an EKF covariance
  P = F P F^T + Gu Q Gu^T (``pose_cov``), from which the pose is drawn at the next observation.

Observation (:meth:`FastSLAM.update`, one scan of M range-bearing observations):

- association: known identities, or per particle the maximum-likelihood landmark among those whose Mahalanobis
  distance^2 passes ``gate_associate``; a new landmark when every distance^2 exceeds ``gate_new``;
- 2.0 proposal, in information form over all associated observations at once (Montemerlo et al. 2003, eqs
  for the proposal; batched): A = sum_m Hv^T S_m^-1 Hv, b = sum_m Hv^T S_m^-1 v_m with S_m = Hf P_m Hf^T + R,
  Sigma = (P^-1 + A)^-1 = (I + P A)^-1 P (no inverse of the possibly singular prediction covariance P),
  mean = x + Sigma b; the pose is drawn from N(mean, Sigma). ``proposal="sequential"`` applies the same step to one
  observation at a time, each linearised at the mean left by the ones before it (Bailey's sample_proposal.m; the
  same proposal as the joint one to first order);
- importance weight: the likelihood of the scan with the pose marginalised, N(v; 0, H P H^T + blockdiag(S_m)),
  evaluated in closed form with the same A and b (matrix determinant lemma and Woodbury):
  log w += -1/2 [sum_m (v_m^T S_m^-1 v_m + log det 2 pi S_m) - b^T Sigma b + log det(I + P A)].
  For 1.0 (P = 0) this is the product of the per-landmark likelihoods N(v_m; 0, S_m); sequentially, the product
  of each observation's predictive likelihood. ``weight_form="sampled"``: Bailey's p(z|x_s) p(x_s|x) / q(x_s) at
  the drawn pose x_s instead;
- landmark EKF updates at the sampled pose, new landmarks from the inverse observation model with covariance
  Gz R Gz^T;
- weights are kept as logarithms (no underflow to 0/0 on long runs); when N_eff = 1 / sum w^2 drops below
  ``resample_fraction * n_particles`` the set is resampled (systematic or stratified), copying landmark arrays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import ConfigError, InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.models import MotionModel, inverse_observation, observation_jacobians, propagate
from icpslam.fastslam.models import propagate_covariance as _propagate_covariance
from icpslam.fastslam.particles import ParticleSet, stratified_resample, systematic_resample
from icpslam.geometry.se2 import wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class UpdateInfo:
    """What one scan did: observations used for existing / new landmarks (summed over particles for unknown
    association, divided by N), ignored ones, whether the set was resampled and N_eff before resampling."""

    n_observations: int
    n_associated: float
    n_new: float
    n_ignored: float
    resampled: bool
    n_eff: float


def inv2(S: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Inverse and log-determinant of a batch of 2x2 matrices (closed form)."""
    a, b, c, d = S[..., 0, 0], S[..., 0, 1], S[..., 1, 0], S[..., 1, 1]
    det = a * d - b * c
    inv = np.empty_like(S)
    inv[..., 0, 0] = d / det
    inv[..., 0, 1] = -b / det
    inv[..., 1, 0] = -c / det
    inv[..., 1, 1] = a / det
    return inv, np.log(det)


def _sandwich(H: FloatArray, P: FloatArray) -> FloatArray:
    """H P H^T for batches of 2x2 H and P."""
    return H @ P @ np.swapaxes(H, -1, -2)


def _nll_terms(v: FloatArray, Sinv: FloatArray, logdet: FloatArray, mask: BoolArray | None) -> FloatArray:
    """Per particle (N,): the sum over the used observations of v^T S^-1 v + log|S| + 2 log(2 pi), i.e. minus twice
    their Gaussian log-likelihood."""
    terms = np.einsum("nmi,nmij,nmj->nm", v, Sinv, v) + logdet + 2.0 * _LOG_2PI
    if mask is not None:
        terms = np.where(mask, terms, 0.0)
    return np.asarray(terms.sum(axis=1), dtype=np.float64)


class FastSLAM:
    """One FastSLAM filter: particles, a motion model, range-bearing noise (sigma_range m, sigma_bearing rad)."""

    def __init__(
        self,
        config: FastSLAMConfig,
        motion: MotionModel,
        sigma_range: float,
        sigma_bearing: float,
        *,
        rng: np.random.Generator,
        n_landmarks: int | None = None,
        initial_pose: ArrayLike | None = None,
    ) -> None:
        if config.association == "known" and (n_landmarks is None or n_landmarks < 0):
            raise ConfigError("known data association needs n_landmarks (the number of landmark ids)")
        if config.gate_new < config.gate_associate:
            raise ConfigError(
                f"gate_new ({config.gate_new}) must not be below gate_associate ({config.gate_associate})"
            )
        if not (sigma_range > 0 and sigma_bearing > 0):
            raise ConfigError("observation noise sigma_range and sigma_bearing must be > 0")
        pose = np.zeros(3) if initial_pose is None else np.asarray(initial_pose, dtype=float)
        if pose.shape != (3,) or not np.all(np.isfinite(pose)):
            raise InputError(f"initial_pose must be a finite (x, y, theta), got {pose}")
        self.config = config
        self.motion = motion
        self.noise_scale = float(config.noise_inflation)
        self.R = np.diag([sigma_range**2, sigma_bearing**2]) * self.noise_scale**2
        self.rng = rng
        self.known = config.association == "known"
        self.n_landmarks = int(n_landmarks) if n_landmarks is not None else None
        capacity = self.n_landmarks if self.known and self.n_landmarks is not None else 16
        self.particles = ParticleSet.create(config.n_particles, capacity, pose)
        self.n_resamples = 0
        self.n_updates = 0

    # ------------------------------------------------------------------ prediction
    def predict(self, controls: ArrayLike, dt: ArrayLike, *, return_path: bool = False) -> FloatArray | None:
        """Apply K control steps (controls (K, 2), dt (K,) s or a scalar). With ``return_path`` return the
        particle poses after every step, (N, K, 3)."""
        u = np.atleast_2d(np.asarray(controls, dtype=float))
        if u.shape[-1] != 2 or u.ndim != 2:
            raise InputError(f"controls must be (K, 2), got {u.shape}")
        dts = np.broadcast_to(np.asarray(dt, dtype=float), (u.shape[0],)).copy()
        if not (np.all(np.isfinite(u)) and np.all(np.isfinite(dts))) or np.any(dts < 0):
            raise InputError("controls and dt must be finite, dt >= 0")
        if u.shape[0] == 0:
            return np.empty((self.particles.n, 0, 3)) if return_path else None
        P = self.particles
        if self.config.variant == "fastslam1":
            std = self.motion.control_std(u, dts) * self.noise_scale  # (K, 2)
            noise = self.rng.standard_normal((P.n, *u.shape)) * std[None] if self.config.sample_pose else 0.0
            path = propagate(self.motion, P.poses, u[None] + noise, dts)
        else:
            path = propagate(self.motion, P.poses, u, dts)
            P.pose_cov = _propagate_covariance(self.motion, P.poses, P.pose_cov, u, dts, self.noise_scale)
        P.poses = path[:, -1, :].copy()
        return path if return_path else None

    # ------------------------------------------------------------------ observation
    def update(self, z: ArrayLike, ids: ArrayLike | None = None, *, resample: bool = True) -> UpdateInfo:
        """Process one scan: z (M, 2) = (range m, bearing rad); ids (M,) landmark ids for known association.

        With ``resample=False`` the weighted set is left as it is (to read the estimate before resampling,
        which is less degenerate); call :meth:`resample` afterwards."""
        zz = np.asarray(z, dtype=float).reshape(-1, 2) if np.size(z) else np.empty((0, 2))
        if not np.all(np.isfinite(zz)):
            raise InputError("observations contain NaN or inf")
        if np.any(zz[:, 0] < 0):
            raise InputError("observations contain a negative range")
        M = zz.shape[0]
        P = self.particles
        if M == 0:
            return UpdateInfo(0, 0.0, 0.0, 0.0, False, P.n_eff())
        if self.known:
            if ids is None:
                raise InputError("known data association needs the landmark id of each observation")
            idv = np.asarray(ids).reshape(-1)
            if idv.shape != (M,) or not np.issubdtype(idv.dtype, np.integer):
                raise InputError(f"ids must be {M} integers, got {idv.shape} {idv.dtype}")
            assert self.n_landmarks is not None
            if idv.min() < 0 or idv.max() >= self.n_landmarks:
                raise InputError(
                    f"landmark id out of range [0, {self.n_landmarks}): got {int(idv.min())}..{int(idv.max())}"
                )
            _, first = np.unique(idv, return_index=True)
            if first.shape[0] < M:  # a landmark seen twice in one scan: process the repeats as another scan
                rest = np.setdiff1d(np.arange(M), first)
                a = self.update(zz[np.sort(first)], idv[np.sort(first)], resample=resample)
                b = self.update(zz[rest], idv[rest], resample=resample)
                return UpdateInfo(
                    M, a.n_associated + b.n_associated, a.n_new + b.n_new, 0.0, a.resampled or b.resampled, b.n_eff
                )
            return self._update_known(zz, idv.astype(np.intp), resample)
        return self._update_unknown(zz, resample)

    def _update_known(self, z: FloatArray, ids: IntArray, resample: bool) -> UpdateInfo:
        P = self.particles
        seen = P.lm_exists[0, ids]
        old, new = ids[seen], ids[~seen]
        z_old, z_new = z[seen], z[~seen]
        if old.size:
            mu = P.lm_mean[:, old]
            Pc = P.lm_cov[:, old]
            xs, dlogw = self._sample_pose(z_old[None], mu, Pc, None)
            mu, Pc = self._landmark_update(xs, z_old[None], mu, Pc)
            P.lm_mean[:, old] = mu
            P.lm_cov[:, old] = Pc
            P.log_w = P.log_w + dlogw
        else:
            xs = self._sample_prior()
        P.poses = xs
        if self.config.variant == "fastslam2":
            P.pose_cov = np.zeros_like(P.pose_cov)
        if new.size:
            m, Pn = self._new_landmarks(xs, z_new[None])
            P.lm_mean[:, new] = m
            P.lm_cov[:, new] = Pn
            P.lm_exists[:, new] = True
        resampled, neff = self.resample(bool(old.size) and resample)
        self.n_updates += 1
        return UpdateInfo(z.shape[0], float(old.size), float(new.size), 0.0, resampled, neff)

    def _update_unknown(self, z: FloatArray, resample: bool) -> UpdateInfo:
        P = self.particles
        N, M = P.n, z.shape[0]
        assoc, old, new = self._associate(z)
        rows = np.broadcast_to(np.arange(N)[:, None], (N, M))
        any_old = bool(old.any())
        if any_old:
            cols = np.where(old, assoc, 0)
            mu = P.lm_mean[rows, cols]
            Pc = P.lm_cov[rows, cols]
            xs, dlogw = self._sample_pose(z[None], mu, Pc, old)
            mu, Pc = self._landmark_update(xs, z[None], mu, Pc)
            P.lm_mean[rows[old], cols[old]] = mu[old]
            P.lm_cov[rows[old], cols[old]] = Pc[old]
            P.log_w = P.log_w + dlogw
        else:
            xs = self._sample_prior()
        P.poses = xs
        if self.config.variant == "fastslam2":
            P.pose_cov = np.zeros_like(P.pose_cov)
        if new.any():
            slots = P.n_lm[:, None] + np.cumsum(new, axis=1) - 1
            P.grow(int((P.n_lm + new.sum(axis=1)).max()))
            m, Pn = self._new_landmarks(xs, z[None])
            r, c = rows[new], slots[new]
            P.lm_mean[r, c] = m[new]
            P.lm_cov[r, c] = Pn[new]
            P.lm_exists[r, c] = True
            P.n_lm = P.n_lm + new.sum(axis=1)
        resampled, neff = self.resample(any_old and resample)
        self.n_updates += 1
        ignored = ~(old | new)
        return UpdateInfo(M, float(old.sum()) / N, float(new.sum()) / N, float(ignored.sum()) / N, resampled, neff)

    def _associate(self, z: FloatArray) -> tuple[IntArray, BoolArray, BoolArray]:
        """Per-particle ML association: (assoc (N, M) slot index, associated mask, new-landmark mask)."""
        P = self.particles
        N, M = P.n, z.shape[0]
        best_idx = np.zeros((N, M), dtype=np.intp)
        best_cost = np.full((N, M), np.inf)
        min_d2 = np.full((N, M), np.inf)
        if P.lm_exists.any():
            zhat, Hv, Hf = observation_jacobians(P.poses[:, None, :], P.lm_mean)
            S = _sandwich(Hf, P.lm_cov) + self.R
            if self.config.variant == "fastslam2":
                S = S + Hv @ P.pose_cov[:, None] @ np.swapaxes(Hv, -1, -2)
            exists = P.lm_exists
            S = np.where(exists[..., None, None], S, np.eye(2))
            Sinv, logdet = inv2(S)
            rows = np.arange(N)
            for m in range(M):  # loop over the scan's observations; every line is vectorised over particles
                v = z[m] - zhat
                v[..., 1] = wrap_angle(v[..., 1])
                d2 = np.einsum("nci,ncij,ncj->nc", v, Sinv, v)
                d2 = np.where(exists, d2, np.inf)
                min_d2[:, m] = d2.min(axis=1)
                cost = np.where(d2 < self.config.gate_associate, d2 + logdet, np.inf)
                j = cost.argmin(axis=1)
                best_idx[:, m] = j
                best_cost[:, m] = cost[rows, j]
        old = np.isfinite(best_cost)
        new = min_d2 > self.config.gate_new
        if M > 1 and old.any():
            # Two observations of one scan may not update the same landmark: the cheaper one keeps it.
            same = (best_idx[:, :, None] == best_idx[:, None, :]) & old[:, :, None] & old[:, None, :]
            order = np.arange(M)
            cm, co = best_cost[:, :, None], best_cost[:, None, :]
            beaten = same & ((co < cm) | ((co == cm) & (order[None, None, :] < order[None, :, None])))
            old = old & ~beaten.any(axis=2)
        return best_idx, old, new

    # ------------------------------------------------------------------ pieces
    def _sample_prior(self) -> FloatArray:
        """2.0 without associated observations: draw the pose from its predicted Gaussian (1.0: unchanged)."""
        P = self.particles
        if self.config.variant == "fastslam1" or not self.config.sample_pose:
            return P.poses.copy()
        return self._draw(P.poses, P.pose_cov)

    def _draw(self, mean: FloatArray, cov: FloatArray) -> FloatArray:
        jitter = self.config.pose_jitter * np.eye(3)
        try:
            L = np.linalg.cholesky(cov + jitter)
        except np.linalg.LinAlgError:
            w, V = np.linalg.eigh(cov)
            L = V * np.sqrt(np.clip(w, 0.0, None))[:, None, :]
        out = mean + np.einsum("nij,nj->ni", L, self.rng.standard_normal(mean.shape))
        out[:, 2] = wrap_angle(out[:, 2])
        return out

    def _innovations(
        self, x: FloatArray, z: FloatArray, mu: FloatArray, Pc: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """At poses x (N, 3): the innovations z - h(x, mu) (N, M, 2, bearing wrapped), the inverse and log-determinant
        of their covariance Hf Pc Hf^T + R, and the pose Jacobian Hv (N, M, 2, 3)."""
        zhat, Hv, Hf = observation_jacobians(x[:, None, :], mu)
        Sinv, logdet = inv2(_sandwich(Hf, Pc) + self.R)
        v = z - zhat
        v[..., 1] = wrap_angle(v[..., 1])
        return v, Sinv, logdet, Hv

    def _sample_pose(
        self, z: FloatArray, mu: FloatArray, Pc: FloatArray, mask: BoolArray | None
    ) -> tuple[FloatArray, FloatArray]:
        """Sampled poses (N, 3) and log-weight increments (N,) for observations z (1|N, M, 2) of landmarks with
        means mu (N, M, 2) and covariances Pc (N, M, 2, 2); ``mask`` (N, M) selects the used pairs."""
        P = self.particles
        x0 = P.poses
        if self.config.variant == "fastslam1":
            v, Sinv, logdet, _ = self._innovations(x0, z, mu, Pc)
            return x0.copy(), -0.5 * _nll_terms(v, Sinv, logdet, mask)
        P0 = P.pose_cov
        eye = np.eye(3)
        if self.config.proposal == "joint":
            mean, Sigma, dlogw = self._proposal(x0, P0, z, mu, Pc, mask)
        else:
            # Bailey's sample_proposal.m: one observation at a time, each linearised at the proposal mean left by
            # the ones before it; the marginal weight is the product of the predictive likelihoods.
            mean, Sigma, dlogw = x0, P0, np.zeros(P.n)
            for m in range(mu.shape[1]):
                zm = z[:, m : m + 1]
                mask_m = None if mask is None else mask[:, m : m + 1]
                mean, Sigma, dl = self._proposal(mean, Sigma, zm, mu[:, m : m + 1], Pc[:, m : m + 1], mask_m)
                dlogw = dlogw + dl
        xs = self._draw(mean, Sigma) if self.config.sample_pose else mean.copy()
        if self.config.weight_form == "sampled" and self.config.sample_pose:
            # Bailey's sample_proposal.m: w *= p(z | x_s) p(x_s | x_prev) / q(x_s), evaluated at the drawn pose
            v, Sinv, logdet, _ = self._innovations(xs, z, mu, Pc)
            log_like = -0.5 * _nll_terms(v, Sinv, logdet, mask)

            def log_gauss(d: FloatArray, C: FloatArray) -> FloatArray:
                d = d.copy()
                d[:, 2] = wrap_angle(d[:, 2])
                Cj = C + self.config.pose_jitter * eye
                sol = np.linalg.solve(Cj, d[..., None])[..., 0]
                _, ld = np.linalg.slogdet(Cj)
                return -0.5 * (np.einsum("ni,ni->n", d, sol) + ld + 3 * _LOG_2PI)

            dlogw = log_like + log_gauss(xs - x0, P0) - log_gauss(xs - mean, Sigma)
        return xs, dlogw

    def _proposal(
        self, x0: FloatArray, P0: FloatArray, z: FloatArray, mu: FloatArray, Pc: FloatArray, mask: BoolArray | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """FastSLAM 2.0 proposal N(mean, Sigma) (N, 3), (N, 3, 3) from the prior N(x0, P0) and observations z
        (1|N, M, 2) of landmarks (mu, Pc), in information form, relinearised ``proposal_iterations`` times (iterated
        EKF); and the log marginal likelihood of z (N,) at the first linearisation (module docstring)."""
        eye = np.eye(3)
        xi = x0
        dlogw = np.zeros(x0.shape[0])
        Sigma = P0
        mean = x0
        for it in range(self.config.proposal_iterations):
            v, Sinv, logdet, Hv = self._innovations(xi, z, mu, Pc)
            v_lin = v
            if it > 0:  # iterated EKF: linearise at xi, keep the prior at x0
                dx = xi - x0
                dx[:, 2] = wrap_angle(dx[:, 2])
                v_lin = v + np.einsum("nmij,nj->nmi", Hv, dx)
            HtSi = np.swapaxes(Hv, -1, -2) @ Sinv  # (N, M, 3, 2)
            if mask is not None:
                HtSi = HtSi * mask[:, :, None, None]
            A = np.einsum("nmik,nmkj->nij", HtSi, Hv)
            b = np.einsum("nmik,nmk->ni", HtSi, v_lin)
            IPA = eye + P0 @ A
            Sigma = np.linalg.solve(IPA, P0)  # (P0^-1 + A)^-1 without inverting P0
            Sigma = 0.5 * (Sigma + np.swapaxes(Sigma, -1, -2))
            mean = x0 + np.einsum("nij,nj->ni", Sigma, b)
            mean[:, 2] = wrap_angle(mean[:, 2])
            if it == 0:
                _, ld = np.linalg.slogdet(IPA)
                dlogw = -0.5 * (_nll_terms(v, Sinv, logdet, mask) - np.einsum("ni,nij,nj->n", b, Sigma, b) + ld)
            xi = mean
        return mean, Sigma, dlogw

    def _landmark_update(
        self, xs: FloatArray, z: FloatArray, mu: FloatArray, Pc: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """EKF update of each landmark Gaussian at the sampled pose (Joseph form keeps P symmetric PSD)."""
        zhat, _, Hf = observation_jacobians(xs[:, None, :], mu)
        PHt = Pc @ np.swapaxes(Hf, -1, -2)
        Sinv, _ = inv2(Hf @ PHt + self.R)
        K = PHt @ Sinv
        v = z - zhat
        v[..., 1] = wrap_angle(v[..., 1])
        mu_new = mu + np.einsum("nmij,nmj->nmi", K, v)
        IKH = np.eye(2) - K @ Hf
        P_new = IKH @ Pc @ np.swapaxes(IKH, -1, -2) + K @ self.R @ np.swapaxes(K, -1, -2)
        return mu_new, P_new

    def _new_landmarks(self, xs: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        m, Gz = inverse_observation(xs[:, None, :], z)
        return m, Gz @ self.R @ np.swapaxes(Gz, -1, -2)

    def resample(self, allowed: bool = True) -> tuple[bool, float]:
        """Normalise the weights; if ``allowed`` and N_eff < resample_fraction * N, resample (copying every
        array). Returns (resampled, N_eff before resampling)."""
        P = self.particles
        P.normalize()
        neff = P.n_eff()
        if not allowed or neff >= self.config.resample_fraction * P.n:
            return False, neff
        w = P.weights()
        if self.config.resampler == "systematic":
            idx = systematic_resample(w, self.rng)
        else:
            idx = stratified_resample(w, self.rng)
        self.particles = P.take(idx)
        self.n_resamples += 1
        return True, neff
