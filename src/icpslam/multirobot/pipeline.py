"""The multi-robot pipeline of the PLICP paper (Xu, Jiang, Chen, section III), one function per stage.

1. :func:`map_robots`: each robot's FastSLAM 2.0 run on its :class:`~icpslam.datasets.landmark_log.LandmarkLog`
   (section III.A), with the weighted pose (eqs 7-8), and if asked the weighted map (eqs 5-6), read at every time
   a rendezvous needs it;
2. :func:`rendezvous_events`: a pair's mutual sightings paired in time (within ``pair_tolerance_s``), each pair
   an initial alignment by eqs 9-12 with both robots' weighted poses at the pair's mean time (section III.B);
3. :func:`refine`: the map alignment of the two landmark maps from that estimate, the paper's Table I (PLICP) and
   the variants of :mod:`icpslam.multirobot.alignment` (section III.C);
4. :func:`merge_fleet_maps`: the pairwise estimates as a pose graph over robot frames (the first robot fixed), the
   maps merged into the first robot's frame and scored against the true landmarks.

Two ways through it:

- :func:`run_pipeline` (MR.CLAM, the demo): every event of a pair fused into one initial alignment (by the
  covariances, :func:`~icpslam.multirobot.estimate.fuse_estimates`), refined with the final maps; pairs that
  never see each other at the same time fall back to the one-way sightings
  (:func:`~icpslam.multirobot.rendezvous.one_way_alignment`); then the merge;
- :func:`map_robots` with the maps recorded, then :func:`align_at_every_rendezvous` (the paper's Monte Carlo
  study, Fig. 3): each event gives its own initial alignment, refined with the maps at that moment.

Both score against the ground truth the input carries (the true start poses and landmarks): the true transform
between two robots' map frames follows from their true start poses.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.evaluate import map_errors
from icpslam.fastslam.filter import FastSLAM
from icpslam.fastslam.models import MotionModel
from icpslam.fastslam.run import FastSLAMResult, QueryEstimate, run_fastslam
from icpslam.geometry import se2
from icpslam.geometry.alignment import rigid_align
from icpslam.multirobot.alignment import MapAlignment, MapAlignmentConfig, align_maps
from icpslam.multirobot.calibration import ParticleSample, calibrated_fusion, joint_covariance
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates
from icpslam.multirobot.merge import FleetFrames, MergeConfig, MergedMap, PairwiseEstimate, fleet_frames, merge_fleet
from icpslam.multirobot.rendezvous import (
    RendezvousMeasurement,
    Sighting,
    one_way_alignment,
    pair_measurements,
    rendezvous_transform,
    sighting_point,
    sighting_point_cov,
)

FloatArray = NDArray[np.float64]

# Method name -> Table I options over the configured MapAlignmentConfig (None: the rendezvous estimate alone).
METHODS: dict[str, dict[str, Any] | None] = {
    "rendezvous": None,
    "plicp": {"method": "point_to_line"},
    "point_to_point": {"method": "point_to_point"},
    "mahalanobis": {"method": "mahalanobis"},
    "ransac_plicp": {"method": "point_to_line", "ransac": True},
    "fused_plicp": {"method": "point_to_line", "fuse": True},
    "fused_mahalanobis": {"method": "mahalanobis", "fuse": True},
    "oracle": {"method": "point_to_point"},  # diagnostic: the simulator's true landmark identities as pairs
}
MAP_METHODS = ("plicp", "point_to_point", "mahalanobis", "ransac_plicp", "fused_plicp")  # run_pipeline's default


class MultiRobotConfig(Config):
    """Options of the multi-robot pipeline: pairing the sightings, map alignment (Table I), pose graph, merge."""

    pair_tolerance_s: float = cfield(
        0.25, "a's sighting of b and b's of a closer in time than this form one rendezvous", "s", ge=0.0
    )
    min_spread_m: float = cfield(0.5, "one-way sightings must spread over at least this to fix a rotation", "m", gt=0)
    alignment: MapAlignmentConfig = cfield(
        MapAlignmentConfig(), "Table I options (a = max_iterations, b = max_distance_m, c = min_correspondences)"
    )
    merge: MergeConfig = cfield(MergeConfig(), "landmark association and fusion when merging maps")
    pose_graph_methods: tuple[str, ...] = cfield(
        ("rendezvous", "plicp", "point_to_point"), "pairwise estimates fed to robot-frame pose graphs (one each)"
    )
    pose_graph_robust: str = cfield(
        "dcs", "robust kernel on the inter-robot edges of the pose graph: none, huber, cauchy, dcs"
    )


# ----------------------------------------------------------------------------------------------- 1. FastSLAM


@dataclass(frozen=True)
class RobotInput:
    """One robot as the pipeline takes it: its log (with ground truth), the filter's models and random stream, and
    its sightings of the other robots (absolute times, range-bearing from its own sensor)."""

    robot: int
    log: LandmarkLog
    motion: MotionModel
    sigma_range_m: float  # the robot's range-bearing sensor: the filter's noise and that of its sightings
    sigma_bearing_rad: float
    rng: np.random.Generator  # the filter's random stream
    sightings: Mapping[int, Sequence[Sighting]]  # robot seen -> sightings, in time order
    t0: float = 0.0  # absolute time of the log's first grid step, s


@dataclass(frozen=True)
class RobotRun:
    """One robot's FastSLAM run with the estimates read at the rendezvous times (stage 1's output)."""

    robot: int
    t0: float  # absolute time of the log's first grid step, s
    log_t: FloatArray  # (K+1,) absolute grid times
    start_pose: FloatArray  # the true start pose in the world: T_world_local
    queries: FastSLAMResult  # the filter's run, with the estimates at the rendezvous steps
    final_map: LocalMap
    sightings: Mapping[int, Sequence[Sighting]]  # robot seen -> sightings
    sigma_range_m: float
    sigma_bearing_rad: float
    n_observations: int
    true_landmarks: FloatArray  # (L, 2) world frame, by landmark id
    true_local: FloatArray  # (K+1, 3) ground-truth poses in the robot's map frame at the grid times

    def at(self, t: float) -> QueryEstimate:
        """The filter's estimate recorded at the grid step nearest to absolute time ``t``."""
        return self.queries.at(nearest_step(self.log_t, t))


