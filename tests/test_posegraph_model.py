"""Pose-graph data model: validation, chi^2, components, chaining, information repair."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se2, se3
from icpslam.posegraph.graph import (
    EdgeKind,
    PoseGraph,
    chain_initial_guess,
    chi2,
    edge_chi2,
    from_matrix,
    pose_vector,
    repair_information,
    repaired_information,
    to_matrix,
)
from test_posegraph_helpers import graph_from_truth, helix_truth, square_truth


def test_pose_vectors_and_matrices_convert_both_ways(rng: np.random.Generator) -> None:
    T2 = se2.exp(rng.normal(size=3))
    assert np.allclose(to_matrix(pose_vector(T2)), T2)
    T3 = se3.exp(rng.normal(size=6))
    v = pose_vector(T3)
    assert v.shape == (7,) and v[3] >= 0  # (x, y, z, qw, qx, qy, qz)
    assert np.allclose(to_matrix(v), T3)
    assert np.allclose(to_matrix(from_matrix(np.stack([T3, T3]))), np.stack([T3, T3]))
    assert not v.flags.writeable


def test_bad_poses_are_rejected() -> None:
    with pytest.raises(InputError, match="shape"):
        pose_vector([1.0, 2.0])
    with pytest.raises(InputError, match="NaN"):
        pose_vector([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match="quaternion"):
        pose_vector([0, 0, 0, 0, 0, 0, 0.0])
    with pytest.raises(InputError, match="rotation"):
        pose_vector(np.diag([2.0, 1.0, 1.0]))


def test_duplicate_node_id_raises() -> None:
    g = PoseGraph(2)
    g.add_node(3, [0, 0, 0])
    with pytest.raises(InputError, match="duplicate node id 3"):
        g.add_node(3, [1, 0, 0])


def test_edge_validation() -> None:
    g = PoseGraph(2)
    g.add_node(0, [0, 0, 0])
    g.add_node(1, [1, 0, 0])
    with pytest.raises(InputError, match=r"edge 0->1.*NaN"):
        g.add_edge(0, 1, [np.nan, 0, 0])
    with pytest.raises(InputError, match="node 7 does not exist"):
        g.add_edge(0, 7, [1, 0, 0])
    with pytest.raises(InputError, match="add_prior"):
        g.add_edge(0, 1, [1, 0, 0], kind=EdgeKind.PRIOR)
    with pytest.raises(InputError, match="3x3"):
        g.add_edge(0, 1, [1, 0, 0], np.eye(6))
    with pytest.raises(InputError, match="symmetric"):
        g.add_edge(0, 1, [1, 0, 0], [[1, 0.5, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(InputError, match="SE\\(3\\)"):
        g.add_edge(0, 1, [0, 0, 0, 1, 0, 0, 0])
    with pytest.raises(InputError, match="itself"):
        g.add_edge(1, 1, [0, 0, 0])
    with pytest.raises(InputError, match="non-negative"):
        g.add_node(-1, [0, 0, 0])
    e = g.add_edge(0, 1, se2.from_xytheta([1, 0, 0]), kind="loop")
    assert e.kind is EdgeKind.LOOP and np.allclose(e.measurement, [1, 0, 0])


@pytest.mark.parametrize("dim", [2, 3])
def test_chi2_is_zero_on_consistent_data_and_grows_with_error(dim: int, rng: np.random.Generator) -> None:
    truth = square_truth(5) if dim == 2 else helix_truth(30)
    sigma = np.full(3 if dim == 2 else 6, 0.1)
    g = graph_from_truth(truth, None, sigma, loop_lag=4 * 5 if dim == 2 else 15)
    assert chi2(g) < 1e-18
    moved = g.with_poses(
        {3: from_matrix(to_matrix(g.pose(3)) @ (se2 if dim == 2 else se3).exp(np.full(len(sigma), 0.01)))}
    )
    per_edge = edge_chi2(moved)
    touched = [n for n, e in enumerate(g.edges) if 3 in (e.i, e.j)]
    assert np.all(per_edge[touched] > 0.01) and np.allclose(np.delete(per_edge, touched), 0.0, atol=1e-18)


@pytest.mark.parametrize("dim", [2, 3])
def test_lie_and_g2o_errors_agree_to_first_order(dim: int, rng: np.random.Generator) -> None:
    truth = square_truth(5) if dim == 2 else helix_truth(30)
    n = 3 if dim == 2 else 6
    lib = se2 if dim == 2 else se3
    g = graph_from_truth(truth, None, np.full(n, 0.1), loop_lag=7)
    gaps = []
    for scale in (1e-2, 1e-3):
        poses = {k: from_matrix(to_matrix(p) @ lib.exp(rng.normal(0, scale, n))) for k, p in enumerate(g.poses())}
        lie, g2o = chi2(g, poses), chi2(g, poses, error="g2o")
        gaps.append(abs(lie - g2o) / lie)
    # The definitions differ at second order in the residual: the relative gap shrinks with the residual.
    assert gaps[0] < 0.05 and gaps[1] < gaps[0] / 5


def test_components_name_every_node() -> None:
    g = PoseGraph(2)
    for k in range(6):
        g.add_node(k, [k, 0, 0])
    g.add_edge(0, 1, [1, 0, 0])
    g.add_edge(1, 2, [1, 0, 0])
    g.add_edge(3, 4, [1, 0, 0])
    assert g.components() == [[0, 1, 2], [3, 4], [5]]


def test_chain_initial_guess_follows_odometry_not_loops(rng: np.random.Generator) -> None:
    truth = square_truth(5)
    g = graph_from_truth(truth, None, np.full(3, 0.1), loop_lag=20)
    # A wrong loop edge (0 -> 10) must not be used while an odometry path exists.
    g.add_edge(0, 10, [50.0, 50.0, 1.0], kind=EdgeKind.LOOP)
    zeroed = g.with_poses({k: [0.0, 0.0, 0.0] for k in g.node_ids})
    guess = chain_initial_guess(zeroed)
    assert max(np.linalg.norm(guess[k][:2] - T[:2, 2]) for k, T in enumerate(truth)) < 1e-9


def test_repair_rule_clips_eigenvalues() -> None:
    V = se3.so3_exp([0.3, -0.2, 0.5])
    bad = V @ np.diag([-2.0, 1e-3, 10.0]) @ V.T
    fixed, floor = repaired_information(bad, rel_floor=1e-6)
    lam = np.linalg.eigvalsh(fixed)
    assert floor == pytest.approx(1e-5)
    assert np.allclose(lam, [1e-5, 1e-3, 10.0])
    with pytest.raises(InputError, match="no positive eigenvalue"):
        repaired_information(-np.eye(3))


def test_repair_information_on_a_graph_reports_and_fixes() -> None:
    g = PoseGraph(2)
    for k in range(3):
        g.add_node(k, [k, 0, 0])
    g.add_edge(0, 1, [1, 0, 0], np.eye(3))
    g.add_edge(1, 2, [1, 0, 0], np.diag([1.0, -1.0, 1.0]))
    assert [b.index for b in repair_information(g.copy(), mode="keep")] == [1]
    with pytest.raises(InputError, match="1 information matrices"):
        repair_information(g.copy(), mode="raise")
    records = repair_information(g, mode="clip")
    assert len(records) == 1 and records[0].eigenvalues[0] == pytest.approx(-1.0)
    assert np.linalg.eigvalsh(g.edges[1].information)[0] > 0
    assert np.array_equal(g.edges[0].information, np.eye(3))
    assert g.non_positive_definite() == []
