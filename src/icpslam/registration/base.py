"""What every ICP variant provides to the shared iteration loop in :mod:`icpslam.registration.icp`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from icpslam.registration.config import RegistrationConfig
from icpslam.registration.correspondences import Matches, TargetModel, nearest
from icpslam.spatial.fastkd import resolve_threads

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class SourceSupport:
    """The denser cloud a subsampled source was drawn from: ``source[i] == points[rows[i]]``. A method that
    describes each source point by its neighbourhood (GICP's covariances) searches that neighbourhood here: among a
    sparse subset (one point per 1.5 m voxel) the k nearest neighbours lie metres apart and describe no surface."""

    points: FloatArray
    rows: IntArray
    model: TargetModel | None = None
    """The compiled model (tree, lazily filled PCA normals) of ``points`` when the caller keeps one: GICP then takes
    the source normals from it (the same values as from a fresh tree), and a later registration onto the same cloud
    reuses the tree and those normals (:meth:`~icpslam.registration.icp.TargetCache.adopt`)."""


class IcpMethod:
    """One ICP variant: how pairs are formed, what the residual is, and how one step is solved.

    ``closed_form`` methods solve for the absolute transform from the original source points each iteration, so
    a repeated correspondence set is a fixed point; the others take a Gauss-Newton step from the current estimate.
    """

    name: ClassVar[str] = ""
    closed_form: ClassVar[bool] = False
    dims: ClassVar[tuple[int, ...]] = (2, 3)

    def __init__(self, config: RegistrationConfig) -> None:
        self.config = config
        # The numba kernels (compiled) on ``threads`` threads, or the NumPy reference path.
        self.compiled = config.backend == "numba"
        self.threads = resolve_threads(config.n_threads) if self.compiled else config.workers

    def target_model(self, cloud: FloatArray) -> TargetModel:
        """A target model for this method's backend and threads."""
        return TargetModel(cloud, self.config.normal_neighbors, self.threads, compiled=self.compiled)

    def prepare(self, model: TargetModel, source: FloatArray, support: SourceSupport | None = None) -> None:
        """Per-registration precomputation (normals, covariances); ``support`` is the cloud ``source`` was drawn
        from (None: ``source`` itself), for methods that use the source's neighbourhoods."""

    def associate(self, model: TargetModel, src_w: FloatArray, max_dist: float) -> Matches:
        return nearest(model, src_w, max_dist)

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        """The scalar residual of each pair (used by trimming, kernels and the inlier RMSE)."""
        raise NotImplementedError

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        """The next transform estimate given accepted pairs and their weights."""
        raise NotImplementedError

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """Gauss-Newton Hessian H = sum w J^T J of the method's cost at T and the whitened residuals."""
        raise NotImplementedError