def nearest_step(log_t: FloatArray, t: float) -> int:
    """Index of the grid time nearest to ``t`` (the earlier one on a tie), clipped to the grid."""
    i = int(np.searchsorted(log_t, t))
    if i <= 0:
        return 0
    if i >= log_t.size:
        return int(log_t.size - 1)
    return i if (log_t[i] - t) < (t - log_t[i - 1]) else i - 1


def _needed_times(robot: int, all_sightings: Mapping[int, Mapping[int, Sequence[Sighting]]], tol: float) -> list[float]:
    """Times at which robot ``robot``'s pose is needed: its own sightings, the others' sightings of it, and the
    mean time of every possible mutual pair."""
    ts: list[float] = []
    for other, seen in all_sightings.get(robot, {}).items():
        ts += [s.t for s in seen]
        back = all_sightings.get(other, {}).get(robot, [])
        pairing = pair_measurements([s.t for s in seen], [s.t for s in back], tol)
        ts += [0.5 * (seen[i].t + back[j].t) for i, j, _ in pairing.pairs]
    for other, d in all_sightings.items():
        if other != robot:
            ts += [s.t for s in d.get(robot, [])]
    return ts


def map_robots(
    robots: Sequence[RobotInput],
    fastslam: FastSLAMConfig,
    config: MultiRobotConfig,
    *,
    query_map: bool = False,
    query_extra: Callable[[FastSLAM], Any] | None = None,
    record_path: bool = False,
    progress: Callable[[str], None] | None = None,
) -> dict[int, RobotRun]:
    """Stage 1: FastSLAM per robot, with the weighted pose (and with ``query_map`` the weighted map, with
    ``query_extra`` anything read from the filter) recorded at every time a rendezvous of ``config`` needs it."""
    say = progress or (lambda _m: None)
    ids = [r.robot for r in robots]
    if len(ids) < 2 or len(set(ids)) != len(ids):
        raise InputError(f"multi-robot alignment needs at least two distinct robots, got {ids}")
    sightings = {r.robot: r.sightings for r in robots}
    runs: dict[int, RobotRun] = {}
    for r in robots:
        log = r.log
        if log.true_poses is None or log.true_landmarks is None:
            raise InputError(f"{log.name}: the multi-robot pipeline scores against ground truth; the log has none")
        abs_t = log.t + r.t0
        steps = sorted({nearest_step(abs_t, t) for t in _needed_times(r.robot, sightings, config.pair_tolerance_s)})
        say(f"robot {r.robot}: FastSLAM over {log.n_steps} steps, {log.n_scans} scans, {len(steps)} rendezvous queries")
        q = run_fastslam(
            log, fastslam, r.motion, r.sigma_range_m, r.sigma_bearing_rad, r.rng, query_steps=steps,
            query_map=query_map, query_extra=query_extra, record_path=record_path,
        )  # fmt: skip
        true_local = se2.to_xytheta(se2.inverse(se2.from_xytheta(log.start_pose)) @ se2.from_xytheta(log.true_poses))
        runs[r.robot] = RobotRun(
            r.robot, r.t0, abs_t, log.start_pose, q, q.final.map, r.sightings, r.sigma_range_m, r.sigma_bearing_rad,
            int(log.z.shape[0]), log.true_landmarks, true_local,
        )  # fmt: skip
    return runs


