"""Loop closure for the 2D pipeline: candidates near the current estimate, a coarse search, ICP, gates.

For a new keyframe c:

1. **Candidates**: older keyframes j (at least ``min_index_gap`` keyframes and ``min_travel`` metres of path
   before c) whose estimate lies within their search radius of c's. The radius grows with the uncertainty of c
   relative to j, ``r_j = clip(search_radius + sigma_factor * sigma_j, search_radius, max_search_radius)``,
   sigma_j propagated along the keyframe chain and through the last accepted loop edges
   (:class:`RelativeUncertainty`); the angular window likewise. At most ``max_candidates`` are tried, nearest
   (relative to their window) first, at least ``candidate_spacing`` keyframes apart.
2. **Coarse search** (:mod:`icpslam.slam2d.correlative`): c's scan is matched by branch and bound over the
   whole window (+-r, +-angle) on the likelihood field of j's submap (keyframes j-h .. j+h and the older
   keyframes within ``submap_radius`` of j, in j's frame: other passes see the place from other directions),
   so drift far beyond ICP's basin is recovered. Gate: ``min_correlative_score``.
3. **ICP** (PLICP by default) from the coarse pose against the same submap. Gates: converged (or, with
   ``accept_unconverged``, at max_iterations) or degenerate (with ``accept_degenerate``: an edge without
   information along the weak directions), inlier fraction ``min_fitness``, residual ``max_rmse``, ICP within
   ``max_refine_shift`` of the coarse pose, and ``min_overlap``: for the submap keyframe that overlaps most, the
   fraction of its points that have a point of c's scan within ``overlap_distance`` (a symmetric check: a scan
   can fit inside a bigger map and still see a different place).
4. **Negative evidence** (``evidence``, :mod:`icpslam.mapping.consistency`): c and the keyframes before it (at
   least ``evidence_keyframes``, more until they cover ``evidence_travel`` of path), placed by the loop with their
   estimated poses relative to c, against the candidate submap's occupied cells and free space: more than
   ``max_through`` of their beams through its walls, or ``max_in_free`` of their end points in its free space,
   rejects the loop. A look-alike place can fit one scan (a robot facing a wall sees a corner like many others)
   but not the path that led there.
5. **Ambiguity** (windows wider than ``ambiguity_window``): the best coarse score at least
   ``ambiguity_exclusion`` away from the match must stay below ``ambiguity_ratio`` of the best.
6. Passed: an edge j -> c of kind ``loop`` with the registration's covariance (scaled, plus a floor) as
   information. The pipeline adds it once a second loop confirms it (``confirm``), and the optimizer puts a
   robust kernel on loop edges, so a false one that passed everything is down-weighted instead of bending the map,
   and removes, after the final optimization, the loop edges the solution disagrees with.

Every candidate is returned as a :class:`LoopCandidate2D` with its scores and the first gate that rejected it (or
``accepted``): the pipeline writes them all to the log.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpslam.config import Config, field
from icpslam.geometry import se2
from icpslam.mapping.consistency import EvidenceMap, beam_conflicts, evidence_from_scans
from icpslam.registration import RegistrationConfig, Status, register
from icpslam.slam2d.correlative import (
    CorrelativeConfig,
    LikelihoodGrid,
    correlative_match,
    likelihood_grid,
    score_poses,
)
from icpslam.slam2d.frontend import default_frontend_registration
from icpslam.slam2d.submap import build_submap

FloatArray = NDArray[np.float64]


def default_loop_registration() -> RegistrationConfig:
    """The front end's PLICP (:func:`default_frontend_registration`) with a tighter gate (0.2 m: it starts from
    the coarse search's pose) and more iterations.

    A loop's weak directions carry no information (see ``accept_degenerate``). A direction counts as weak below
    the registration's default share of the strongest eigenvalue of the normalized Hessian (5 %). Corridors with a
    few doors pass that test; the flatness test of the coarse score (``flat_ratio``), the negative evidence and
    the back end's pruning catch the loops that would lock two passes together along a corridor. (Until the
    negative evidence existed the threshold here was 15 %: on the simulated laboratory, 4 seeds, that threw away
    the along-corridor information of correct loops, ATE 0.052-0.059 m against 0.042-0.050 m at 5 %, with Intel
    and ACES unchanged to 0.0003 m.)
    """
    return default_frontend_registration().replace(max_correspondence_distance=0.2, max_iterations=40)


class LoopClosure2DConfig(Config):
    """Loop-closure candidates, verification gates and edge uncertainty."""

    enabled: bool = field(True, "Search for loop closures")
    min_index_gap: int = field(
        30, "Candidates are at least this many keyframes older than the current one", "keyframes", ge=1
    )
    min_travel: float = field(5.0, "... and at least this much path behind it", "m", ge=0)
    search_radius: float = field(1.0, "Search radius with no uncertainty (the window of the coarse search)", "m", gt=0)
    max_search_radius: float = field(8.0, "Largest search radius", "m", gt=0)
    angular_window: float = field(np.deg2rad(10.0), "Angular search window with no uncertainty (+-)", "rad", gt=0)
    max_angular_window: float = field(np.deg2rad(45.0), "Largest angular window (+-)", "rad", gt=0)
    sigma_factor: float = field(3.0, "Window growth per standard deviation of the current estimate", "sigma", ge=0)
    max_candidates: int = field(2, "Candidates tried per keyframe", "candidates", ge=1)
    candidate_spacing: int = field(15, "Tried candidates are at least this many keyframes apart", "keyframes", ge=1)
    submap_half_width: int = field(3, "The candidate's submap holds keyframes j-h .. j+h ...", "keyframes", ge=0)
    submap_radius: float = field(
        6.0,
        "... and the older keyframes within this distance of j (other passes, seen from other directions: a "
        "180 deg scanner driving the other way sees what those saw)",
        "m",
        ge=0,
    )
    submap_max_keyframes: int = field(20, "Largest candidate submap (nearest keyframes kept)", "keyframes", ge=1)
    skip_after_accept: int = field(
        1,
        "After a keyframe whose loop closure was accepted, this many keyframes are not searched (revisiting a mapped "
        "area, the last loop already ties the new keyframes to the map: every other keyframe still gets loop edges)",
        "keyframes",
        ge=0,
    )
    correlative: CorrelativeConfig = field(CorrelativeConfig(), "The coarse branch-and-bound search")
    registration: RegistrationConfig = field(default_loop_registration(), "ICP refinement of the coarse pose")
    min_correlative_score: float = field(
        0.55, "Coarse search: least mean likelihood of the scan's points", "-", ge=0, le=1
    )
    min_fitness: float = field(0.55, "ICP: least inlier fraction of the scan", "-", ge=0, le=1)
    max_rmse: float = field(0.05, "ICP: largest residual RMS", "m", gt=0)
    max_refine_shift: float = field(0.3, "ICP may move the coarse pose by at most this much", "m", gt=0)
    min_overlap: float = field(
        0.4, "Least fraction of a submap keyframe's points seen by the current scan", "-", ge=0, le=1
    )
    overlap_distance: float = field(0.1, "Distance within which a point counts as seen (overlap gate)", "m", gt=0)
    accept_degenerate: bool = field(
        True,
        "A degenerate match (a corridor) still makes an edge, with no information along its weak directions",
    )
    accept_unconverged: bool = field(
        True, "A refinement that hit max_iterations may still pass the other gates (off: rejected)"
    )
    confirm: bool = field(
        True,
        "A loop that passed the gates becomes an edge only when another one within confirm_window keyframes agrees "
        "with it (their cycle through the graph closes within confirm_translation / confirm_rotation)",
    )
    confirm_window: int = field(5, "Keyframes within which a loop must be confirmed", "keyframes", ge=1)
    confirm_translation: float = field(0.1, "Largest translation error of the confirming cycle", "m", gt=0)
    confirm_rotation: float = field(np.deg2rad(2.0), "Largest rotation error of the confirming cycle", "rad", gt=0)
    ambiguity_window: float = field(
        2.0, "Searches with a window wider than this also look for a second-best place (aliasing test)", "m", gt=0
    )
    ambiguity_exclusion: float = field(1.0, "The second-best place lies at least this far from the best", "m", gt=0)
    ambiguity_ratio: float = field(
        0.9,
        "A second place scoring at least this fraction of the best makes the match ambiguous (rejected)",
        "-",
        gt=0,
        le=1,
    )
    flat_distance: float = field(
        0.5,
        "Flatness test: the coarse score of the refined pose is compared with the scores at this shift along "
        "each direction",
        "m",
        gt=0,
    )
    flat_ratio: float = field(
        0.9,
        "A direction along which the shifted poses keep at least this fraction of the score is weak (a corridor "
        "the Hessian sees as constrained by a few doors): the edge gets no information along it",
        "-",
        gt=0,
        le=1,
    )
    flat_reject: bool = field(
        False, "A loop with a flat direction is rejected (gate 'flat') instead of becoming an edge weak along it"
    )
    evidence: bool = field(
        True,
        "Negative evidence gate: reject a loop whose scans, placed by it, cross walls of the candidate submap or end "
        "in its free space (see max_through, max_in_free)",
    )
    evidence_keyframes: int = field(
        10,
        "Negative evidence: the current keyframe and at least this many before it (placed relative to it by the front "
        "end) are checked at the loop's pose against the candidate submap's occupied and free cells",
        "keyframes",
        ge=0,
    )
    evidence_travel: float = field(
        3.0,
        "... and more keyframes before it until they cover this much path (a robot turning on the spot makes "
        "keyframes that see one place), at most 4 x evidence_keyframes",
        "m",
        ge=0,
    )
    evidence_resolution: float = field(0.1, "Cell size of the candidate submap's occupied / free cells", "m", gt=0)
    evidence_margin: float = field(
        0.2,
        "Negative evidence tolerance: a beam must cross a wall this far before its end, an end point must lie this "
        "far inside free space, to count as a contradiction",
        "m",
        gt=0,
    )
    max_through: float = field(
        0.15,
        "Largest fraction of the checked beams that may cross an occupied cell of the candidate submap (gate "
        "'negative evidence')",
        "-",
        ge=0,
        le=1,
    )
    max_in_free: float = field(
        0.15,
        "Largest fraction of the checked end points that may lie in the candidate submap's free space (gate "
        "'negative evidence')",
        "-",
        ge=0,
        le=1,
    )
    covariance_scale: float = field(
        10.0,
        "Loop edge covariance = scale * registration covariance + floor^2 (the Hessian one is optimistic)",
        "-",
        gt=0,
    )
    sigma_floor_xy: float = field(0.02, "Floor of a loop edge's standard deviation in x and y", "m", gt=0)
    sigma_floor_theta: float = field(np.deg2rad(0.5), "Floor of a loop edge's standard deviation in theta", "rad", gt=0)
    cache_size: int = field(300, "Candidate submaps (likelihood grids) kept in memory", "submaps", ge=1)


@dataclass(frozen=True)
class LoopCandidate2D:
    """One verified (or rejected) loop-closure candidate, for the log."""

    current: int
    candidate: int
    distance: float
    """Distance between the two estimates before verification (m)."""
    radius: float
    angular_window: float
    correlative_score: float = float("nan")
    fitness: float = float("nan")
    rmse: float = float("nan")
    overlap: float = float("nan")
    refine_shift: float = float("nan")
    runner_up_score: float = float("nan")
    """Best coarse score away from the accepted place (searched for wide windows only)."""
    flatness: float = float("nan")
    """Largest fraction of the coarse score kept by shifting the refined pose ``flat_distance`` along a direction."""
    through: float = float("nan")
    """Negative evidence: fraction of the checked beams (current keyframe and the ones before it, at the loop's
    pose) that cross an occupied cell of the candidate submap."""
    in_free: float = float("nan")
    """Negative evidence: fraction of their end points in the candidate submap's free space."""
    status: str = "rejected"
    gate: str = ""
    """accepted, or the first gate that rejected the candidate."""
    pose: FloatArray | None = None
    """T_candidate_current (x, y, theta) as ICP refined it (every candidate that reached ICP)."""
    measurement: FloatArray | None = None
    """T_candidate_current (x, y, theta) when accepted."""
    information: FloatArray | None = None
    weak: FloatArray | None = None
    """(k, 3) directions of the edge error (translation in the current keyframe's frame, rotation) the match
    does not constrain (a corridor): they carry no information, and the confirmation ignores them."""

    @property
    def accepted(self) -> bool:
        return self.status == "accepted"

    def describe(self) -> str:
        return (
            f"loop kf {self.current} -> kf {self.candidate}: distance {self.distance:.2f} m, window "
            f"+-{self.radius:.2f} m +-{np.degrees(self.angular_window):.1f} deg, corr {self.correlative_score:.3f}, "
            f"fitness {self.fitness:.3f}, rmse {self.rmse:.4f} m, overlap {self.overlap:.3f}, "
            f"shift {self.refine_shift:.3f} m"
            + (f", runner-up {self.runner_up_score:.3f}" if np.isfinite(self.runner_up_score) else "")
            + (f", flatness {self.flatness:.3f}" if np.isfinite(self.flatness) else "")
            + (
                f", through {self.through:.3f}, in free {self.in_free:.3f}"
                if np.isfinite(self.through) or np.isfinite(self.in_free)
                else ""
            )
            + f": {self.status}"
            + (f" ({self.gate})" if self.gate else "")
            + (" [degenerate: weak direction not constrained]" if self.weak is not None and self.accepted else "")
        )


