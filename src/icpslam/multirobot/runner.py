"""Drive one robot's FastSLAM filter and read its estimate (paper eqs 5-8) at chosen steps: the rendezvous.

:func:`icpslam.fastslam.run_fastslam` gives the estimate after every landmark scan; a rendezvous happens at its own
times (1.6 Hz in the paper, 1 Hz scans), so the filter is stepped here with the same order of operations
(predict the controls up to the step; process the scans of that step; read the weighted estimate before
resampling, as ``run_fastslam`` does; resample), and the estimate is also read at every requested step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import FastSLAMEstimate, LocalMap, estimate, weighted_map, weighted_pose
from icpslam.fastslam.filter import FastSLAM
from icpslam.fastslam.log import LandmarkLog
from icpslam.fastslam.models import MotionModel

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

_MAX_BLOCK_ELEMENTS = 4_000_000  # particles x steps per prediction block, as run_fastslam


@dataclass(frozen=True)
class QueryEstimate:
    """The weighted pose (eq 7), its covariance (eq 8) and, if asked for, the weighted map (eqs 5-6) at a step."""

    step: int
    pose: FloatArray
    pose_cov: FloatArray
    map: LocalMap | None


@dataclass(frozen=True)
class QueryRun:
    """Estimates at the requested steps (sorted, unique), the final estimate, and the wall time."""

    steps: IntArray
    estimates: tuple[QueryEstimate, ...]
    final: FastSLAMEstimate
    wall_time_s: float

    def at(self, step: int) -> QueryEstimate:
        i = int(np.searchsorted(self.steps, step))
        if i >= self.steps.size or int(self.steps[i]) != int(step):
            raise InputError(f"no estimate was recorded at step {step}")
        return self.estimates[i]


def run_with_queries(
    log: LandmarkLog,
    config: FastSLAMConfig,
    motion: MotionModel,
    sigma_range: float,
    sigma_bearing: float,
    rng: np.random.Generator,
    query_steps: ArrayLike,
    *,
    with_map: bool = True,
    include_spread: bool = True,
) -> QueryRun:
    """Filter ``log`` and record the estimate at each of ``query_steps`` (pose indices in ``[0, K]``)."""
    t0 = time.perf_counter()
    q = np.unique(np.asarray(query_steps, dtype=np.intp).reshape(-1))
    K = log.n_steps
    if q.size and (q[0] < 0 or q[-1] > K):
        raise InputError(f"{log.name}: query steps must lie in [0, {K}], got [{int(q[0])}, {int(q[-1])}]")
    fs = FastSLAM(config, motion, sigma_range, sigma_bearing, rng=rng, n_landmarks=log.n_landmarks)
    dt = log.dt
    max_block = max(1, _MAX_BLOCK_ELEMENTS // config.n_particles)
    k = 0

    def advance(to: int) -> None:
        nonlocal k
        while k < to:
            j = min(to, k + max_block)
            fs.predict(log.controls[k:j], dt[k:j])
            k = j

    def read(step: int) -> QueryEstimate:
        pose, cov = weighted_pose(fs.particles, include_spread)
        m = weighted_map(fs.particles, fs.known, include_spread) if with_map else None
        return QueryEstimate(step, pose, cov, m)

    out: list[QueryEstimate] = []
    scan_steps = log.scan_step
    events = np.union1d(scan_steps, q)
    s = 0  # next scan
    qset = set(q.tolist())
    for step in events.tolist():
        advance(step)
        scans_here = []
        while s < log.n_scans and int(scan_steps[s]) == step:
            scans_here.append(s)
            s += 1
        infos = []
        for i, si in enumerate(scans_here):
            a, b = int(log.scan_offsets[si]), int(log.scan_offsets[si + 1])
            infos.append(fs.update(log.z[a:b], log.ids[a:b], resample=False))
            if i < len(scans_here) - 1:
                fs.resample(infos[-1].n_associated > 0)
        if step in qset:
            out.append(read(step))
        if scans_here:
            fs.resample(infos[-1].n_associated > 0)
    advance(K)
    final = estimate(fs.particles, fs.known, include_spread)
    return QueryRun(q, tuple(out), final, time.perf_counter() - t0)
