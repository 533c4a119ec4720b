"""Pose-graph optimization through the Optimizer protocol (GTSAM underneath)."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import OptimizationError
from icpslam.geometry import se2, se3
from icpslam.posegraph.graph import EdgeKind, Node, PoseGraph, chi2, from_matrix, to_matrix
from icpslam.posegraph.optimizer import (
    GtsamOptimizer,
    IncrementalOptimizer,
    Optimizer,
    OptimizerConfig,
    initial_guess,
)
from test_posegraph_helpers import graph_from_truth, helix_truth, max_position_error, square_truth


def _truth(dim: int) -> list[np.ndarray]:
    return square_truth(5, laps=2) if dim == 2 else helix_truth(40)


def _sigma(dim: int) -> np.ndarray:
    return np.array([0.02, 0.02, 0.005]) if dim == 2 else np.array([0.02, 0.02, 0.02, 0.005, 0.005, 0.005])


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("algorithm", ["lm", "gn"])
def test_small_loop_error_drops_to_zero_on_consistent_data(dim: int, algorithm: str, rng: np.random.Generator) -> None:
    truth = _truth(dim)
    g = graph_from_truth(truth, None, _sigma(dim), loop_lag=20)
    lib = se2 if dim == 2 else se3
    n = 3 if dim == 2 else 6
    start = {k: from_matrix(T @ lib.exp(rng.normal(0, 0.05, n))) for k, T in enumerate(truth)}
    start[0] = from_matrix(truth[0])  # the anchored first node
    g = g.with_poses(start)
    assert chi2(g) > 100.0
    r = GtsamOptimizer(OptimizerConfig(algorithm=algorithm, init="file", relative_error_tol=1e-12)).optimize(g)
    assert r.final_chi2 < 1e-12 and r.final_chi2 <= r.initial_chi2
    assert max_position_error(r.poses, truth) < 1e-6
    assert r.anchored == (0,) and r.converged and r.iterations >= 1
    assert r.final_cost == pytest.approx(r.final_chi2, abs=1e-9)


def test_gauge_is_fixed_by_a_prior() -> None:
    truth = _truth(2)
    g = graph_from_truth(truth, None, _sigma(2), loop_lag=20)
    T_world_map = se2.from_xytheta([5.0, -3.0, 0.7])
    g.add_prior(7, from_matrix(T_world_map @ truth[7]), np.eye(3))
    r = GtsamOptimizer(OptimizerConfig(init="odometry")).optimize(g)
    assert r.anchored == ()
    assert np.allclose(to_matrix(r.poses[7]), T_world_map @ truth[7], atol=1e-6)
    # The whole map moved with the prior: it is the truth seen from another frame.
    moved = [from_matrix(T_world_map @ T) for T in truth]
    assert max(np.linalg.norm(r.poses[k][:2] - moved[k][:2]) for k in range(len(truth))) < 1e-6
    assert r.final_chi2 < 1e-12


def test_no_prior_with_gauge_priors_is_under_constrained() -> None:
    g = graph_from_truth(_truth(2), None, _sigma(2), loop_lag=20)
    with pytest.raises(OptimizationError, match="no prior and no fixed node"):
        GtsamOptimizer(OptimizerConfig(gauge="priors")).optimize(g)


def test_disconnected_components_are_named() -> None:
    g = PoseGraph(2)
    for k in range(8):
        g.add_node(k, [k, 0, 0])
    for k in (0, 1, 2):
        g.add_edge(k, k + 1, [1, 0, 0])
    g.add_edge(4, 5, [1, 0, 0])
    g.add_edge(5, 6, [1, 0, 0])
    with pytest.raises(OptimizationError, match=r"2 of 3 connected components.*nodes \[4, 5, 6\]; node 7 \(no edges\)"):
        GtsamOptimizer().optimize(g)
    g.add_prior(5)  # with a prior somewhere, the first node is no longer anchored automatically
    with pytest.raises(OptimizationError, match=r"2 of 3 .*nodes \[0, 1, 2, 3\]; node 7 \(no edges\)"):
        GtsamOptimizer().optimize(g)
    g.add_prior(0)
    g.add_edge(6, 7, [1, 0, 0])
    assert GtsamOptimizer().optimize(g).final_chi2 < 1e-12


def test_indeterminate_system_names_the_node() -> None:
    g = PoseGraph(2)
    for k in range(3):
        g.add_node(k, [k * 1.1, 0.1, 0.0])
    g.add_edge(0, 1, [1, 0, 0])
    g.add_edge(1, 2, [1, 0, 0], np.diag([1.0, 1.0, 1e-40]))  # positive definite, numerically singular
    with pytest.raises(OptimizationError, match=r"indeterminate linear system near node \d"):
        GtsamOptimizer(OptimizerConfig(algorithm="gn", init="file")).optimize(g)


def _with_false_loop(rng: np.random.Generator) -> tuple[PoseGraph, list[np.ndarray], PoseGraph]:
    truth = square_truth(10, laps=2)
    sigma = np.array([0.002, 0.002, np.radians(0.05)])
    clean = graph_from_truth(truth, rng, sigma, loop_lag=40, init="chain")
    bad = clean.copy()
    # Nodes 5 and 25 are 14 m apart; this closure claims they coincide, with the confidence of a good match.
    bad.add_edge(5, 25, [0.0, 0.0, 0.0], np.diag(1.0 / sigma**2), kind=EdgeKind.LOOP)
    return bad, truth, clean


@pytest.mark.parametrize("kernel", ["dcs", "cauchy"])
def test_false_loop_closure_is_rejected_by_robust_kernel(kernel: str, rng: np.random.Generator) -> None:
    bad, truth, clean = _with_false_loop(rng)
    reference = GtsamOptimizer(OptimizerConfig(init="file")).optimize(clean)
    plain = GtsamOptimizer(OptimizerConfig(init="file")).optimize(bad)
    robust = GtsamOptimizer(OptimizerConfig(robust=kernel)).optimize(bad)
    assert max_position_error(reference.poses, truth) < 0.03  # without the false closure
    assert max_position_error(plain.poses, truth) > 1.0  # the false closure wrecks the least-squares map
    assert max_position_error(robust.poses, truth) < 0.05
    assert max_position_error(robust.poses, truth) < max_position_error(reference.poses, truth) + 0.01
    assert robust.edge_weights[-1] < 1e-3 and robust.init == "file"
    assert np.all(robust.edge_weights[: len(truth) - 1] == 1.0)  # odometry never gets a kernel


def test_dcs_default_width_keeps_correct_loops(rng: np.random.Generator) -> None:
    bad, _, _ = _with_false_loop(rng)
    default = GtsamOptimizer(OptimizerConfig(robust="dcs")).optimize(bad)
    paper = GtsamOptimizer(OptimizerConfig(robust="dcs", robust_width=1.0)).optimize(bad)
    n_loops = sum(1 for e in bad.edges if e.kind is EdgeKind.LOOP)
    assert np.flatnonzero(default.edge_weights < 0.5).tolist() == [len(bad.edges) - 1]  # only the false one
    # Phi = 1 (the DCS paper's value) also down-weights most correct closures, whose initial residual is large.
    assert np.sum(paper.edge_weights < 0.5) > n_loops // 2


def test_huber_bounds_but_does_not_reject_a_false_loop(rng: np.random.Generator) -> None:
    bad, truth, _ = _with_false_loop(rng)
    plain = GtsamOptimizer(OptimizerConfig(init="file")).optimize(bad)
    huber = GtsamOptimizer(OptimizerConfig(robust="huber")).optimize(bad)
    assert huber.edge_weights[-1] < 0.01
    assert max_position_error(huber.poses, truth) < 0.2 * max_position_error(plain.poses, truth)


@pytest.mark.parametrize("dim", [2, 3])
def test_incremental_and_batch_agree(dim: int, rng: np.random.Generator) -> None:
    truth = _truth(dim)
    g = graph_from_truth(truth, rng, _sigma(dim), loop_lag=20, init="chain")
    batch = GtsamOptimizer(OptimizerConfig(relative_error_tol=1e-10)).optimize(g, covariances=[10])
    exact = OptimizerConfig(relative_error_tol=1e-10, relinearize_threshold=1e-9, wildfire_threshold=0.0)
    inc = IncrementalOptimizer(dim, exact).optimize(g, covariances=[10])
    assert inc.final_chi2 == pytest.approx(batch.final_chi2, rel=1e-9)
    assert max(np.abs(inc.poses[k][:dim] - batch.poses[k][:dim]).max() for k in g.node_ids) < 1e-6
    assert np.allclose(inc.covariances[10], batch.covariances[10], rtol=1e-6, atol=1e-15)
    # With ISAM2's default thresholds (relinearize above 0.01, partial back-substitution) they agree less tightly.
    fast = IncrementalOptimizer(dim).optimize(g)
    assert max(np.abs(fast.poses[k][:dim] - batch.poses[k][:dim]).max() for k in g.node_ids) < 1e-3


def test_incremental_add_update_as_a_pipeline_uses_it(rng: np.random.Generator) -> None:
    truth = square_truth(5, laps=2)
    sigma = _sigma(2)
    info = np.diag(1 / sigma**2)
    opt = IncrementalOptimizer(2)
    opt.add(Node(0, from_matrix(truth[0])))
    opt.update()
    for k in range(1, len(truth)):
        Z = se2.inverse(truth[k - 1]) @ truth[k] @ se2.exp(rng.normal(0, sigma))
        opt.add_node(k, from_matrix(opt.matrix(k - 1) @ Z))  # predict from the last estimate
        opt.add_edge(k - 1, k, Z, info)
        if k >= 20:
            Zl = se2.inverse(truth[k - 20]) @ truth[k] @ se2.exp(rng.normal(0, sigma))
            opt.add_edge(k - 20, k, Zl, info, kind="loop")
        opt.update()
        if k % 10 == 0:
            assert set(opt.estimate) == set(range(k + 1))
    batch = GtsamOptimizer(OptimizerConfig(init="file")).optimize(opt.graph)
    opt.update(iterations=3)
    assert opt.chi2() == pytest.approx(batch.final_chi2, rel=1e-4)
    assert opt.covariance(len(truth) - 1).shape == (3, 3)
    with pytest.raises(OptimizationError, match=r"node 99 are joined by no edge to the rest"):
        opt.add_node(99, [0, 0, 0])
        opt.update()


def test_marginal_covariance_of_a_chain_matches_the_closed_form() -> None:
    # Prior on node 0 then one edge: Sigma_1 = Ad(Z^-1) Sigma_0 Ad(Z^-1)^T + Sigma_edge (right perturbation).
    Z2 = se2.from_xytheta([1.0, 0.5, 0.4])
    Z3 = se3.exp(np.array([1.0, 0.5, -0.2, 0.1, 0.3, 0.4]))
    for dim, Z, lib in ((2, Z2, se2), (3, Z3, se3)):
        n = 3 if dim == 2 else 6
        S0 = np.diag(np.linspace(0.01, 0.06, n))
        Se = np.diag(np.linspace(0.02, 0.04, n))
        g = PoseGraph(dim)
        g.add_node(0, from_matrix(np.eye(dim + 1)))
        g.add_node(1, from_matrix(Z))
        g.add_prior(0, information=np.linalg.inv(S0))
        g.add_edge(0, 1, Z, np.linalg.inv(Se))
        r = GtsamOptimizer(OptimizerConfig(init="file")).optimize(g, covariances=True)
        Ad = lib.adjoint(lib.inverse(Z))
        assert np.allclose(r.covariances[0], S0, atol=1e-12)
        assert np.allclose(r.covariances[1], Ad @ S0 @ Ad.T + Se, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_chordal_initialization_recovers_from_a_bad_guess(dim: int, rng: np.random.Generator) -> None:
    truth = _truth(dim)
    g = graph_from_truth(truth, rng, _sigma(dim), loop_lag=20)
    lib = se2 if dim == 2 else se3
    n = 3 if dim == 2 else 6
    wild = {
        k: from_matrix(
            T @ lib.exp(np.r_[np.zeros(n // 2 if dim == 3 else 2), rng.uniform(-2.5, 2.5, 3 if dim == 3 else 1)])
        )
        for k, T in enumerate(truth)
    }
    wild[0] = g.pose(0)
    g = g.with_poses(wild)
    from_truth = g.with_poses({k: from_matrix(T) for k, T in enumerate(truth)})
    reference = GtsamOptimizer(OptimizerConfig(init="file")).optimize(from_truth)
    guess = initial_guess(g, OptimizerConfig(init="chordal"))
    assert max_position_error(guess, truth) < 0.5
    r = GtsamOptimizer(OptimizerConfig(init="chordal")).optimize(g)
    assert r.init == "chordal" and r.final_chi2 == pytest.approx(reference.final_chi2, rel=1e-6)
    assert max(np.linalg.norm(r.poses[k][:dim] - reference.poses[k][:dim]) for k in g.node_ids) < 1e-5
    from_wild = GtsamOptimizer(OptimizerConfig(init="file")).optimize(g)
    assert from_wild.final_chi2 > 10 * reference.final_chi2  # the wild guess alone ends in a local minimum


def test_optimizers_satisfy_the_protocol_and_leave_the_graph_alone(rng: np.random.Generator) -> None:
    g = graph_from_truth(_truth(2), rng, _sigma(2), loop_lag=20, init="chain")
    before = g.poses().copy()
    for opt in (GtsamOptimizer(), IncrementalOptimizer(2)):
        assert isinstance(opt, Optimizer)
        r = opt.optimize(g)
        assert np.array_equal(g.poses(), before)
        assert np.array_equal(r.apply(g).poses()[:, :2], np.stack([r.poses[k] for k in g.node_ids])[:, :2])


def test_fixed_nodes_stay_put(rng: np.random.Generator) -> None:
    truth = _truth(2)
    g = graph_from_truth(truth, rng, _sigma(2), loop_lag=20, init="chain")
    g.set_fixed(0)
    g.set_fixed(len(truth) - 1)
    r = GtsamOptimizer(OptimizerConfig(init="file")).optimize(g)
    assert r.anchored == ()
    for k in (0, len(truth) - 1):
        assert np.allclose(r.poses[k], g.pose(k), atol=1e-5)
