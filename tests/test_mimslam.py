"""The MIM_SLAM pipeline end to end: a simulated loop, determinism, bad input, the CLI, real KITTI frames."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.lidar import LidarScan
from icpslam.errors import ConfigError, InputError
from icpslam.eval.ate import absolute_trajectory_error, relative_pose_error
from icpslam.geometry import se3
from icpslam.posegraph.graph import EdgeKind
from icpslam.runs.slam3d import load_config, loop_truth
from icpslam.slam3d.config import Steps
from icpslam.slam3d.loop_closure import LoopClosure3DConfig
from icpslam.slam3d.mim_slam import MimSlam, MimSlamConfig, default_optimizer_config, run_mim_slam

# A quick simulated loop: the urban figure eight (one 200 m lap, it crosses itself at the centre), a 32-beam
# spinning sensor with 360 columns, every third sweep (2.4 m between frames). 70 frames reach the crossing.
N_FRAMES = 70
FAST = {"local_map_keyframes": 10, "keyframe_distance": 3.0}


@pytest.fixture(scope="module")
def sim_loop() -> tuple[list[LidarScan], np.ndarray]:
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    scenario = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0)
    sim = scenario.simulator()
    scans = [sim.frame(k).scan for k in range(0, 3 * N_FRAMES, 3)]
    gt = np.array([s.T_world_lidar for s in scans])
    return scans, np.linalg.inv(gt[0]) @ gt


def _odometry_chain(result: object) -> np.ndarray:
    """Keyframe poses from the odometry edges alone (what the front end would give without loop closure)."""
    poses = [np.eye(4)]
    for e in result.graph.edges:  # type: ignore[attr-defined]
        if e.kind is EdgeKind.ODOMETRY:
            poses.append(poses[-1] @ e.matrix)
    return np.array(poses)


@pytest.mark.slow
def test_simulated_loop_closes(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    scans, gt = sim_loop
    res = run_mim_slam(scans, MimSlamConfig(**FAST))
    assert res.poses.shape == (N_FRAMES, 4, 4)
    assert res.n_loops >= 1
    truth = loop_truth(res, gt, tolerance_m=0.2)
    assert truth["loop_closures_false"] == 0
    ate = absolute_trajectory_error(gt, res.poses).rmse_m
    assert ate < 0.1
    # The optimized keyframes are no worse than the odometry chain they started from.
    kf_gt = gt[[k.frame for k in res.keyframes.keyframes]]
    odo = absolute_trajectory_error(kf_gt, _odometry_chain(res)).rmse_m
    opt = absolute_trajectory_error(kf_gt, res.keyframes.poses()).rmse_m
    assert opt <= odo * 1.05
    # Every candidate was logged with its score and verdict; the graph holds the accepted loop edges.
    assert len(res.candidates) >= res.n_loops
    assert sum(1 for line in res.log if line.startswith("loop candidate")) == len(res.candidates)
    assert res.graph.count_kinds().get("loop", 0) == res.n_loops
    # Level 1 alone (standard ICP) drifts more than the multi-level front end on the same frames.
    base = run_mim_slam(scans, MimSlamConfig(levels=1))
    assert absolute_trajectory_error(gt, base.poses).rmse_m > ate
    # Without level 3 the keyframe graph is the odometry chain, written out as is.
    assert len(base.graph.edges) == len(base.keyframes) - 1 == len(base.graph) - 1


def test_deterministic(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    scans = sim_loop[0][:12]
    a = run_mim_slam(scans, MimSlamConfig(**FAST))
    b = run_mim_slam(scans, MimSlamConfig(**FAST))
    np.testing.assert_array_equal(a.poses, b.poses)
    assert [c.row() for c in a.candidates] == [c.row() for c in b.candidates]


def test_planar_option_and_motion_prior(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    scans, gt = sim_loop
    scans = scans[:8]
    res = run_mim_slam(scans, MimSlamConfig(levels=2, planar=True))
    rpy = se3.matrix_to_rpy(res.poses[:, :3, :3])
    np.testing.assert_allclose(rpy[:, :2], 0.0, atol=1e-12)
    np.testing.assert_allclose(res.poses[:, 2, 3], 0.0, atol=1e-12)
    # An odometry prior replaces the constant-velocity guess: with the true motion as prior the result is as good.
    slam = MimSlam(MimSlamConfig(levels=2))
    for k, s in enumerate(scans):
        slam.process(s, None if k == 0 else np.linalg.inv(gt[k - 1]) @ gt[k])
    prior = slam.result()
    assert relative_pose_error(gt[:8], prior.poses).translation_m.mean < 0.05


def _path_length(poses: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum())


def test_motion_prior_is_a_graph_factor(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    """With level 3 the prior's keyframe-to-keyframe motion is a second odometry edge: a prior that claims 5 % more
    travel, trusted at 0.1 % per metre, stretches the optimized trajectory; without the factor (initial guess only)
    ICP corrects the guess and the bias leaves no trace."""
    scans, gt = sim_loop
    scans, gt = scans[:24], gt[:24]
    stretched = gt.copy()
    stretched[:, :3, 3] *= 1.05
    tight = {"prior_sigma_translation": 1e-3, "prior_sigma_min_translation": 1e-3}

    def run(prior: np.ndarray | None, **cfg: object) -> object:
        slam = MimSlam(MimSlamConfig(**{**FAST, **cfg}))
        for k, s in enumerate(scans):
            rel = None if prior is None or k == 0 else np.linalg.inv(prior[k - 1]) @ prior[k]
            slam.process(s, rel, T_odom_lidar=None if prior is None else prior[k])
        return slam.result()

    plain = run(None)
    guess_only = run(stretched, prior_factor=False, **tight)
    fused = run(stretched, **tight)
    truthful = run(gt, **tight)
    n_kf = len(fused.keyframes)  # type: ignore[attr-defined]
    assert n_kf >= 5
    assert fused.graph.count_kinds()["odometry"] == 2 * (n_kf - 1)  # type: ignore[attr-defined]
    assert guess_only.graph.count_kinds()["odometry"] == n_kf - 1  # type: ignore[attr-defined]
    L = _path_length(gt)
    assert abs(_path_length(guess_only.poses) - _path_length(plain.poses)) < 0.005 * L  # type: ignore[attr-defined]
    assert _path_length(fused.poses) > _path_length(plain.poses) + 0.02 * L  # type: ignore[attr-defined]
    # A truthful prior fused in does not make the run worse.
    ate_plain = absolute_trajectory_error(gt, plain.poses).rmse_m  # type: ignore[attr-defined]
    assert absolute_trajectory_error(gt, truthful.poses).rmse_m <= max(ate_plain, 0.02)  # type: ignore[attr-defined]


# ------------------------------------------------------------------------------------------------- bad input


def _scan(points: np.ndarray, stamp: float, index: int) -> LidarScan:
    return LidarScan(points=points, stamp=stamp, index=index, source=f"test:{index}")


def test_bad_frames_are_skipped_and_counted(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    scans = sim_loop[0][:4]
    empty = _scan(np.zeros((0, 3)), scans[1].stamp + 0.01, 101)
    nan = _scan(np.full((500, 3), np.nan), scans[1].stamp + 0.02, 102)
    old = replace(scans[0], index=103)  # stamp earlier than the previous frame
    frames = [scans[0], scans[1], empty, nan, old, scans[2], scans[3]]
    res = run_mim_slam(frames, MimSlamConfig(levels=2))
    assert res.counts["skipped_empty"] == 2
    assert res.counts["skipped_out_of_order"] == 1
    assert res.counts["nonfinite_points"] == 500
    assert res.poses.shape[0] == 4
    assert list(res.frame_indices) == [s.index for s in scans]
    assert any("103" in line and "not after" in line for line in res.log)


def test_too_short_and_empty_sequences(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    one = run_mim_slam(sim_loop[0][:1], MimSlamConfig())
    assert one.poses.shape == (1, 4, 4) and len(one.keyframes) == 1
    assert any("only one keyframe" in line for line in one.log)
    with pytest.raises(InputError, match="no usable frame among 2 input frames"):
        run_mim_slam([_scan(np.zeros((0, 3)), 0.0, 0), _scan(np.full((9, 3), np.nan), 0.1, 1)], MimSlamConfig())
    with pytest.raises(InputError, match="no usable frame among 0"):
        run_mim_slam([], MimSlamConfig())
    with pytest.raises(ConfigError, match="min_range"):
        MimSlamConfig.create(min_range=50.0, max_range=40.0)


# ---------------------------------------------------------------------------------------------------- CLI


@pytest.mark.data
def test_cli_on_kitti_frames(shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    seq = shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05"
    out = tmp_path / "run"
    code = main(["slam3d", str(seq), "--out", str(out), "--count", "6", "--quiet", "--no-plots"])
    assert code == 0
    names = {p.name for p in out.iterdir()}
    for f in ("config.yaml", "metrics.json", "trajectory_tum.txt", "trajectory_kitti.txt", "map.ply",
              "pose_graph.g2o", "log.txt", "loop_candidates.csv", "frames.csv"):  # fmt: skip
        assert f in names, f
    assert not any(n.startswith(".") for n in names)  # no temporary leftovers
    m = json.loads((out / "metrics.json").read_text())
    assert m["frames_processed"] == 6
    # 6 frames of KITTI 05 (about 4 m): per-frame error a few cm against the official ground truth.
    assert m["rpe_trans_mean_m"] < 0.05
    assert "slam3d" in capsys.readouterr().out
    kitti = np.loadtxt(out / "trajectory_kitti.txt")
    assert kitti.shape == (6, 12)
    np.testing.assert_allclose(kitti[0], np.eye(4)[:3].reshape(-1), atol=1e-9)
    # config.yaml of a run is a valid --config for the next one: one MimSlamConfig section, the rest nested.
    cfg = load_config(out / "config.yaml")
    assert cfg == MimSlamConfig() and cfg.optimizer == default_optimizer_config()


def _sequence_of(frames: list[LidarScan], length: int | None = None) -> object:
    """A ScanSequence of ``frames``; with ``length`` > len(frames), reading past them is a KeyboardInterrupt (an
    interrupted run)."""
    from icpslam.datasets import lidar

    class Frames(lidar.ScanSequence):
        def __len__(self) -> int:
            return len(frames) if length is None else length

        def _load(self, i: int) -> LidarScan:
            if i >= len(frames):
                raise KeyboardInterrupt
            return frames[i]

        @property
        def stamps(self) -> np.ndarray:
            return np.array([s.stamp for s in frames])

    return Frames()


def test_interrupted_run_leaves_no_outputs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sim_loop: tuple[list[LidarScan], np.ndarray]
) -> None:
    from icpslam.runs import slam3d as runs_slam3d

    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of(sim_loop[0][:2], length=5))
    out = tmp_path / "run"
    # (The exit code is the shared CLI's business: with click 8.2 an abort is returned, not raised.)
    main(["slam3d", str(tmp_path), "--out", str(out), "--quiet"])
    assert not out.exists() or not any(out.iterdir())
    # Interrupted while writing the products (in the third file, after its data went out): the run folder is
    # written whole or not at all, so nothing is left: no --out, no staging folder, no temporary file.
    import icpslam.outputs

    real_fsync, calls = icpslam.outputs.os.fsync, []

    def fsync(fd: int) -> None:
        calls.append(fd)
        if len(calls) == 3:
            raise KeyboardInterrupt
        real_fsync(fd)

    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of(sim_loop[0][:3]))
    monkeypatch.setattr(icpslam.outputs.os, "fsync", fsync)
    out = tmp_path / "run2"
    main(["slam3d", str(tmp_path), "--out", str(out), "--quiet", "--no-plots"])
    monkeypatch.setattr(icpslam.outputs.os, "fsync", real_fsync)
    assert len(calls) == 3  # the interruption did happen while the products were being written
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("run2")) == []


def test_cli_counts_bad_frames_in_metrics(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sim_loop: tuple[list[LidarScan], np.ndarray]
) -> None:
    from icpslam.runs import slam3d as runs_slam3d

    scans = sim_loop[0][:3]
    empty = _scan(np.zeros((0, 3)), scans[1].stamp + 0.01, 101)
    nan = _scan(np.full((300, 3), np.nan), scans[1].stamp + 0.02, 102)
    old = replace(scans[0], index=103)
    frames = [scans[0], scans[1], empty, nan, old, scans[2]]
    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of(frames))
    out = tmp_path / "run"
    assert main(["slam3d", str(tmp_path), "--out", str(out), "--quiet", "--no-plots", "--levels", "2"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["count_input_frames"] == 6 and m["frames_processed"] == 3
    assert m["count_skipped_empty"] == 2 and m["count_skipped_out_of_order"] == 1
    assert m["count_nonfinite_points"] == 300
    log = (out / "log.txt").read_text()
    assert "frame 101: 0 usable points" in log and "frame 103: stamp" in log
    # Shorter than one keyframe: one frame gives its trajectory and says there is no graph to optimize.
    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of(scans[:1]))
    out1 = tmp_path / "one"
    assert main(["slam3d", str(tmp_path), "--out", str(out1), "--quiet", "--no-plots"]) == 0
    assert "only one keyframe" in (out1 / "log.txt").read_text()
    assert np.loadtxt(out1 / "trajectory_kitti.txt").shape == (12,)
    # Nothing usable at all: an InputError (exit code 1), and no outputs.
    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of([empty, nan]))
    out2 = tmp_path / "none"
    assert main(["slam3d", str(tmp_path), "--out", str(out2), "--quiet"]) == 1
    assert not out2.exists() or not any(out2.iterdir())


def test_cli_rejects_bad_config(tmp_path: Path) -> None:
    bad = tmp_path / "c.yaml"
    bad.write_text("MimSlamConfig:\n  levels: 7\n")
    assert main(["slam3d", str(tmp_path), "--config", str(bad), "--out", str(tmp_path / "o")]) == 1
    bad.write_text("Nonsense: {}\n")
    assert main(["slam3d", str(tmp_path), "--config", str(bad), "--out", str(tmp_path / "o")]) == 1


# ------------------------------------------------------------------------------------------------- config


def test_levels_are_decided_in_one_place() -> None:
    assert MimSlamConfig(levels=1).steps == Steps(scan_to_map=False, pose_graph=False, loop_search=False)
    assert MimSlamConfig(levels=2).steps == Steps(scan_to_map=True, pose_graph=False, loop_search=False)
    assert MimSlamConfig(levels=3).steps == Steps(scan_to_map=True, pose_graph=True, loop_search=True)
    assert MimSlamConfig(levels=3, loop={"enabled": False}).steps.loop_search is False
    assert MimSlamConfig(levels=2).to_dict()["derived"]["steps"]["pose_graph"] is False


def test_voxel_rules_are_validated() -> None:
    # The local map merges clouds kept at map_voxel: finer is an error (it used to be a silent max()), unset
    # follows map_voxel, and the effective value is written beside the fields.
    with pytest.raises(ConfigError, match=r"local_map_voxel: .*below map_voxel \(0.5 m\)"):
        MimSlamConfig.create(local_map_voxel=0.3)
    assert MimSlamConfig().local_map_voxel_m == 0.5
    coarse = MimSlamConfig.create(map_voxel=1.0)
    assert coarse.local_map_voxel_m == 1.0 and coarse.to_dict()["derived"]["local_map_voxel_m"] == 1.0
    assert MimSlamConfig.create(local_map_voxel=0.8).local_map_voxel_m == 0.8
    with pytest.raises(ConfigError, match=r"loop.pyramid_voxel_sizes: .*decreasing"):
        MimSlamConfig.create(loop={"pyramid_voxel_sizes": (2.0, 4.0)})
    with pytest.raises(ConfigError, match=r"max_threshold: .*min_threshold"):
        MimSlamConfig.create(min_threshold=4.0)
    # A partial mapping for a nested config keeps the other defaults.
    cfg = MimSlamConfig.create(loop={"fitness_ratio": 2.0}, optimizer={"robust_width": 500.0})
    assert cfg.loop == LoopClosure3DConfig(fitness_ratio=2.0)
    assert cfg.optimizer == default_optimizer_config().replace(robust_width=500.0)


def test_run_config_round_trips_and_old_layout_is_refused(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, sim_loop: tuple[list[LidarScan], np.ndarray]
) -> None:
    from icpslam.runs import slam3d as runs_slam3d

    monkeypatch.setattr(runs_slam3d, "open_lidar", lambda *a, **k: _sequence_of(sim_loop[0][:3]))
    mine = tmp_path / "mine.yaml"
    mine.write_text(
        "MimSlamConfig:\n  keyframe_distance: 3.0\n  map_voxel: 0.6\n  loop:\n    fitness_ratio: 2.0\n"
        "    pyramid_voxel_sizes: [3.0]\n  optimizer:\n    robust_width: 500.0\n"
    )
    out = tmp_path / "run"
    assert main(["slam3d", str(tmp_path), "--config", str(mine), "--out", str(out), "--quiet", "--no-plots"]) == 0
    written = load_config(out / "config.yaml")
    assert written == load_config(mine) != MimSlamConfig()
    assert written.loop.pyramid_voxel_sizes == (3.0,) and written.optimizer.robust_width == 500.0
    assert written.local_map_voxel is None and written.local_map_voxel_m == 0.6
    # A run's config.yaml is one MimSlamConfig section with the loop closure and the optimizer nested in it.
    import yaml

    doc = yaml.safe_load((out / "config.yaml").read_text())
    assert set(doc) == {"MimSlamConfig", "run"}
    assert doc["MimSlamConfig"]["loop"]["fitness_ratio"] == 2.0
    # The old three-section layout: a clear error that says how to convert it, exit code 1 from the CLI.
    old = tmp_path / "old.yaml"
    old.write_text("MimSlamConfig:\n  levels: 2\nLoopClosure3DConfig:\n  fitness_ratio: 2.0\nOptimizerConfig: {}\n")
    with pytest.raises(ConfigError, match=r"old layout.*MimSlamConfig\.loop.*MimSlamConfig\.optimizer"):
        load_config(old)
    assert main(["slam3d", str(tmp_path), "--config", str(old), "--out", str(tmp_path / "o"), "--quiet"]) == 1


def test_continuous_time_only_for_consecutive_sweeps(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    """Frames three sweeps apart (the fixture keeps every third) are registered rigidly whatever continuous_time
    says (ct_max_gap_sweeps = 2.5); with the gate opened, level 2 estimates their twists and the answer moves."""
    scans = sim_loop[0][:8]
    off = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="off"))
    gated = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2"))
    np.testing.assert_array_equal(gated.poses, off.poses)
    opened = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2", ct_max_gap_sweeps=10.0))
    assert not np.array_equal(opened.poses, off.poses)


def test_continuous_time_counts_a_sector_sensors_sweeps() -> None:
    """The gate's unit is the sensor's sweep period, not the span of the points' times: a 70 deg forward cone keeps
    a fifth of each turn (times 0.04-0.06 s of a 0.1 s sweep), and its consecutive sweeps (0.1 s apart) are
    registered in continuous time; told that a sweep lasts 0.02 s, the same frames are five sweeps apart: rigid."""
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    cone = {"cone_deg": 70.0, "elevation_min_deg": -35.0, "elevation_max_deg": 35.0, "elevation_split_deg": None}
    sensor = sensor_preset("hdl64e", columns=360, rings=32, **cone)
    sim = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0).simulator()
    scans = [sim.frame(k).scan for k in range(6)]
    times = scans[1].times
    assert times is not None and np.ptp(times) < 0.03 and 0.1 > 1.5 * np.max(times)  # the old gate's rigid case
    off = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="off"))
    ct = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2"))
    assert not np.array_equal(ct.poses, off.poses)
    short = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2", sweep_period=0.02))
    np.testing.assert_array_equal(short.poses, off.poses)


def test_continuous_time_for_every_second_sweep() -> None:
    """Frames two sweeps apart are within the default gate (2.5 sweeps): level 2 estimates their twists, and the
    answer moves from the rigid one; a gate of 1.5 sweeps registers them rigidly."""
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    sim = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0).simulator()
    scans = [sim.frame(k).scan for k in range(0, 12, 2)]
    off = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="off"))
    ct = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2"))
    assert not np.array_equal(ct.poses, off.poses)
    narrow = run_mim_slam(scans, MimSlamConfig(levels=2, continuous_time="level2", ct_max_gap_sweeps=1.5))
    np.testing.assert_array_equal(narrow.poses, off.poses)


def test_level2_refinement_is_seeded_and_off_by_default(sim_loop: tuple[list[LidarScan], np.ndarray]) -> None:
    """level2_refine_points: GICP of a random subset of the kept points after level 2, drawn with a generator seeded
    by level2_refine_seed (the same seed, the same poses; another seed, other draws); 0 (the default) is level 2
    alone. The subset must be smaller than the kept cloud for the seed to matter (about 3k points here)."""
    scans, gt = sim_loop
    scans, gt = scans[:8], gt[:8]
    base = run_mim_slam(scans, MimSlamConfig(levels=2))
    np.testing.assert_array_equal(
        base.poses, run_mim_slam(scans, MimSlamConfig(levels=2, level2_refine_points=0)).poses
    )
    cfg = MimSlamConfig(levels=2, level2_refine_points=500)
    a, b = run_mim_slam(scans, cfg), run_mim_slam(scans, cfg)
    np.testing.assert_array_equal(a.poses, b.poses)
    other = run_mim_slam(scans, cfg.with_overrides({"level2_refine_seed": 1}))
    assert not np.array_equal(other.poses, a.poses)
    for res in (a, other):
        assert res.judgement.get("frames_lost", 0) == 0
        assert absolute_trajectory_error(gt, res.poses).rmse_m < 0.05


@pytest.mark.data
@pytest.mark.parametrize("seq", ["01", "03", "05"])
def test_level2_refinement_lowers_the_kitti_frame_to_frame_error(shared_data: Path, seq: str) -> None:
    """On real KITTI frames the fine refinement (8000 of the 0.25 m kept points) lowers the mean frame-to-frame
    translation error of the default on every kitti_mini sequence. Measured (m, default -> refined, seed 0): 01
    0.0462 -> 0.0339, 03 0.0274 -> 0.0241, 05 0.0179 -> 0.0085 (small_gicp GICP: 0.0395, 0.0239, 0.0091; the seed
    moves the refined figures by up to 0.006, 0.0003 and 0.001: benchmarks/results/kitti_fine.md)."""
    from icpslam.datasets.kitti import KittiSequence

    ks = KittiSequence(shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq)
    assert ks.ground_truth is not None
    frames = [ks[i] for i in range(len(ks))]
    errors = []
    for cfg in (MimSlamConfig(), MimSlamConfig(map_voxel=0.25, level2_refine_points=8000)):
        res = run_mim_slam(frames, cfg)
        assert res.judgement.get("frames_lost", 0) == 0
        errors.append(relative_pose_error(ks.ground_truth, res.poses).translation_m.mean)
    assert errors[1] < errors[0]


def test_level2_refinement_shares_its_cloud_with_the_next_level1(monkeypatch: pytest.MonkeyPatch) -> None:
    """Consecutive sweeps (continuous time at level 2): the fine refinement deskews the kept cloud with the sweep's
    own twist, which is the frame's kept cloud, so the next frame's level 1 reuses its tree and normals
    (TargetCache.adopt). The poses equal those of a run that builds everything afresh."""
    from icpslam.registration.icp import TargetCache
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    sim = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0).simulator()
    scans = [sim.frame(k).scan for k in range(8)]
    cfg = MimSlamConfig(levels=2, level2_refine_points=500)
    adopted: list[object] = []
    real_adopt = TargetCache.adopt
    monkeypatch.setattr(TargetCache, "adopt", lambda self, model: (adopted.append(model), real_adopt(self, model)))
    shared = run_mim_slam(scans, cfg)
    assert len(adopted) >= len(scans) - 2  # every frame with a sweep twist handed its cloud on
    monkeypatch.setattr(TargetCache, "adopt", lambda self, model: None)
    fresh = run_mim_slam(scans, cfg)
    np.testing.assert_array_equal(shared.poses, fresh.poses)
