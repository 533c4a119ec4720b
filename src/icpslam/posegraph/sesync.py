"""The SE-Sync objective and its isotropic re-weighting (Rosen et al., "SE-Sync", IJRR 38(2-3), 2019).

SE-Sync solves the pose-graph problem with isotropic noise, i.e. minimizes::

    f(R, t) = sum_ij kappa_ij ||R_j - R_i R~_ij||_F^2 + tau_ij ||t_j - t_i - R_i t~_ij||^2

with per-edge weights taken from the information matrix I of the file: in 2D tau = 2 / tr(I_tt^-1),
kappa = I_theta,theta; in 3D tau = 3 / tr(I_tt^-1), kappa = 3 / (2 tr(I_RR^-1)), I_RR in g2o's quaternion-vector
units as SE-Sync reads the g2o file (icpslam keeps the rotation-vector information, 1/4 of it). Its published
optima f* are global. Since ||R(theta) - I||_F^2 = 4 (1 - cos theta) ~ 2 theta^2, replacing each information by
diag(tau I, 2 kappa I) makes chi^2 equal f to first order, so minimizing the re-weighted graph locally (from a good
initialization) reaches f* (checked against the published values in tests and benchmarks/posegraph.py).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike

from icpslam.errors import InputError
from icpslam.posegraph.graph import Edge, FloatArray, PoseGraph, to_matrix

# Rotation-vector information -> g2o quaternion-vector information (qvec = omega / 2).
_G2O_ROTATION_FACTOR = 4.0


def sesync_weights(graph: PoseGraph) -> tuple[FloatArray, FloatArray]:
    """Per-edge (tau, kappa) from each edge's information (see the module docstring)."""
    _, _, _, I = graph.edge_arrays()
    if graph.dim == 2:
        tau = 2.0 / np.trace(np.linalg.inv(I[:, :2, :2]), axis1=1, axis2=2)
        kappa = I[:, 2, 2].copy()
    else:
        tau = 3.0 / np.trace(np.linalg.inv(I[:, :3, :3]), axis1=1, axis2=2)
        rot_cov_g2o = np.linalg.inv(_G2O_ROTATION_FACTOR * I[:, 3:, 3:])
        kappa = 3.0 / (2.0 * np.trace(rot_cov_g2o, axis1=1, axis2=2))
    if not (np.all(np.isfinite(tau)) and np.all(tau > 0) and np.all(np.isfinite(kappa)) and np.all(kappa > 0)):
        raise InputError("SE-Sync weights need positive definite translation and rotation information blocks")
    return tau, kappa


def reweight_sesync(graph: PoseGraph) -> PoseGraph:
    """A copy whose edge information matrices are SE-Sync's isotropic diag(tau I, 2 kappa I).

    Priors are kept. Evaluate :func:`sesync_objective` with the *original* graph: the weights are defined from the
    file's information, and re-deriving them from the re-weighted matrices would not give them back.
    """
    tau, kappa = sesync_weights(graph)
    d = graph.dim
    edges = []
    for e, t, k in zip(graph.edges, tau, kappa, strict=True):
        info = np.diag(np.r_[np.full(d, t), np.full(3 if d == 3 else 1, 2.0 * k)])
        edges.append(Edge(e.i, e.j, e.measurement, info, e.kind))
    out = graph.copy()
    out.replace_edges(edges)
    return out


def sesync_objective(graph: PoseGraph, poses: Mapping[int, ArrayLike] | None = None) -> float:
    """The SE-Sync objective f at the graph's poses (or ``poses``), weights from the graph's information."""
    tau, kappa = sesync_weights(graph)
    ii, jj, Z, _ = graph.edge_arrays()
    ids = graph.node_ids
    size = max(ids) + 1
    d = graph.dim
    T = np.zeros((size, d + 1, d + 1))
    if poses is None:
        T[ids] = to_matrix(graph.poses())
    else:
        T[ids] = to_matrix(np.stack([np.asarray(poses[k], dtype=float) for k in ids]))
    Zm = to_matrix(Z)
    Ri, ti = T[ii, :d, :d], T[ii, :d, d]
    Rj, tj = T[jj, :d, :d], T[jj, :d, d]
    Rz, tz = Zm[:, :d, :d], Zm[:, :d, d]
    rot = np.sum((Rj - Ri @ Rz) ** 2, axis=(1, 2))
    tra = np.sum((tj - ti - np.einsum("mab,mb->ma", Ri, tz)) ** 2, axis=1)
    return float(np.sum(kappa * rot + tau * tra))


PUBLISHED_OPTIMA: dict[str, float] = {
    "intel": 52.35,
    "manhattan": 6432.0,
    "csail": 31.70,
    "garage": 1.263,
    "sphere": 1687.0,
}
"""SE-Sync's globally optimal objective values f* (Rosen et al. 2019, Tables 1-2) for the files named in
../shared/data/README.md: intel.g2o, manhattan_sesync.g2o, csail_sesync.g2o, parking-garage.g2o, sphere2500.g2o."""
