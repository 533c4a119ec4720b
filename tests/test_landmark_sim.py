"""Landmark-world simulator (Bailey's): fidelity to the reference run, controller limits, sensor model, fleets."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.bailey import read_landmark_world
from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.datasets.registry import reader_for
from icpslam.errors import ConfigError, DataFormatError, DataNotFoundError, InputError
from icpslam.fastslam.presets import preset
from icpslam.geometry.se2 import relative_pose, wrap_angle
from icpslam.sim.landmarks import (
    PAPER_T_1_2,
    LandmarkWorld,
    SimConfig,
    VehicleSpec,
    drive,
    paper_scenario,
    range_bearing,
    simulate,
    simulate_fleet,
)


@pytest.fixture
def webmap(shared_data: Path) -> LandmarkWorld:
    return LandmarkWorld.from_file(shared_data / "multirobot" / "bailey_webmap" / "example_webmap.mat")


def test_bailey_preset_reproduces_reference_run_counts(webmap: LandmarkWorld) -> None:
    # data/README.md: the reference MATLAB run has 17,382 control steps, 1,931 observation steps, 30 of 35 seen.
    sim_cfg, fs_cfg = preset("bailey")
    assert (sim_cfg.speed_mps, sim_cfg.max_steer_deg, sim_cfg.steer_rate_dps, sim_cfg.wheelbase_m) == (3, 30, 20, 4)
    assert fs_cfg.n_particles == 100 and fs_cfg.resample_fraction == 0.75
    log = simulate(webmap, sim_cfg, np.random.default_rng(0))
    assert webmap.landmarks.shape == (35, 2) and webmap.waypoints.shape == (17, 2)
    assert log.n_steps == 17_382
    assert log.n_scans == 1_931
    assert log.landmarks_seen().size == 30


def test_mat_and_csv_worlds_agree(shared_data: Path) -> None:
    folder = shared_data / "multirobot" / "bailey_webmap"
    lm_m, wp_m, _ = read_landmark_world(folder / "example_webmap.mat")
    lm_c, wp_c, name = read_landmark_world(folder / "example_webmap_wp.csv")
    assert name == "example_webmap"
    np.testing.assert_array_equal(lm_m, lm_c)
    np.testing.assert_array_equal(wp_m, wp_c)
    assert reader_for(folder / "example_webmap_lm.csv", kind="landmark_world").name == "bailey_world"
    assert reader_for(folder / "example_webmap.mat", kind="landmark_world").name == "bailey_world"


def test_world_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "w_lm.csv"
    bad.write_text("# x,y\n1.0,2.0\n3.0,oops\n")
    with pytest.raises(DataFormatError) as exc:
        read_landmark_world(bad)
    assert exc.value.line == 3
    with pytest.raises(DataNotFoundError):
        read_landmark_world(tmp_path / "missing_lm.csv")
    (tmp_path / "junk.mat").write_bytes(b"not a mat file")
    with pytest.raises(DataFormatError):
        read_landmark_world(tmp_path / "junk.mat")


def test_bicycle_kinematics_and_steering_limits() -> None:
    cfg = SimConfig(n_loops=1)
    wp = np.array([[20.0, 0.0], [20.0, 20.0], [-5.0, 15.0]])
    poses, u, obs = drive(wp, cfg)
    V, B, dt = cfg.speed_mps, cfg.wheelbase_m, cfg.dt_control_s
    G = u[:, 1]
    assert np.all(u[:, 0] == V)
    assert np.max(np.abs(G)) <= math.radians(cfg.max_steer_deg) + 1e-12
    dG = np.diff(np.concatenate([[0.0], G]))
    assert np.max(np.abs(dG)) <= math.radians(cfg.steer_rate_dps) * dt + 1e-12
    # Every step obeys x += V dt cos(G + phi), y += V dt sin(G + phi), phi += V dt sin(G) / B.
    p, q = poses[:-1], poses[1:]
    np.testing.assert_allclose(q[:, 0], p[:, 0] + V * dt * np.cos(G + p[:, 2]), atol=1e-12)
    np.testing.assert_allclose(q[:, 1], p[:, 1] + V * dt * np.sin(G + p[:, 2]), atol=1e-12)
    np.testing.assert_allclose(wrap_angle(q[:, 2] - p[:, 2] - V * dt * np.sin(G) / B), 0.0, atol=1e-12)
    # The route ends within the tolerance of the last waypoint.
    assert np.hypot(*(poses[-1, :2] - wp[-1])) < cfg.waypoint_tolerance_m + V * dt
    assert obs.size > 0 and np.all(np.diff(obs) > 0)


def test_observations_inside_range_and_fov_with_the_configured_noise() -> None:
    rng = np.random.default_rng(3)
    world = LandmarkWorld.random(80, (-60, 60, -60, 60), rng, waypoints=[[40, 0], [40, 40], [-40, 40], [-40, -40]])
    cfg = SimConfig(n_loops=1, fov_deg=120.0, max_range_m=25.0)
    log = simulate(world, cfg, np.random.default_rng(4))
    clean = simulate(world, cfg.replace(sensor_noise=False, control_noise=False), np.random.default_rng(4))
    steps = np.repeat(clean.scan_step, np.diff(clean.scan_offsets))
    assert clean.true_poses is not None
    z_true = range_bearing(clean.true_poses[steps], world.landmarks)[np.arange(steps.size), clean.ids]
    np.testing.assert_allclose(clean.z, z_true, atol=1e-12)
    assert np.all(clean.z[:, 0] < 25.0) and np.all(np.abs(clean.z[:, 1]) < math.radians(60.0))
    # Every landmark inside range and FOV at a scan is reported (none missed).
    zz = range_bearing(clean.true_poses[clean.scan_step], world.landmarks)
    inside = (zz[..., 0] < 25.0) & (np.abs(zz[..., 1]) < math.radians(60.0))
    assert inside.sum() == clean.z.shape[0]
    # Noise statistics (thousands of samples: std within 10 %).
    np.testing.assert_array_equal(log.ids, clean.ids)
    res = log.z - clean.z
    res[:, 1] = wrap_angle(res[:, 1])
    assert res.shape[0] > 1000
    np.testing.assert_allclose(res.std(axis=0), [cfg.sigma_range_m, math.radians(cfg.sigma_bearing_deg)], rtol=0.1)
    du = log.controls - clean.controls
    np.testing.assert_allclose(du.std(axis=0), [cfg.sigma_speed_mps, math.radians(cfg.sigma_steer_deg)], rtol=0.1)


def test_fleet_has_independent_streams_and_paper_alignment() -> None:
    world, vehicles = paper_scenario(np.random.default_rng(0))
    assert world.landmarks.shape == (60, 2)
    assert np.all(np.abs(world.landmarks[:, 0]) <= 50) and np.all(np.abs(world.landmarks[:, 1]) <= 40)
    np.testing.assert_allclose(relative_pose(vehicles[0].start_pose, vehicles[1].start_pose), PAPER_T_1_2, atol=1e-9)
    cfg, _ = preset("paper")
    assert (cfg.dt_control_s, cfg.dt_observe_s) == (0.125, 1.0)
    logs = simulate_fleet(world, vehicles, cfg, np.random.default_rng(5))
    assert [lg.name for lg in logs] == ["robot1", "robot2"]
    for lg, v in zip(logs, vehicles, strict=True):
        assert lg.true_poses is not None
        np.testing.assert_array_equal(lg.true_poses[0], v.start_pose)
        np.testing.assert_array_equal(lg.start_pose, v.start_pose)
        assert np.all(np.diff(lg.scan_step) == 8)  # 1 Hz observations at 8 Hz control
        np.testing.assert_allclose(lg.t[1], 0.125)
    n = min(logs[0].n_steps, logs[1].n_steps)
    noise0 = logs[0].controls[:n] - logs[0].true_controls[:n]  # type: ignore[index]
    noise1 = logs[1].controls[:n] - logs[1].true_controls[:n]  # type: ignore[index]
    assert abs(np.corrcoef(noise0[:, 0], noise1[:, 0])[0, 1]) < 0.15
    # Same seed, same fleet.
    again = simulate_fleet(world, vehicles, cfg, np.random.default_rng(5))
    np.testing.assert_array_equal(again[1].z, logs[1].z)


def test_presets_and_overrides() -> None:
    cfg, fc = preset("paper", {"speed_mps": 2.0}, {"n_particles": 7})
    assert cfg.speed_mps == 2.0 and fc.n_particles == 7 and cfg.dt_control_s == 0.125
    with pytest.raises(ConfigError):
        preset("nope")
    with pytest.raises(ConfigError):
        preset("bailey", {"no_such_field": 1})
    with pytest.raises(ConfigError):
        preset("bailey", {"fov_deg": 400})
    assert "min_turn_radius_m" in SimConfig().to_dict()["derived"]


def test_bad_routes_and_logs() -> None:
    with pytest.raises(InputError):
        drive(np.zeros((0, 2)), SimConfig())
    with pytest.raises(InputError, match="not finished"):
        drive([[1000.0, 0.0]], SimConfig(max_steps=10))
    world = LandmarkWorld(np.array([[5.0, 0.0]]), np.array([[10.0, 0.0]]))
    log = simulate(world, SimConfig(n_loops=1), np.random.default_rng(0), VehicleSpec(world.waypoints))
    with pytest.raises(InputError, match="ids"):
        LandmarkLog(log.t, log.controls, log.scan_step, log.scan_offsets, log.z, log.ids + 5, n_landmarks=1)
    z = log.z.copy()
    z[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        LandmarkLog(log.t, log.controls, log.scan_step, log.scan_offsets, z, log.ids, n_landmarks=1)


def test_world_folder_reader(shared_data: Path, tmp_path: Path) -> None:
    src = shared_data / "multirobot" / "bailey_webmap" / "example_webmap.mat"
    shutil.copy(src, tmp_path / "w.mat")
    lm, wp, name = read_landmark_world(tmp_path)
    assert name == "w" and lm.shape == (35, 2) and wp.shape == (17, 2)
