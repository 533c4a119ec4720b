"""Map merging: landmark maps fused into one frame, and N robots' frames made consistent by a pose graph.

Two maps (:func:`merge_maps`): map B is moved into A's frame with ``T_A_B`` (means ``R mu + t``, covariances
``R Sigma R^T`` plus, optionally, the transform's own uncertainty ``J_T C_T J_T^T`` with ``J_T = [I, perp(R mu)]``).
Landmarks of B are associated one-to-one with landmarks of A (greedy by Mahalanobis distance, gated by
``gate_chi2`` on ``d^2 = (mu_a - mu_b)^T (Sigma_a + Sigma_b)^-1 (mu_a - mu_b)`` and by ``max_distance_m``; or, when
the landmark ids are global, ``associate="id"``: the same id is the same landmark); an
associated pair is fused by its covariances (information form: ``Sigma = (Sigma_a^-1 + Sigma_b^-1)^-1``,
``mu = Sigma (Sigma_a^-1 mu_a + Sigma_b^-1 mu_b)``); the others are added.

N robots (:func:`fleet_frames`): every pairwise estimate ``T_i_j`` is an edge between robot-frame nodes of an
SE(2) pose graph (:mod:`icpslam.posegraph.graph`, solved by GTSAM behind
:class:`~icpslam.posegraph.optimizer.Optimizer`),
with the reference robot's frame fixed at the identity. The optimised node poses are one consistent set of
frames ``T_ref_k`` (composition around any loop of robots closes exactly), and :func:`merge_fleet` merges every
map into the reference robot's frame. The graph's errors are right perturbations ``Log(Z^-1 T_i^-1 T_j)``, so
each additive covariance over (t_x, t_y, theta) is converted with ``J = blockdiag(R^T, 1)`` and back.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry import se2
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.posegraph.graph import EdgeKind, PoseGraph
from icpslam.posegraph.optimizer import GtsamOptimizer, OptimizerConfig

FloatArray = NDArray[np.float64]

Source = tuple[int, int]  # (robot, landmark id in that robot's map)


class MergeConfig(Config):
    """Association and fusion of landmarks when maps are merged."""

    associate: Literal["mahalanobis", "id"] = cfield(
        "mahalanobis",
        "mahalanobis: greedy one-to-one by Mahalanobis distance with the landmark covariances (gated below); id: "
        "landmarks with the same id are one landmark and no other pair is (for maps whose ids are global, e.g. "
        "landmarks identified by barcode: MR.CLAM, or the simulator with known association)",
    )
    gate_chi2: float = cfield(
        13.82, "associate two landmarks only if their Mahalanobis distance^2 is below this (chi2 2 dof, 99.9 %)", gt=0.0
    )
    max_distance_m: float = cfield(2.0, "... and if they are closer than this", "m", gt=0.0)
    propagate_transform_cov: bool = cfield(True, "add the transform's covariance to the moved landmarks' covariances")
    cov_floor_m2: float = cfield(1e-8, "added to every landmark covariance diagonal before inverting", "m^2", ge=0.0)


@dataclass(frozen=True)
class MergedMap:
    """Landmarks in one frame: means (L, 2), covariances (L, 2, 2) and the (robot, id) landmarks fused in each."""

    means: FloatArray
    covs: FloatArray
    sources: tuple[tuple[Source, ...], ...]

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @classmethod
    def from_local(cls, m: LocalMap, robot: int) -> MergedMap:
        means = np.asarray(m.means, dtype=float).reshape(-1, 2)
        covs = np.asarray(m.covs, dtype=float).reshape(-1, 2, 2)
        return cls(means.copy(), covs.copy(), tuple(((robot, int(i)),) for i in np.asarray(m.ids).tolist()))

    def n_fused(self) -> int:
        """Landmarks made of more than one robot's landmark."""
        return sum(len(s) > 1 for s in self.sources)


