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
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig

FloatArray = NDArray[np.float64]


class LiveGrid:
    """A grid kept in step with a growing list of keyframe scans and their (changing) poses."""

    def __init__(self, config: OccupancyGridConfig | None = None, tolerance: float = 1e-6) -> None:
        self.config = config or OccupancyGridConfig()
        self.tolerance = tolerance
        """A keyframe that moved by more than this (m or rad) since it was integrated triggers a rebuild."""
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
        if P.shape[0] < k or (k and np.abs(P[:k] - self._poses).max() > self.tolerance):
            self.grid = OccupancyGrid(self.config)
            self._poses = np.zeros((0, 3))
            self.rebuilds += 1
            k = 0
        for scan, pose in zip(scans[k:], P[k:], strict=True):
            self.grid.integrate(scan, pose)
        self._poses = P.copy()
        return self.grid
