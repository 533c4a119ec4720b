"""Run a FastSLAM filter over a whole :class:`~icpslam.datasets.landmark_log.LandmarkLog`.

The controls between two events (scans, or steps where the caller wants the estimate) are applied as one block
(:meth:`FastSLAM.predict`, vectorised over particles and steps), then the scans of that step are processed; the
weighted mean pose is recorded at every grid time and after every scan, and the full estimate (eqs 5-8: pose and,
if asked for, map) at every requested query step (e.g. the rendezvous of a multi-robot run, which happen at their
own times). Every estimate is read from the weighted set before resampling (resampling only adds noise to it).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import FastSLAMEstimate, LocalMap, estimate, weighted_map, weighted_path, weighted_pose
from icpslam.fastslam.filter import FastSLAM
from icpslam.fastslam.models import MotionModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_MAX_BLOCK_ELEMENTS = 4_000_000  # particles x steps per prediction block (bounds the (N, K, 3) path arrays)


@dataclass(frozen=True)
class QueryEstimate:
    """The weighted pose (eq 7), its covariance (eq 8) and, if asked for, the weighted map (eqs 5-6) at a step."""

    step: int
    pose: FloatArray
    pose_cov: FloatArray
    map: LocalMap | None
    extra: Any = None  # what ``query_extra(filter)`` returned at this step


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
    query_steps: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # (Q,) sorted, unique
    queries: tuple[QueryEstimate, ...] = ()  # the estimate at each query step

    @property
    def n_resamples(self) -> int:
        return int(self.resampled.sum())

    def at(self, step: int) -> QueryEstimate:
        """The estimate recorded at query step ``step``."""
        i = int(np.searchsorted(self.query_steps, step))
        if i >= self.query_steps.size or int(self.query_steps[i]) != int(step):
            raise InputError(f"no estimate was recorded at step {step}")
        return self.queries[i]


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
    query_steps: ArrayLike | None = None,
    query_map: bool = True,
    query_extra: Callable[[FastSLAM], Any] | None = None,
    record_path: bool = True,
) -> FastSLAMResult:
    """Filter ``log`` from ``initial_pose`` (default: the origin of the local frame, i.e. the start pose).

    ``query_steps`` (pose indices in ``[0, K]``): also record the estimate there (``query_map``: with the weighted
    map; ``query_extra(filter)``: anything else read from the filter, e.g. its particles), after that step's scans
    and before their resampling. ``record_path=False`` skips the weighted path between events (``path`` then
    holds only the scan poses, NaN elsewhere). ``progress(done_steps, total_steps)`` is called after every scan."""
    t0 = time.perf_counter()
    K = log.n_steps
    q = np.unique(np.asarray([] if query_steps is None else query_steps, dtype=np.intp).reshape(-1))
    if q.size and (q[0] < 0 or q[-1] > K):
        raise InputError(f"{log.name}: query steps must lie in [0, {K}], got [{int(q[0])}, {int(q[-1])}]")
    fs = FastSLAM(
        config, motion, sigma_range, sigma_bearing, rng=rng, n_landmarks=log.n_landmarks, initial_pose=initial_pose
    )
    dt = log.dt
    path = np.full((K + 1, 3), np.nan)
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
            w = fs.particles.weights()
            seg = fs.predict(log.controls[k:j], dt[k:j], return_path=record_path)
            if seg is not None:
                path[k + 1 : j + 1] = weighted_path(seg, w)
            k = j

    queries: list[QueryEstimate] = []
    qset = set(q.tolist())
    s = 0  # next scan
    for step in np.union1d(log.scan_step, q).tolist():
        advance(step)
        pending: tuple[int, bool] | None = None  # (scan index, resampling allowed) of the scan just processed
        while s < S and int(log.scan_step[s]) == step:
            if pending is not None:  # an earlier scan of the same step: resample before the next update
                resampled[pending[0]], n_eff[pending[0]] = fs.resample(pending[1])
            a, b = int(log.scan_offsets[s]), int(log.scan_offsets[s + 1])
            info = fs.update(log.z[a:b], log.ids[a:b], resample=False)
            scan_pose[s], scan_cov[s] = weighted_pose(fs.particles, include_spread)
            path[step] = scan_pose[s]
            pending = (s, info.n_associated > 0)
            s += 1
        if step in qset:
            pose, cov = weighted_pose(fs.particles, include_spread)
            m = weighted_map(fs.particles, fs.known, include_spread) if query_map else None
            extra = None if query_extra is None else query_extra(fs)
            queries.append(QueryEstimate(int(step), pose, cov, m, extra))
        if pending is not None:
            resampled[pending[0]], n_eff[pending[0]] = fs.resample(pending[1])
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
        query_steps=q,
        queries=tuple(queries),
    )
