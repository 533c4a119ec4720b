"""Run a FastSLAM filter over a whole :class:`~icpslam.fastslam.log.LandmarkLog`.

The controls between two scans are applied as one block (:meth:`FastSLAM.predict`, vectorised over particles
and steps), then the scan is processed; the weighted mean pose is recorded at every grid time and the full
estimate (eqs 5-8) after every scan.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import FastSLAMEstimate, estimate, weighted_path, weighted_pose
from icpslam.fastslam.filter import FastSLAM
from icpslam.fastslam.log import LandmarkLog
from icpslam.fastslam.models import MotionModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_MAX_BLOCK_ELEMENTS = 4_000_000  # particles x steps per prediction block (bounds the (N, K, 3) path arrays)


@dataclass(frozen=True)
class FastSLAMResult:
    """A whole run, all in the filter's local frame (the vehicle's start pose)."""

    path: FloatArray  # (K+1, 3) weighted mean pose at every grid time
    scan_step: IntArray  # (S,) grid index of each recorded scan estimate
    scan_pose: FloatArray  # (S, 3) weighted mean pose after each scan (eq 7)
    scan_pose_cov: FloatArray  # (S, 3, 3) its covariance (eq 8)
    n_eff: FloatArray  # (S,) effective sample size after each scan's weighting, before resampling
    resampled: NDArray[np.bool_]  # (S,)
    final: FastSLAMEstimate  # weighted map and pose, best particle, at the end of the log
    filter: FastSLAM  # the filter in its final state (particles, counters)
    wall_time_s: float

    @property
    def n_resamples(self) -> int:
        return int(self.resampled.sum())


def run_fastslam(
    log: LandmarkLog,
    config: FastSLAMConfig,
    motion: MotionModel,
    sigma_range: float,
    sigma_bearing: float,
    rng: np.random.Generator,
    *,
    initial_pose: ArrayLike | None = None,
    progress: Callable[[int, int], None] | None = None,
    include_spread: bool = True,
) -> FastSLAMResult:
    """Filter ``log`` from ``initial_pose`` (default: the origin of the local frame, i.e. the start pose).

    ``progress(done_steps, total_steps)`` is called after every scan."""
    t0 = time.perf_counter()
    fs = FastSLAM(
        config, motion, sigma_range, sigma_bearing, rng=rng, n_landmarks=log.n_landmarks, initial_pose=initial_pose
    )
    K = log.n_steps
    dt = log.dt
    path = np.empty((K + 1, 3))
    path[0] = fs.particles.poses[0]
    S = log.n_scans
    scan_pose = np.empty((S, 3))
    scan_cov = np.empty((S, 3, 3))
    n_eff = np.empty(S)
    resampled = np.zeros(S, dtype=bool)
    max_block = max(1, _MAX_BLOCK_ELEMENTS // config.n_particles)
    k = 0

    def advance(to: int) -> None:
        nonlocal k
        while k < to:
            j = min(to, k + max_block)
            P = fs.particles
            w = P.weights()
            seg = fs.predict(log.controls[k:j], dt[k:j], return_path=True)
            assert seg is not None
            path[k + 1 : j + 1] = weighted_path(seg, w)
            k = j

    for s in range(S):
        step = int(log.scan_step[s])
        advance(step)
        a, b = int(log.scan_offsets[s]), int(log.scan_offsets[s + 1])
        info = fs.update(log.z[a:b], log.ids[a:b], resample=False)
        # The estimate is read from the weighted set before resampling (resampling only adds noise to it).
        scan_pose[s], scan_cov[s] = weighted_pose(fs.particles, include_spread)
        path[step] = scan_pose[s]
        resampled[s], n_eff[s] = fs.resample(info.n_associated > 0)
        if progress is not None:
            progress(step, K)
    advance(K)
    if progress is not None:
        progress(K, K)
    final = estimate(fs.particles, fs.known, include_spread)
    return FastSLAMResult(
        path=path,
        scan_step=log.scan_step.copy(),
        scan_pose=scan_pose,
        scan_pose_cov=scan_cov,
        n_eff=n_eff,
        resampled=resampled,
        final=final,
        filter=fs,
        wall_time_s=time.perf_counter() - t0,
    )
