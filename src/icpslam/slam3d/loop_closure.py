"""MIM_SLAM's third level: matching the current keyframe with area-neighbour keyframes (the paper's Algorithm 2).

1. Candidates are the keyframes within a search radius of the current keyframe's estimated position, excluding
   recent ones (those less than ``min_path_separation`` metres of travel ago, which level 2 already matched). The
   radius grows with the uncertainty accumulated since the last accepted closure:
   r = min(max_radius, base_radius + k sigma_acc), sigma_acc^2 = the sum of the odometry edges' translational
   variances since then (:func:`search_radius`).
2. Candidates are tried nearest first (at most ``max_candidates``). Each is registered (point-to-plane by default,
   the paper's Algorithm 1) from the estimated relative pose T_i_j = T_world_i^-1 T_world_j, coarse to fine over
   a voxel pyramid: a submap of the current keyframe and its predecessors against a submap around the candidate.
3. A match is accepted only if the registration is valid (converged, not degenerate), its fitness score (the mean
   squared distance of the pairs, m^2) is under ``fitness_threshold``, its overlap (fraction of source points
   paired) is at least ``min_overlap``, and its correction of the estimate is one the accumulated drift can explain
   (``max_correction`` + k sigma_acc, :func:`correction_limit`; ``max_correction_deg``). The first accepted
   candidate ends the search (Algorithm 2 returns it).
4. The edge's information comes from the registration covariance (the paper's uncertainty estimation, Sec. 3.3),
   moved to the edge's tangent frame, scaled by ``covariance_scale`` and floored by ``sigma_floor_*``
   (:func:`loop_information`); a robust kernel on loop edges in the optimizer bounds what a false one can do.

Every candidate is returned as a :class:`LoopCandidate3D` with its score and verdict, so a run can log all of them.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pydantic import field_validator

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.registration import RegistrationConfig, Status, register

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class LoopClosure3DConfig(Config):
    """Area-neighbour loop closure (level 3): candidate search, verification and the edge's uncertainty."""

    enabled: bool = cfield(True, "Search loop closures at each new keyframe (level 3)")
    base_radius: float = cfield(10.0, "Search radius around the current keyframe with no accumulated drift", "m", gt=0)
    radius_sigma_factor: float = cfield(
        3.0, "Radius grows by this many standard deviations of the drift accumulated since the last closure", "-", ge=0
    )
    max_radius: float = cfield(30.0, "Upper bound of the search radius", "m", gt=0)
    max_correction: float = cfield(
        1.0,
        "Accept only if the registration moves the estimate by less than this plus radius_sigma_factor drift "
        "sigmas (the search radius finds candidates; a correction larger than the drift explains is a slide "
        "along a weak direction or a wrong place)",
        "m",
        gt=0,
    )
    max_correction_deg: float = cfield(5.0, "Accept only if the rotation correction is below this", "deg", gt=0)
    min_path_separation: float = cfield(
        50.0, "Keyframes fewer than this many metres of travel before the current one are not candidates", "m", ge=0
    )
    max_candidates: int = cfield(
        1,
        "Candidates registered per search, nearest first (Algorithm 2 tries them all). Each costs a full "
        "registration, and a search that fails is repeated at the next keyframe: on the sparse benchmark the "
        "nearest was the accepted one in 21 of 26 closures, and 1 instead of 3 kept the ATE (0.0217 vs 0.0213 m) "
        "at a third of the verifications",
        "keyframes",
        ge=1,
    )
    cooldown_keyframes: int = cfield(
        5,
        "After an accepted closure, skip the search for this many keyframes (the same place again)",
        "keyframes",
        ge=0,
    )
    submap_keyframes: int = cfield(
        3,
        "Neighbours on each side of the candidate (and predecessors of the query) merged into its submap",
        "keyframes",
        ge=0,
    )
    method: str = cfield("point_to_plane", "Registration method of the verification (Algorithm 1: point_to_plane)")
    pyramid_voxel_sizes: tuple[float, ...] = cfield(
        (4.0, 2.0),
        "Coarse-to-fine voxel levels (positive, decreasing) before the query submap's own resolution (the front "
        "end's source_voxel)",
        "m",
    )
    max_correspondence_distance: float = cfield(1.0, "Pair gate of the fine level", "m", gt=0)
    max_iterations: int = cfield(30, "ICP iterations per pyramid level", "iterations", ge=1)
    fitness_threshold: float = cfield(
        0.15, "Fitness score (mean squared pair distance) always good enough to accept", "m^2", gt=0
    )
    fitness_ratio: float = cfield(
        1.5,
        "Also accept a fitness score below this multiple of the front end's median level-2 score (the sensor's and "
        "scene's own baseline: sparse beams give larger pair distances even when aligned); 0 disables",
        "-",
        ge=0,
    )
    fitness_threshold_max: float = cfield(0.5, "Fitness score never accepted, whatever the baseline", "m^2", gt=0)
    reject_degenerate: bool = cfield(
        False,
        "Reject a match whose registration is degenerate; otherwise keep it (its covariance is large along the weak "
        "axes, so the edge constrains little there); sparse scenes are often degenerate by the 0.05 eigenvalue test",
    )
    min_overlap: float = cfield(
        0.5, "Accept only if at least this fraction of the query submap is paired", "-", ge=0, le=1
    )
    covariance_scale: float = cfield(
        100.0, "Registration covariance multiplier (the Hessian covariance ignores correlated errors)", "-", gt=0
    )
    sigma_floor_translation: float = cfield(0.05, "Smallest standard deviation of a loop edge's translation", "m", gt=0)
    sigma_floor_rotation: float = cfield(0.002, "Smallest standard deviation of a loop edge's rotation", "rad", gt=0)

    @field_validator("pyramid_voxel_sizes")
    @classmethod
    def _coarse_to_fine(cls, sizes: tuple[float, ...]) -> tuple[float, ...]:
        if any(not v > 0 for v in sizes) or any(a <= b for a, b in pairwise(sizes)):
            raise ValueError(f"pyramid voxel sizes must be positive and decreasing (coarse to fine), got {sizes}")
        return sizes

    def registration(self) -> RegistrationConfig:
        return RegistrationConfig.create(
            method=self.method,
            max_correspondence_distance=self.max_correspondence_distance,
            max_iterations=self.max_iterations,
            pyramid_voxel_sizes=self.pyramid_voxel_sizes,
            translation_tolerance=1e-4,
            rotation_tolerance=1e-5,
        )

    def derived(self) -> dict[str, Any]:
        return {"registration": self.registration().model_dump(mode="json")}


