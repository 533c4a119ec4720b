"""Synthetic pose graphs with known truth, shared by the pose-graph tests (plus a check of the helpers)."""

from __future__ import annotations

import numpy as np

from icpslam.geometry import se2, se3
from icpslam.posegraph.graph import EdgeKind, PoseGraph, from_matrix


def square_truth(n_side: int = 10, laps: int = 2, step: float = 1.0) -> list[np.ndarray]:
    """T_world_k of a robot driving ``laps`` times around a square with ``n_side`` steps per side."""
    T = np.eye(3)
    out = [T]
    for k in range(4 * n_side * laps - 1):
        turn = np.pi / 2 if (k + 1) % n_side == 0 else 0.0
        T = T @ se2.from_xytheta([step, 0.0, turn])
        out.append(T)
    return out


def helix_truth(n: int = 60, turns: float = 2.0, radius: float = 5.0, rise: float = 2.0) -> list[np.ndarray]:
    """T_world_k along a helix, heading tangent to it (a 3D trajectory that revisits its x-y footprint)."""
    out = []
    for k in range(n):
        a = 2 * np.pi * turns * k / n
        R = se3.rpy_to_matrix(0.1 * np.sin(a), 0.05 * np.cos(a), a + np.pi / 2)
        t = np.array([radius * np.cos(a), radius * np.sin(a), rise * k / n])
        out.append(se3.from_rt(R, t))
    return out


def graph_from_truth(
    truth: list[np.ndarray],
    rng: np.random.Generator | None,
    sigma: np.ndarray,
    loop_lag: int,
    init: str = "truth",
) -> PoseGraph:
    """Odometry i -> i+1 and loop i -> i+loop_lag edges measured from ``truth`` with noise ``sigma`` (tangent
    order); node poses = truth, or the noisy odometry chain with ``init="chain"``."""
    dim = truth[0].shape[0] - 1
    lib = se2 if dim == 2 else se3
    info = np.diag(1.0 / sigma**2)
    g = PoseGraph(dim)
    for k, T in enumerate(truth):
        g.add_node(k, from_matrix(T))

    def meas(i: int, j: int) -> np.ndarray:
        Z = lib.inverse(truth[i]) @ truth[j]
        if rng is not None:
            Z = Z @ lib.exp(rng.normal(0.0, sigma))
        return from_matrix(Z)

    for k in range(len(truth) - 1):
        g.add_edge(k, k + 1, meas(k, k + 1), info)
    for k in range(loop_lag, len(truth)):
        g.add_edge(k - loop_lag, k, meas(k - loop_lag, k), info, kind=EdgeKind.LOOP)
    if init == "chain":
        T = truth[0]
        for k in range(1, len(truth)):
            T = T @ g.edges[k - 1].matrix
            g.set_pose(k, from_matrix(T))
    return g


def max_position_error(poses: dict[int, np.ndarray], truth: list[np.ndarray]) -> float:
    d = truth[0].shape[0] - 1
    return max(float(np.linalg.norm(poses[k][:d] - T[:d, d])) for k, T in enumerate(truth))


def test_square_truth_closes_its_loop() -> None:
    truth = square_truth(n_side=5, laps=1)
    last_step = truth[-1] @ se2.from_xytheta([1.0, 0.0, np.pi / 2])
    assert np.allclose(last_step, truth[0], atol=1e-12)
