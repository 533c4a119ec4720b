"""Multi-robot alignment on real data: UTIAS MR.CLAM (Leung et al., IJRR 30(8), 2011), all robot pairs.

Each robot builds its FastSLAM 2.0 map (landmarks by barcode, :func:`icpslam.datasets.mrclam.mrclam_log`; local
frame = its first ground-truth pose). A measurement whose barcode is another robot's is a sighting of that robot.
For every pair (a, b):

- ``rendezvous``: a's sightings of b paired in time with b's sightings of a (within ``pair_tolerance_s``,
  :func:`~icpslam.multirobot.rendezvous.pair_measurements`), each pair giving eqs 9-12 with both weighted poses at
  the pair's mean time; all events fused by their covariances. Pairs of robots that never see each other within
  the tolerance fall back to ``one_way``: every sighting (either direction) is one point known in both frames
  (:func:`~icpslam.multirobot.rendezvous.one_way_alignment`), when those points spread enough;
- map alignment from that estimate with the final maps: PLICP (Table I) and the variants;
- N robots: the pairwise PLICP estimates become a pose graph over robot frames (robot 1 fixed); the frames
  merge the five maps into robot 1's frame, scored against ``Landmark_Groundtruth.dat``.

The true transform between two robots' map frames follows from their ground-truth start poses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.mrclam import MrclamDataset, mrclam_log, read_mrclam
from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.models import UnicycleModel
from icpslam.fastslam.run import FastSLAMResult, run_fastslam
from icpslam.geometry import se2
from icpslam.geometry.alignment import rigid_align
from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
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

MAP_METHODS: dict[str, dict[str, Any]] = {
    "plicp": {"method": "point_to_line"},
    "point_to_point": {"method": "point_to_point"},
    "mahalanobis": {"method": "mahalanobis"},
    "ransac_plicp": {"method": "point_to_line", "ransac": True},
    "fused_plicp": {"method": "point_to_line", "fuse": True},
}


class MrclamAlignConfig(Config):
    """Options of the MR.CLAM multi-robot alignment (FastSLAM noise models: :class:`MrclamConfig`)."""

    robots: tuple[int, ...] = cfield((1, 2, 3, 4, 5), "robots to use (1-5)")
    n_particles: int = cfield(100, "FastSLAM particles per robot", "particles", ge=1)
    seed: int = cfield(1, "seed: robot r's filter uses the Generator seeded with (seed, r)", ge=0)
    pair_tolerance_s: float = cfield(
        0.25, "a's sighting of b and b's of a closer in time than this form one rendezvous", "s", ge=0.0
    )
    min_spread_m: float = cfield(0.5, "one-way sightings must spread over at least this to fix a rotation", "m", gt=0)
    alignment: MapAlignmentConfig = cfield(
        MapAlignmentConfig(max_distance_m=1.0),
        "Table I options; MR.CLAM's 15 landmarks stand in 6 clusters (0.18 m apart within one) in 3 m x 9 m, so "
        "the gate b is 1 m here instead of the paper's 2 m",
    )
    merge: MergeConfig = cfield(
        MergeConfig(associate="id", max_distance_m=0.5),
        "landmark association when merging maps: by barcode (MR.CLAM's landmarks are identified); the merged maps "
        "are also scored with the Mahalanobis association for comparison",
    )
    pose_graph_methods: tuple[str, ...] = cfield(
        ("rendezvous", "plicp", "point_to_point"), "pairwise estimates fed to robot-frame pose graphs (one each)"
    )
    pose_graph_robust: str = cfield(
        "dcs", "robust kernel on the inter-robot edges of the pose graph: none, huber, cauchy, dcs"
    )


@dataclass(frozen=True)
class RobotRun:
    robot: int
    t0: float  # absolute time of the log's first grid step, s
    log_t: FloatArray  # (K+1,) absolute grid times
    start_pose: FloatArray
    queries: FastSLAMResult  # the filter's run, with the estimates at the rendezvous steps
    final_map: LocalMap
    sightings: dict[int, list[Sighting]]  # robot seen -> sightings
    n_observations: int
    true_landmarks: FloatArray  # (L, 2) world frame, by landmark id
    true_local: FloatArray  # (K+1, 3) ground-truth poses in the robot's map frame at the grid times


@dataclass(frozen=True)
class PairResult:
    a: int
    b: int
    truth: FloatArray
    kind: str  # "mutual", "one_way" or "none"
    n_events: int
    n_unpaired: int
    estimates: dict[str, AlignmentEstimate]  # method -> estimate (rendezvous and map methods)
    statuses: dict[str, str]
    message: str = ""

    def error(self, method: str) -> FloatArray | None:
        e = self.estimates.get(method)
        return None if e is None else e.error(self.truth)


@dataclass(frozen=True)
class MrclamAlignResult:
    robots: tuple[int, ...]
    runs: dict[int, RobotRun]
    pairs: list[PairResult]
    frames: dict[str, FleetFrames]  # method -> frames
    merged: dict[str, MergedMap]  # method (or "truth") -> merged map in robot 1's frame
    merged_scores: dict[str, dict[str, float]]
    wall_time_s: float
    notes: list[str] = field(default_factory=list)


def _sightings(ds: MrclamDataset, robot: int, t0: float, t1: float) -> dict[int, list[Sighting]]:
    meas = ds.robots[robot].measurements
    meas = meas[np.argsort(meas[:, 0], kind="stable")]
    robot_of_barcode = {ds.barcode_of_subject[r]: r for r in range(1, 6) if r in ds.barcode_of_subject}
    out: dict[int, list[Sighting]] = {}
    for t, bc, r, phi in meas.tolist():
        other = robot_of_barcode.get(int(bc))
        if other is None or other == robot or not (t0 <= t <= t1):
            continue
        out.setdefault(other, []).append(Sighting(float(t), float(r), float(phi)))
    return out


def _step(log_t: FloatArray, t: float) -> int:
    i = int(np.searchsorted(log_t, t))
    if i <= 0:
        return 0
    if i >= log_t.size:
        return int(log_t.size - 1)
    return i if (log_t[i] - t) < (t - log_t[i - 1]) else i - 1


def _needed_times(robot: int, all_sightings: dict[int, dict[int, list[Sighting]]], tol: float) -> list[float]:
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


def run_robots(
    dataset: str | Path,
    config: MrclamAlignConfig | None = None,
    noise: MrclamConfig | None = None,
    fastslam: FastSLAMConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[int, RobotRun]:
    """FastSLAM per robot, with the weighted pose recorded at every time a rendezvous needs it."""
    cfg = config or MrclamAlignConfig()
    nz = noise or MrclamConfig()
    fs_cfg = (fastslam or FastSLAMConfig()).replace(n_particles=cfg.n_particles)
    say = progress or (lambda _m: None)
    robots = tuple(int(r) for r in cfg.robots)
    if len(robots) < 2:
        raise InputError(f"multi-robot alignment needs at least two robots, got {list(robots)}")
    ds = read_mrclam(dataset, list(robots))
    sig_r, sig_phi = nz.sigma_range_m, math.radians(nz.sigma_bearing_deg)
    logs, spans = {}, {}
    for r in robots:
        log, _ = mrclam_log(ds, r, nz.duration_s)
        t0 = float(np.min(ds.robots[r].odometry[:, 0]))
        logs[r] = log
        spans[r] = (t0, t0 + float(log.t[-1]))
    sightings = {r: _sightings(ds, r, *spans[r]) for r in robots}
    runs: dict[int, RobotRun] = {}
    motion = UnicycleModel(nz.sigma_v, nz.sigma_w)
    for r in robots:
        log = logs[r]
        abs_t = log.t + spans[r][0]
        steps = sorted({_step(abs_t, t) for t in _needed_times(r, sightings, cfg.pair_tolerance_s)})
        say(f"robot {r}: FastSLAM over {log.n_steps} steps, {log.n_scans} scans, {len(steps)} rendezvous queries")
        q = run_fastslam(
            log, fs_cfg, motion, sig_r, sig_phi, np.random.default_rng([cfg.seed, r]), query_steps=steps,
            query_map=False, record_path=False,
        )  # fmt: skip
        assert log.true_poses is not None
        true_local = se2.to_xytheta(se2.inverse(se2.from_xytheta(log.start_pose)) @ se2.from_xytheta(log.true_poses))
        runs[r] = RobotRun(
            r, spans[r][0], abs_t, log.start_pose, q, q.final.map, sightings[r], int(log.z.shape[0]), ds.landmarks,
            true_local,
        )  # fmt: skip
    return runs


def run_mrclam_alignment(
    dataset: str | Path,
    config: MrclamAlignConfig | None = None,
    noise: MrclamConfig | None = None,
    fastslam: FastSLAMConfig | None = None,
    progress: Callable[[str], None] | None = None,
    runs: dict[int, RobotRun] | None = None,
) -> MrclamAlignResult:
    """FastSLAM per robot (or the given ``runs``), every pair aligned by rendezvous and by map alignment, the pose
    graph over robot frames, the merged map."""
    t_start = time.perf_counter()
    cfg = config or MrclamAlignConfig()
    nz = noise or MrclamConfig()
    say = progress or (lambda _m: None)
    if runs is None:
        runs = run_robots(dataset, cfg, nz, fastslam, progress)
    robots = tuple(int(r) for r in cfg.robots)
    sig_r, sig_phi = nz.sigma_range_m, math.radians(nz.sigma_bearing_deg)

    def pose(r: int, t: float) -> tuple[FloatArray, FloatArray]:
        e = runs[r].queries.at(_step(runs[r].log_t, t))
        return e.pose, e.pose_cov

    pairs: list[PairResult] = []
    for i, a in enumerate(robots):
        for b in robots[i + 1 :]:
            pairs.append(_align_pair(a, b, runs, pose, cfg, sig_r, sig_phi))
            p = pairs[-1]
            say(f"pair {a}-{b}: {p.kind}, {p.n_events} events {p.message}")
    frames: dict[str, FleetFrames] = {}
    merged: dict[str, MergedMap] = {}
    scores: dict[str, dict[str, float]] = {}
    maps = {r: runs[r].final_map for r in robots}
    for method in cfg.pose_graph_methods:
        pw = [PairwiseEstimate(p.a, p.b, p.estimates[method]) for p in pairs if method in p.estimates]
        ff = fleet_frames(robots, pw, robots[0], robust=cfg.pose_graph_robust)
        frames[method] = ff
        merged[method] = merge_fleet(maps, ff, cfg.merge)
    true_frames = {
        r: AlignmentEstimate(se2.relative_pose(runs[robots[0]].start_pose, runs[r].start_pose), np.zeros((3, 3)))
        for r in robots
    }
    frames["truth"] = FleetFrames(robots[0], true_frames, (), 0.0, 0)
    merged["truth"] = merge_fleet(maps, frames["truth"], cfg.merge)
    if cfg.merge.associate != "mahalanobis":  # what the association by position alone gives, for comparison
        by_position = cfg.merge.replace(associate="mahalanobis")
        for k in list(merged):
            merged[f"{k}_mahalanobis_association"] = merge_fleet(maps, frames[k], by_position)
    truth_lm = runs[robots[0]].true_landmarks
    for k, mm in merged.items():
        scores[k] = merged_map_scores(mm, runs[robots[0]].start_pose, truth_lm)
    return MrclamAlignResult(robots, runs, pairs, frames, merged, scores, time.perf_counter() - t_start)


def _align_pair(
    a: int,
    b: int,
    runs: dict[int, RobotRun],
    pose: Callable[[int, float], tuple[FloatArray, FloatArray]],
    cfg: MrclamAlignConfig,
    sig_r: float,
    sig_phi: float,
) -> PairResult:
    truth = se2.relative_pose(runs[a].start_pose, runs[b].start_pose)
    ab = runs[a].sightings.get(b, [])
    ba = runs[b].sightings.get(a, [])
    pairing = pair_measurements([s.t for s in ab], [s.t for s in ba], cfg.pair_tolerance_s)
    estimates: dict[str, AlignmentEstimate] = {}
    statuses: dict[str, str] = {}
    events, events_gt = [], []
    for i, j, _ in pairing.pairs:
        s1, s2 = ab[i], ba[j]
        tm = 0.5 * (s1.t + s2.t)
        (pa, ca), (pb, cb) = pose(a, tm), pose(b, tm)
        m = RendezvousMeasurement(s1.r, s1.phi, s2.r, s2.phi, sig_r, sig_phi, sig_r, sig_phi, tm)
        events.append(rendezvous_transform(pa, pb, m, ca, cb))
        # diagnostic: the same measurements with the ground-truth poses (what eqs 9-12 give with perfect maps)
        ga, gb = (runs[r].true_local[_step(runs[r].log_t, tm)] for r in (a, b))
        events_gt.append(rendezvous_transform(ga, gb, m, np.eye(3) * 1e-4, np.eye(3) * 1e-4))
    kind, message = "mutual", ""
    n_unpaired = len(pairing.unpaired_ab) + len(pairing.unpaired_ba)
    if events:
        prior = fuse_estimates(events)
        estimates["rendezvous_true_poses"] = fuse_estimates(events_gt)
        statuses["rendezvous_true_poses"] = "diagnostic"
    else:
        pts_a, pts_b, cov_a, cov_b = [], [], [], []
        for s in ab:
            (pa, ca), (pb, cb) = pose(a, s.t), pose(b, s.t)
            pts_a.append(sighting_point(pa, s.r, s.phi))
            cov_a.append(sighting_point_cov(pa, ca, s.r, s.phi, sig_r, sig_phi))
            pts_b.append(pb[:2])
            cov_b.append(cb[:2, :2])
        for s in ba:
            (pa, ca), (pb, cb) = pose(a, s.t), pose(b, s.t)
            pts_b.append(sighting_point(pb, s.r, s.phi))
            cov_b.append(sighting_point_cov(pb, cb, s.r, s.phi, sig_r, sig_phi))
            pts_a.append(pa[:2])
            cov_a.append(ca[:2, :2])
        if not pts_a:
            return PairResult(a, b, truth, "none", 0, n_unpaired, {}, {}, "the robots never observed each other")
        try:
            floor = np.eye(2) * 1e-6
            prior = one_way_alignment(pts_a, pts_b, np.array(cov_a) + floor, np.array(cov_b) + floor, cfg.min_spread_m)
        except DegenerateGeometryError as exc:
            return PairResult(a, b, truth, "none", 0, n_unpaired, {}, {}, str(exc))
        kind = "one_way"
        message = f"(no sighting pair within {cfg.pair_tolerance_s} s: {len(pts_a)} one-way sightings)"
    estimates["rendezvous"] = prior
    statuses["rendezvous"] = kind
    ma, mb = runs[a].final_map, runs[b].final_map
    _, ia, ib = np.intersect1d(ma.ids, mb.ids, return_indices=True)
    if ia.size >= 2:  # diagnostic: the maps aligned on their true landmark identities
        estimates["oracle"] = AlignmentEstimate.from_matrix(rigid_align(mb.means[ib], ma.means[ia]))
        statuses["oracle"] = f"{ia.size} common landmarks"
    for name, opts in MAP_METHODS.items():
        res = align_maps(
            runs[a].final_map, runs[b].final_map, prior, cfg.alignment.replace(**opts), rng=np.random.default_rng(0)
        )
        estimates[name] = res.estimate
        statuses[name] = res.status
    return PairResult(a, b, truth, kind, len(events), n_unpaired, estimates, statuses, message)


def merged_map_scores(merged: MergedMap, T_world_ref: FloatArray, truth: FloatArray) -> dict[str, float]:
    """RMSE of the merged map against the true landmarks (world frame), each merged landmark scored against the
    true position of the landmark id most of its sources carry; counts of wrong merges and duplicates."""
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
    return {
        "landmark_rmse_m": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
        "landmark_median_error_m": float(np.median(e)) if e.size else float("nan"),
        "n_landmarks": float(len(merged)),
        "n_distinct_ids": float(n_ids),
        "n_duplicates": float(len(ids) - n_ids),
        "n_wrong_merges": float(wrong),
    }


def result_metrics(res: MrclamAlignResult) -> dict[str, Any]:
    out: dict[str, Any] = {"wall_time_s": res.wall_time_s}
    for p in res.pairs:
        key = f"pair{p.a}{p.b}"
        out[f"{key}_kind"] = p.kind
        out[f"{key}_events"] = p.n_events
        for m in p.estimates:
            e = p.error(m)
            assert e is not None
            out[f"{key}_{m}_error_m"] = float(np.hypot(e[0], e[1]))
            out[f"{key}_{m}_error_rad"] = float(abs(e[2]))
            out[f"{key}_{m}_status"] = p.statuses.get(m, "")
    for method, ff in res.frames.items():
        if method == "truth":
            continue
        for p in res.pairs:
            if p.a in ff.frames and p.b in ff.frames:
                e = ff.relative(p.a, p.b).error(p.truth)
                out[f"graph_{method}_pair{p.a}{p.b}_error_m"] = float(np.hypot(e[0], e[1]))
                out[f"graph_{method}_pair{p.a}{p.b}_error_rad"] = float(abs(e[2]))
        out[f"graph_{method}_unconnected"] = list(ff.unconnected)
    for k, sc in res.merged_scores.items():
        for name, v in sc.items():
            out[f"merged_{k}_{name}"] = v
    return out


def pairs_markdown(res: MrclamAlignResult) -> str:
    methods = ["rendezvous", *MAP_METHODS, "oracle", "rendezvous_true_poses"]
    graphs = [g for g in res.frames if g != "truth"]
    lines = [
        "| pair | rendezvous from | events | " + " | ".join(f"{m} (m, deg)" for m in methods)
        + " | pose graph: rendezvous | pose graph: plicp |",
        "|---|---|---|" + "---|" * (len(methods) + 2),
    ]  # fmt: skip
    for p in res.pairs:
        cells = []
        for m in methods:
            e = p.error(m)
            cells.append("-" if e is None else f"{math.hypot(e[0], e[1]):.2f}, {math.degrees(abs(e[2])):.1f}")
        for g in graphs:
            ff = res.frames.get(g)
            if ff is None or p.a not in ff.frames or p.b not in ff.frames:
                cells.append("-")
                continue
            e = ff.relative(p.a, p.b).error(p.truth)
            cells.append(f"{math.hypot(e[0], e[1]):.2f}, {math.degrees(abs(e[2])):.1f}")
        lines.append(f"| {p.a}-{p.b} | {p.kind} | {p.n_events} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| merged map (robot 1's frame) | landmark RMSE (m) | median (m) | landmarks | distinct ids | duplicates "
        "| wrong merges |",
        "|---|---|---|---|---|---|---|",
    ]
    for k, sc in res.merged_scores.items():
        lines.append(
            f"| frames from {k} | {sc['landmark_rmse_m']:.3f} | {sc['landmark_median_error_m']:.3f} "
            f"| {sc['n_landmarks']:.0f} | {sc['n_distinct_ids']:.0f} | {sc['n_duplicates']:.0f} "
            f"| {sc['n_wrong_merges']:.0f} |"
        )
    return "\n".join(lines) + "\n"
