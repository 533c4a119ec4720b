"""The 2D ICP-SLAM pipeline: front end, keyframes, loop closure, incremental pose-graph optimization, grid.

Per scan (the paper's Fig. 3 loop, extended with a back end):

1. the scan's usable returns in ``base_link`` (:mod:`icpslam.slam2d.scan`);
2. the front end predicts ``T_map_base`` from odometry (or constant velocity) and matches the scan against the
   local submap (:mod:`icpslam.slam2d.frontend`), falling back to the prediction where the match is weak;
3. if the keyframe rule fires (distance, rotation, time: :mod:`icpslam.slam2d.keyframes`) the scan becomes a node
   of the pose graph, joined to the previous keyframe by the front end's relative pose; loop closure looks for
   older keyframes near it (:mod:`icpslam.slam2d.loop_closure`); when it finds some, the graph is updated
   incrementally (ISAM2, through :class:`icpslam.posegraph.optimizer.IncrementalOptimizer`) and the front end moves
   to the corrected map (the ``map -> odom`` correction changes);
4. at the end one batch optimization polishes the graph, every scan's pose is re-expressed from the optimized
   keyframes around it, and the occupancy grid (eqs 12-15) is rebuilt from the optimized poses.

Every scan gets a pose: a scan between keyframes a and b keeps its front-end pose relative to both, and its
final pose is the interpolation (by time) of the two (``T_a^opt (T_a^-1 T_s)`` and ``T_b^opt (T_b^-1 T_s)``).
The ``map -> odom`` correction of a scan is ``T_map_odom = T_map_base T_odom_base^-1``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.laserscan import Laser2DLog
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.consistency import MapCheck, MapCheckConfig, map_self_check
from icpslam.mapping.grid import OccupancyGridConfig
from icpslam.mapping.map2d import MapResult, build_map
from icpslam.posegraph.graph import Edge, EdgeKind, PoseGraph
from icpslam.posegraph.optimizer import GtsamOptimizer, IncrementalOptimizer, OptimizerConfig, optimize_pruned
from icpslam.slam2d.frontend import Frontend, FrontendConfig, FrontendStep
from icpslam.slam2d.keyframes import KeyframeConfig, KeyframeSelector
from icpslam.slam2d.loop_closure import (
    LoopCandidate2D,
    LoopCloser,
    LoopClosure2DConfig,
    RelativeUncertainty,
    cycle_matrix,
    edge_information,
)
from icpslam.slam2d.scan import ScanFilterConfig, scan_points

FloatArray = NDArray[np.float64]

Mode = Literal["full", "frontend", "scan_to_scan", "odometry"]


def default_optimizer() -> OptimizerConfig:
    """Cauchy kernel on loop edges (a false loop's influence falls off); the batch polish starts from the
    incremental estimate."""
    return OptimizerConfig(robust="cauchy", init="file", max_iterations=50)


class BackendConfig(Config):
    """The pose graph: edge uncertainty and optimization."""

    optimizer: OptimizerConfig = cfield(default_optimizer(), "Pose-graph optimizer (GTSAM, see docs/pose-graph.md)")
    covariance_scale: float = cfield(
        10.0, "Sequential edge covariance = scale * registration covariance + floor^2", "-", gt=0
    )
    sigma_floor_xy: float = cfield(0.01, "Floor of a sequential edge's standard deviation in x and y", "m", gt=0)
    sigma_floor_theta: float = cfield(
        np.deg2rad(0.25), "Floor of a sequential edge's standard deviation in theta", "rad", gt=0
    )
    fallback_sigma_per_m: float = cfield(
        0.1,
        "Where the front end fell back to the prediction between two keyframes, the edge also gets this much "
        "standard deviation per metre travelled (x, y) and per radian turned (theta)",
        "m/m",
        gt=0,
    )
    update_iterations: int = cfield(3, "ISAM2 steps after loop closures are added", "steps", ge=1)
    update_every: int = cfield(25, "ISAM2 update at least every this many keyframes", "keyframes", ge=1)
    defer_chi2: float = cfield(
        1.0,
        "A new loop edge whose chi^2 at the current estimate is below this (it agrees with the map within its "
        "covariance: revisiting a mapped place) does not trigger an ISAM2 update at once; such edges wait for the next "
        "one, at most defer_keyframes keyframes",
        "chi^2",
        ge=0,
    )
    defer_keyframes: int = cfield(
        5, "Most keyframes loop edges that agree with the map wait for their ISAM2 update", "keyframes", ge=0
    )
    final_batch: bool = cfield(True, "Polish the whole graph with one batch optimization at the end")
    prune_chi2: float = cfield(
        16.27,
        "After the batch optimization, loop edges whose chi^2 at the solution exceeds this (the 99.9 % chi-square "
        "quantile of 3 degrees of freedom: a measurement the map disagrees with beyond its covariance) are removed "
        "and the graph is solved again",
        "chi^2",
        gt=0,
    )
    prune_rounds: int = cfield(
        3, "Removal rounds after the batch optimization (0: keep every loop edge)", "rounds", ge=0
    )


class Slam2DConfig(Config):
    """Every option of the 2D pipeline (one default for all datasets)."""

    mode: Mode = cfield(
        "full",
        "full (submap front end + loop closure), frontend (no loop closure), scan_to_scan (the paper's method: "
        "each scan matched against the previous one, no loop closure), odometry (no matching)",
    )
    scan: ScanFilterConfig = cfield(ScanFilterConfig(), "Which returns are used")
    frontend: FrontendConfig = cfield(FrontendConfig(), "Prediction and scan-to-submap matching")
    keyframes: KeyframeConfig = cfield(KeyframeConfig(), "Keyframe thresholds")
    loop: LoopClosure2DConfig = cfield(LoopClosure2DConfig(), "Loop closure")
    backend: BackendConfig = cfield(BackendConfig(), "Pose graph")
    grid: OccupancyGridConfig = cfield(OccupancyGridConfig(), "Occupancy grid rebuilt from the optimized poses")
    map_scans: Literal["keyframes", "all"] = cfield(
        "keyframes", "Scans integrated into the final grid: the keyframes (fast) or every scan"
    )
    check: MapCheckConfig = cfield(
        MapCheckConfig(), "Self-check of the final grid: the scans that built it, checked against it"
    )


@dataclass
class Slam2DResult:
    """Everything a run produced (the command writes it to files)."""

    stamps: FloatArray
    poses: FloatArray
    """(N, 3) final T_map_base of every scan."""
    frontend_poses: FloatArray
    """(N, 3) T_map_base as the front end had it when the scan arrived (before later corrections)."""
    odometry: FloatArray | None
    """(N, 3) T_odom_base per scan, None when the log has none."""
    outcomes: list[str]
    keyframe_scans: list[int]
    """Scan index of every keyframe (node id = position in this list)."""
    graph: PoseGraph
    candidates: list[LoopCandidate2D]
    log: list[str]
    timings: dict[str, float]
    config: Slam2DConfig
    map: MapResult | None = None
    """The occupancy grid rebuilt from the final poses (``map_scans``); None before :func:`run_slam2d` builds it."""
    map_check: MapCheck | None = None
    """The self-check of ``map`` (None when disabled)."""

    def map_poses(self) -> FloatArray:
        """(N, 3) the poses the final grid integrates: every scan's, or NaN except at keyframes (``map_scans``)."""
        poses = self.poses.copy()
        if self.config.map_scans == "keyframes" and self.keyframe_scans:
            keep = np.zeros(len(poses), dtype=bool)
            keep[np.asarray(self.keyframe_scans)] = True
            poses[~keep] = np.nan
        return poses

    @property
    def keyframe_poses(self) -> FloatArray:
        return self.poses[np.asarray(self.keyframe_scans, dtype=np.int64)] if self.keyframe_scans else np.zeros((0, 3))

    def map_odom(self) -> FloatArray | None:
        """(N, 3) the map -> odom correction T_map_odom = T_map_base T_odom_base^-1 per scan."""
        if self.odometry is None:
            return None
        return se2.to_xytheta(se2.from_xytheta(self.poses) @ se2.inverse(se2.from_xytheta(self.odometry)))

    def metrics(self) -> dict[str, Any]:
        counts: dict[str, int] = {}
        for o in self.outcomes:
            counts[o] = counts.get(o, 0) + 1
        acc = sum(c.accepted for c in self.candidates)
        m: dict[str, Any] = {
            "scans": len(self.outcomes),
            "keyframes": len(self.keyframe_scans),
            "loop_candidates": len(self.candidates),
            "loop_closures_accepted": acc,
            "loop_edges_removed": sum(c.status == "removed" for c in self.candidates),
            "graph_edges": len(self.graph.edges),
        }
        for k, v in sorted(counts.items()):
            m[f"frontend_{k}"] = v
        gates: dict[str, int] = {}
        for c in self.candidates:
            if c.status == "rejected":
                key = c.gate.split(" (")[0].replace(" ", "_")
                gates[key] = gates.get(key, 0) + 1
        for k, v in sorted(gates.items()):
            m[f"loop_rejected_{k}"] = v
        for name, seconds in self.timings.items():
            m[f"time_{name}_s"] = seconds
        duration = float(np.ptp(self.stamps)) if self.stamps.size else 0.0
        m["log_duration_s"] = duration
        total = self.timings.get("total", float("nan"))
        m["real_time_factor"] = duration / total if total > 0 else float("nan")
        m["scans_per_s"] = len(self.outcomes) / total if total > 0 else float("nan")
        if self.stamps.size > 1:
            m["path_length_m"] = float(np.hypot(*np.diff(self.poses[:, :2], axis=0).T).sum())
        if self.map_check is not None:
            m.update(self.map_check.metrics())
        return m


@dataclass
class _ScanRecord:
    kf_prev: int = -1
    rel_prev: FloatArray = field(default_factory=lambda: np.zeros(3))
    kf_next: int = -1
    rel_next: FloatArray = field(default_factory=lambda: np.zeros(3))


class Slam2D:
    """The pipeline as an object: feed scans with :meth:`process`, then :meth:`finish`."""

    def __init__(self, config: Slam2DConfig | None = None, has_odometry: bool = True) -> None:
        self.config = cfg = config or Slam2DConfig()
        fcfg = cfg.frontend
        if cfg.mode == "scan_to_scan":
            fcfg = fcfg.replace(target="previous_scan")
        if not has_odometry and fcfg.motion_model == "odometry":
            raise InputError("motion_model=odometry but the log has no odometry (use auto or constant_velocity)")
        self.frontend = Frontend(fcfg)
        self.selector = KeyframeSelector(cfg.keyframes)
        self.closer = LoopCloser(cfg.loop)
        self.solver = IncrementalOptimizer(2, cfg.backend.optimizer)
        self.kf_poses: dict[int, FloatArray] = {}
        self._positions = np.zeros((64, 2))  # kf_poses' (x, y) as an array (rows 0..k), for the loop search
        self.kf_clouds: dict[int, FloatArray] = {}
        self.kf_sensors: dict[int, FloatArray] = {}
        """Laser position in the base frame of each keyframe (the origin of its beams)."""
        self.kf_scans: list[int] = []
        self.kf_stamps: list[float] = []
        self.kf_travel: list[float] = []
        self.records: list[_ScanRecord] = []
        self.fe_poses: list[FloatArray] = []
        self.odom: list[FloatArray | None] = []
        self.stamps: list[float] = []
        self.outcomes: list[str] = []
        self.candidates: list[LoopCandidate2D] = []
        self.log: list[str] = []
        self.uncertainty = RelativeUncertainty()
        self._last_loop_kf = -(10**9)  # newest keyframe with an accepted loop edge
        self._pending: list[int] = []  # indices into self.candidates: verified, awaiting confirmation
        self._since_kf: list[int] = []
        self._fallback_since_kf = False
        self._pending_update = 0
        self._loops_pending = 0
        self._loops_urgent = False  # a pending loop disagrees with the current estimate: update at once
        self._last_update_kf = 0
        self.timings = {"frontend": 0.0, "loop_closure": 0.0, "optimization": 0.0}

    # ------------------------------------------------------------------ per scan
    def process(self, index: int, scan: Any) -> FrontendStep:
        cfg = self.config
        sp = scan_points(scan, index, cfg.scan)
        t0 = time.perf_counter()
        if cfg.mode == "odometry":
            if scan.odom_pose is None:
                raise InputError(f"scan {index}: mode odometry needs odometry")
            step = FrontendStep(scan.odom_pose.copy(), scan.odom_pose.copy(), "odometry")
            self.frontend.pose = step.pose
        else:
            step = self.frontend.step(sp.points, scan.odom_pose, sp.stamp, self.kf_poses, cfg.scan.min_points)
        self.timings["frontend"] += time.perf_counter() - t0
        if step.outcome == "fallback":
            self._fallback_since_kf = True
            self.log.append(f"scan {index} (t={sp.stamp:.3f}): front end fell back to the prediction: {step.reason}")
        elif step.outcome == "degenerate":
            self._fallback_since_kf = True
            self.log.append(f"scan {index} (t={sp.stamp:.3f}): degenerate match, {step.reason}")
        self.fe_poses.append(step.pose.copy())
        self.odom.append(None if scan.odom_pose is None else np.asarray(scan.odom_pose, dtype=float))
        self.stamps.append(sp.stamp)
        self.outcomes.append(step.outcome)
        self.records.append(_ScanRecord())
        if cfg.mode != "odometry" and (self.selector.due(step.pose, sp.stamp) or not self.kf_scans):
            if len(sp) >= cfg.scan.min_points or not self.kf_scans:
                self._new_keyframe(index, sp.points, step, np.asarray(scan.T_base_laser, dtype=float)[:2])
        if self.kf_scans:
            k = len(self.kf_scans) - 1
            rec = self.records[index]
            rec.kf_prev = k
            assert self.frontend.pose is not None
            rec.rel_prev = se2.relative_one(self.kf_poses[k], self.frontend.pose)
            if self.kf_scans[k] != index:
                self._since_kf.append(index)
        return step

    # ------------------------------------------------------------------ keyframes
    def _new_keyframe(self, index: int, points: FloatArray, step: FrontendStep, sensor: FloatArray) -> None:
        cfg = self.config
        k = len(self.kf_scans)
        pose = step.pose.copy()
        # scans since the previous keyframe learn their pose relative to this one (same front-end frame)
        for s in self._since_kf:
            rec = self.records[s]
            rec.kf_next = k
            rec.rel_next = se2.relative_one(pose, self.fe_poses_current(s))
        self._since_kf = []
        self.kf_scans.append(index)
        self.kf_stamps.append(self.stamps[index])
        self.kf_clouds[k] = points
        self.kf_sensors[k] = sensor
        if k == 0:
            self.kf_travel.append(0.0)
            self.solver.add_node(k, pose, stamp=self.stamps[index], payload=index)
            self.solver.add_prior(k, pose, np.eye(3) * 1e6)
            self._pending_update += 1
        else:
            prev = self.kf_poses[k - 1]
            z = se2.relative_one(prev, pose)
            dist = float(np.hypot(z[0], z[1]))
            self.kf_travel.append(self.kf_travel[-1] + dist)
            bc = cfg.backend
            info = edge_information(step.covariance, bc.covariance_scale, bc.sigma_floor_xy, bc.sigma_floor_theta)
            if self._fallback_since_kf or step.outcome in ("fallback", "degenerate", "odometry"):
                extra = np.diag(
                    [(bc.fallback_sigma_per_m * dist) ** 2] * 2 + [(bc.fallback_sigma_per_m * abs(z[2])) ** 2]
                )
                info = np.linalg.inv(np.linalg.inv(info) + extra)
                info = 0.5 * (info + info.T)
            self.uncertainty.add_edge(np.asarray(np.linalg.inv(info), dtype=np.float64))
            self.solver.add_node(k, pose, stamp=self.stamps[index], payload=index)
            self.solver.add_edge(k - 1, k, z, info, kind=EdgeKind.ODOMETRY)
            self._pending_update += 1
        self._fallback_since_kf = False
        self._set_pose(k, pose)
        self.frontend.add_keyframe(k, points)
        self.selector.mark(pose, self.stamps[index])
        if cfg.mode == "full" and cfg.loop.enabled and k > 0 and k - self._last_loop_kf > cfg.loop.skip_after_accept:
            t0 = time.perf_counter()
            self._close_loops(k)
            self.timings["loop_closure"] += time.perf_counter() - t0
        bc = cfg.backend
        deferred_too_long = self._loops_pending and k - self._last_update_kf >= bc.defer_keyframes
        if self._loops_urgent or deferred_too_long or self._pending_update >= bc.update_every:
            t0 = time.perf_counter()
            self._update()
            self.timings["optimization"] += time.perf_counter() - t0

    def _set_pose(self, k: int, pose: FloatArray) -> None:
        """Keyframe k's estimate, in kf_poses and in the positions array."""
        self.kf_poses[k] = pose
        if k >= self._positions.shape[0]:
            grown = np.zeros((2 * self._positions.shape[0], 2))
            grown[: self._positions.shape[0]] = self._positions
            self._positions = grown
        self._positions[k] = pose[:2]

    def fe_poses_current(self, s: int) -> FloatArray:
        """Front-end pose of scan s in the current map frame (relative to its keyframe)."""
        rec = self.records[s]
        return se2.compose_one(self.kf_poses[rec.kf_prev], rec.rel_prev)

    def _close_loops(self, k: int) -> None:
        cfg = self.config.loop
        P = self._positions[: k + 1]
        travel = np.asarray(self.kf_travel)
        # verified loops that waited too long for a confirmation are rejected
        for idx in [i for i in self._pending if k - self.candidates[i].current > cfg.confirm_window]:
            self._pending.remove(idx)
            c = replace(self.candidates[idx], status="rejected", gate="unconfirmed")
            self.candidates[idx] = c
            self.log.append(
                f"loop kf {c.current} -> kf {c.candidate}: rejected (unconfirmed within {cfg.confirm_window} keyframes)"
            )
        for j, dist, radius, angular in self.closer.candidates(P, travel, self.uncertainty):
            cand = self.closer.verify(
                k, j, dist, radius, angular, self.kf_clouds, self.kf_poses, P, sensors=self.kf_sensors, travel=travel
            )
            if not cand.accepted:
                self.candidates.append(cand)
                self.log.append(cand.describe())
                continue
            if not cfg.confirm:
                self.candidates.append(cand)
                self.log.append(cand.describe())
                self._add_loop(cand)
                continue
            partner = self._confirming(cand)
            if partner is None:
                pending = replace(cand, status="verified", gate="awaiting confirmation")
                self.candidates.append(pending)
                self._pending.append(len(self.candidates) - 1)
                self.log.append(pending.describe())
                continue
            self.candidates.append(cand)
            self.log.append(cand.describe() + f"; confirmed by kf {partner.current} -> kf {partner.candidate}")
            self._add_loop(cand)
            for idx in list(self._pending):
                other = self.candidates[idx]
                if self._agree(cand, other):
                    self._pending.remove(idx)
                    self.candidates[idx] = replace(other, status="accepted", gate="")
                    self.log.append(
                        f"loop kf {other.current} -> kf {other.candidate}: accepted (confirmed by kf "
                        f"{cand.current} -> kf {cand.candidate})"
                    )
                    self._add_loop(self.candidates[idx])

    def _agree(self, a: LoopCandidate2D, b: LoopCandidate2D) -> bool:
        cfg = self.config.loop
        if a.measurement is None or b.measurement is None or (a.current, a.candidate) == (b.current, b.candidate):
            return False
        T_ja_jb = se2.relative_one(self.kf_poses[a.candidate], self.kf_poses[b.candidate])
        T_ca_cb = se2.relative_one(self.kf_poses[a.current], self.kf_poses[b.current])
        E = cycle_matrix(a.measurement, b.measurement, T_ja_jb, T_ca_cb)
        e = np.array([E[0, 2], E[1, 2], np.arctan2(E[1, 0], E[0, 0])])
        # Directions a degenerate loop cannot see are not checked: a's weak directions are in a's measurement
        # frame (c_a), b's in c_b; the cycle error is in j_a's frame.
        weak = []
        for cand, T_ja_c in ((a, a.measurement), (b, se2.compose_one(T_ja_jb, b.measurement))):
            if cand.weak is not None:
                c, s = np.cos(T_ja_c[2]), np.sin(T_ja_c[2])
                for w in cand.weak:
                    weak.append([c * w[0] - s * w[1], s * w[0] + c * w[1], w[2]])
        if weak:
            Q, _ = np.linalg.qr(np.array(weak).T)
            e = e - Q @ (Q.T @ e)
        return bool(np.hypot(e[0], e[1]) <= cfg.confirm_translation and abs(e[2]) <= cfg.confirm_rotation)

    def _confirming(self, cand: LoopCandidate2D) -> LoopCandidate2D | None:
        """A pending or accepted recent loop that agrees with ``cand`` (None if there is none)."""
        cfg = self.config.loop
        for other in reversed(self.candidates):
            if cand.current - other.current > cfg.confirm_window:
                break
            if other.status in ("accepted", "verified") and self._agree(cand, other):
                return other
        return None

    def _add_loop(self, cand: LoopCandidate2D) -> None:
        assert cand.measurement is not None and cand.information is not None
        self.solver.add_edge(cand.candidate, cand.current, cand.measurement, cand.information, kind=EdgeKind.LOOP)
        self.uncertainty.add_loop(
            cand.candidate, cand.current, np.asarray(np.linalg.inv(cand.information), dtype=np.float64)
        )
        self._loops_pending += 1
        self._last_loop_kf = max(self._last_loop_kf, cand.current)
        # How far the map is from this measurement (the edge's error Z^-1 T_j^-1 T_c, weighted by its information):
        # far means update now.
        T_j_c = se2.relative_one(self.kf_poses[cand.candidate], self.kf_poses[cand.current])
        e = se2.relative_one(cand.measurement, T_j_c)
        if float(e @ cand.information @ e) > self.config.backend.defer_chi2:
            self._loops_urgent = True

    def _update(self) -> None:
        cfg = self.config
        iters = cfg.backend.update_iterations if self._loops_pending else 1
        k = len(self.kf_scans) - 1
        old = self.kf_poses[k].copy()
        loops = self._loops_pending > 0
        self.solver.update(iterations=iters)
        if loops:
            est = self.solver.estimate
            self.kf_poses.update(est)
            ids = np.fromiter(est.keys(), dtype=np.int64, count=len(est))
            self._positions[ids] = np.array(list(est.values()))[:, :2]
        else:
            # Without new loop edges the graph is a chain whose new nodes sit at their initial guesses: only the
            # newest pose is read (cheap), older ones keep their values.
            self._set_pose(k, np.array(self.solver.pose(k), dtype=float))
        self._loops_pending = 0
        self._loops_urgent = False
        self._pending_update = 0
        self._last_update_kf = k
        correction = se2.from_xytheta(self.kf_poses[k]) @ se2.inverse(se2.from_xytheta(old))
        if np.abs(se2.to_xytheta(correction)).max() > 1e-9:
            self.frontend.correct(correction)
            self.selector.shift(correction)
        else:
            self.frontend.submap.invalidate()

    def _mark_removed(self, edges: tuple[Edge, ...], chi2: tuple[float, ...]) -> None:
        """Loop candidates whose edges the back end removed get status ``removed`` (and a log line each)."""
        by_pair = {(c.candidate, c.current): n for n, c in enumerate(self.candidates) if c.accepted}
        for e, c2 in zip(edges, chi2, strict=True):
            n = by_pair.get((e.i, e.j))
            if n is None:
                continue
            c = self.candidates[n]
            self.candidates[n] = replace(c, status="removed", gate=f"inconsistent after optimization, chi2 {c2:.1f}")
            self.log.append(
                f"loop kf {c.current} -> kf {c.candidate}: removed by the back end (chi2 {c2:.1f} at the batch "
                f"solution > {self.config.backend.prune_chi2:g})"
            )

    # ------------------------------------------------------------------ end
    def finish(self) -> tuple[FloatArray, PoseGraph]:
        """Final optimization; returns (N, 3) final poses of every scan and the optimized graph."""
        cfg = self.config
        n = len(self.records)
        if n == 0:
            raise InputError("no scans were processed")
        if cfg.mode == "odometry":
            return np.array(self.fe_poses), PoseGraph(2)
        for idx in self._pending:
            c = replace(self.candidates[idx], status="rejected", gate="unconfirmed")
            self.candidates[idx] = c
            self.log.append(f"loop kf {c.current} -> kf {c.candidate}: rejected (unconfirmed at the end of the log)")
        self._pending = []
        t0 = time.perf_counter()
        self._update()
        graph = self.solver.current_graph()
        if cfg.backend.final_batch and any(e.kind is EdgeKind.LOOP for e in graph.edges):
            bc = cfg.backend
            pr = optimize_pruned(
                GtsamOptimizer(bc.optimizer),
                graph,
                bc.prune_chi2,
                rounds=bc.prune_rounds,
                initial=self.solver.estimate,
            )
            res, graph = pr.result, pr.graph
            self._mark_removed(pr.removed, pr.removed_chi2)
            self.log.append(
                f"batch optimization: chi2 {res.initial_chi2:.4g} -> {res.final_chi2:.4g} in {res.iterations} "
                f"iterations, {int(np.sum(res.edge_weights < 0.5))} edges down-weighted by the kernel; "
                f"{len(pr.removed)} loop edges removed (chi2 > {bc.prune_chi2:g} at the solution) in {pr.rounds} rounds"
            )
        self.timings["optimization"] += time.perf_counter() - t0
        opt = np.array([graph.pose(k) for k in range(len(self.kf_scans))])
        kp = np.array([r.kf_prev for r in self.records])
        kn = np.array([r.kf_next for r in self.records])
        a = se2.compose_poses(opt[kp], np.array([r.rel_prev for r in self.records]))
        poses = a.copy()
        has = kn >= 0
        if has.any():
            b = se2.compose_poses(opt[kn[has]], np.array([r.rel_next for r in self.records])[has])
            st = np.asarray(self.stamps)
            ks = np.asarray(self.kf_stamps)
            ki = np.asarray(self.kf_scans)
            s_idx = np.flatnonzero(has)
            ta, tb, ts = ks[kp[has]], ks[kn[has]], st[has]
            ia, ib = ki[kp[has]], ki[kn[has]]
            # by time when the stamps increase, else by scan index (the Intel log's stamps go backwards)
            by_time = (tb > ta) & (ta <= ts) & (ts <= tb)
            alpha = np.where(
                by_time, (ts - ta) / np.where(tb > ta, tb - ta, 1.0), (s_idx - ia) / np.maximum(ib - ia, 1)
            )
            poses[has] = se2.interpolate(a[has], b, np.clip(alpha, 0.0, 1.0))
        return poses, graph

    def current_pose(self, index: int) -> FloatArray:
        """T_map_base of scan ``index`` as the map stands now (relative to its keyframe; the front end's pose
        before the first keyframe)."""
        if self.records[index].kf_prev < 0:
            return self.fe_poses[index].copy()
        return self.fe_poses_current(index)

    def result(self, started: float | None = None) -> Slam2DResult:
        """:meth:`finish` and everything the run produced; ``started`` (a ``time.perf_counter()`` value) sets the
        ``total`` timing."""
        poses, graph = self.finish()
        if started is not None:
            self.timings["total"] = time.perf_counter() - started
        odo = None
        if all(o is not None for o in self.odom):
            odo = np.array(self.odom, dtype=float).reshape(-1, 3)
        return Slam2DResult(
            stamps=np.asarray(self.stamps, dtype=float),
            poses=poses,
            frontend_poses=np.array(self.fe_poses),
            odometry=odo,
            outcomes=self.outcomes,
            keyframe_scans=self.kf_scans,
            graph=graph,
            candidates=self.candidates,
            log=self.log,
            timings=dict(self.timings),
            config=self.config,
        )


Observer2D = Callable[["Slam2D", int, Any, FrontendStep], None]
"""Called after every scan with the pipeline, the scan's index, the scan and the front end's step (the ``--viz``
hook: :mod:`icpslam.slam2d.observe` turns it into viewer frames)."""


def run_slam2d(
    log: Laser2DLog,
    config: Slam2DConfig | None = None,
    progress: Callable[[int], None] | None = None,
    observer: Observer2D | None = None,
) -> Slam2DResult:
    """Run the pipeline over a whole log (scans in file order)."""
    cfg = config or Slam2DConfig()
    if len(log.scans) == 0:
        raise InputError(f"{log.report.path}: the log has no scans")
    has_odom = any(s.odom_pose is not None for s in log.scans)
    if cfg.mode == "odometry" and not all(s.odom_pose is not None for s in log.scans):
        raise InputError(f"{log.report.path}: mode odometry needs odometry on every scan")
    usable = [int(np.count_nonzero(s.valid)) for s in log.scans]
    if max(usable) == 0:
        raise InputError(f"{log.report.path}: every range of every scan is invalid: nothing to match or map")
    slam = Slam2D(cfg, has_odometry=has_odom)
    t0 = time.perf_counter()
    for i, scan in enumerate(log.scans):
        step = slam.process(i, scan)
        if observer is not None:
            observer(slam, i, scan, step)
        if progress is not None:
            progress(i + 1)
    result = slam.result()
    # The final grid and its self-check: does every scan agree with the map the scans built?
    t1 = time.perf_counter()
    result.map = build_map(log, result.map_poses(), cfg.grid)
    if cfg.check.enabled and cfg.mode != "odometry":
        result.map_check = map_self_check(result.map.grid, log.scans, result.map.poses, cfg.check)
        result.log.extend(result.map_check.summary())
    result.timings["map"] = time.perf_counter() - t1
    result.timings["total"] = time.perf_counter() - t0
    return result