def transform_landmarks(
    means: FloatArray, covs: FloatArray, T_a_b: AlignmentEstimate, propagate_cov: bool = True
) -> tuple[FloatArray, FloatArray]:
    """Landmarks of frame B expressed in frame A (means and covariances)."""
    T = T_a_b.T
    R = T[:2, :2]
    mu = means @ R.T + T[:2, 2]
    C = R @ covs @ R.T
    if propagate_cov and T_a_b.cov is not None and means.shape[0]:
        J = np.zeros((means.shape[0], 2, 3))
        J[:, 0, 0] = J[:, 1, 1] = 1.0
        Rm = means @ R.T
        J[:, 0, 2] = -Rm[:, 1]
        J[:, 1, 2] = Rm[:, 0]
        C = C + J @ T_a_b.cov @ np.swapaxes(J, 1, 2)
    return mu, 0.5 * (C + np.swapaxes(C, 1, 2))


def _check_map(means: FloatArray, covs: FloatArray, what: str) -> None:
    if means.ndim != 2 or means.shape[1] != 2 or covs.shape != (means.shape[0], 2, 2):
        raise InputError(f"{what}: landmarks must be means (L, 2) and covariances (L, 2, 2)")
    if not (np.all(np.isfinite(means)) and np.all(np.isfinite(covs))):
        raise InputError(f"{what}: landmark means or covariances contain NaN or inf")


def merge_maps(
    map_a: MergedMap,
    map_b: LocalMap,
    T_a_b: AlignmentEstimate,
    robot_b: int,
    config: MergeConfig | None = None,
) -> MergedMap:
    """Merge robot ``robot_b``'s map into ``map_a`` (A's frame) with the transform ``T_A_B``."""
    cfg = config or MergeConfig()
    mb = np.asarray(map_b.means, dtype=float).reshape(-1, 2)
    cb = np.asarray(map_b.covs, dtype=float).reshape(-1, 2, 2)
    _check_map(mb, cb, f"map of robot {robot_b}")
    _check_map(map_a.means, map_a.covs, "merged map")
    mu_b, C_b = transform_landmarks(mb, cb, T_a_b, cfg.propagate_transform_cov)
    ids_b = np.asarray(map_b.ids).tolist()
    floor = np.eye(2) * cfg.cov_floor_m2
    A, CA = map_a.means, map_a.covs + floor
    C_b = C_b + floor
    pairs: list[tuple[float, int, int]] = []
    if cfg.associate == "id":
        index = {lid: i for i, src in enumerate(map_a.sources) for _, lid in src}
        pairs = [(0.0, index[lid], j) for j, lid in enumerate(ids_b) if lid in index]
    elif len(map_a) and mb.shape[0]:
        d = A[:, None, :] - mu_b[None, :, :]  # (La, Lb, 2)
        S = CA[:, None] + C_b[None, :]
        d2 = np.einsum("abi,abij,abj->ab", d, np.linalg.inv(S), d)
        dist = np.hypot(d[..., 0], d[..., 1])
        ia, ib = np.nonzero((d2 < cfg.gate_chi2) & (dist < cfg.max_distance_m))
        pairs = sorted(zip(d2[ia, ib].tolist(), ia.tolist(), ib.tolist(), strict=True))
    used_a: set[int] = set()
    used_b: set[int] = set()
    means = [row for row in A]
    covs = [row for row in map_a.covs]
    sources = list(map_a.sources)
    for _, i, j in pairs:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        Ia, Ib = np.linalg.inv(CA[i]), np.linalg.inv(C_b[j])
        C = np.linalg.inv(Ia + Ib)
        means[i] = C @ (Ia @ A[i] + Ib @ mu_b[j])
        covs[i] = 0.5 * (C + C.T)
        sources[i] = sources[i] + ((robot_b, int(ids_b[j])),)
    for j in range(mb.shape[0]):
        if j not in used_b:
            means.append(mu_b[j])
            covs.append(C_b[j] - floor)
            sources.append(((robot_b, int(ids_b[j])),))
    M = np.array(means, dtype=float).reshape(-1, 2)
    C = np.array(covs, dtype=float).reshape(-1, 2, 2)
    return MergedMap(M, C, tuple(sources))


# ----------------------------------------------------------------------------------------------- N robots


@dataclass(frozen=True)
class PairwiseEstimate:
    """An estimate of ``T_i_j`` (robot j's map frame in robot i's) from any method."""

    i: int
    j: int
    estimate: AlignmentEstimate


