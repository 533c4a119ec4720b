"""MIM_SLAM's back end: the keyframes, their pose graph and solver, and level 3's loop search (Algorithm 2).

As slam_toolbox separates scan matcher, graph and solver, the front end (:mod:`icpslam.slam3d.frontend`) only
hands over keyframes: :meth:`BackEnd.add_keyframe` puts each into the graph with its odometry edge (and the
prior's edge), :meth:`BackEnd.search_loop` runs Algorithm 2 for it, :meth:`BackEnd.close_loop` adds an accepted
loop edge and re-optimizes (Sec. 3.1: SLAM as an incremental optimization problem, ISAM2 here), and
:meth:`BackEnd.finish` gives the final keyframe poses and the graph. Without level 3 the graph is the odometry
chain, written out as it is (nothing to optimize).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.geometry import se3
from icpslam.posegraph.graph import Edge, EdgeKind, Node, PoseGraph, Prior, from_matrix, to_matrix
from icpslam.posegraph.optimizer import IncrementalOptimizer
from icpslam.slam3d.config import MimSlamConfig
from icpslam.slam3d.frontend import orthonormalize
from icpslam.slam3d.keyframes import Keyframe3D, KeyframeStore
from icpslam.slam3d.loop_closure import (
    LoopCandidate3D,
    correction_limit,
    find_candidates,
    floored_information,
    loop_information,
    search_radius,
    verify_candidate,
)
from icpslam.spatial import voxel_downsample

FloatArray = NDArray[np.float64]
LogFn = Callable[[str], None]


def per_metre_sigmas(Z: FloatArray, sigma_t: float, sigma_r: float, min_t: float, min_r: float) -> tuple[float, float]:
    """Translation and rotation stds (m, rad) of a keyframe-to-keyframe motion ``Z``: per metre travelled,
    floored (the drift model of the odometry and of the prior edges)."""
    d = float(np.linalg.norm(Z[:3, 3]))
    return max(sigma_t * d, min_t), max(sigma_r * d, min_r)


@dataclass(frozen=True)
class LoopSearch:
    """Algorithm 2 for one keyframe: the candidates verified (nearest first) and the one accepted, if any."""

    query: int
    radius_m: float
    candidates: tuple[LoopCandidate3D, ...] = ()

    @property
    def accepted(self) -> LoopCandidate3D | None:
        return next((c for c in self.candidates if c.accepted), None)


class BackEnd:
    """Keyframes, the keyframe pose graph (ISAM2 at level 3) and the loop search."""

    def __init__(self, config: MimSlamConfig, log: LogFn) -> None:
        self.config = config
        self.log = log
        self.keyframes = KeyframeStore(
            config.map_voxel,
            config.local_map_keyframes,
            config.local_map_voxel_m,
            archive_voxel=config.archive_voxel,
            # The query submap of a loop search reaches back loop.submap_keyframes: those stay at full resolution.
            archive_after=config.archive_after,
        )
        self.optimizer = IncrementalOptimizer(3, config.optimizer) if config.steps.pose_graph else None
        self.chain = PoseGraph(3)
        """The keyframe graph without level 3: the odometry chain, kept as built."""
        self.candidates: list[LoopCandidate3D] = []
        self.drift_variance = 0.0
        """Translational variance (m^2) of the keyframe motions fused since the last closure: Algorithm 2's
        search radius and correction limit grow with it."""
        self.cooldown = 0

    def add_keyframe(
        self, kf: Keyframe3D, covariance: FloatArray, lost_sigmas: tuple[float, float] | None = None
    ) -> None:
        """The keyframe's node and, after the first, its odometry edge from the previous keyframe with the
        information of the registrations since then (Sec. 3.3, floored by the per-metre drift model ``covariance``
        is their sum) and the prior's edge; solved incrementally at level 3. ``lost_sigmas`` (m, rad): the front
        end lost track before this keyframe, whose edge then carries only these wide stds (the motion model's
        guess), so the graph holds two pieces that a later loop closure joins."""
        cfg = self.config
        node = Node(kf.id, from_matrix(kf.T_world_kf), stamp=kf.stamp, payload=kf.id)
        if kf.id == 0:
            items: list[Node | Edge | Prior] = [node, Prior(0, from_matrix(kf.T_world_kf), np.eye(6) * 1e6)]
        else:
            prev = self.keyframes.last
            Z = se3.inverse(prev.T_world_kf) @ kf.T_world_kf
            s_t, s_r = per_metre_sigmas(
                Z, cfg.odometry_sigma_translation, cfg.odometry_sigma_rotation,
                cfg.odometry_sigma_min_translation, cfg.odometry_sigma_min_rotation,
            )  # fmt: skip
            info = floored_information(covariance, cfg.covariance_scale, s_t, s_r)
            if lost_sigmas is not None:
                info = np.diag([lost_sigmas[0] ** -2] * 3 + [lost_sigmas[1] ** -2] * 3)
            items = [node, Edge(prev.id, kf.id, from_matrix(Z), info, EdgeKind.ODOMETRY)]
            fused = info
            prior_edge = self._prior_edge(prev, kf)
            if prior_edge is not None:
                items.append(prior_edge)
                fused = info + prior_edge.information
            # The drift the loop search allows for: the variance of the fused keyframe-to-keyframe motion.
            self.drift_variance += float(np.trace(np.linalg.inv(fused)[:3, :3]))
        if self.optimizer is not None:
            self.optimizer.add(items)
            self.optimizer.update()
        else:
            for item in items:
                if isinstance(item, Node):
                    self.chain.insert_node(item)
                elif isinstance(item, Edge):
                    self.chain.insert_edge(item)
                else:
                    self.chain.add_prior(item.node, item.pose, item.information)
        self.keyframes.add(kf)

    def _prior_edge(self, prev: Keyframe3D, kf: Keyframe3D) -> Edge | None:
        """The odometry / IMU prior's motion between keyframes ``prev`` and ``kf`` as a second odometry edge, with a
        diagonal information from the prior's per-metre stds; None without a prior pose for both or without level
        3 (nothing to fuse it in)."""
        cfg = self.config
        if not cfg.prior_factor or self.optimizer is None or prev.T_odom_kf is None or kf.T_odom_kf is None:
            return None
        Zp = orthonormalize(se3.inverse(prev.T_odom_kf) @ kf.T_odom_kf)
        s_t, s_r = per_metre_sigmas(
            Zp, cfg.prior_sigma_translation, cfg.prior_sigma_rotation,
            cfg.prior_sigma_min_translation, cfg.prior_sigma_min_rotation,
        )  # fmt: skip
        info = np.diag([s_t**-2] * 3 + [s_r**-2] * 3)
        return Edge(prev.id, kf.id, from_matrix(Zp), info, EdgeKind.ODOMETRY)

    def search_loop(self, kf: Keyframe3D, reference_fitness: float | None) -> LoopSearch:
        """Algorithm 2 for the new keyframe ``kf``: lines 1-4, the area-neighbour candidates within the search
        radius (none: return null); lines 5-8, each registered with Algorithm 1 (a submap of ``kf`` and its
        predecessors onto a submap around the candidate), nearest first; lines 9-11, the first that passes the
        gates (fitness score, overlap, correction, :func:`~icpslam.slam3d.loop_closure.verify_candidate`) is
        returned. ``reference_fitness``: the front end's typical fitness score (the gate's baseline)."""
        lc = self.config.loop
        if self.cooldown > 0:
            self.cooldown -= 1
            return LoopSearch(kf.id, float("nan"))
        radius = search_radius(lc, self.drift_variance)
        store = self.keyframes
        ids, dists = find_candidates(store.positions(), store.path(), kf.id, radius, lc.min_path_separation)
        if ids.size == 0:
            return LoopSearch(kf.id, radius)
        n = len(store)
        source = store.merged(range(max(0, kf.id - lc.submap_keyframes), kf.id + 1), frame=kf.T_world_kf)
        source = voxel_downsample(source, self.config.source_voxel) if source.shape[0] else source
        reg = lc.registration()
        tried: list[int] = []
        verified: list[LoopCandidate3D] = []
        for cand, dist in zip(ids.tolist(), dists.tolist(), strict=True):
            # Skip candidates adjacent to one already tried: their submaps overlap almost entirely.
            if any(abs(cand - t) <= lc.submap_keyframes for t in tried):
                continue
            if len(tried) >= lc.max_candidates:
                break
            tried.append(cand)
            ck = store[cand]
            around = range(max(0, cand - lc.submap_keyframes), min(n, cand + lc.submap_keyframes + 1))
            c_ids = [k for k in around if store[k].path_m <= kf.path_m - lc.min_path_separation]
            target = store.merged(c_ids, frame=ck.T_world_kf)
            res = verify_candidate(
                source, target, se3.inverse(ck.T_world_kf) @ kf.T_world_kf, lc, query=kf.id, candidate=cand,
                distance_m=dist, radius_m=radius, registration=reg, reference_fitness=reference_fitness,
                max_correction_m=correction_limit(lc, self.drift_variance),
            )  # fmt: skip
            verified.append(res)
            self.candidates.append(res)
            self.log(
                f"loop candidate kf {kf.id} -> kf {cand}: distance {dist:.2f} m (radius {radius:.2f} m), "
                f"{res.status}, fitness score {res.fitness_score:.4f} m^2, overlap {res.overlap:.2f}, correction "
                f"{res.correction_m:.3f} m / {res.correction_deg:.3f} deg: "
                f"{'ACCEPTED' if res.accepted else 'rejected'} ({res.reason})"
            )
            if res.accepted:
                break
        return LoopSearch(kf.id, radius, tuple(verified))

    def close_loop(self, kf: Keyframe3D, cand: LoopCandidate3D) -> FloatArray:
        """Add the accepted loop edge (Algorithm 2, line 10) and re-optimize; returns the correction C of the
        current keyframe (world frame: T_after = C T_before), by which the front end moves too."""
        assert self.optimizer is not None  # loop search runs at level 3 only
        info = loop_information(cand, self.config.loop)
        self.optimizer.add_edge(cand.candidate, kf.id, from_matrix(cand.T_i_j), info, kind=EdgeKind.LOOP)
        self.optimizer.update(self.config.loop_update_iterations, full_backsubstitution=True)
        T_before = kf.T_world_kf.copy()
        self.keyframes.set_poses({k: to_matrix(v) for k, v in self.optimizer.estimate.items()})
        C = kf.T_world_kf @ se3.inverse(T_before)
        self.drift_variance = 0.0
        self.cooldown = self.config.loop.cooldown_keyframes
        self.log(
            f"loop closed kf {cand.candidate} -> kf {kf.id}: current keyframe moved by "
            f"{float(np.linalg.norm(C[:3, 3])):.3f} m, {math.degrees(float(se3.rotation_angle(C[:3, :3]))):.3f} deg"
        )
        return C

    def finish(self) -> PoseGraph:
        """The final keyframe poses (one last update with a full back-substitution: ISAM2 skips small ones, its
        wildfire threshold) and the keyframe graph."""
        if self.optimizer is None:
            return self.chain
        if len(self.keyframes) > 1:
            self.optimizer.update(1, full_backsubstitution=True)
            self.keyframes.set_poses({k: to_matrix(v) for k, v in self.optimizer.estimate.items()})
        return self.optimizer.current_graph()
