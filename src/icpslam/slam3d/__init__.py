"""MIM_SLAM: multi-level ICP LiDAR SLAM for large, sparse scenes (Wang, Zhao, Chen, Appl. Sci. 2018).

Level 1 matches each scan against the previous one, level 2 against the local map of the recent keyframes
(:mod:`~icpslam.slam3d.keyframes`), level 3 closes loops against area-neighbour keyframes gated by a fitness score
(:mod:`~icpslam.slam3d.loop_closure`) on an incremental pose graph. :class:`MimSlam` is the pipeline as an object
(one :meth:`~MimSlam.process` call per scan), :func:`run_mim_slam` runs it over a sequence.
"""

from icpslam.slam3d.mim_slam import MimSlam, MimSlamConfig, MimSlamResult, OdometryPrior, run_mim_slam

__all__ = ["MimSlam", "MimSlamConfig", "MimSlamResult", "OdometryPrior", "run_mim_slam"]
