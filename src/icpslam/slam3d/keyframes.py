"""Keyframes of the 3D LiDAR pipeline: selection by distance and angle, storage, and the local map built from them.

MIM_SLAM's second level matches each scan against keyframes rather than against the previous scan alone. A new
keyframe is made when the pose estimate has moved ``distance`` metres or turned ``angle`` degrees since the last
one (:func:`keyframe_needed`). Each keyframe keeps its downsampled cloud in its own frame (float32, so memory per
keyframe is 12 bytes a point), its pose, and the covariance of the registration that placed it.

The local map of level 2 is the union of the most recent keyframes' clouds, placed with their current (optimized)
poses and voxel-downsampled again so that overlapping keyframes do not stack points. It is rebuilt only when the
keyframe set or the poses change (a new keyframe, a loop closure), never per scan.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.spatial import voxel_downsample

FloatArray = NDArray[np.float64]


def keyframe_needed(T_world_last: FloatArray, T_world_current: FloatArray, distance: float, angle_rad: float) -> bool:
    """True when the current pose is at least ``distance`` m or ``angle_rad`` rad away from the last keyframe."""
    D = se3.inverse(T_world_last) @ T_world_current
    moved = float(np.linalg.norm(D[:3, 3]))
    turned = float(se3.rotation_angle(D[:3, :3]))
    return moved >= distance or turned >= angle_rad


@dataclass
class Keyframe3D:
    """One keyframe: its cloud in its own frame, where it was made, and how certain its placement was."""

    id: int
    frame: int
    """Index of the scan it was made from (0-based, in the processed sequence)."""
    stamp: float
    cloud: NDArray[np.float32]
    """(N, 3) downsampled points in the keyframe's frame."""
    T_world_kf: FloatArray
    """Current best pose (the front end's estimate, replaced by the optimizer's after each graph update)."""
    path_m: float
    """Distance travelled (front end) when it was made."""
    covariance: FloatArray | None = None
    """6x6 covariance (t, rotation) of the registration that placed it, in its own frame (right perturbation)."""
    fitness_score: float = float("nan")
    T_odom_kf: FloatArray | None = None
    """The odometry / IMU prior's pose of the keyframe's scan (T_odom_lidar), when a prior covers it."""

    @property
    def position(self) -> FloatArray:
        return self.T_world_kf[:3, 3]

    def world_cloud(self) -> FloatArray:
        P = self.cloud.astype(np.float64)
        return P @ self.T_world_kf[:3, :3].T + self.T_world_kf[:3, 3]

    @property
    def nbytes(self) -> int:
        return int(self.cloud.nbytes) + 8 * 16 + (8 * 36 if self.covariance is not None else 0)


@dataclass
class KeyframeStore:
    """All keyframes in creation order, with the local map of the most recent ones cached."""

    map_voxel: float
    local_keyframes: int
    local_voxel: float | None = None
    """Voxel of the merged local map (default: ``map_voxel``)."""
    archive_voxel: float | None = None
    """Keyframes that leave the local map keep their cloud at this coarser voxel (None: keep it as is), so that
    memory grows by a fixed, small amount per keyframe."""
    archive_after: int = 0
    """The ``max(archive_after, local_keyframes)`` newest keyframes keep their cloud; older ones are archived."""
    keyframes: list[Keyframe3D] = field(default_factory=list)
    anchor: int = 0
    """The local map uses keyframes from this one on: after a lost frame it starts again from its keyframe."""
    _version: int = 0
    _cache_key: tuple[int, int] | None = None
    _cache: FloatArray | None = None

    def __post_init__(self) -> None:
        if not self.map_voxel > 0:
            raise InputError(f"map_voxel must be > 0 m, got {self.map_voxel}")
        if self.local_keyframes < 1:
            raise InputError(f"local_keyframes must be >= 1, got {self.local_keyframes}")

    def __len__(self) -> int:
        return len(self.keyframes)

    def __getitem__(self, i: int) -> Keyframe3D:
        return self.keyframes[i]

    @property
    def last(self) -> Keyframe3D:
        if not self.keyframes:
            raise InputError("no keyframe yet")
        return self.keyframes[-1]

    def add(self, kf: Keyframe3D) -> Keyframe3D:
        if kf.id != len(self.keyframes):
            raise InputError(f"keyframe ids are consecutive: expected {len(self.keyframes)}, got {kf.id}")
        self.keyframes.append(kf)
        self._version += 1
        if self.archive_voxel is not None:
            k = len(self.keyframes) - 1 - max(self.archive_after, self.local_keyframes)
            if k >= 0:
                old = self.keyframes[k]
                if old.cloud.shape[0]:
                    old.cloud = voxel_downsample(old.cloud.astype(np.float64), self.archive_voxel).astype(np.float32)
        return kf

    def set_poses(self, poses: Mapping[int, FloatArray]) -> None:
        """Replace keyframe poses (id -> 4x4), e.g. with the optimizer's estimate."""
        for k, T in poses.items():
            self.keyframes[k].T_world_kf = np.asarray(T, dtype=float)
        if poses:
            self._version += 1

    def touch(self) -> None:
        """Invalidate the cached local map (after a keyframe's cloud was replaced)."""
        self._version += 1

    @property
    def version(self) -> tuple[int, int]:
        """Changes whenever the local map may have: keyframes added or moved, clouds replaced, a re-anchor."""
        return self._version, len(self.keyframes)

    def reanchor(self) -> None:
        """The local map starts again from the newest keyframe (the pipeline lost track before it)."""
        self.anchor = max(len(self.keyframes) - 1, 0)
        self._version += 1

    def positions(self) -> FloatArray:
        if not self.keyframes:
            return np.zeros((0, 3))
        return np.array([kf.position for kf in self.keyframes])

    def path(self) -> FloatArray:
        return np.array([kf.path_m for kf in self.keyframes])

    def poses(self) -> FloatArray:
        if not self.keyframes:
            return np.zeros((0, 4, 4))
        return np.array([kf.T_world_kf for kf in self.keyframes])

    def merged(self, ids: Iterable[int], frame: FloatArray | None = None, voxel: float | None = None) -> FloatArray:
        """The clouds of ``ids`` in the world frame (or in ``frame``: T_world_frame), voxel-downsampled."""
        parts = [self.keyframes[k].world_cloud() for k in ids]
        if not parts:
            return np.zeros((0, 3))
        P = np.vstack(parts)
        if frame is not None:
            T = se3.inverse(frame)
            P = P @ T[:3, :3].T + T[:3, 3]
        v = self.map_voxel if voxel is None else voxel
        return voxel_downsample(P, v) if (len(parts) > 1 or v > self.map_voxel) and P.shape[0] else P

    def local_map(self) -> FloatArray:
        """Merged clouds of the ``local_keyframes`` most recent keyframes, world frame (cached)."""
        n = len(self.keyframes)
        key = (self._version, n)
        if self._cache is None or self._cache_key != key:
            ids = range(max(self.anchor, n - self.local_keyframes), n)
            self._cache = self.merged(ids, voxel=self.local_voxel)
            self._cache_key = key
        return self._cache

    @property
    def nbytes(self) -> int:
        return sum(kf.nbytes for kf in self.keyframes) + (0 if self._cache is None else int(self._cache.nbytes))
