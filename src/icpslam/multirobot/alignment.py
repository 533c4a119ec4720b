"""Map alignment updating on landmark maps: the paper's Table I loop (PLICP, eqs 13-14) and our variants.

Table I, with a = ``max_iterations`` (10), b = ``max_distance_m`` (2 m), c = ``min_correspondences`` (5):

    T = T_0 (the rendezvous estimate); iter = 0
    while iter < a and not converged:
        iter += 1
        transform map B into A with T
        correspondences: for each landmark of B its nearest landmark of A (K-D tree), rejected beyond b
        sub-maps A' (the matched landmarks of A) and B' (the matched landmarks of B)
        if |B'| > c:
            for each landmark p of B': the two closest landmarks q1, q2 of A' and the normal n of q1-q2
            T = argmin sum (n^T (R p + t - q1))^2                                           (eq 14)
    (converged: two consecutive estimates agree, or the correspondence set repeats)

If the first iteration finds c or fewer correspondences the rendezvous estimate is kept (the paper's first 27
rendezvous steps).

Correspondences by identity (``associate="id"``): when the landmark ids are global (landmarks identified by a
barcode, MR.CLAM; a simulator with known association), the pairs are the landmarks both maps hold by id instead of
nearest neighbours. The first update uses every such pair, whatever the prior; later iterations drop the pairs
farther apart than b under the current estimate (outlier rejection: a misread id) and repeat until the set repeats.
The point-to-line update then pairs each landmark p of B' with its own landmark q1 of A' and takes the normal of the
segment from q1 to q1's closest landmark of A'. Nearest neighbours need the prior within about half the landmark
spacing; on MR.CLAM's clustered landmarks (0.18 m within a cluster) priors 9-14 deg off the maps' consistent
transform made PLICP settle in wrong minima on 2 of Dataset6's 10 pairs, with 3-8 of 15 pairs on the wrong
landmark on every pair. Eq 14 is solved exactly by the registration core's closed form
(:func:`icpslam.registration.point_to_line.solve_point_to_line`) on the *original* coordinates of B', so every
iteration yields an absolute transform.

Variants (same loop, same gating, selectable with ``method`` / ``ransac`` / ``fuse``):

- ``point_to_point``: eq 13, sum ||R p + t - q||^2 in closed form (:func:`icpslam.geometry.rigid_align`);
- ``mahalanobis``: sum e^T (C_q + R C_p R^T)^-1 e, e = q - R p - t, with the landmark covariances of eq 6
  (Gauss-Newton on (t_x, t_y, theta), :func:`~icpslam.multirobot.estimate.mahalanobis_solve`);
- ``ransac``: before the loop, 2-point RANSAC over candidate correspondences within ``ransac_search_radius_m``
  of the rendezvous prediction; the loop then starts from the consensus transform (the paper's future work for
  high noise); if no consensus of more than c landmarks is found the rendezvous estimate is kept;
- ``fuse``: the map alignment and the rendezvous estimate combined by their covariances (information-weighted)
  instead of the first replacing the second.

Covariance of a map alignment (needed by ``fuse``): the inverse of the information of the method's own cost with
each pair's noise from the landmark covariances: point-to-point and Mahalanobis J^T (C_q + R C_p R^T)^-1 J,
point-to-line J^T n n^T J / (n^T (C_q + R C_p R^T) n), with J = [I, perp(R p)]. It treats landmarks as
independent, which FastSLAM's maps are not (their errors share the robot's drift), so it is optimistic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry import se2
from icpslam.geometry.alignment import rigid_align
from icpslam.multirobot.estimate import (
    PERP,
    AlignmentEstimate,
    covariance_of_information,
    fuse_estimates,
    mahalanobis_solve,
    pair_covariances,
    transform_jacobians,
)
from icpslam.registration.point_to_line import solve_point_to_line
from icpslam.spatial import KDTree

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

AlignMethod = Literal["point_to_line", "point_to_point", "mahalanobis"]
Association = Literal["nearest", "id"]


class MapAlignmentConfig(Config):
    """The Table I loop (paper defaults a = 10, b = 2 m, c = 5) and the variants' options."""

    method: AlignMethod = cfield(
        "point_to_line",
        "update step: point_to_line (PLICP, eq 14, the paper), point_to_point (eq 13), mahalanobis (landmark "
        "covariances of eq 6)",
    )
    associate: Association = cfield(
        "nearest",
        "correspondences: nearest (Table I: each landmark of B's nearest landmark of A, K-D tree, gated by b); id: "
        "the landmarks both maps hold by id, only for maps whose ids are global (identified landmarks), gated by b "
        "from the second iteration on",
    )
    max_iterations: int = cfield(10, "a: maximum iterations of the update loop", "iterations", ge=1)
    max_distance_m: float = cfield(2.0, "b: correspondences farther apart than this are rejected", "m", gt=0.0)
    min_correspondences: int = cfield(
        5, "c: the update runs only with more than this many correspondences", "pairs", ge=2
    )
    translation_tolerance_m: float = cfield(
        1e-6, "converged when consecutive estimates differ by less than this in translation", "m", gt=0.0
    )
    rotation_tolerance_rad: float = cfield(1e-6, "... and by less than this in rotation", "rad", gt=0.0)
    gauss_newton_iterations: int = cfield(
        10, "mahalanobis: Gauss-Newton steps per correspondence set", "iterations", ge=1
    )
    ransac: bool = cfield(False, "2-point RANSAC over candidate correspondences before the update loop")
    ransac_iterations: int = cfield(200, "RANSAC hypotheses", "hypotheses", ge=1)
    ransac_search_radius_m: float = cfield(
        10.0, "RANSAC candidate pairs: landmarks of A within this of a landmark of B mapped by the prior", "m", gt=0.0
    )
    ransac_inlier_m: float = cfield(1.0, "RANSAC inlier distance", "m", gt=0.0)
    fuse: bool = cfield(
        False,
        "combine the map alignment with the prior (rendezvous) estimate by their covariances (align_maps: as "
        "independent estimates; the study: with their joint covariance calibrated from the particles)",
    )