# ----------------------------------------------------------------------------------------------- 2. rendezvous


@dataclass(frozen=True)
class RendezvousEvent:
    """One mutual rendezvous of robots a and b: the paired measurement and its eqs 9-12 estimate of ``T_A_B``."""

    t: float  # the pair's mean time (absolute), s
    measurement: RendezvousMeasurement
    pose_a: QueryEstimate  # a's weighted estimate at t (eqs 7-8; the map too when stage 1 recorded it)
    pose_b: QueryEstimate
    estimate: AlignmentEstimate  # eqs 9-12 with both weighted poses
    with_true_poses: AlignmentEstimate  # diagnostic: eqs 9-12 with both ground-truth poses


@dataclass(frozen=True)
class PairRendezvous:
    """A pair's mutual rendezvous in time order and the sightings left without a partner."""

    a: int
    b: int
    events: tuple[RendezvousEvent, ...]
    n_unpaired: int


def rendezvous_events(a: int, b: int, runs: Mapping[int, RobotRun], config: MultiRobotConfig) -> PairRendezvous:
    """Stage 2: a's sightings of b paired in time with b's of a; each pair is one rendezvous (eqs 9-12)."""
    ra, rb = runs[a], runs[b]
    ab, ba = ra.sightings.get(b, []), rb.sightings.get(a, [])
    pairing = pair_measurements([s.t for s in ab], [s.t for s in ba], config.pair_tolerance_s)
    events = []
    for i, j, _ in pairing.pairs:
        s1, s2 = ab[i], ba[j]
        tm = 0.5 * (s1.t + s2.t)
        ea, eb = ra.at(tm), rb.at(tm)
        m = RendezvousMeasurement(
            s1.r, s1.phi, s2.r, s2.phi, ra.sigma_range_m, ra.sigma_bearing_rad, rb.sigma_range_m,
            rb.sigma_bearing_rad, tm,
        )  # fmt: skip
        est = rendezvous_transform(ea.pose, eb.pose, m, ea.pose_cov, eb.pose_cov)
        # what eqs 9-12 give with perfect poses: checks the equations and the pairing on real measurements
        ga, gb = (runs[r].true_local[nearest_step(runs[r].log_t, tm)] for r in (a, b))
        truth = rendezvous_transform(ga, gb, m, np.eye(3) * 1e-4, np.eye(3) * 1e-4)
        events.append(RendezvousEvent(tm, m, ea, eb, est, truth))
    return PairRendezvous(a, b, tuple(events), len(pairing.unpaired_ab) + len(pairing.unpaired_ba))


