"""Scans as the 2D SLAM pipeline uses them: valid returns in the ``base_link`` frame, in beam order.

The laser -> base_link change of frame is the paper's eqs 8-10 (``LaserScan.points_base``). Returns outside
``[min_range, max_range]`` are dropped: below, they are the robot itself; beyond, their beams are so far apart
(0.5 m at 30 m for a 1 deg scanner) that they make no usable point-to-line segments. No-returns never become
points: the readers mark them (``r >= range_max``; a CARMEN log that stores them as a repeated maximum, like
ACES's 50.0, is recognized by :func:`icpslam.datasets.carmen.saturation_value`), and the grid traces them as
free space only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.datasets.laserscan import LaserScan

FloatArray = NDArray[np.float64]


class ScanFilterConfig(Config):
    """Which returns of a scan the pipeline uses."""

    min_range: float = field(0.05, "Returns closer than this are dropped (the robot itself)", "m", ge=0)
    max_range: float = field(
        30.0,
        "Returns farther than this are dropped (sparse beams make no point-to-line segments)",
        "m",
        gt=0,
    )
    min_points: int = field(
        20, "A scan with fewer usable returns is not matched (the prediction is kept)", "points", ge=3
    )


@dataclass(frozen=True, eq=False)
class ScanPoints:
    """The usable returns of one scan: (N, 2) points in base_link, beam order, with their ranges."""

    index: int
    stamp: float
    points: FloatArray
    ranges: FloatArray

    def __len__(self) -> int:
        return int(self.points.shape[0])


def scan_points(scan: LaserScan, index: int, config: ScanFilterConfig) -> ScanPoints:
    """Valid returns of ``scan`` within the configured range window, in the base_link frame (beam order)."""
    keep = scan.valid & (scan.ranges >= config.min_range) & (scan.ranges <= config.max_range)
    r = scan.ranges[keep]
    a = scan.angles[keep]
    pts = np.column_stack([r * np.cos(a), r * np.sin(a)])
    tb = scan.T_base_laser
    if np.any(tb != 0.0):
        c, s = np.cos(tb[2]), np.sin(tb[2])
        pts = pts @ np.array([[c, s], [-s, c]]) + tb[:2]  # p_base = R_l p_laser + t_l (eqs 8-10)
    return ScanPoints(index, float(scan.stamp), np.ascontiguousarray(pts), r)
