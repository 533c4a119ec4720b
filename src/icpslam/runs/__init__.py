"""The application layer: open a dataset, run a pipeline with its config, score it against the ground truth the
input carries, and write the run folder (:class:`~icpslam.runs.folder.RunFolder`: whole or not at all).

One module per pipeline: :mod:`~icpslam.runs.slam2d`, :mod:`~icpslam.runs.localize2d`, :mod:`~icpslam.runs.map2d`,
:mod:`~icpslam.runs.slam3d`, :mod:`~icpslam.runs.lidar_benchmark`, :mod:`~icpslam.runs.fastslam`,
:mod:`~icpslam.runs.multirobot`, :mod:`~icpslam.runs.posegraph`, :mod:`~icpslam.runs.sim`. The command line, the
demo, the benchmarks and the tests all call these functions; each module's docstring lists the files its run
writes.
"""