def _one_way_points(
    observer: RobotRun, observed: RobotRun, sightings: Sequence[Sighting]
) -> tuple[list[FloatArray], list[FloatArray], list[FloatArray], list[FloatArray]]:
    """Each sighting of ``observed`` by ``observer`` as one point in both frames: (points in the observer's frame,
    their covariances, the observed robot's own positions, their covariances)."""
    seen, seen_cov, own, own_cov = [], [], [], []
    for s in sightings:
        eo, ee = observer.at(s.t), observed.at(s.t)
        seen.append(sighting_point(eo.pose, s.r, s.phi))
        seen_cov.append(
            sighting_point_cov(eo.pose, eo.pose_cov, s.r, s.phi, observer.sigma_range_m, observer.sigma_bearing_rad)
        )
        own.append(ee.pose[:2])
        own_cov.append(ee.pose_cov[:2, :2])
    return seen, seen_cov, own, own_cov


def one_way_prior(a: int, b: int, runs: Mapping[int, RobotRun], config: MultiRobotConfig) -> AlignmentEstimate:
    """``T_A_B`` from every one-way sighting of the pair (either direction): each is a point known in both frames
    (:func:`~icpslam.multirobot.rendezvous.one_way_alignment`); :class:`DegenerateGeometryError` when they cannot
    fix the transform, :class:`InputError` when there are none."""
    ra, rb = runs[a], runs[b]
    ab_seen, ab_seen_cov, ab_own, ab_own_cov = _one_way_points(ra, rb, ra.sightings.get(b, []))  # a sees b
    ba_seen, ba_seen_cov, ba_own, ba_own_cov = _one_way_points(rb, ra, rb.sightings.get(a, []))  # b sees a
    pts_a, cov_a = ab_seen + ba_own, ab_seen_cov + ba_own_cov
    pts_b, cov_b = ab_own + ba_seen, ab_own_cov + ba_seen_cov
    if not pts_a:
        raise InputError("the robots never observed each other")
    floor = np.eye(2) * 1e-6
    return one_way_alignment(pts_a, pts_b, np.array(cov_a) + floor, np.array(cov_b) + floor, config.min_spread_m)


# ----------------------------------------------------------------------------------------------- 3. Table I


@dataclass(frozen=True)
class MethodEstimate:
    """One method's estimate of ``T_A_B`` from a prior and two maps.

    ``status``: ``rendezvous`` (the prior itself), :class:`~icpslam.multirobot.alignment.MapAlignment`'s status,
    or for ``oracle`` ``updated`` / ``too_few_common_landmarks``. ``map_calibrated`` (fused methods with the
    particles): the map alignment alone with its calibrated covariance, or the prior without covariance when the
    map did not update it."""

    estimate: AlignmentEstimate
    status: str
    updated: bool
    n_correspondences: int = 0
    map_calibrated: AlignmentEstimate | None = None


@dataclass(frozen=True)
class Calibration:
    """What the calibrated fusion (:mod:`icpslam.multirobot.calibration`) needs besides the maps: the rendezvous
    measurement, both weighted poses and both filters' particles at that moment."""

    measurement: RendezvousMeasurement
    pose_a: FloatArray
    pose_b: FloatArray
    sample_a: ParticleSample
    sample_b: ParticleSample


def oracle_alignment(map_a: LocalMap, map_b: LocalMap, min_common: int) -> AlignmentEstimate | None:
    """Point-to-point alignment (eq 13) on the landmarks both maps hold by true identity, if there are at least
    ``min_common``: the best a map alignment can do with these maps, whatever finds its correspondences."""
    _, ia, ib = np.intersect1d(map_a.ids, map_b.ids, return_indices=True)
    if ia.size < min_common:
        return None
    return AlignmentEstimate.from_matrix(rigid_align(map_b.means[ib], map_a.means[ia]))


