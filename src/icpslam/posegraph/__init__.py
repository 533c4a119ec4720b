"""Pose graphs in SE(2) and SE(3): the model, its file formats, and its optimization behind one protocol.

- :mod:`~icpslam.posegraph.graph`: nodes, relative-pose edges with information matrices, priors, chi^2 (pure NumPy);
- :mod:`~icpslam.posegraph.io`: g2o, TORO and iSAM files, read and written so that a round trip is exact;
- :mod:`~icpslam.posegraph.optimizer`: the :class:`Optimizer` protocol, batch (:class:`GtsamOptimizer`) and
  incremental (:class:`IncrementalOptimizer`, ISAM2) solvers on GTSAM, robust kernels (Huber, Cauchy, DCS);
- :mod:`~icpslam.posegraph.sesync`: SE-Sync's objective and isotropic re-weighting;
- :mod:`~icpslam.posegraph.metrics` (errors against ground truth) and :mod:`~icpslam.posegraph.plot` (figures).

The SLAM pipelines build a :class:`PoseGraph` and hand it to an :class:`Optimizer`; none of them imports GTSAM.
"""

from icpslam.posegraph.graph import Edge, EdgeKind, Node, PoseGraph, Prior, chi2
from icpslam.posegraph.io import read_graph, write_graph
from icpslam.posegraph.optimizer import (
    GtsamOptimizer,
    IncrementalOptimizer,
    OptimizationResult,
    Optimizer,
    OptimizerConfig,
)

__all__ = [
    "Edge",
    "EdgeKind",
    "GtsamOptimizer",
    "IncrementalOptimizer",
    "Node",
    "OptimizationResult",
    "Optimizer",
    "OptimizerConfig",
    "PoseGraph",
    "Prior",
    "chi2",
    "read_graph",
    "write_graph",
]