@dataclass(frozen=True)
class MapAlignment:
    """Outcome of :func:`align_maps`.

    ``estimate`` is the answer to use (the prior when the map could not update it); ``map_estimate`` is the map
    alignment alone (None when not updated). ``status``: ``updated``, ``too_few_correspondences``,
    ``empty_map``, ``degenerate`` or ``no_consensus`` (RANSAC)."""

    estimate: AlignmentEstimate
    prior: AlignmentEstimate
    map_estimate: AlignmentEstimate | None
    status: str
    iterations: int
    n_correspondences: int
    converged: bool
    ransac_inliers: int = 0
    matched: tuple[IntArray, IntArray] | None = None  # last correspondences: (rows of map B, rows of map A)

    @property
    def updated(self) -> bool:
        return self.status == "updated"


def _points(m: LocalMap, what: str) -> tuple[FloatArray, FloatArray]:
    P = np.asarray(m.means, dtype=float).reshape(-1, 2)
    C = np.asarray(m.covs, dtype=float).reshape(-1, 2, 2)
    if C.shape[0] != P.shape[0]:
        raise InputError(f"{what}: {P.shape[0]} landmark means but {C.shape[0]} covariances")
    if not (np.all(np.isfinite(P)) and np.all(np.isfinite(C))):
        raise InputError(f"{what}: landmark means or covariances contain NaN or inf")
    return P, C


