"""The registration options: one table, each with a description, unit and bounds (CSM-style)."""

from __future__ import annotations

from typing import Any, Literal

from icpslam.config import Config, field

Method = Literal["point_to_point", "point_to_line", "point_to_plane", "gicp"]
Kernel = Literal["none", "huber", "cauchy", "geman_mcclure", "tukey"]
CovarianceModel = Literal["hessian", "censi", "none"]
NoiseModel = Literal["isotropic", "range"]
Backend = Literal["numba", "numpy"]


class RegistrationConfig(Config):
    """Options of :func:`icpslam.registration.register` (every ICP variant)."""

    method: Method = field(
        "point_to_point",
        "ICP variant: point_to_point (SVD, 2D/3D), point_to_line (Censi's PLICP, 2D), "
        "point_to_plane (Gauss-Newton, 2D/3D), gicp (plane-to-plane Generalized ICP, 2D/3D)",
    )
    max_iterations: int = field(50, "Maximum number of ICP iterations per pyramid level", "iterations", ge=1, le=100000)
    max_correspondence_distance: float = field(
        1.0,
        "Pairs farther apart than this (point-to-point distance to the closest target point) are ignored",
        "m",
        gt=0,
    )
    min_correspondences: int = field(
        6,
        "Fewer accepted pairs than this stops the registration with status too_few_correspondences",
        "pairs",
        ge=3,
    )
    trim_fraction: float = field(
        1.0,
        "Keep only this fraction of pairs, those with the smallest residuals (trimmed ICP); 1 keeps all",
        "-",
        gt=0,
        le=1,
    )
    reject_duplicates: bool = field(
        False, "When several source points share a target point, keep only the closest pair"
    )
    kernel: Kernel = field("none", "Robust kernel applied by iteratively reweighted least squares")
    kernel_scale: float = field(
        0.1, "Scale k of the robust kernel (residual at which down-weighting starts)", "m", gt=0
    )
    translation_tolerance: float = field(
        1e-6,
        "Converged when the translation step is below this (and the rotation step below its tolerance)",
        "m",
        gt=0,
    )
    rotation_tolerance: float = field(1e-6, "Converged when the rotation step is below this", "rad", gt=0)
    stop_on_repeated_correspondences: bool = field(
        True,
        "Closed-form methods (point_to_point, point_to_line) without a kernel: stop when the correspondence set "
        "repeats, since the same set gives the same solution (Censi 2008)",
    )
    ordered_target: bool = field(
        False,
        "point_to_line: the target rows are consecutive beams of one scan, so the second point of each pair is "
        "taken from the neighbouring beams of the closest one instead of a second tree search",
    )
    max_segment_length: float = field(
        0.5, "point_to_line: a target segment longer than this (gap between two beams) is not used", "m", gt=0
    )
    normal_neighbors: int = field(
        10,
        "Neighbours used by PCA for normals (point_to_plane, degeneracy analysis) and covariances (gicp)",
        "points",
        ge=3,
        le=200,
    )
    gicp_epsilon: float = field(
        1e-3,
        "GICP: smallest eigenvalue given to each regularized (plane-like) covariance, relative to 1",
        "-",
        gt=0,
        lt=1,
    )
    pyramid_voxel_sizes: tuple[float, ...] = field(
        (),
        "Coarse-to-fine voxel sizes run before the full-resolution level (the multi-level idea); empty = one level",
        "m",
    )
    pyramid_distance_factor: float = field(
        3.0,
        "At a pyramid level of voxel v the correspondence distance is max(max_correspondence_distance, f * v)",
        "-",
        gt=0,
    )
    covariance: CovarianceModel = field(
        "hessian",
        "hessian: sigma^2 H^-1 with sigma^2 the residual variance; censi: Censi's closed form (2D point_to_line); "
        "none: skip",
    )
    noise_model: NoiseModel = field(
        "isotropic",
        "censi covariance: measurement noise on each point coordinate (isotropic) or along each beam "
        "(range, both clouds in their own sensor frames)",
    )
    measurement_noise_std: float | None = field(
        None, "censi covariance: noise of a measurement; None estimates it from the residuals", "m", gt=0
    )
    degeneracy_threshold: float = field(
        0.05,
        "An axis of the normalized point-to-plane Hessian whose eigenvalue is below this fraction of the largest "
        "is reported degenerate",
        "-",
        gt=0,
        lt=1,
    )
    backend: Backend = field(
        "numba",
        "numba: compiled kernels (K-D tree, normals, correspondences, linear systems; compiled once, cached on disk); "
        "numpy: the NumPy / SciPy reference implementation (same results to rounding)",
    )
    n_threads: int = field(
        1,
        "numba backend: threads for normals, correspondence search and linear-system accumulation on large clouds "
        "(0 = all cores; 1 by default: on a shared 2-core machine more threads were measured slower, see "
        "docs/registration.md); the result does not depend on it",
        "threads",
        ge=0,
        le=1024,
    )
    workers: int = field(
        1, "numpy backend: threads for SciPy's nearest-neighbour queries (-1 = all cores)", "threads", ge=-1
    )
    blas_threads: int = field(
        1,
        "BLAS threads inside the iterations (tall N x 3 products are slower with more on small machines)",
        "threads",
        ge=1,
    )

    def derived(self) -> dict[str, Any]:
        levels = [*self.pyramid_voxel_sizes, None]
        return {
            "levels": [
                {
                    "voxel_size_m": v,
                    "max_correspondence_distance_m": self.max_correspondence_distance
                    if v is None
                    else max(self.max_correspondence_distance, self.pyramid_distance_factor * v),
                }
                for v in levels
            ]
        }