def refine(
    prior: AlignmentEstimate,
    map_a: LocalMap,
    map_b: LocalMap,
    methods: Sequence[str],
    alignment: MapAlignmentConfig,
    rng: np.random.Generator,
    calibration: Calibration | None = None,
) -> dict[str, MethodEstimate]:
    """Stage 3: every method of :data:`METHODS` from the rendezvous estimate ``prior`` and the two maps.

    Methods that share an update step share one Table I run. A ``fused_*`` method combines the map alignment with
    the prior by the joint covariance calibrated from the particles when ``calibration`` is given (the study),
    as independent estimates otherwise (:func:`~icpslam.multirobot.alignment.align_maps` with ``fuse``). ``rng``
    is the RANSAC stream."""
    out: dict[str, MethodEstimate] = {}
    done: dict[MapAlignmentConfig, MapAlignment] = {}  # one alignment per update step, shared by its fusion
    for m in methods:
        if m not in METHODS:
            raise InputError(f"unknown alignment method {m!r}; known: {', '.join(METHODS)}")
        opts = METHODS[m]
        if opts is None:
            out[m] = MethodEstimate(prior, "rendezvous", False)
            continue
        if m == "oracle":
            found = oracle_alignment(map_a, map_b, alignment.min_correspondences + 1)
            x = prior.x if found is None else found.x
            updated = not np.array_equal(x, prior.x)
            out[m] = MethodEstimate(AlignmentEstimate(x), "updated" if updated else "too_few_common_landmarks", updated)
            continue
        mc = alignment.replace(**opts)
        calibrated = mc.fuse and calibration is not None
        run_cfg = mc.replace(fuse=False) if calibrated else mc
        if run_cfg not in done:
            done[run_cfg] = align_maps(map_a, map_b, prior, run_cfg, rng=rng)
        res = done[run_cfg]
        if not calibrated:
            out[m] = MethodEstimate(res.estimate, res.status, res.updated, res.n_correspondences)
            continue
        assert calibration is not None
        est = map_cal = prior
        if res.updated:
            c = calibration
            C = joint_covariance(prior, c.measurement, c.pose_a, c.pose_b, map_a, map_b, res, c.sample_a, c.sample_b)
            est, map_cal = calibrated_fusion(prior, res, C)
        else:
            map_cal = AlignmentEstimate(prior.x)
        out[m] = MethodEstimate(est, res.status, res.updated, res.n_correspondences, map_cal)
    return out


# ----------------------------------------------------------------------------------------------- 4. merge


@dataclass(frozen=True)
class PairResult:
    """One pair's alignment at the end of the run: every method's estimate and status, against the truth."""

    a: int
    b: int
    truth: FloatArray
    kind: str  # "mutual", "one_way" or "none"
    n_events: int
    n_unpaired: int
    estimates: dict[str, AlignmentEstimate]  # method -> estimate (rendezvous, diagnostics and map methods)
    statuses: dict[str, str]
    message: str = ""

    def error(self, method: str) -> FloatArray | None:
        e = self.estimates.get(method)
        return None if e is None else e.error(self.truth)


def merged_map_scores(merged: MergedMap, T_world_ref: FloatArray, truth: FloatArray) -> dict[str, float]:
    """RMSE of the merged map against the true landmarks (world frame), each merged landmark scored against the
    true position of the landmark id most of its sources carry; the same after the rigid fit of the merged map onto
    the truth (``landmark_aligned_rmse_m``: how well the maps agree with each other, without the reference robot's
    own drift from its start frame, which no alignment of the others can remove); counts of wrong merges and
    duplicates."""
    P = se2.transform_points(se2.from_xytheta(T_world_ref), merged.means)
    errs, wrong, ids = [], 0, []
    for k, src in enumerate(merged.sources):
        lm = [i for _, i in src]
        vals, counts = np.unique(lm, return_counts=True)
        ident = int(vals[np.argmax(counts)])
        wrong += int(vals.size > 1)
        ids.append(ident)
        errs.append(float(np.hypot(*(P[k] - truth[ident]))))
    e = np.array(errs)
    n_ids = len(set(ids))
    ref_map = LocalMap(np.array(ids, dtype=np.intp), merged.means, merged.covs)
    return {
        "landmark_rmse_m": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "landmark_aligned_rmse_m": map_errors(ref_map, T_world_ref, truth).aligned_rmse_m,
        "landmark_median_error_m": float(np.median(e)) if e.size else float("nan"),
        "n_landmarks": float(len(merged)),
        "n_distinct_ids": float(n_ids),
        "n_duplicates": float(len(ids) - n_ids),
        "n_wrong_merges": float(wrong),
    }