def cycle_error(z_a: FloatArray, z_b: FloatArray, T_ja_jb: FloatArray, T_ca_cb: FloatArray) -> tuple[float, float]:
    """(translation (m), |rotation| (rad)) error of the cycle ja -> ca -> cb -> jb -> ja of two loop measurements
    z_a = T_ja_ca and z_b = T_jb_cb, with the graph's T_ja_jb (old side) and T_ca_cb (new side), all (x, y, th).

    Consistent loops give the identity: T_ja_jb = z_a T_ca_cb z_b^-1.
    """
    E = cycle_matrix(z_a, z_b, T_ja_jb, T_ca_cb)
    return float(np.hypot(E[0, 2], E[1, 2])), float(abs(np.arctan2(E[1, 0], E[0, 0])))


def cycle_matrix(z_a: FloatArray, z_b: FloatArray, T_ja_jb: FloatArray, T_ca_cb: FloatArray) -> FloatArray:
    """The cycle's 3x3 error (T_ja_jb)^-1 z_a T_ca_cb z_b^-1, in the frame of keyframe ja (see cycle_error)."""
    B = se2.from_xytheta(z_a) @ se2.from_xytheta(T_ca_cb) @ se2.inverse(se2.from_xytheta(z_b))
    return se2.inverse(se2.from_xytheta(T_ja_jb)) @ B


