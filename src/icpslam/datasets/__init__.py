"""Readers (and writers) of every dataset format: 2D laser logs (CARMEN, ROS bags, laser folders), 3D LiDAR
(KITTI, point-cloud folders, ROS bags), the landmark logs of FastSLAM (:mod:`~icpslam.datasets.landmark_log`;
MR.CLAM, Bailey's world files), each registered by :func:`~icpslam.datasets.registry.register_reader`."""