def search_radius(config: LoopClosure3DConfig, drift_variance: float) -> float:
    """Algorithm 2's search radius (m) for a translational drift variance (m^2) accumulated since the last closure."""
    r = config.base_radius + config.radius_sigma_factor * math.sqrt(max(drift_variance, 0.0))
    return min(r, config.max_radius)


def fitness_gate(config: LoopClosure3DConfig, reference_fitness: float | None = None) -> float:
    """The fitness-score threshold (m^2): ``fitness_threshold``, raised to ``fitness_ratio`` times the front end's
    typical score when that is larger, never above ``fitness_threshold_max``."""
    gate = config.fitness_threshold
    if reference_fitness is not None and math.isfinite(reference_fitness) and config.fitness_ratio > 0:
        gate = max(gate, config.fitness_ratio * reference_fitness)
    return min(gate, config.fitness_threshold_max)


def correction_limit(config: LoopClosure3DConfig, drift_variance: float) -> float:
    """Largest translation correction (m) a match may apply: ``max_correction`` plus ``radius_sigma_factor``
    standard deviations of the accumulated drift, never more than the search radius."""
    limit = config.max_correction + config.radius_sigma_factor * math.sqrt(max(drift_variance, 0.0))
    return min(limit, search_radius(config, drift_variance))


