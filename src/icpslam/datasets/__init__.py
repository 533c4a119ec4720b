"""Readers and writers of every file format the toolkit meets, one module per format.

2D laser logs: :mod:`carmen` (CARMEN text), :mod:`rosbag2d` (ROS 1 / ROS 2 bags with LaserScan), both into
:class:`~icpslam.datasets.laserscan.Laser2DLog`; :mod:`relations` (Kuemmerle et al.'s relations), :mod:`laserazos`
(SICK scan pairs), :mod:`poses2d` (planar pose files). 3D LiDAR: :mod:`kitti` (KITTI odometry sequences),
:mod:`scan_folder` (folders of PCD / PLY / NPY / BIN scans, :mod:`pointcloud`), :mod:`rosbag` (PointCloud2 bags),
all as :class:`~icpslam.datasets.lidar.ScanSequence`. Landmarks: :mod:`landmark_log` (the landmark logs FastSLAM
reads), :mod:`mrclam` (UTIAS MR.CLAM), :mod:`bailey` (Bailey's simulator maps). Trajectories: :mod:`trajectory`
(TUM and KITTI pose files).

Every reader registers itself with :func:`~icpslam.datasets.registry.register_reader`; importing this package
imports every reader module (below), so :func:`~icpslam.datasets.registry.reader_for` knows all of them and the
registry itself imports none.
"""

from icpslam.datasets import (  # noqa: F401 - each module registers its readers
    bailey,
    carmen,
    kitti,
    laserazos,
    mrclam,
    pointcloud,
    relations,
    rosbag,
    rosbag2d,
    scan_folder,
)
