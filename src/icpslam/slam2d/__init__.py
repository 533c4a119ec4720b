"""2D laser ICP-SLAM for an indoor robot (the lab-robot paper), and localization in a saved map.

Per scan (:class:`Slam2D`, :func:`run_slam2d`): the front end predicts the pose from odometry and matches the scan
against the local submap by PLICP (:mod:`~icpslam.slam2d.frontend`, :mod:`~icpslam.slam2d.submap`); keyframes
(:mod:`~icpslam.slam2d.keyframes`) are pose-graph nodes and loop-closure candidates; loop closure
(:mod:`~icpslam.slam2d.loop_closure`, with the correlative search of :mod:`~icpslam.slam2d.correlative`) adds
verified edges; the graph is optimized incrementally; the grid is rebuilt from the optimized poses.
:mod:`~icpslam.slam2d.localization` tracks a robot in a saved map and relocalizes it when lost.
"""

from icpslam.slam2d.localization import LocalizationConfig, LocalizationResult, Localizer, MapModel, run_localization
from icpslam.slam2d.pipeline import Slam2D, Slam2DConfig, Slam2DResult, run_slam2d

__all__ = [
    "LocalizationConfig",
    "LocalizationResult",
    "Localizer",
    "MapModel",
    "Slam2D",
    "Slam2DConfig",
    "Slam2DResult",
    "run_localization",
    "run_slam2d",
]