def correspondences(tree_a: KDTree, points_b_in_a: FloatArray, max_distance: float) -> tuple[IntArray, IntArray]:
    """Nearest landmark of A for every landmark of B (already in A's frame) within ``max_distance``:
    (indices into B, indices into A)."""
    _, j = tree_a.query(points_b_in_a, k=1, distance_upper_bound=max_distance)
    ib = np.flatnonzero(j >= 0).astype(np.intp)
    return ib, j[ib].astype(np.intp)


def point_to_line_covariance(
    T: FloatArray, p: FloatArray, n: FloatArray, Cp: FloatArray, Cq: FloatArray
) -> FloatArray | None:
    """Covariance of the eq 14 solution with each residual's variance n^T (C_q + R C_p R^T) n."""
    J = transform_jacobians(T, p)
    nJ = np.einsum("nk,nki->ni", n, J)  # (N, 3)
    var = np.einsum("nk,nkl,nl->n", n, pair_covariances(T, Cp, Cq), n)
    var = np.maximum(var, 1e-18)
    return covariance_of_information((nJ / var[:, None]).T @ nJ)


def point_to_point_covariance(T: FloatArray, p: FloatArray, Cp: FloatArray, Cq: FloatArray) -> FloatArray | None:
    J = transform_jacobians(T, p)
    W = np.linalg.inv(pair_covariances(T, Cp, Cq))
    return covariance_of_information(np.einsum("nki,nkl,nlj->ij", J, W, J))


def _plicp_step(
    Pb: FloatArray, Pa_sub: FloatArray, T: FloatArray, partners: IntArray | None = None
) -> tuple[FloatArray, IntArray, FloatArray] | None:
    """Table I lines 9-13: for each landmark of B' its two closest landmarks of A', the normal of their
    segment, and the eq 14 minimiser. With ``partners`` (index in A' of each landmark's known counterpart) q1 is
    that counterpart and q2 the landmark of A' closest to q1. Returns (T_new, index in A' of each q1, normals), or
    None when the pairs cannot fix the transform."""
    if Pa_sub.shape[0] < 2:
        return None
    tree = KDTree(Pa_sub)
    if partners is None:
        _, jj = tree.query(se2.transform_points(T, Pb), k=2)
    else:
        _, near = tree.query(Pa_sub[partners], k=2)  # the first is q1 itself (or a landmark at the same place)
        jj = np.column_stack([partners, np.where(near[:, 0] == partners, near[:, 1], near[:, 0])])
    q1, q2 = Pa_sub[jj[:, 0]], Pa_sub[jj[:, 1]]
    seg = q2 - q1
    length = np.hypot(seg[:, 0], seg[:, 1])
    if np.any(length <= 0):
        return None
    n = (seg @ PERP.T) / length[:, None]
    T_new, determined = solve_point_to_line(Pb, q1, n)
    if not determined or not np.all(np.isfinite(T_new)):
        return None
    return T_new, jj[:, 0].astype(np.intp), n