@dataclass(frozen=True)
class FleetFrames:
    """Consistent frames ``T_ref_k`` of the robots connected to the reference, and those left out."""

    reference: int
    frames: dict[int, AlignmentEstimate]
    unconnected: tuple[int, ...]
    final_chi2: float
    iterations: int

    def relative(self, i: int, j: int) -> AlignmentEstimate:
        """``T_i_j`` implied by the frames (no covariance)."""
        return AlignmentEstimate.from_matrix(se2.inverse(self.frames[i].T) @ self.frames[j].T)


def _to_right(x: FloatArray, cov: FloatArray) -> FloatArray:
    J = np.eye(3)
    J[:2, :2] = se2.rot2(x[2]).T
    return J @ cov @ J.T


def _to_additive(x: FloatArray, cov: FloatArray) -> FloatArray:
    J = np.eye(3)
    J[:2, :2] = se2.rot2(x[2])
    return J @ cov @ J.T


def fleet_frames(
    robots: Sequence[int],
    pairwise: Sequence[PairwiseEstimate],
    reference: int | None = None,
    robust: str = "none",
) -> FleetFrames:
    """One consistent set of robot frames in the reference robot's frame from pairwise transforms.

    ``robust`` (none, huber, cauchy, dcs) puts that kernel on the inter-robot edges (a wrong pairwise alignment
    with an optimistic covariance would otherwise bend every frame)."""

    ids = [int(r) for r in robots]
    if not ids:
        raise InputError("fleet_frames needs at least one robot")
    if len(set(ids)) != len(ids):
        raise InputError(f"duplicate robot ids: {ids}")
    ref = ids[0] if reference is None else int(reference)
    if ref not in ids:
        raise InputError(f"reference robot {ref} is not among {ids}")
    for p in pairwise:
        if p.i not in ids or p.j not in ids or p.i == p.j:
            raise InputError(f"pairwise estimate {p.i}->{p.j} joins unknown or identical robots")
    # Robots reachable from the reference through the pairwise edges (breadth-first).
    adj: dict[int, list[tuple[int, FloatArray]]] = {r: [] for r in ids}
    for p in pairwise:
        adj[p.i].append((p.j, p.estimate.T))
        adj[p.j].append((p.i, se2.inverse(p.estimate.T)))
    guess = {ref: np.eye(3)}
    queue = [ref]
    while queue:
        r = queue.pop(0)
        for o, T in adj[r]:
            if o not in guess:
                guess[o] = guess[r] @ T
                queue.append(o)
    connected = [r for r in ids if r in guess]
    unconnected = tuple(r for r in ids if r not in guess)
    if len(connected) == 1:
        return FleetFrames(ref, {ref: AlignmentEstimate(np.zeros(3), np.zeros((3, 3)))}, unconnected, 0.0, 0)
    graph = PoseGraph(2)
    for r in connected:
        graph.add_node(r, se2.to_xytheta(guess[r]), fixed=r == ref)
    for p in pairwise:
        if p.i in guess:
            x = p.estimate.x
            info = None
            if p.estimate.cov is not None:
                info = np.linalg.pinv(_to_right(x, p.estimate.cov), hermitian=True)
                info = 0.5 * (info + info.T)
            graph.add_edge(p.i, p.j, x, info, kind=EdgeKind.INTER_ROBOT)
    opt_cfg = OptimizerConfig.create(init="file", robust=robust)
    result = GtsamOptimizer(opt_cfg).optimize(graph, covariances=True)
    frames: dict[int, AlignmentEstimate] = {}
    for r in connected:
        x = np.asarray(result.poses[r], dtype=float)
        cov = result.covariances.get(r)
        frames[r] = AlignmentEstimate(x.copy(), None if cov is None else _to_additive(x, np.asarray(cov)))
    return FleetFrames(ref, frames, unconnected, float(result.final_chi2), int(result.iterations))


def merge_fleet(maps: Mapping[int, LocalMap], frames: FleetFrames, config: MergeConfig | None = None) -> MergedMap:
    """Every connected robot's map merged into the reference robot's frame (reference first, then by id)."""
    ref = frames.reference
    if ref not in maps:
        raise InputError(f"no map for the reference robot {ref}")
    merged = MergedMap.from_local(maps[ref], ref)
    for r in sorted(frames.frames):
        if r == ref or r not in maps:
            continue
        merged = merge_maps(merged, maps[r], frames.frames[r], r, config)
    return merged
