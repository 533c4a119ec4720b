"""``icpslam benchmark lidar``: several sequences at once on a Dask LocalCluster, one output folder each and a
summary table; and the odometry prior read from a pose file."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.trajectory import read_tum_trajectory, write_kitti_trajectory, write_tum_trajectory
from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se3
from icpslam.runs.dask_executor import run_tasks
from icpslam.runs.lidar_benchmark import run_benchmark, sequence_names
from icpslam.runs.slam3d import load_config, load_prior
from icpslam.slam3d.mim_slam import OdometryPrior

FRAMES = 8


def _write_sequence(root: Path, seed: int) -> Path:
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset, write_kitti_sequence

    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    scenario = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=seed)
    write_kitti_sequence(root, scenario.simulator(), frames=range(0, 3 * FRAMES, 3))
    return root / "sequences" / "00"


@pytest.fixture(scope="module")
def two_sequences(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    base = tmp_path_factory.mktemp("bench")
    return [_write_sequence(base / f"sim{seed}", seed) for seed in (0, 1)]


def test_sequence_names_are_distinct() -> None:
    assert sequence_names([Path("/a/sequences/00"), Path("/b/sequences/01")]) == ["00", "01"]
    assert sequence_names([Path("/a/sequences/00"), Path("/b/sequences/00")]) == ["a_sequences_00", "b_sequences_00"]


def test_benchmark_two_sequences_on_a_local_cluster(two_sequences: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "bench"
    bad = tmp_path / "empty_folder"
    bad.mkdir()
    config = load_config(None, levels=2)
    results = run_benchmark(
        [*two_sequences, bad], out, config, {"start": 0, "count": None, "stride": 1}, workers=1,
        processes=False, plots=False,
    )  # fmt: skip
    names = sequence_names([*two_sequences, bad])
    assert list(results) == names
    for name in names[:2]:
        m = results[name]
        assert "error" not in m, m
        assert m["frames_processed"] == FRAMES
        # 8 frames 2.4 m apart of a clean simulation: a few cm of drift at most.
        assert m["rpe_trans_mean_m"] < 0.05
        folder = out / name
        for f in ("config.yaml", "metrics.json", "trajectory_tum.txt", "trajectory_kitti.txt", "map.ply", "log.txt"):
            assert (folder / f).is_file(), f
        assert json.loads((folder / "metrics.json").read_text())["frames_processed"] == FRAMES
        assert len(read_tum_trajectory(folder / "trajectory_tum.txt")) == FRAMES
    # The two simulated worlds differ (seeds 0 and 1): their runs are not copies of each other.
    assert results[names[0]]["ate_odometry_rmse_m"] != results[names[1]]["ate_odometry_rmse_m"]
    # A sequence that cannot be read is a row with its error, the others still run.
    assert "error" in results[names[2]]
    rows = list(csv.DictReader((out / "summary.csv").open()))
    assert [r["sequence"] for r in rows] == names
    assert rows[2]["error"] and not rows[0]["error"]
    assert int(rows[0]["frames_processed"]) == FRAMES
    md = (out / "summary.md").read_text()
    assert all(n in md for n in names)
    flat = json.loads((out / "metrics.json").read_text())
    assert flat["sequences"] == 3 and flat["sequences_failed"] == 1
    assert flat[f"{names[1]}/frames_processed"] == FRAMES


def test_benchmark_cli_without_dask_and_bad_scheduler(two_sequences: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "cli"
    code = main(["benchmark", "lidar", str(two_sequences[0]), "--out", str(out), "--workers", "0", "--levels", "1",
                 "--count", "4", "--no-plots"])  # fmt: skip
    assert code == 0
    assert json.loads((out / "00" / "metrics.json").read_text())["frames_processed"] == 4
    # An unreachable scheduler is a ConfigError, not a hang or a traceback.
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        run_tasks(len, [("a", ([1],))], lambda k, v: None, scheduler="tcp://127.0.0.1:9", connect_timeout="1s")


def test_run_tasks_in_process_and_on_threads() -> None:
    for workers, processes in ((0, True), (2, False)):
        got: dict[str, int] = {}
        used = run_tasks(sum, [(f"t{i}", ([i, i],)) for i in range(4)], got.__setitem__, workers=workers,
                         processes=processes)  # fmt: skip
        assert got == {f"t{i}": 2 * i for i in range(4)}
        assert used == ("in-process" if workers == 0 else 2)


# --------------------------------------------------------------------------------------------- odometry prior


def test_odometry_prior_from_tum_and_kitti_files(two_sequences: list[Path], tmp_path: Path) -> None:
    seq = two_sequences[0]
    truth = read_tum_trajectory(seq / "poses_lidar_tum.txt")
    assert truth.stamps is not None
    # An odometry frame far from the map frame: only relative motions may matter.
    T_odom_world = se3.exp(np.array([50.0, -20.0, 3.0, 0.1, -0.05, 1.0]))
    odo = T_odom_world @ truth.poses
    tum = write_tum_trajectory(tmp_path / "odo_tum.txt", odo, truth.stamps)
    prior = load_prior(tum)
    assert prior.stamps is not None
    np.testing.assert_allclose(prior.pose_at(float(truth.stamps[3]), 3), odo[3], atol=1e-6)
    mid = 0.5 * float(truth.stamps[3] + truth.stamps[4])
    np.testing.assert_allclose(prior.pose_at(mid, 99), se3.interpolate(odo[3], odo[4], 0.5), atol=1e-6)
    assert prior.pose_at(float(truth.stamps[-1]) + 1.0, 0) is None
    # A KITTI pose file is indexed by frame; in the cam0 convention it is converted with Tr.
    Tr = se3.exp(np.array([0.1, 0.2, 0.3, 1.2, -1.2, 1.2]))
    kit = write_kitti_trajectory(tmp_path / "odo_kitti.txt", Tr @ odo @ np.linalg.inv(Tr))
    by_index = load_prior(kit, Tr=Tr)
    assert by_index.stamps is None
    np.testing.assert_allclose(by_index.pose_at(-5.0, 2), odo[2], atol=1e-6)
    assert by_index.pose_at(0.0, len(odo)) is None
    with pytest.raises(InputError, match="strictly increasing"):
        OdometryPrior(odo[:3], np.array([0.0, 0.2, 0.1]))


def test_slam3d_uses_the_prior(two_sequences: list[Path], tmp_path: Path) -> None:
    """The prior is level 1's initial guess: a truthful prior keeps the run accurate, while a prior that claims
    the vehicle stood still (a wrong guess of 2.4 m per frame, beyond the correspondence gate) visibly degrades
    level 1; level 2 then has to rescue it."""
    seq = two_sequences[0]
    truth = read_tum_trajectory(seq / "poses_lidar_tum.txt")
    assert truth.stamps is not None
    good = write_tum_trajectory(tmp_path / "good.txt", truth.poses, truth.stamps)
    still = write_tum_trajectory(tmp_path / "still.txt", np.tile(np.eye(4), (len(truth), 1, 1)), truth.stamps)
    runs = {}
    for name, f in (("good", good), ("still", still)):
        out = tmp_path / name
        code = main(["slam3d", str(seq), "--out", str(out), "--levels", "1", "--prior", str(f), "--quiet",
                     "--no-plots"])  # fmt: skip
        assert code == 0
        runs[name] = json.loads((out / "metrics.json").read_text())
        assert "odometry prior" in (out / "log.txt").read_text()
    assert runs["good"]["rpe_trans_mean_m"] < 0.05
    assert runs["still"]["rpe_trans_mean_m"] > 2 * runs["good"]["rpe_trans_mean_m"]
    assert main(["slam3d", str(seq), "--out", str(tmp_path / "x"), "--prior", str(tmp_path / "none.txt")]) == 1