def weak_error_directions(directions: FloatArray, theta: float) -> FloatArray:
    """The registration's weak directions ((t, L dtheta) in the candidate's frame) as directions of the
    pose-graph edge error (translation in the frame of the measurement T_j_c, rotation): a translation-like
    direction u becomes (R(theta)^T u, 0), a rotation-like one (0, 0, 1)."""
    out = []
    c, s = np.cos(theta), np.sin(theta)
    for v in np.asarray(directions, dtype=float).reshape(-1, 3):
        u = v[:2]
        if np.hypot(u[0], u[1]) >= abs(v[2]):
            u = u / max(np.hypot(u[0], u[1]), 1e-12)
            out.append([c * u[0] + s * u[1], -s * u[0] + c * u[1], 0.0])
        else:
            out.append([0.0, 0.0, 1.0])
    return np.array(out, dtype=float).reshape(-1, 3)


FLAT_DIRECTIONS = 32  # directions over 180 deg tried by the flatness test (5.6 deg apart)


def flat_directions(
    grid: LikelihoodGrid, source: FloatArray, pose: FloatArray, distance: float, ratio: float
) -> tuple[float, FloatArray]:
    """(flatness, weak directions) of the coarse score around ``pose`` (T_j_c, x y theta).

    For each of ``FLAT_DIRECTIONS`` unit directions u (in j's frame) the score of ``source`` at ``pose`` shifted
    by +-distance u, averaged over both sides, is divided by the score at ``pose``. Flatness is the largest such
    ratio; the directions whose ratio reaches ``ratio`` are returned as (k, 3) registration-style directions
    (u, 0) in (t, L dtheta) coordinates: a translation the scan cannot pin down against this submap (a corridor
    whose few doors make the ICP Hessian look well conditioned).
    """
    phi = np.arange(FLAT_DIRECTIONS) * (np.pi / FLAT_DIRECTIONS)
    U = np.column_stack([np.cos(phi), np.sin(phi)])
    shifted = np.concatenate([pose[None, :2] + distance * U, pose[None, :2] - distance * U])
    poses = np.vstack([pose, np.column_stack([shifted, np.full(len(shifted), pose[2])])])
    sc = score_poses(grid, source, poses)
    if sc[0] <= 0:
        return float("nan"), np.zeros((0, 3))
    r = 0.5 * (sc[1 : 1 + FLAT_DIRECTIONS] + sc[1 + FLAT_DIRECTIONS :]) / sc[0]
    weak = U[r >= ratio]
    if weak.shape[0] > 1:
        weak = U[[int(np.argmax(r))]] if weak.shape[0] < FLAT_DIRECTIONS else U[[0, FLAT_DIRECTIONS // 2]]
    return float(r.max()), np.column_stack([weak, np.zeros(weak.shape[0])])


def remove_directions(information: FloatArray, weak: FloatArray, floor: float = 1e-6) -> FloatArray:
    """The information with the directions ``weak`` (k, 3, unit) projected out (a tiny floor keeps it positive
    definite): a measurement that cannot see along them says nothing there."""
    W = np.asarray(weak, dtype=float).reshape(-1, 3)
    if W.shape[0] == 0:
        return information
    Q, _ = np.linalg.qr(W.T)
    P = np.eye(3) - Q @ Q.T
    info = P @ information @ P + floor * float(np.trace(information)) * (Q @ Q.T)
    return 0.5 * (info + info.T)


def edge_information(covariance: FloatArray | None, scale: float, floor_xy: float, floor_theta: float) -> FloatArray:
    """Information of an edge: (scale * registration covariance + diag(floor^2))^-1."""
    C = np.diag([floor_xy**2, floor_xy**2, floor_theta**2])
    if covariance is not None and np.all(np.isfinite(covariance)):
        C = C + scale * 0.5 * (covariance + covariance.T)
    info = np.linalg.inv(C)
    return 0.5 * (info + info.T)


class RelativeUncertainty:
    """How uncertain the newest keyframe is relative to each older one, for the loop search windows.

    Along the keyframe chain, an edge m (m-1 -> m) with translational variance qt[m] (m^2, per axis) and
    rotational variance qth[m] (rad^2) adds, to the relative pose between keyframe j and the newest keyframe c,
    ``qt[m] + qth[m] |p_c - p_m|^2`` (a heading error at m swings everything after it about p_m) for every m in
    (j, c]. Prefix sums make this O(N) for all j at once. After an accepted loop closure between keyframes j0
    (old) and k0 (new) the chain is not the only path: c -> k0 -> j0 -> j also links them, so the variance used
    is the smallest over the chain and the paths through the last few loop edges (first order, ignoring the
    correlation between the paths).
    """

    def __init__(self) -> None:
        self.qt: list[float] = [0.0]
        self.qth: list[float] = [0.0]
        self.loops: list[tuple[int, int, float, float]] = []
        """(j0, k0, var_xy, var_theta) of the last accepted loop edges (at most ``keep``)."""
        self.keep = 10

    def add_edge(self, covariance: FloatArray) -> None:
        """Variances of the edge from the newest keyframe to a new one (covariance in the edge's frame)."""
        self.qt.append(float(np.linalg.eigvalsh(covariance[:2, :2])[-1]))
        self.qth.append(float(covariance[2, 2]))

    def add_loop(self, old: int, new: int, covariance: FloatArray) -> None:
        self.loops.append((old, new, float(np.linalg.eigvalsh(covariance[:2, :2])[-1]), float(covariance[2, 2])))
        del self.loops[: -self.keep]

    def _prefix(self, positions: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Prefix sums (xy, theta) of the edge variances with lever arms to the newest keyframe: the variance of
        the chain segment (lo, hi] is A[hi] - A[lo], B[hi] - B[lo]."""
        n = positions.shape[0]
        qt = np.asarray(self.qt[:n])
        qth = np.asarray(self.qth[:n])
        d = positions - positions[-1]
        rel2 = d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]
        return np.cumsum(qt + qth * rel2), np.cumsum(qth)

    def to_newest(self, positions: FloatArray, last: int) -> tuple[FloatArray, FloatArray]:
        """(var_xy, var_theta) of the newest keyframe relative to keyframes 0..last."""
        c = positions.shape[0] - 1
        A, B = self._prefix(positions)
        j = np.arange(last + 1)
        vxy, vth = A[c] - A[j], B[c] - B[j]
        for j0, k0, lxy, lth in self.loops:
            if k0 <= c and j0 <= last:
                # c -> k0 along the chain, the loop edge k0 -> j0, then j0 -> j along the chain
                lo, hi = np.minimum(j, j0), np.maximum(j, j0)
                vxy = np.minimum(vxy, (A[c] - A[k0]) + lxy + (A[hi] - A[lo]))
                vth = np.minimum(vth, (B[c] - B[k0]) + lth + (B[hi] - B[lo]))
        return vxy, vth


@dataclass
class _SubmapEntry:
    grid: LikelihoodGrid
    points: FloatArray
    bounds: NDArray[np.int64]
    """Row ranges of each member keyframe's scan in ``points``."""
    rel: FloatArray
    members: tuple[int, ...]
    evidence: EvidenceMap | None = None
    """Occupied / free cells of the submap (built on first use by the negative-evidence gate)."""


class LoopCloser:
    """Finds and verifies loop closures for new keyframes (one per run)."""

    def __init__(self, config: LoopClosure2DConfig) -> None:
        self.config = config
        self._cache: OrderedDict[int, _SubmapEntry] = OrderedDict()

    def window(self, var_xy: float, var_theta: float) -> tuple[float, float]:
        """(radius (m), angular window (rad)) for a relative-pose variance (m^2, rad^2)."""
        cfg = self.config
        r = float(
            np.clip(
                cfg.search_radius + cfg.sigma_factor * np.sqrt(max(var_xy, 0.0)),
                cfg.search_radius,
                cfg.max_search_radius,
            )
        )
        a = float(
            np.clip(
                cfg.angular_window + cfg.sigma_factor * np.sqrt(max(var_theta, 0.0)),
                cfg.angular_window,
                cfg.max_angular_window,
            )
        )
        return r, a

    def candidates(
        self, positions: FloatArray, travel: FloatArray, uncertainty: RelativeUncertainty
    ) -> list[tuple[int, float, float, float]]:
        """(id, distance, radius, angular window) of the candidates for the newest keyframe, nearest (relative
        to its own window) first. ``positions`` (N, 2) and cumulative path ``travel`` (N,) of keyframes 0..N-1,
        the newest last."""
        cfg = self.config
        n = positions.shape[0]
        last = n - 1 - cfg.min_index_gap
        if last < 0:
            return []
        d = np.hypot(positions[: last + 1, 0] - positions[-1, 0], positions[: last + 1, 1] - positions[-1, 1])
        var_xy, var_th = uncertainty.to_newest(positions, last)
        f = cfg.sigma_factor
        radius = np.clip(
            cfg.search_radius + f * np.sqrt(np.maximum(var_xy, 0.0)), cfg.search_radius, cfg.max_search_radius
        )
        angular = np.clip(
            cfg.angular_window + f * np.sqrt(np.maximum(var_th, 0.0)), cfg.angular_window, cfg.max_angular_window
        )
        ok = (d <= radius) & (travel[-1] - travel[: last + 1] >= cfg.min_travel)
        idx = np.flatnonzero(ok)
        order = idx[np.argsort(d[idx] / radius[idx], kind="stable")]
        chosen: list[int] = []
        for k in order:
            if all(abs(int(k) - c) >= cfg.candidate_spacing for c in chosen):
                chosen.append(int(k))
            if len(chosen) >= cfg.max_candidates:
                break
        return [(k, float(d[k]), float(radius[k]), float(angular[k])) for k in chosen]

    def _submap(
        self,
        j: int,
        clouds: Mapping[int, FloatArray],
        poses: Mapping[int, FloatArray],
        newest: int,
        positions: FloatArray | None = None,
    ) -> _SubmapEntry:
        cfg = self.config
        members = {
            k for k in range(j - cfg.submap_half_width, j + cfg.submap_half_width + 1) if k in clouds and k <= newest
        }
        if positions is not None and cfg.submap_radius > 0:
            P = positions[: newest + 1]
            d = np.hypot(P[:, 0] - poses[j][0], P[:, 1] - poses[j][1])
            near = np.flatnonzero(d <= cfg.submap_radius)
            near = near[np.argsort(d[near], kind="stable")][: max(cfg.submap_max_keyframes - len(members), 0)]
            members.update(int(k) for k in near)
        order = sorted(members)
        T_j_map = se2.inverse(se2.from_xytheta(poses[j]))
        rel = np.array([se2.relative_one(poses[j], poses[k]) for k in order])
        key = tuple(order)
        hit = self._cache.get(j)
        if hit is not None and hit.members == key and np.abs(hit.rel - rel).max() < 0.01:
            self._cache.move_to_end(j)
            return hit
        pts = build_submap([clouds[k] for k in order], [poses[k] for k in order], T_j_map, voxel=0.0)
        sizes = np.cumsum([0] + [clouds[k].shape[0] for k in order])
        cc = cfg.correlative
        grid = likelihood_grid(pts, cc.resolution, cc.sigma, cc.levels, margin=2.0)
        entry = _SubmapEntry(grid, pts, sizes, rel, key)
        self._cache[j] = entry
        while len(self._cache) > cfg.cache_size:
            self._cache.popitem(last=False)
        return entry

    def _runner_up(
        self,
        grid: LikelihoodGrid,
        src: FloatArray,
        guess: FloatArray,
        radius: float,
        angular: float,
        pose: FloatArray,
        best: float,
    ) -> float:
        """Best coarse score of the window with the positions within ``ambiguity_exclusion`` of ``pose`` left out
        (a second place that explains the scan almost as well: perceptual aliasing)."""
        cfg = self.config
        ny, nx = grid.shape
        res = grid.resolution
        cx = grid.origin[0] + (np.arange(nx) + 0.5) * res
        cy = grid.origin[1] + (np.arange(ny) + 0.5) * res
        allowed = (cx[None, :] - pose[0]) ** 2 + (cy[:, None] - pose[1]) ** 2 > cfg.ambiguity_exclusion**2
        other = correlative_match(
            grid,
            src,
            guess,
            radius,
            angular,
            cfg.correlative,
            min_score=cfg.ambiguity_ratio * best,
            allowed=(allowed, grid.origin),
        )
        return other.score

    def negative_evidence(
        self,
        entry: _SubmapEntry,
        current: int,
        pose: FloatArray,
        clouds: Mapping[int, FloatArray],
        poses: Mapping[int, FloatArray],
        sensors: Mapping[int, FloatArray] | None = None,
        travel: FloatArray | None = None,
    ) -> tuple[float, float]:
        """(fraction through, fraction in free space) of the beams of the keyframes up to ``current`` (the last
        ``evidence_keyframes`` and more until they cover ``evidence_travel`` of the cumulative path ``travel``)
        placed by the loop hypothesis ``pose`` (T_j_c) against the candidate submap (see
        :mod:`icpslam.mapping.consistency`).

        The keyframes before c keep their estimated poses relative to c (the front end's local map, accurate over
        a few metres): a look-alike place can fit one scan, above all a short one (a robot facing a wall), but
        the scans before it then run through the candidate submap's walls or end in its open floor.
        """
        cfg = self.config

        def sensor(k: int) -> FloatArray:
            return np.zeros(2) if sensors is None else np.asarray(sensors[k], dtype=float)

        if entry.evidence is None:
            origins = np.array(
                [se2.compose_one(entry.rel[i], np.array([*sensor(k), 0.0]))[:2] for i, k in enumerate(entry.members)]
            )
            b = entry.bounds
            hits = [entry.points[b[i] : b[i + 1]] for i in range(len(b) - 1)]
            entry.evidence = evidence_from_scans(origins, hits, cfg.evidence_resolution, cfg.evidence_margin)
        T_j_c = se2.from_xytheta(pose)
        T_c_map = se2.inverse(se2.from_xytheta(poses[current]))
        origin_rows: list[FloatArray] = []
        end_rows: list[FloatArray] = []
        first = max(0, current - cfg.evidence_keyframes)
        if travel is not None:
            limit = max(0, current - 4 * cfg.evidence_keyframes)
            while first > limit and travel[current] - travel[first] < cfg.evidence_travel:
                first -= 1
        for k in range(first, current + 1):
            if k not in clouds:
                continue
            T = T_j_c @ T_c_map @ se2.from_xytheta(poses[k])  # keyframe k in j's frame, by the loop hypothesis
            pts = clouds[k]
            end_rows.append(pts @ T[:2, :2].T + T[:2, 2])
            o = T[:2, :2] @ sensor(k) + T[:2, 2]
            origin_rows.append(np.broadcast_to(o, pts.shape))
        bc = beam_conflicts(entry.evidence, np.vstack(origin_rows), np.vstack(end_rows), cfg.evidence_margin)
        through, in_free, _ = bc.fractions()
        return through, in_free

    def verify(
        self,
        current: int,
        candidate: int,
        distance: float,
        radius: float,
        angular: float,
        clouds: Mapping[int, FloatArray],
        poses: Mapping[int, FloatArray],
        positions: FloatArray | None = None,
        sensors: Mapping[int, FloatArray] | None = None,
        travel: FloatArray | None = None,
    ) -> LoopCandidate2D:
        """Coarse search, ICP and gates for the pair (candidate j, current c); ``positions`` (N, 2) of all
        keyframes lets the candidate's submap take in other passes near it; ``sensors`` holds each keyframe's
        laser position in its base frame (the origin of its beams; zeros when omitted), ``travel`` the cumulative
        path length at each keyframe (the negative evidence covers ``evidence_travel`` of it)."""
        cfg = self.config
        newest = current - cfg.min_index_gap
        base = {
            "current": current,
            "candidate": candidate,
            "distance": distance,
            "radius": radius,
            "angular_window": angular,
        }
        entry = self._submap(candidate, clouds, poses, newest, positions)
        src = clouds[current]
        guess = se2.relative_one(poses[candidate], poses[current])  # T_j_c from the estimates
        coarse = correlative_match(
            entry.grid, src, guess, radius, angular, cfg.correlative, min_score=0.5 * cfg.min_correlative_score
        )
        if coarse.score < cfg.min_correlative_score:
            return LoopCandidate2D(**base, correlative_score=coarse.score, gate="correlative score")  # type: ignore[arg-type]
        res = register(src, entry.points, init=se2.from_xytheta(coarse.pose), config=cfg.registration)
        pose = se2.to_xytheta(res.T_target_source)
        shift = float(np.hypot(*(pose[:2] - coarse.pose[:2])))
        # Overlap: for the submap keyframe that sees most of what c sees, the fraction of its points that have
        # a point of c's scan nearby (symmetric to the fitness, which counts c's points).
        tree_c = cKDTree(src @ res.T_target_source[:2, :2].T + res.T_target_source[:2, 2])
        d_all, _ = tree_c.query(entry.points, k=1, distance_upper_bound=cfg.overlap_distance)
        seen = np.isfinite(d_all)
        b = entry.bounds
        overlap = max(float(seen[b[i] : b[i + 1]].mean()) for i in range(len(b) - 1) if b[i + 1] > b[i])
        scores = {
            "pose": pose,
            "correlative_score": coarse.score,
            "fitness": res.fitness,
            "rmse": res.inlier_rmse,
            "overlap": overlap,
            "refine_shift": shift,
        }
        gate = ""
        weak_dirs: FloatArray | None = None  # registration-style (t, L dtheta) directions in j's frame
        if res.status is Status.DEGENERATE and res.degenerate_directions is not None and cfg.accept_degenerate:
            weak_dirs = res.degenerate_directions
        elif res.status is Status.MAX_ITERATIONS and cfg.accept_unconverged:
            pass  # IRLS still moving by more than the tolerance: the gates below judge the pose it reached
        elif not res.valid:
            gate = f"icp {res.status.value}" + (f" ({','.join(res.degenerate_axes)})" if res.degenerate_axes else "")
        # the quality gates apply to every registration that got this far, degenerate or not
        if gate:
            pass
        elif res.fitness < cfg.min_fitness:
            gate = "fitness"
        elif res.inlier_rmse > cfg.max_rmse:
            gate = "rmse"
        elif shift > cfg.max_refine_shift:
            gate = "refine shift"
        elif overlap < cfg.min_overlap:
            gate = "overlap"
        if not gate:
            flatness, flat = flat_directions(entry.grid, src, pose, cfg.flat_distance, cfg.flat_ratio)
            scores["flatness"] = flatness
            if flat.shape[0] and cfg.flat_reject:
                gate = "flat"
            elif weak_dirs is None and flat.shape[0]:
                weak_dirs = flat
        if not gate and cfg.evidence:
            through, in_free = self.negative_evidence(entry, current, pose, clouds, poses, sensors, travel)
            scores["through"], scores["in_free"] = through, in_free
            if through > cfg.max_through or in_free > cfg.max_in_free:
                gate = "negative evidence"
        weak = None if weak_dirs is None else weak_error_directions(weak_dirs, float(pose[2]))
        if not gate and weak is None and radius > cfg.ambiguity_window:
            runner_up = self._runner_up(entry.grid, src, guess, radius, angular, pose, coarse.score)
            scores["runner_up_score"] = runner_up
            if runner_up >= cfg.ambiguity_ratio * coarse.score:
                gate = "ambiguous"
        if gate:
            return LoopCandidate2D(**base, **scores, gate=gate)  # type: ignore[arg-type]
        info = edge_information(res.covariance, cfg.covariance_scale, cfg.sigma_floor_xy, cfg.sigma_floor_theta)
        if weak is not None:
            info = remove_directions(info, weak)
        return LoopCandidate2D(**base, **scores, status="accepted", measurement=pose, information=info, weak=weak)  # type: ignore[arg-type]
