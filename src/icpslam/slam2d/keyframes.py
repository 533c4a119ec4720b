"""Keyframe2D selection: a scan becomes a keyframe (a pose-graph node, a piece of the local submap, a loop-closure
candidate) after the robot has travelled far enough, turned far enough, or enough time has passed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.geometry import se2

FloatArray = NDArray[np.float64]


class KeyframeConfig(Config):
    """When a scan becomes a keyframe (any one threshold suffices)."""

    distance: float = field(0.25, "Travelled distance since the last keyframe", "m", gt=0)
    rotation: float = field(np.deg2rad(10.0), "Rotation since the last keyframe", "rad", gt=0)
    time: float = field(10.0, "Time since the last keyframe (a robot standing still keeps its graph alive)", "s", gt=0)


@dataclass(frozen=True, eq=False)
class Keyframe2D:
    """A keyframe: its node id, the scan it was taken from, and the scan's points in base_link (beam order)."""

    id: int
    scan_index: int
    stamp: float
    points: FloatArray


@dataclass
class KeyframeSelector:
    """Decides, scan by scan, whether the current pose is far enough from the last keyframe's."""

    config: KeyframeConfig
    last_pose: FloatArray | None = None
    last_stamp: float = 0.0

    def due(self, pose: FloatArray, stamp: float) -> bool:
        """True when ``pose`` (x, y, theta in map) at ``stamp`` should become a keyframe."""
        if self.last_pose is None:
            return True
        rel = se2.relative_one(self.last_pose, pose)
        return bool(
            np.hypot(rel[0], rel[1]) >= self.config.distance
            or abs(rel[2]) >= self.config.rotation
            or abs(stamp - self.last_stamp) >= self.config.time
        )

    def mark(self, pose: FloatArray, stamp: float) -> None:
        self.last_pose = np.asarray(pose, dtype=float).copy()
        self.last_stamp = float(stamp)

    def shift(self, correction: FloatArray) -> None:
        """Apply a map-frame correction (3x3) to the remembered pose (after the back end moved the map)."""
        if self.last_pose is not None:
            self.last_pose = se2.to_xytheta(correction @ se2.from_xytheta(self.last_pose))
