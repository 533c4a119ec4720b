"""Metrics against ground truth: trajectory errors (:mod:`~icpslam.eval.ate`, ATE and RPE), the KITTI odometry
metric (:mod:`~icpslam.eval.kitti_metric`), relations (:mod:`~icpslam.eval.relations_metric`), estimator
consistency (:mod:`~icpslam.eval.consistency`, NEES), and trajectory files (:mod:`~icpslam.eval.trajectory`)."""
