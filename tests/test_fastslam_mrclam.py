"""MR.CLAM Dataset6 reader and FastSLAM per robot; the ``icpslam fastslam`` CLI."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.mrclam import mrclam_log, read_mrclam
from icpslam.datasets.registry import reader_for
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.fastslam import FastSLAMConfig, MrclamConfig, UnicycleModel, run_fastslam
from icpslam.fastslam.evaluate import dead_reckoning, path_errors, to_world
from icpslam.sim.landmarks import LandmarkWorld, SimConfig, drive


@pytest.fixture
def dataset6(shared_data: Path) -> Path:
    return shared_data / "multirobot" / "mrclam" / "Dataset6"


def test_reader_counts_and_excludes_robot_and_unknown_barcodes(dataset6: Path) -> None:
    assert reader_for(dataset6, kind="mrclam").name == "mrclam"
    ds = read_mrclam(dataset6, [1])
    assert ds.landmarks.shape == (15, 2) and list(ds.landmark_subjects) == list(range(6, 21))
    assert ds.robot_barcodes == {5, 14, 41, 32, 23}
    log, st = mrclam_log(ds, 1)
    raw = ds.robots[1].measurements
    robot_rows = np.isin(raw[:, 1], [5, 14, 41, 32, 23])
    known_rows = np.isin(raw[:, 1], list(ds.barcode_of_subject.values()))
    assert st.n_robot_observations == int(robot_rows.sum()) > 0
    assert st.n_unknown_barcodes == int((~known_rows).sum()) >= 1
    assert 43 in st.unknown_barcodes
    assert st.n_landmark_observations == log.z.shape[0] == int((known_rows & ~robot_rows).sum())
    assert log.n_landmarks == 15 and log.ids.max() < 15
    # Odometry holds between samples: every grid step's control is an odometry row.
    odo = ds.robots[1].odometry
    assert log.n_steps >= odo.shape[0] - 1
    assert np.all(np.isin(log.controls[:, 0], odo[:, 1]))
    assert log.true_poses is not None
    np.testing.assert_array_equal(log.start_pose, log.true_poses[0])


def test_fastslam_beats_dead_reckoning_on_robot1(dataset6: Path) -> None:
    ds = read_mrclam(dataset6, [1])
    cfg = MrclamConfig()  # the whole ~890 s log
    log, _ = mrclam_log(ds, 1, cfg.duration_s)
    res = run_fastslam(
        log,
        FastSLAMConfig(n_particles=50),
        UnicycleModel(cfg.sigma_v, cfg.sigma_w),
        cfg.sigma_range_m,
        np.radians(cfg.sigma_bearing_deg),
        np.random.default_rng(1),
    )
    assert log.true_poses is not None
    pe, _ = path_errors(to_world(log.start_pose, res.path), log.true_poses)
    de, _ = path_errors(to_world(log.start_pose, dead_reckoning(log)), log.true_poses)
    assert np.sqrt(np.mean(pe**2)) < 0.5 * np.sqrt(np.mean(de**2))
    assert np.sqrt(np.mean(pe**2)) < 1.0  # the arena is 7 m x 10 m; landmarks are seen from < 5 m


def test_dataset_errors(dataset6: Path, tmp_path: Path) -> None:
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat", "Robot1_Odometry.dat", "Robot1_Measurement.dat"):
        shutil.copy(dataset6 / name, tmp_path / name)
    with pytest.raises(DataNotFoundError, match="Robot1_Groundtruth"):
        read_mrclam(tmp_path, [1])
    shutil.copy(dataset6 / "Robot1_Groundtruth.dat", tmp_path / "Robot1_Groundtruth.dat")
    lines = (tmp_path / "Robot1_Measurement.dat").read_text().splitlines()
    lines[10] = "1248444190.0 \t 14 \t abc \t 0.1"
    (tmp_path / "Robot1_Measurement.dat").write_text("\n".join(lines) + "\n")
    with pytest.raises(DataFormatError) as exc:
        read_mrclam(tmp_path, [1])
    assert exc.value.line == 11
    with pytest.raises(InputError):
        read_mrclam(dataset6, [6])
    with pytest.raises(DataNotFoundError):
        read_mrclam(tmp_path / "nowhere")


def test_cli_sim_writes_the_run_folder(tmp_path: Path, shared_data: Path) -> None:
    out = tmp_path / "sim"
    rc = main(
        [
            "fastslam",
            "sim",
            "--preset",
            "bailey",
            "--out",
            str(out),
            "--particles",
            "20",
            "--set",
            "n_loops=1",
            "--set",
            "fastslam.variant=fastslam1",
            "--quiet",
        ]
    )
    assert rc == 0
    for name in (
        "config.yaml",
        "metrics.json",
        "trajectory_tum.txt",
        "ground_truth_tum.txt",
        "landmarks.csv",
        "paths.png",
        "errors.png",
        "log.txt",
    ):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    one_loop = drive(
        LandmarkWorld.from_file(shared_data / "multirobot" / "bailey_webmap" / "example_webmap.mat").waypoints,
        SimConfig(n_loops=1),
    )[1]
    assert m["n_control_steps"] == one_loop.shape[0] and m["n_landmarks_seen"] == 30
    assert m["landmark_rmse_m"] > 0 and "nees_median" in m
    tum = np.loadtxt(out / "trajectory_tum.txt")
    assert tum.shape == (one_loop.shape[0] + 1, 8)
    assert "fastslam1" in (out / "config.yaml").read_text()
    assert main(["fastslam", "sim", "--out", str(out), "--set", "nope=1", "--quiet"]) == 1
    assert main(["fastslam", "sim", "--out", str(out), "--set", "n_particles=0", "--quiet"]) == 1


def test_cli_mrclam_writes_dead_reckoning_rows(tmp_path: Path, dataset6: Path) -> None:
    out = tmp_path / "mr"
    rc = main(
        [
            "fastslam",
            "mrclam",
            str(dataset6),
            "--robot",
            "2",
            "--out",
            str(out),
            "--particles",
            "20",
            "--set",
            "mrclam.duration_s=60",
            "--no-plots",
            "--quiet",
        ]
    )
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert {
        "robot2_pose_rmse_m",
        "robot2_dr_pose_rmse_m",
        "robot2_landmark_rmse_m",
        "robot2_dr_landmark_rmse_m",
        "robot2_n_robot_observations",
    } <= set(m)
    assert (out / "trajectory_tum.txt").is_file() and (out / "dead_reckoning_tum.txt").is_file()
    assert main(["fastslam", "mrclam", str(tmp_path / "missing"), "--out", str(out), "--quiet"]) == 1