def find_candidates(
    positions: FloatArray, path_m: FloatArray, query: int, radius: float, min_path_separation: float
) -> tuple[IntArray, FloatArray]:
    """Keyframes within ``radius`` of keyframe ``query`` and at least ``min_path_separation`` m of travel before it,
    nearest first: (ids, distances)."""
    P = np.asarray(positions, dtype=float)
    s = np.asarray(path_m, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or s.shape != (P.shape[0],):
        raise InputError(f"positions must be (N, 3) with one path length each, got {P.shape} and {s.shape}")
    if not 0 <= query < P.shape[0]:
        raise InputError(f"query keyframe {query} outside 0..{P.shape[0] - 1}")
    old = np.flatnonzero(s[: query + 1] <= s[query] - min_path_separation)
    if old.size == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0)
    d = np.linalg.norm(P[old] - P[query], axis=1)
    near = d <= radius
    order = np.argsort(d[near], kind="stable")
    return old[near][order].astype(np.intp), d[near][order]


@dataclass(frozen=True)
class LoopCandidate3D:
    """One verified candidate: the registration's scores and the verdict (logged for every candidate)."""

    query: int
    candidate: int
    distance_m: float
    radius_m: float
    status: str
    fitness_score: float
    overlap: float
    iterations: int
    correction_m: float
    correction_deg: float
    accepted: bool
    reason: str
    T_i_j: FloatArray
    covariance: FloatArray | None
    time_ms: float
    inlier_rmse_m: float = float("nan")
    """RMS of the registration's own residual (point-to-plane distance by default) over the pairs."""
    fitness_gate_m2: float = float("nan")
    """The fitness-score threshold this candidate was held to (:func:`fitness_gate`)."""

    def row(self) -> dict[str, Any]:
        """One line of loop_candidates.csv (columns: :data:`CANDIDATE_COLUMNS`)."""
        values = (
            self.query,
            self.candidate,
            round(self.distance_m, 3),
            round(self.radius_m, 3),
            self.status,
            round(self.fitness_score, 5) if math.isfinite(self.fitness_score) else None,
            round(self.inlier_rmse_m, 5) if math.isfinite(self.inlier_rmse_m) else None,
            round(self.fitness_gate_m2, 5) if math.isfinite(self.fitness_gate_m2) else None,
            round(self.overlap, 4),
            self.iterations,
            round(self.correction_m, 4),
            round(self.correction_deg, 4),
            "accepted" if self.accepted else "rejected",
            self.reason,
            round(self.time_ms, 2),
        )
        return dict(zip(CANDIDATE_COLUMNS, values, strict=True))


CANDIDATE_COLUMNS = (
    "query",
    "candidate",
    "distance_m",
    "radius_m",
    "status",
    "fitness_score_m2",
    "inlier_rmse_m",
    "fitness_gate_m2",
    "overlap",
    "iterations",
    "correction_m",
    "correction_deg",
    "verdict",
    "reason",
    "time_ms",
)