def ransac_prior(
    Pa: FloatArray,
    Pb: FloatArray,
    T0: FloatArray,
    config: MapAlignmentConfig,
    rng: np.random.Generator,
) -> tuple[FloatArray, int] | None:
    """2-point RANSAC: hypotheses from two candidate pairs (landmarks of A within ``ransac_search_radius_m`` of
    a landmark of B mapped by T0), scored by the number of landmarks of B with a landmark of A within
    ``ransac_inlier_m``; the best is refined on its inliers. None when no hypothesis has more than c inliers."""
    tree = KDTree(Pa)
    Bw = se2.transform_points(T0, Pb)
    near = tree.query_radius(Bw, config.ransac_search_radius_m)
    ib = np.array([i for i, js in enumerate(near) for _ in js], dtype=np.intp)
    ja = np.array([j for js in near for j in js], dtype=np.intp)
    c = config.min_correspondences
    if ib.size < 2 or np.unique(ib).size <= c:
        return None
    H = config.ransac_iterations
    k1 = rng.integers(0, ib.size, H)
    k2 = rng.integers(0, ib.size, H)
    b1, b2, a1, a2 = Pb[ib[k1]], Pb[ib[k2]], Pa[ja[k1]], Pa[ja[k2]]
    db, da = b2 - b1, a2 - a1
    lb, la = np.hypot(db[:, 0], db[:, 1]), np.hypot(da[:, 0], da[:, 1])
    # A rigid motion keeps the distance between the two landmarks; both pairs must be distinct.
    ok = (ib[k1] != ib[k2]) & (ja[k1] != ja[k2]) & (lb > 1e-6) & (np.abs(lb - la) < 2.0 * config.ransac_inlier_m)
    if not np.any(ok):
        return None
    b1, db, a1, da = b1[ok], db[ok], a1[ok], da[ok]
    theta = np.arctan2(da[:, 1], da[:, 0]) - np.arctan2(db[:, 1], db[:, 0])
    R = se2.rot2(theta)  # (h, 2, 2)
    # The midpoints correspond: t = mid_a - R mid_b.
    t = (a1 + 0.5 * da) - np.einsum("hij,hj->hi", R, b1 + 0.5 * db)
    moved = np.einsum("hij,nj->hni", R, Pb) + t[:, None, :]  # (h, NB, 2)
    d, _ = tree.query(moved.reshape(-1, 2), k=1, distance_upper_bound=config.ransac_inlier_m)
    d = d.reshape(moved.shape[:2])
    inl = np.isfinite(d)
    score = inl.sum(axis=1)
    sse = np.where(inl, d**2, 0.0).sum(axis=1)
    best = int(np.lexsort((sse, -score))[0])
    if int(score[best]) <= c:
        return None
    Tb = np.eye(3)
    Tb[:2, :2] = R[best]
    Tb[:2, 2] = t[best]
    ib2, ja2 = correspondences(tree, se2.transform_points(Tb, Pb), config.ransac_inlier_m)
    try:
        Tb = rigid_align(Pb[ib2], Pa[ja2])
    except DegenerateGeometryError:
        pass
    return Tb, int(score[best])


def id_correspondences(ids_a: IntArray, ids_b: IntArray) -> tuple[IntArray, IntArray]:
    """The landmarks both maps hold by id: (indices into B, indices into A), by id. Raises InputError when a map
    holds an id twice (its ids are not identities)."""
    for ids, what in ((ids_a, "map A"), (ids_b, "map B")):
        if np.unique(ids).size != ids.size:
            raise InputError(f"{what}: landmark ids repeat, so they are not identities (use associate='nearest')")
    _, ja, ib = np.intersect1d(ids_a, ids_b, assume_unique=True, return_indices=True)
    return ib.astype(np.intp), ja.astype(np.intp)


def _update(
    cfg: MapAlignmentConfig,
    Pa: FloatArray,
    Pb: FloatArray,
    Ca: FloatArray,
    Cb: FloatArray,
    ib: IntArray,
    ja: IntArray,
    T: FloatArray,
) -> tuple[FloatArray, IntArray, FloatArray | None]:
    """One update of Table I's loop with the configured metric: (T_new, the A index of each pair, the normals of
    point-to-line or None). Raises DegenerateGeometryError when the pairs do not fix the transform."""
    if cfg.method == "point_to_line":
        sub = np.unique(ja)
        partners = np.searchsorted(sub, ja).astype(np.intp) if cfg.associate == "id" else None
        step = _plicp_step(Pb[ib], Pa[sub], T, partners)
        if step is None:
            raise DegenerateGeometryError("point-to-line: the correspondences do not fix the transform")
        T_new, j1, normals = step
        return T_new, sub[j1], normals  # eq 14 pairs each p with its closest landmark of A' (usually its gated match)
    if cfg.method == "point_to_point":
        return rigid_align(Pb[ib], Pa[ja]), ja, None
    T_new, _ = mahalanobis_solve(Pb[ib], Pa[ja], Cb[ib], Ca[ja], T, cfg.gauss_newton_iterations)
    return T_new, ja, None


