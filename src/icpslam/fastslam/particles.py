"""The particle set as arrays, and resampling.

A particle (paper eq 4) is a weight, a pose with its covariance and one Gaussian per landmark. All N particles
live in a handful of arrays, so every filter step is a few NumPy operations over all of them:

    poses (N, 3), pose_cov (N, 3, 3), lm_mean (N, C, 2), lm_cov (N, C, 2, 2), lm_exists (N, C), log_w (N,)

C is the landmark capacity: the number of landmark ids with known association, grown on demand with unknown
association (each particle then has its own ``n_lm`` landmarks in slots 0 .. n_lm-1).

Resampling (:meth:`ParticleSet.take`) indexes the arrays with the drawn ancestor indices. NumPy fancy indexing
always returns a fresh copy, so two particles drawn from the same ancestor own separate landmark storage and a
later update of one never changes the other (object-per-particle implementations that copy references instead
get this wrong).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]


@dataclass
class ParticleSet:
    """All particles of one filter (see the module docstring). Weights are kept as normalised logarithms."""

    poses: FloatArray
    pose_cov: FloatArray
    lm_mean: FloatArray
    lm_cov: FloatArray
    lm_exists: BoolArray
    n_lm: IntArray
    log_w: FloatArray

    @classmethod
    def create(cls, n: int, capacity: int, pose: FloatArray | None = None) -> ParticleSet:
        p0 = np.zeros(3) if pose is None else np.asarray(pose, dtype=float)
        return cls(
            poses=np.tile(p0, (n, 1)),
            pose_cov=np.zeros((n, 3, 3)),
            lm_mean=np.zeros((n, capacity, 2)),
            lm_cov=np.zeros((n, capacity, 2, 2)),
            lm_exists=np.zeros((n, capacity), dtype=bool),
            n_lm=np.zeros(n, dtype=np.intp),
            log_w=np.full(n, -np.log(n)),
        )

    @property
    def n(self) -> int:
        return int(self.poses.shape[0])

    @property
    def capacity(self) -> int:
        return int(self.lm_mean.shape[1])

    def weights(self) -> FloatArray:
        """Normalised weights (sum 1)."""
        w = np.exp(self.log_w - self.log_w.max())
        return w / w.sum()

    def normalize(self) -> None:
        m = float(self.log_w.max())
        self.log_w = self.log_w - (m + np.log(np.exp(self.log_w - m).sum()))

    def n_eff(self) -> float:
        """Effective sample size 1 / sum(w^2)."""
        w = self.weights()
        return float(1.0 / np.dot(w, w))

    def take(self, idx: IntArray) -> ParticleSet:
        """The particles ``idx`` (with repeats) as a new set with equal weights; every array is a copy."""
        n = idx.shape[0]
        return ParticleSet(
            poses=self.poses[idx],
            pose_cov=self.pose_cov[idx],
            lm_mean=self.lm_mean[idx],
            lm_cov=self.lm_cov[idx],
            lm_exists=self.lm_exists[idx],
            n_lm=self.n_lm[idx],
            log_w=np.full(n, -np.log(n)),
        )

    def grow(self, capacity: int) -> None:
        """Make room for at least ``capacity`` landmarks per particle (doubling, so growth is amortised)."""
        if capacity <= self.capacity:
            return
        new_c = max(capacity, 2 * self.capacity, 8)
        n, c = self.n, self.capacity
        lm_mean = np.zeros((n, new_c, 2))
        lm_cov = np.zeros((n, new_c, 2, 2))
        exists = np.zeros((n, new_c), dtype=bool)
        lm_mean[:, :c] = self.lm_mean
        lm_cov[:, :c] = self.lm_cov
        exists[:, :c] = self.lm_exists
        self.lm_mean, self.lm_cov, self.lm_exists = lm_mean, lm_cov, exists


def systematic_resample(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """Low-variance sampler: N equally spaced pointers with one random offset (Thrun et al., Table 4.4)."""
    n = weights.shape[0]
    positions = (np.arange(n) + rng.random()) / n
    cum = np.cumsum(weights)
    cum[-1] = 1.0  # guard against round-off leaving the last pointer past the end
    return np.minimum(np.searchsorted(cum, positions, side="right"), n - 1).astype(np.intp)


def stratified_resample(weights: FloatArray, rng: np.random.Generator) -> IntArray:
    """One uniform draw inside each of N equal strata (the scheme of Bailey's ``stratified_resample.m``)."""
    n = weights.shape[0]
    positions = (np.arange(n) + rng.random(n)) / n
    cum = np.cumsum(weights)
    cum[-1] = 1.0
    return np.minimum(np.searchsorted(cum, positions, side="right"), n - 1).astype(np.intp)
