"""The occupancy grid of a run that is still going: the keyframes' scans at their current poses.

A SLAM run's final grid is rebuilt once from the optimized poses (:func:`icpslam.mapping.map2d.build_map`). While
it runs, a viewer or a ROS ``/map`` subscriber wants the grid as it stands, many times: :class:`LiveGrid` keeps one
grid and integrates only the keyframes added since the last call, and rebuilds it from every keyframe when an
earlier keyframe's pose has moved (a loop closure corrected the graph), since log-odds cannot be taken back out.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.laserscan import LaserScan
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig

FloatArray = NDArray[np.float64]


class LiveGrid:
    """A grid kept in step with a growing list of keyframe scans and their (changing) poses."""

    def __init__(
        self, config: OccupancyGridConfig | None = None, tolerance: float | None = None, reach: float = 10.0
    ) -> None:
        self.config = config or OccupancyGridConfig()
        self.tolerance = self.config.resolution / 2 if tolerance is None else tolerance
        """A keyframe whose pose moved, since it was integrated, by more than this at ``reach`` metres from it (its
        translation plus ``reach`` times its rotation) triggers a rebuild; default half a cell. Every graph update
        moves old keyframes a little: rebuilding for sub-cell moves would rebuild at every call."""
        self.reach = reach
        self.grid = OccupancyGrid(self.config)
        self._poses = np.zeros((0, 3))
        self.rebuilds = 0
        """How many times the grid was rebuilt from scratch (loop corrections seen)."""

    def update(self, scans: Sequence[LaserScan], poses: ArrayLike) -> OccupancyGrid:
        """The grid of ``scans`` at ``poses`` (K, 3) T_map_base; the first keyframes must be those of the last call
        (in order), possibly at corrected poses."""
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        if P.shape[0] != len(scans):
            raise InputError(f"{len(scans)} keyframe scans but {P.shape[0]} poses")
        k = self._poses.shape[0]
        if k and P.shape[0] >= k:
            d = P[:k] - self._poses
            moved = float((np.hypot(d[:, 0], d[:, 1]) + self.reach * np.abs(se2.wrap_angle(d[:, 2]))).max())
        else:
            moved = 0.0
        if P.shape[0] < k or moved > self.tolerance:
            self.grid = OccupancyGrid(self.config)
            self._poses = np.zeros((0, 3))
            self.rebuilds += 1
            k = 0
        for scan, pose in zip(scans[k:], P[k:], strict=True):
            self.grid.integrate(scan, pose)
        if k == 0 or P.shape[0] > k:
            self._poses = np.vstack([self._poses[:k], P[k:]]) if k else P.copy()
        return self.grid