def align_maps(
    map_a: LocalMap,
    map_b: LocalMap,
    prior: AlignmentEstimate,
    config: MapAlignmentConfig | None = None,
    rng: np.random.Generator | None = None,
) -> MapAlignment:
    """Refine ``T_A_B`` (``prior``, e.g. from a rendezvous) by aligning landmark map B onto map A (Table I).

    ``rng`` is needed only with ``ransac``."""
    cfg = config or MapAlignmentConfig()
    Pa, Ca = _points(map_a, "map A")
    Pb, Cb = _points(map_b, "map B")
    c = cfg.min_correspondences

    def keep(status: str, iterations: int = 0, n: int = 0, inliers: int = 0) -> MapAlignment:
        return MapAlignment(prior, prior, None, status, iterations, n, False, inliers)

    if Pa.shape[0] == 0 or Pb.shape[0] == 0:
        return keep("empty_map")
    tree_a = KDTree(Pa)
    by_id = id_correspondences(np.asarray(map_a.ids), np.asarray(map_b.ids)) if cfg.associate == "id" else None

    def pairs(T: FloatArray, first: bool) -> tuple[IntArray, IntArray]:
        if by_id is None:
            return correspondences(tree_a, se2.transform_points(T, Pb), cfg.max_distance_m)
        ib, ja = by_id
        if first:  # known pairs: the first update needs no prior
            return ib, ja
        d = np.hypot(*(se2.transform_points(T, Pb[ib]) - Pa[ja]).T)
        keep = d <= cfg.max_distance_m
        return ib[keep], ja[keep]

    T = prior.T
    inliers = 0
    if cfg.ransac:
        if rng is None:
            raise InputError("align_maps with ransac=True needs a numpy Generator (rng)")
        found = ransac_prior(Pa, Pb, T, cfg, rng)
        if found is None:
            return keep("no_consensus")
        T, inliers = found
    prev_sets: set[tuple[tuple[int, int], ...]] = set()
    n_corr = 0
    iterations = 0
    converged = False
    updated = False
    last: tuple[IntArray, IntArray, FloatArray | None] | None = None
    while iterations < cfg.max_iterations and not converged:
        iterations += 1
        ib, ja = pairs(T, not updated)
        if ib.size <= c:
            if not updated:
                return keep("too_few_correspondences", iterations, int(ib.size), inliers)
            break  # the last update stands
        key = tuple(zip(ib.tolist(), ja.tolist(), strict=True))
        if key in prev_sets:  # the same set gives the same closed-form solution: a fixed point
            converged = True
            break
        prev_sets.add(key)
        n_corr = int(ib.size)
        try:
            T_new, ja, normals = _update(cfg, Pa, Pb, Ca, Cb, ib, ja, T)
        except DegenerateGeometryError:
            if not updated:
                return keep("degenerate", iterations, n_corr, inliers)
            break
        d = se2.to_xytheta(se2.inverse(T) @ T_new)
        converged = math.hypot(d[0], d[1]) < cfg.translation_tolerance_m and abs(d[2]) < cfg.rotation_tolerance_rad
        T = T_new
        updated = True
        last = (ib, ja, normals)
    assert last is not None
    ib, ja, normals = last
    if cfg.method == "point_to_line" and normals is not None:
        cov = point_to_line_covariance(T, Pb[ib], normals, Cb[ib], Ca[ja])
    else:
        cov = point_to_point_covariance(T, Pb[ib], Cb[ib], Ca[ja])
    map_est = AlignmentEstimate.from_matrix(T, cov)
    est = map_est
    if cfg.fuse:
        est = fuse_estimates([prior, map_est]) if (prior.cov is not None and cov is not None) else map_est
    return MapAlignment(est, prior, map_est, "updated", iterations, n_corr, converged, inliers, (ib, ja))
