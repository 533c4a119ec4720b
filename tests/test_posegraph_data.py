"""Pose graphs on the real benchmark files in ../shared/data/posegraph (see its README)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.errors import OptimizationError
from icpslam.posegraph.graph import relative_error, to_matrix
from icpslam.posegraph.io import read_graph, read_poses
from icpslam.posegraph.metrics import pose_errors
from icpslam.posegraph.optimizer import GtsamOptimizer, IncrementalOptimizer, OptimizerConfig
from icpslam.posegraph.sesync import PUBLISHED_OPTIMA, reweight_sesync, sesync_objective

pytestmark = pytest.mark.data


@pytest.mark.parametrize(
    ("name", "nodes", "edges"),
    [  # sizes as listed in ../shared/data/README.md
        ("intel/intel.g2o", 1728, 2512),
        ("manhattan/M3500.g2o", 3500, 5453),
        ("manhattan/olson3500.g2o", 3500, 5598),
        ("manhattan/manhattan_sesync.g2o", 3500, 5453),
        ("csail/csail.toro.graph", 1045, 1172),
        ("csail/csail_sesync.g2o", 1045, 1172),
        ("ring/ring.g2o", 434, 459),
        ("garage/parking-garage.g2o", 1661, 6275),
        ("sphere2500/sphere2500.g2o", 2500, 4949),
        ("sphere2500/sphere2500_groundtruth_edges_isam.txt", 2500, 4949),
    ],
)
def test_files_read_with_their_documented_sizes(shared_data: Path, name: str, nodes: int, edges: int) -> None:
    graph, report = read_graph(shared_data / "posegraph" / name)
    assert (len(graph), len(graph.edges)) == (nodes, edges)
    assert not report.skipped and len(graph.components()) == 1
    assert report.initialized_from_edges == (report.vertices == 0)
    if name.endswith("olson3500.g2o"):
        assert report.duplicate_pairs == 136  # "136 duplicated pairs" in the README


@pytest.mark.parametrize(
    ("key", "name"),
    [
        ("intel", "intel/intel.g2o"),
        ("csail", "csail/csail_sesync.g2o"),
        ("garage", "garage/parking-garage.g2o"),
        ("manhattan", "manhattan/manhattan_sesync.g2o"),
        ("sphere", "sphere2500/sphere2500.g2o"),
    ],
)
def test_sesync_reweighting_reaches_the_published_global_optimum(shared_data: Path, key: str, name: str) -> None:
    graph, _ = read_graph(shared_data / "posegraph" / name)
    result = GtsamOptimizer(OptimizerConfig(init="chordal")).optimize(reweight_sesync(graph))
    f = sesync_objective(graph, result.poses)
    assert abs(f - PUBLISHED_OPTIMA[key]) / PUBLISHED_OPTIMA[key] < 1e-3
    # chi^2 of the re-weighted graph equals the SE-Sync objective to first order in the residuals.
    assert result.final_chi2 == pytest.approx(f, rel=2e-3)


def test_intel_from_the_file_guess_reaches_the_optimum_too(shared_data: Path) -> None:
    graph, _ = read_graph(shared_data / "posegraph/intel/intel.g2o")
    result = GtsamOptimizer(OptimizerConfig(init="file")).optimize(reweight_sesync(graph))
    assert abs(sesync_objective(graph, result.poses) / PUBLISHED_OPTIMA["intel"] - 1.0) < 1e-3


def test_toro_frame_conversion_reproduces_sesyncs_csail_file(shared_data: Path) -> None:
    toro, _ = read_graph(shared_data / "posegraph/csail/csail.toro.graph")
    g2o, _ = read_graph(shared_data / "posegraph/csail/csail_sesync.g2o")
    for a, b in zip(toro.edges, g2o.edges, strict=True):
        assert (a.i, a.j) == (b.i, b.j) and np.array_equal(a.measurement, b.measurement)
        # SE-Sync's file holds 6 decimals of the same matrices, rotated into the measurement frame.
        assert np.allclose(a.information, b.information, rtol=1e-6, atol=1e-5)


def test_isam_values_are_square_root_information(shared_data: Path) -> None:
    """Whitening the noise of sphere2500.g2o (noisy) against the iSAM ground-truth edges gives unit variance."""
    noisy, _ = read_graph(shared_data / "posegraph/sphere2500/sphere2500.g2o")
    truth, _ = read_graph(shared_data / "posegraph/sphere2500/sphere2500_groundtruth_edges_isam.txt")
    by_pair = {(e.i, e.j): e for e in truth.edges}
    pairs = [(e, by_pair[(e.i, e.j)]) for e in noisy.edges]  # the two files list the edges in different orders
    assert len(pairs) == len(truth.edges)
    Zn = to_matrix(np.stack([a.measurement for a, _ in pairs]))
    Zt = to_matrix(np.stack([b.measurement for _, b in pairs]))
    eye = np.broadcast_to(np.eye(4), Zn.shape)
    err = relative_error(eye, Zn, Zt)  # noise of each noisy measurement around the true one
    L = np.linalg.cholesky(np.stack([b.information for _, b in pairs]))
    white = np.einsum("mji,mj->mi", L, err)  # L^T e, unit covariance if I = L L^T is the true information
    assert np.allclose(white.std(axis=0), 1.0, atol=0.05)


@pytest.mark.parametrize(
    ("name", "truth_file"),
    [
        ("ring/ring.g2o", "ring/ring_groundtruth.g2o"),
        ("manhattan/olson3500.g2o", "manhattan/olson3500_nodes_groundtruth.dat"),
        ("sphere2500/sphere2500.g2o", "sphere2500/sphere2500_groundtruth_edges_isam.txt"),
    ],
)
def test_optimization_moves_the_map_towards_ground_truth(shared_data: Path, name: str, truth_file: str) -> None:
    graph, _ = read_graph(shared_data / "posegraph" / name)
    truth = read_poses(shared_data / "posegraph" / truth_file)
    result = GtsamOptimizer().optimize(graph)
    before = pose_errors({k: graph.pose(k) for k in graph.node_ids}, truth)
    after = pose_errors(result.poses, truth)
    assert after.translation_rmse_m < before.translation_rmse_m / 5
    assert after.rotation_rmse_deg < before.rotation_rmse_deg / 2


def test_isam2_qr_handles_badly_conditioned_information(shared_data: Path) -> None:
    # csail's edge information spans 44 .. 4e8: ISAM2's Cholesky gives up, QR (the default here) does not.
    graph, _ = read_graph(shared_data / "posegraph/csail/csail_sesync.g2o")
    with pytest.raises(OptimizationError, match="indeterminate linear system near node"):
        IncrementalOptimizer(2, OptimizerConfig(factorization="cholesky")).optimize(graph)
    incremental = IncrementalOptimizer(2).optimize(graph)
    batch = GtsamOptimizer(OptimizerConfig(init="file")).optimize(graph)
    assert incremental.final_chi2 == pytest.approx(batch.final_chi2, rel=1e-4)


def test_sesync_weights_come_from_the_files_raw_information(shared_data: Path, tmp_path: Path) -> None:
    """Issue 19, "repaired input changes the problem": SE-Sync takes tau and kappa from the file's information
    blocks as written. A file whose matrices are indefinite (here: a translation-rotation cross term on every third
    edge of the garage, its blocks untouched) is repaired by clipping for the plain solve, but ``--reweight sesync``
    must weight by the raw blocks: the clipped ones would change the problem and miss its optimum."""
    from icpslam.posegraph.sesync import sesync_weights
    from icpslam.runs.posegraph import optimize_graph

    lines = (shared_data / "posegraph/garage/parking-garage.g2o").read_text().splitlines()
    edges = 0
    for k, line in enumerate(lines):
        t = line.split()
        if t[0] == "EDGE_SE3:QUAT":
            edges += 1
            if edges % 3 == 0:  # I[0, 3] (upper-triangle entry 3, field 13) = 2 sqrt(I[0, 0] I[3, 3]): indefinite
                t[13] = repr(2.0 * (float(t[10]) * float(t[25])) ** 0.5)
                lines[k] = " ".join(t)
    path = tmp_path / "garage_indefinite.g2o"
    path.write_text("\n".join(lines) + "\n")
    raw, _ = read_graph(path, repair="keep")
    clipped, report = read_graph(path, repair="clip")
    assert len(report.not_positive_definite) == edges // 3
    tau_raw, kappa_raw = sesync_weights(raw)
    tau_clip, kappa_clip = sesync_weights(clipped)
    assert not (np.allclose(tau_raw, tau_clip) and np.allclose(kappa_raw, kappa_clip))  # clipping changes them

    config = OptimizerConfig(init="chordal")
    run = optimize_graph(path, config, sesync_weights=True)
    on_raw = GtsamOptimizer(config).optimize(reweight_sesync(raw))
    on_clipped = GtsamOptimizer(config).optimize(reweight_sesync(clipped))
    for k in raw.node_ids:  # the run solved the problem of the raw weights ...
        np.testing.assert_allclose(run.result.poses[k], on_raw.poses[k], atol=1e-9)
    assert run.metrics["sesync_objective"] == pytest.approx(sesync_objective(raw, on_raw.poses), rel=1e-12)
    # ... whose optimum is lower, by SE-Sync's own objective, than where the clipped weights lead
    assert sesync_objective(raw, on_raw.poses) < sesync_objective(raw, on_clipped.poses)