@dataclass(frozen=True)
class FleetMerge:
    """Stage 4's output: robot frames per pose-graph method (and the truth), the merged maps and their scores."""

    frames: dict[str, FleetFrames]  # method -> frames
    merged: dict[str, MergedMap]  # method (or "truth") -> merged map in the first robot's frame
    scores: dict[str, dict[str, float]]


def merge_fleet_maps(
    robots: Sequence[int], runs: Mapping[int, RobotRun], pairs: Sequence[PairResult], config: MultiRobotConfig
) -> FleetMerge:
    """Stage 4: for each of ``config.pose_graph_methods`` a pose graph over the robot frames (the first robot's
    fixed) from the pairs' estimates, every final map merged into the first robot's frame; the same with the true
    frames, and each merged map scored against the true landmarks (also merged by position alone when the merge
    associates by id, for comparison)."""
    frames: dict[str, FleetFrames] = {}
    merged: dict[str, MergedMap] = {}
    maps = {r: runs[r].final_map for r in robots}
    for method in config.pose_graph_methods:
        pw = [PairwiseEstimate(p.a, p.b, p.estimates[method]) for p in pairs if method in p.estimates]
        ff = fleet_frames(robots, pw, robots[0], robust=config.pose_graph_robust)
        frames[method] = ff
        merged[method] = merge_fleet(maps, ff, config.merge)
    ref = runs[robots[0]]
    true_frames = {
        r: AlignmentEstimate(se2.relative_pose(ref.start_pose, runs[r].start_pose), np.zeros((3, 3))) for r in robots
    }
    frames["truth"] = FleetFrames(robots[0], true_frames, (), 0.0, 0)
    merged["truth"] = merge_fleet(maps, frames["truth"], config.merge)
    if config.merge.associate != "mahalanobis":  # what the association by position alone gives, for comparison
        by_position = config.merge.replace(associate="mahalanobis")
        for k in list(merged):
            merged[f"{k}_mahalanobis_association"] = merge_fleet(maps, frames[k], by_position)
    scores = {k: merged_map_scores(mm, ref.start_pose, ref.true_landmarks) for k, mm in merged.items()}
    return FleetMerge(frames, merged, scores)


# ----------------------------------------------------------------------------------------------- the pipeline


@dataclass(frozen=True)
class FleetResult:
    """:func:`run_pipeline`'s result: the robots' runs, every pair's alignment, the frames and the merged maps."""

    robots: tuple[int, ...]
    runs: dict[int, RobotRun]
    pairs: list[PairResult]
    frames: dict[str, FleetFrames]  # method -> frames
    merged: dict[str, MergedMap]  # method (or "truth") -> merged map in the first robot's frame
    merged_scores: dict[str, dict[str, float]]
    wall_time_s: float
    notes: list[str] = field(default_factory=list)


def align_pair(
    a: int, b: int, runs: Mapping[int, RobotRun], config: MultiRobotConfig, methods: Sequence[str] = MAP_METHODS
) -> PairResult:
    """Stages 2-3 at the end of the run: the pair's rendezvous fused into one initial alignment (or the one-way
    sightings when none is mutual), refined with the final maps by every method; with the diagnostics
    ``rendezvous_true_poses`` (eqs 9-12 with the true poses) and ``oracle`` (the maps aligned on their true
    landmark identities)."""
    truth = se2.relative_pose(runs[a].start_pose, runs[b].start_pose)
    rdv = rendezvous_events(a, b, runs, config)
    estimates: dict[str, AlignmentEstimate] = {}
    statuses: dict[str, str] = {}
    kind, message = "mutual", ""
    if rdv.events:
        prior = fuse_estimates([e.estimate for e in rdv.events])
        estimates["rendezvous_true_poses"] = fuse_estimates([e.with_true_poses for e in rdv.events])
        statuses["rendezvous_true_poses"] = "diagnostic"
    else:
        try:
            prior = one_way_prior(a, b, runs, config)
        except (InputError, DegenerateGeometryError) as exc:
            return PairResult(a, b, truth, "none", 0, rdv.n_unpaired, {}, {}, str(exc))
        n = len(runs[a].sightings.get(b, [])) + len(runs[b].sightings.get(a, []))
        kind = "one_way"
        message = f"(no sighting pair within {config.pair_tolerance_s} s: {n} one-way sightings)"
    estimates["rendezvous"] = prior
    statuses["rendezvous"] = kind
    ma, mb = runs[a].final_map, runs[b].final_map
    oracle = oracle_alignment(ma, mb, 2)
    if oracle is not None:
        estimates["oracle"] = oracle
        statuses["oracle"] = f"{np.intersect1d(ma.ids, mb.ids).size} common landmarks"
    for name, res in refine(prior, ma, mb, methods, config.alignment, np.random.default_rng(0)).items():
        estimates[name] = res.estimate
        statuses[name] = res.status
    return PairResult(a, b, truth, kind, len(rdv.events), rdv.n_unpaired, estimates, statuses, message)


