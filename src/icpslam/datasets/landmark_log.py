"""The input of a FastSLAM run: controls on a time grid and range-bearing scans of point landmarks.

Both the simulator (:mod:`icpslam.sim.landmarks`) and the real-data readers (MR.CLAM) produce a
:class:`LandmarkLog`, so the filter and its evaluation see one format:

- a time grid ``t[0..K]`` of poses; control ``k`` (``controls[k]``) is held over ``[t[k], t[k+1]]``;
- scans: scan ``s`` is taken at pose index ``scan_step[s]`` (after ``scan_step[s]`` controls) and holds the
  observations ``z[scan_offsets[s]:scan_offsets[s+1]]`` (range m, bearing rad) with landmark ids ``ids`` (the
  true identity, ``0 <= id < n_landmarks``; a filter run with unknown association never reads them);
- optional ground truth in the *world* frame: ``true_poses`` at every grid time and ``true_landmarks``; the
  filter works in its *local* frame, the vehicle's start pose, with ``T_world_local = start_pose``.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class Scan:
    """One scan: the pose index it is taken at, observations (M, 2) = (range m, bearing rad), ids (M,)."""

    step: int
    z: FloatArray
    ids: IntArray


@dataclass(frozen=True)
class LandmarkLog:
    """Controls, scans and (optionally) ground truth of one vehicle; see the module docstring."""

    t: FloatArray  # (K+1,) s
    controls: FloatArray  # (K, 2) as measured / commanded (with noise): (V m/s, G rad) or (v m/s, w rad/s)
    scan_step: IntArray  # (S,) pose index of each scan, non-decreasing
    scan_offsets: IntArray  # (S+1,) observation rows of each scan
    z: FloatArray  # (M, 2) range (m), bearing (rad)
    ids: IntArray  # (M,) landmark id of each observation
    n_landmarks: int
    start_pose: FloatArray = field(default_factory=lambda: np.zeros(3))  # T_world_local as (x, y, theta)
    true_poses: FloatArray | None = None  # (K+1, 3) world frame
    true_landmarks: FloatArray | None = None  # (n_landmarks, 2) world frame
    true_controls: FloatArray | None = None  # (K, 2) noise-free controls (simulation only)
    name: str = "vehicle"

    def __post_init__(self) -> None:
        validate_log(self)

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    @property
    def n_scans(self) -> int:
        return int(self.scan_step.shape[0])

    @property
    def dt(self) -> FloatArray:
        return np.diff(self.t)

    def scan(self, s: int) -> Scan:
        a, b = int(self.scan_offsets[s]), int(self.scan_offsets[s + 1])
        return Scan(int(self.scan_step[s]), self.z[a:b], self.ids[a:b])

    def scans(self) -> Iterator[Scan]:
        for s in range(self.n_scans):
            yield self.scan(s)

    def landmarks_seen(self) -> IntArray:
        """Sorted ids of the landmarks observed at least once."""
        return np.unique(self.ids).astype(np.intp)

    def truncated(self, n_steps: int) -> LandmarkLog:
        """The first ``n_steps`` controls and the scans taken up to pose ``n_steps`` (for short test runs)."""
        n = int(min(max(n_steps, 0), self.n_steps))
        n_sc = int(np.searchsorted(self.scan_step, n, side="right"))
        m = int(self.scan_offsets[n_sc])
        return LandmarkLog(
            t=self.t[: n + 1],
            controls=self.controls[:n],
            scan_step=self.scan_step[:n_sc],
            scan_offsets=self.scan_offsets[: n_sc + 1],
            z=self.z[:m],
            ids=self.ids[:m],
            n_landmarks=self.n_landmarks,
            start_pose=self.start_pose,
            true_poses=None if self.true_poses is None else self.true_poses[: n + 1],
            true_landmarks=self.true_landmarks,
            true_controls=None if self.true_controls is None else self.true_controls[:n],
            name=self.name,
        )


def validate_log(log: LandmarkLog) -> None:
    """Check shapes, ordering, finiteness and id ranges; raise :class:`InputError` naming the problem."""
    K = log.controls.shape[0] if log.controls.ndim == 2 else -1
    if log.controls.ndim != 2 or log.controls.shape[1] != 2:
        raise InputError(f"{log.name}: controls must be (K, 2), got {log.controls.shape}")
    if log.t.shape != (K + 1,):
        raise InputError(f"{log.name}: t must have K+1 = {K + 1} entries, got {log.t.shape}")
    if not np.all(np.isfinite(log.t)) or np.any(np.diff(log.t) < 0):
        raise InputError(f"{log.name}: times must be finite and non-decreasing")
    if not np.all(np.isfinite(log.controls)):
        raise InputError(f"{log.name}: controls contain NaN or inf")
    S = log.scan_step.shape[0]
    if log.scan_offsets.shape != (S + 1,) or (S + 1 > 0 and log.scan_offsets[0] != 0):
        raise InputError(f"{log.name}: scan_offsets must have S+1 entries starting at 0")
    if np.any(np.diff(log.scan_offsets) < 0) or int(log.scan_offsets[-1]) != log.z.shape[0]:
        raise InputError(f"{log.name}: scan_offsets must be non-decreasing and end at the number of observations")
    if S and (np.any(np.diff(log.scan_step) < 0) or log.scan_step[0] < 0 or log.scan_step[-1] > K):
        raise InputError(f"{log.name}: scan steps must be non-decreasing pose indices in [0, {K}]")
    if log.z.ndim != 2 or log.z.shape[1] != 2 or log.ids.shape != (log.z.shape[0],):
        raise InputError(f"{log.name}: z must be (M, 2) with one id per row, got {log.z.shape}, {log.ids.shape}")
    if not np.all(np.isfinite(log.z)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(log.z), axis=1))[0])
        raise InputError(f"{log.name}: observation {bad} is NaN or inf")
    if np.any(log.z[:, 0] < 0):
        raise InputError(f"{log.name}: negative range in the observations")
    if log.ids.size and (log.ids.min() < 0 or log.ids.max() >= log.n_landmarks):
        raise InputError(
            f"{log.name}: landmark ids must be in [0, {log.n_landmarks}), got [{log.ids.min()}, {log.ids.max()}]"
        )
    if log.true_poses is not None and log.true_poses.shape != (K + 1, 3):
        raise InputError(f"{log.name}: true_poses must be (K+1, 3), got {log.true_poses.shape}")
    if log.true_landmarks is not None and log.true_landmarks.shape != (log.n_landmarks, 2):
        raise InputError(f"{log.name}: true_landmarks must be (n_landmarks, 2), got {log.true_landmarks.shape}")
