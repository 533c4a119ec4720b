"""Simulators with ground truth: Bailey's landmark world (:mod:`~icpslam.sim.landmarks`, the FastSLAM and
multi-robot input), a 2D laser robot (:mod:`~icpslam.sim.laser2d`) and a spinning 3D LiDAR in procedural outdoor
worlds (:mod:`~icpslam.sim.lidar3d`)."""