def run_pipeline(
    robots: Sequence[RobotInput],
    config: MultiRobotConfig,
    fastslam: FastSLAMConfig,
    *,
    methods: Sequence[str] = MAP_METHODS,
    record_path: bool = False,
    progress: Callable[[str], None] | None = None,
) -> FleetResult:
    """The whole pipeline: FastSLAM per robot, every pair aligned at the end of the run (rendezvous, then every
    method of ``methods``), the pose graph over robot frames, the merged maps (in the first robot's frame)."""
    t_start = time.perf_counter()
    say = progress or (lambda _m: None)
    runs = map_robots(robots, fastslam, config, record_path=record_path, progress=progress)
    ids = tuple(r.robot for r in robots)
    pairs: list[PairResult] = []
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            p = align_pair(a, b, runs, config, methods)
            pairs.append(p)
            say(f"pair {a}-{b}: {p.kind}, {p.n_events} events {p.message}")
    fm = merge_fleet_maps(ids, runs, pairs, config)
    return FleetResult(ids, runs, pairs, fm.frames, fm.merged, fm.scores, time.perf_counter() - t_start)


@dataclass(frozen=True)
class RendezvousAlignment:
    """One rendezvous of :func:`align_at_every_rendezvous`: the event (with both filters' estimates and maps) and
    every method's estimate from it."""

    event: RendezvousEvent
    estimates: dict[str, MethodEstimate]

    @property
    def maps(self) -> tuple[LocalMap, LocalMap]:
        """Both robots' weighted maps at the rendezvous."""
        ma, mb = self.event.pose_a.map, self.event.pose_b.map
        assert ma is not None and mb is not None
        return ma, mb


def needs_particles(methods: Sequence[str]) -> bool:
    """Whether ``methods`` hold a ``fused_*`` method, whose calibrated fusion needs the particles at every
    rendezvous (stage 1's ``query_extra=ParticleSample.of``)."""
    return any((METHODS.get(m) or {}).get("fuse", False) for m in methods)


def align_at_every_rendezvous(
    runs: Mapping[int, RobotRun],
    a: int,
    b: int,
    config: MultiRobotConfig,
    methods: Sequence[str],
    rng: np.random.Generator,
) -> list[RendezvousAlignment]:
    """The paper's section IV protocol for a pair: at each rendezvous its own eqs 9-12 estimate, refined by every
    method with the maps of that moment (Fig. 3). ``runs`` from :func:`map_robots` with ``query_map`` (and the
    particles, ``query_extra=ParticleSample.of``, for the calibrated fusion of the ``fused_*`` methods). Returns
    the alignments in time order; ``rng`` is the RANSAC stream."""
    out = []
    for e in rendezvous_events(a, b, runs, config).events:
        ea, eb = e.pose_a, e.pose_b
        if ea.map is None or eb.map is None:
            raise InputError("align_at_every_rendezvous needs the maps at the rendezvous (map_robots, query_map)")
        cal = None
        if isinstance(ea.extra, ParticleSample) and isinstance(eb.extra, ParticleSample):
            cal = Calibration(e.measurement, ea.pose, eb.pose, ea.extra, eb.extra)
        out.append(RendezvousAlignment(e, refine(e.estimate, ea.map, eb.map, methods, config.alignment, rng, cal)))
    return out