def verify_candidate(
    source: FloatArray,
    target: FloatArray,
    T_init: FloatArray,
    config: LoopClosure3DConfig,
    *,
    query: int = -1,
    candidate: int = -1,
    distance_m: float = float("nan"),
    radius_m: float = float("inf"),
    registration: RegistrationConfig | None = None,
    reference_fitness: float | None = None,
    max_correction_m: float | None = None,
) -> LoopCandidate3D:
    """Register the query submap ``source`` (its own frame) onto the candidate submap ``target`` (its frame) from
    ``T_init`` = estimated T_i_j, and apply the acceptance gates of Algorithm 2. ``reference_fitness`` is the front
    end's typical fitness score (see :func:`fitness_gate`)."""
    t0 = time.perf_counter()
    cfg = registration or config.registration()
    if source.shape[0] < cfg.min_correspondences or target.shape[0] < cfg.min_correspondences:
        return LoopCandidate3D(
            query, candidate, distance_m, radius_m, Status.TOO_FEW_CORRESPONDENCES.value, float("nan"), 0.0, 0,
            0.0, 0.0, False, "too few points", T_init, None, (time.perf_counter() - t0) * 1e3,
        )  # fmt: skip
    res = register(source, target, init=T_init, config=cfg)
    D = se3.inverse(T_init) @ res.T_target_source
    corr_m = float(np.linalg.norm(D[:3, 3]))
    corr_deg = float(np.degrees(se3.rotation_angle(D[:3, :3])))
    reasons = []
    usable = res.valid or (res.status is Status.DEGENERATE and not config.reject_degenerate)
    if not usable:
        reasons.append(f"registration {res.status.value}")
    gate = fitness_gate(config, reference_fitness)
    if not (res.fitness_score < gate):
        reasons.append(f"fitness score {res.fitness_score:.3g} >= {gate:.3g} m^2")
    if res.fitness < config.min_overlap:
        reasons.append(f"overlap {res.fitness:.2f} < {config.min_overlap:g}")
    limit = radius_m if max_correction_m is None else min(radius_m, max_correction_m)
    if corr_m > limit:
        reasons.append(f"correction {corr_m:.2f} m > {limit:.2f} m")
    if corr_deg > config.max_correction_deg:
        reasons.append(f"rotation correction {corr_deg:.2f} deg > {config.max_correction_deg:g} deg")
    accepted = not reasons
    return LoopCandidate3D(
        query=query,
        candidate=candidate,
        distance_m=distance_m,
        radius_m=radius_m,
        status=res.status.value,
        fitness_score=float(res.fitness_score),
        overlap=float(res.fitness),
        iterations=res.iterations,
        correction_m=corr_m,
        correction_deg=corr_deg,
        accepted=accepted,
        reason="; ".join(reasons) if reasons else "all gates passed",
        T_i_j=res.T_target_source,
        covariance=res.covariance,
        time_ms=(time.perf_counter() - t0) * 1e3,
        inlier_rmse_m=float(res.inlier_rmse),
        fitness_gate_m2=gate,
    )


def target_to_tangent_covariance(covariance: FloatArray, T_target_source: FloatArray) -> FloatArray:
    """Registration covariance (t, dtheta in the target frame: t = t^ + dt, R = Exp(dtheta) R^) as the covariance
    of the right perturbation xi of T_target_source = T^ Exp(xi), the error the pose graph uses.

    To first order dt = R^ v and dtheta = R^ omega, so xi = blockdiag(R^T, R^T) (dt, dtheta)."""
    R = np.asarray(T_target_source, dtype=float)[:3, :3]
    J = np.zeros((6, 6))
    J[:3, :3] = R.T
    J[3:, 3:] = R.T
    C = J @ np.asarray(covariance, dtype=float) @ J.T
    return 0.5 * (C + C.T)


def floored_information(covariance: FloatArray | None, scale: float, sigma_t: float, sigma_r: float) -> FloatArray:
    """Information matrix from a 6x6 covariance (tangent frame), multiplied by ``scale`` and with at least the floor
    variances (sigma_t^2 on translation, sigma_r^2 on rotation) added; the floor alone when the covariance is
    missing or not finite."""
    floor = np.diag([sigma_t**2] * 3 + [sigma_r**2] * 3)
    C = floor.copy()
    if covariance is not None and np.all(np.isfinite(covariance)):
        C = C + scale * np.asarray(covariance, dtype=float)
    C = 0.5 * (C + C.T)
    w, V = np.linalg.eigh(C)
    w = np.maximum(w, min(sigma_t, sigma_r) ** 2 * 1e-3)
    info = (V / w) @ V.T
    return 0.5 * (info + info.T)


def loop_information(candidate: LoopCandidate3D, config: LoopClosure3DConfig) -> FloatArray:
    """The 6x6 information of an accepted loop edge i -> j (see the module docstring, step 4)."""
    cov = None
    if candidate.covariance is not None:
        cov = target_to_tangent_covariance(candidate.covariance, candidate.T_i_j)
    return floored_information(
        cov, config.covariance_scale, config.sigma_floor_translation, config.sigma_floor_rotation
    )
