"""Scores against ground truth: ATE and RPE (:mod:`~icpslam.eval.ate`), the KITTI odometry metric
(:mod:`~icpslam.eval.kitti_metric`), Kuemmerle et al.'s relations metric (:mod:`~icpslam.eval.relations_metric`)
and estimator consistency (:mod:`~icpslam.eval.consistency`, NEES). Pure functions of trajectories; the trajectory
files themselves are read and written by :mod:`icpslam.datasets.trajectory`."""
