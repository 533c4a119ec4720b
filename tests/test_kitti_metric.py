"""The KITTI odometry metric, ATE and RPE: KISS-ICP's reference scores, peers (kiss-icp, evo), exact cases."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.trajectory import read_kitti_trajectory
from icpslam.errors import InputError
from icpslam.eval.ate import absolute_trajectory_error, align_trajectories, relative_pose_error
from icpslam.eval.kitti_metric import (
    KITTI_LENGTHS_M,
    kitti_metric,
    kitti_metric_files,
    segment_errors,
    trajectory_distances,
)
from icpslam.geometry import se3

REF = ("lidar3d", "kitti_reference_kissicp")
# KISS-ICP's own printed scores (../shared/data/lidar3d/kitti_reference_kissicp/*_result_metrics.log).
KISS_SCORES = {"00": (0.527, 0.002), "01": (0.786, 0.001)}


def _straight(n: int, step: float = 1.0) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3] = step * np.arange(n)
    return T


def _ref_files(root: Path, seq: str) -> tuple[Path, Path]:
    d = root.joinpath(*REF)
    return d / f"{seq}_{seq}_poses_kitti.txt", d / f"{seq}_{seq}_gt_kitti.txt"


# ------------------------------------------------------------------------------------------- reference scores


@pytest.mark.data
@pytest.mark.parametrize("seq", ["00", "01"])
def test_reproduces_kiss_icp_scores_to_the_printed_precision(shared_data: Path, seq: str) -> None:
    est, gt = _ref_files(shared_data, seq)
    m = kitti_metric_files(est, gt)
    t_ref, r_ref = KISS_SCORES[seq]
    assert f"{m.t_err_percent:.3f}" == f"{t_ref:.3f}"
    assert f"{m.r_err_deg_per_m:.3f}" == f"{r_ref:.3f}"
    assert m.n_segments > 600
    assert sum(k for _, _, k in m.by_length.values()) == m.n_segments
    assert set(m.by_length) == set(KITTI_LENGTHS_M)


@pytest.mark.data
@pytest.mark.parametrize("seq", ["00", "01"])
def test_matches_kiss_icp_own_implementation(shared_data: Path, seq: str) -> None:
    """The same numbers as kiss-icp's C++ metric (its ``_kitti_seq_error`` and ``_absolute_trajectory_error``)."""
    pybind = pytest.importorskip("kiss_icp.pybind.kiss_icp_pybind")
    est_f, gt_f = _ref_files(shared_data, seq)
    G = read_kitti_trajectory(gt_f).poses
    E = read_kitti_trajectory(est_f).poses
    t_k, r_k = pybind._kitti_seq_error(G, E)
    m = kitti_metric(G, E)
    assert m.t_err_percent == pytest.approx(t_k, rel=1e-6)
    # kiss-icp accumulates the rotation error in float32: agreement to 1e-3 relative.
    assert m.r_err_deg_per_m == pytest.approx(r_k, rel=1e-3)
    are_k, ate_k = pybind._absolute_trajectory_error(G, E)
    a = absolute_trajectory_error(G, E)
    assert a.rmse_m == pytest.approx(ate_k, rel=1e-6)
    assert a.rotation_rad.rmse == pytest.approx(are_k, rel=1e-5)


@pytest.mark.data
def test_ate_matches_evo(shared_data: Path) -> None:
    pytest.importorskip("evo")
    from evo.core import metrics as evo_metrics
    from evo.tools import file_interface

    est_f, gt_f = _ref_files(shared_data, "01")
    t_gt = file_interface.read_kitti_poses_file(str(gt_f))
    t_est = file_interface.read_kitti_poses_file(str(est_f))
    t_est.align(t_gt, correct_scale=False)
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((t_gt, t_est))
    stats = ape.get_all_statistics()
    a = absolute_trajectory_error(read_kitti_trajectory(gt_f).poses, read_kitti_trajectory(est_f).poses)
    assert a.rmse_m == pytest.approx(stats["rmse"], rel=1e-9)
    assert a.translation.max == pytest.approx(stats["max"], rel=1e-9)
    assert a.translation.median == pytest.approx(stats["median"], rel=1e-9)


