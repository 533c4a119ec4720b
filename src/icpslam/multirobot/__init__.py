"""Multi-robot map alignment after Xu, Jiang and Chen (ISIE 2012): FastSLAM 2.0 maps per robot, the rendezvous
estimate (eqs 9-12), PLICP over the landmark maps (Table I), the pose graph over robot frames and the merge.

The pipeline is :mod:`~icpslam.multirobot.pipeline` (one function per stage); its pieces are
:mod:`~icpslam.multirobot.estimate` (the transform estimate, fusion), :mod:`~icpslam.multirobot.rendezvous`,
:mod:`~icpslam.multirobot.alignment`, :mod:`~icpslam.multirobot.calibration`, :mod:`~icpslam.multirobot.merge`;
its inputs come from :mod:`~icpslam.multirobot.mrclam` (real robots) or :mod:`~icpslam.multirobot.scenario`
(the paper's simulated world); :mod:`~icpslam.multirobot.grid` aligns occupancy grids.
"""

from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates
from icpslam.multirobot.merge import MergeConfig
from icpslam.multirobot.pipeline import (
    FleetResult,
    MultiRobotConfig,
    RobotInput,
    align_at_every_rendezvous,
    map_robots,
    run_pipeline,
)

__all__ = [
    "AlignmentEstimate",
    "FleetResult",
    "MapAlignmentConfig",
    "MergeConfig",
    "MultiRobotConfig",
    "RobotInput",
    "align_at_every_rendezvous",
    "align_maps",
    "fuse_estimates",
    "map_robots",
    "run_pipeline",
]
