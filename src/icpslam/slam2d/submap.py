"""Local submaps: the points of a few keyframes, in one frame, kept in beam order scan after scan.

The front end matches each scan against the submap of the most recent keyframes (not only the previous scan),
and loop closure matches a keyframe against the submap around an older keyframe. Both use PLICP with
``ordered_target=True``: the second point of each pair is a neighbouring beam of the closest point. In a
concatenation of whole scans, consecutive rows are neighbouring beams of the same scan except at the seams
between scans, where the two rows are far apart and the segment is rejected by ``max_segment_length``. Thinning
keeps every scan's rows in order too (it only removes rows), so the property holds.

Thinning (``voxel`` > 0): where a newer keyframe already has a point in a voxel, older keyframes' points in that
voxel are dropped. Overlapping scans then add coverage, not duplicates, and the target stays small (registration
time grows with it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

from icpslam.geometry import se2

FloatArray = NDArray[np.float64]


def _voxel_keys(points: FloatArray, voxel: float) -> NDArray[np.int64]:
    k = np.floor(points / voxel).astype(np.int64)
    return (k[:, 0] << 32) ^ (k[:, 1] & 0xFFFFFFFF)


def build_submap(
    clouds: Sequence[FloatArray],
    poses: Sequence[FloatArray],
    T_frame_map: FloatArray | None = None,
    voxel: float = 0.0,
) -> FloatArray:
    """Concatenate ``clouds`` (base-frame points, oldest first) placed at ``poses`` (x, y, theta in map).

    Points are expressed in the frame ``T_frame_map`` (3x3; the map itself when None). With ``voxel`` > 0,
    a point of an older cloud is dropped when a newer cloud has a point in the same voxel (see module doc).
    Each cloud's rows stay in their order.
    """
    if not clouds:
        return np.zeros((0, 2))
    placed: list[FloatArray] = []
    for pts, pose in zip(clouds, poses, strict=True):
        T = se2.from_xytheta(pose)
        if T_frame_map is not None:
            T = T_frame_map @ T
        placed.append(pts @ T[:2, :2].T + T[:2, 2])
    if voxel > 0.0 and len(placed) > 1:
        kept: list[FloatArray] = [placed[-1]]
        seen = _voxel_keys(placed[-1], voxel)
        for P in reversed(placed[:-1]):
            keys = _voxel_keys(P, voxel)
            fresh = ~np.isin(keys, seen)
            kept.append(P[fresh])
            seen = np.concatenate([seen, keys[fresh]])
        placed = kept[::-1]
    return np.ascontiguousarray(np.vstack(placed))


class LocalSubmap:
    """The front end's target: the last ``size`` keyframes' points in the map frame, rebuilt on change."""

    def __init__(self, size: int, voxel: float = 0.0) -> None:
        self.size = size
        self.voxel = voxel
        self.ids: list[int] = []
        self._clouds: dict[int, FloatArray] = {}
        self._points: FloatArray | None = None

    def add(self, kf_id: int, points: FloatArray) -> None:
        self.ids.append(kf_id)
        self._clouds[kf_id] = points
        while len(self.ids) > self.size:
            del self._clouds[self.ids.pop(0)]
        self._points = None

    def invalidate(self) -> None:
        """Forget the built target (the keyframes' poses changed)."""
        self._points = None

    def points(self, poses: Mapping[int, FloatArray]) -> FloatArray:
        """The target points in the map frame at the given keyframe poses (built once per change)."""
        if self._points is None:
            self._points = build_submap(
                [self._clouds[k] for k in self.ids], [poses[k] for k in self.ids], voxel=self.voxel
            )
        return self._points

    def __len__(self) -> int:
        return len(self.ids)