@pytest.mark.data
def test_cli_eval_kitti(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    est, gt = _ref_files(shared_data, "01")
    assert main(["eval", "kitti", str(est), str(gt), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "0.786" in out and "0.001" in out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert f"{metrics['kitti_t_err_percent']:.3f}" == "0.786"
    assert (tmp_path / "log.txt").read_text().startswith("icpslam eval kitti")


# ------------------------------------------------------------------------------------------------ exact cases


def test_identical_trajectories_score_zero() -> None:
    G = _straight(1000)
    m = kitti_metric(G, G)
    assert m.t_err_percent == 0.0 and m.r_err_deg_per_m == 0.0
    assert absolute_trajectory_error(G, G).rmse_m == 0.0


def test_segment_selection_follows_the_devkit() -> None:
    """1 m per frame: the segment of length L from frame i ends at the first frame beyond i + L, i.e. i + L + 1;
    segments start every 10th frame and only those that end inside the trajectory count."""
    n = 1000
    seg = segment_errors(_straight(n), _straight(n))
    for L in KITTI_LENGTHS_M:
        rows = seg.length_m == L
        firsts = np.arange(0, n, 10)
        expected = firsts[firsts + int(L) + 1 < n]
        np.testing.assert_array_equal(seg.first_frame[rows], expected)
        np.testing.assert_array_equal(seg.last_frame[rows], expected + int(L) + 1)
    np.testing.assert_allclose(trajectory_distances(_straight(5, 2.0)), [0, 2, 4, 6, 8])


def test_scale_drift_gives_its_percentage() -> None:
    """An estimate stretched by 1 % along a straight line is 1 % off over every segment (exactly)."""
    G = _straight(1200)
    E = G.copy()
    E[:, :3, 3] *= 1.01
    m = kitti_metric(G, E)
    seg = m.segments
    assert seg is not None
    # Segment j - i frames long (one more than L): the error is 1 % of that displacement over L.
    expected = 0.01 * (seg.last_frame - seg.first_frame) / seg.length_m
    np.testing.assert_allclose(seg.t_err, expected, rtol=1e-9)
    assert m.r_err_deg_per_m == 0.0
    assert m.t_err_percent == pytest.approx(100 * expected.mean(), rel=1e-12)


def test_heading_drift_gives_its_rate() -> None:
    """Orientation drifting by c rad per metre about z: each segment's rotation error is c * (its length)."""
    c = 1e-4
    G = _straight(1200)
    E = G.copy()
    E[:, :3, :3] = se3.so3_exp(np.column_stack([np.zeros((1200, 2)), c * np.arange(1200)]))
    seg = segment_errors(G, E)
    np.testing.assert_allclose(seg.r_err, c * (seg.last_frame - seg.first_frame) / seg.length_m, rtol=1e-6)


def test_invariant_to_a_common_world_frame(rng: np.random.Generator) -> None:
    G = _straight(900, 1.037)  # not a whole number of metres per frame: no segment ends exactly on a boundary
    noise = se3.exp(rng.normal(0, [0.01, 0.01, 0.01, 1e-3, 1e-3, 1e-3], (900, 6)))
    E = G @ noise
    W = se3.exp(np.array([5.0, -3.0, 1.0, 0.2, -0.1, 1.0]))
    a, b = kitti_metric(G, E), kitti_metric(W @ G, W @ E)
    assert b.t_err_percent == pytest.approx(a.t_err_percent, rel=1e-9)
    assert b.r_err_deg_per_m == pytest.approx(a.r_err_deg_per_m, rel=1e-6)
    # ATE after alignment does not change either; T_gt_est recovers a world change applied to the estimate only.
    assert absolute_trajectory_error(G, W @ E).rmse_m == pytest.approx(absolute_trajectory_error(G, E).rmse_m)
    T = align_trajectories(G, W @ G)
    np.testing.assert_allclose(T @ W, np.eye(4), atol=1e-9)


def test_short_trajectory_has_no_segment_but_has_rpe() -> None:
    G = _straight(10)
    E = G.copy()
    E[:, 0, 3] *= 1.1
    m = kitti_metric(G, E)
    assert not m.valid and m.n_segments == 0 and np.isnan(m.t_err_percent)
    r = relative_pose_error(G, E)
    np.testing.assert_allclose(r.translation_errors_m, 0.1)
    assert r.translation_m.mean == pytest.approx(0.1) and r.translation_m.std == pytest.approx(0.0, abs=1e-12)


def test_ate_of_a_displaced_copy_is_zero_after_alignment() -> None:
    G = _straight(50)
    G[:, 1, 3] = np.sin(np.arange(50) / 5.0)  # not collinear
    W = se3.exp(np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3]))
    a = absolute_trajectory_error(G, W @ G)
    assert a.rmse_m < 1e-9 and a.rotation_rad.rmse < 1e-7
    assert absolute_trajectory_error(G, W @ G, "none").rmse_m > 1.0
    assert absolute_trajectory_error(G, W @ G, "origin").rmse_m < 1e-9


# ------------------------------------------------------------------------------------------------- bad input


def test_bad_input_raises_input_error() -> None:
    G = _straight(20)
    with pytest.raises(InputError, match="19 poses but the ground truth 20"):
        kitti_metric(G, G[:-1])
    bad = G.copy()
    bad[3, 0, 3] = np.nan
    with pytest.raises(InputError, match="pose 3 contains NaN"):
        kitti_metric(G, bad)
    with pytest.raises(InputError, match="expected"):
        kitti_metric(G, np.zeros((20, 3)))
    skew = G.copy()
    skew[2, :3, :3] *= 2.0
    with pytest.raises(InputError, match="not a rotation"):
        absolute_trajectory_error(skew, G)
    with pytest.raises(InputError):
        relative_pose_error(G, G, delta=0)
    with pytest.raises(InputError):
        segment_errors(G, G, lengths=(-1.0,))


def test_cli_reports_missing_segments_and_bad_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from icpslam.datasets.trajectory import write_kitti_trajectory

    write_kitti_trajectory(tmp_path / "gt.txt", _straight(10))
    write_kitti_trajectory(tmp_path / "est.txt", _straight(10, 1.05))
    assert main(["eval", "kitti", str(tmp_path / "est.txt"), str(tmp_path / "gt.txt")]) == 0
    assert "no 100 m segment fits" in capsys.readouterr().out
    write_kitti_trajectory(tmp_path / "est9.txt", _straight(9))
    assert main(["eval", "kitti", str(tmp_path / "est9.txt"), str(tmp_path / "gt.txt")]) == 1
    assert "9 poses but the ground truth 10" in capsys.readouterr().err
