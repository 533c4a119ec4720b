"""The 2D pipeline on simulated worlds: loop closure on the laboratory loop, the corridor, outputs, bad input."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.laserscan import Laser2DLog, LaserScan
from icpslam.errors import InputError
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.geometry import se2
from icpslam.geometry.se2 import to_se3 as se2_to_se3
from icpslam.mapping.grid import occupancy_iou
from icpslam.runs.slam2d import write_slam_outputs
from icpslam.sim.laser2d import (
    DiffDriveConfig,
    OdometryErrorConfig,
    laboratory_route,
    laboratory_world,
    laser_preset,
    long_corridor_world,
    simulate_run,
)
from icpslam.slam2d.pipeline import Slam2DConfig, Slam2DResult, run_slam2d

# Wheel odometry much worse than the simulator's default, so that odometry alone drifts by metres.
BAD_ODOMETRY = OdometryErrorConfig(
    left_scale_error=0.01, right_scale_error=-0.01, wheelbase_error=0.03, wheel_noise=0.005
)


def lab_loop(seed: int = 7) -> Laser2DLog:
    """Corridor -> lab S1 -> lab N1 -> east along the corridor and back to the start (81 m, 902 scans)."""
    rng = np.random.default_rng(seed)
    return simulate_run(
        laboratory_world(),
        laboratory_route(["S1", "N1"]),
        laser_preset("sick_lms200"),
        rng,
        odometry_error=BAD_ODOMETRY,
        robot=DiffDriveConfig(scan_rate=5.0),
    )


def ate(log: Laser2DLog, poses: np.ndarray) -> float:
    return absolute_trajectory_error(se2_to_se3(log.true_poses()), se2_to_se3(poses), "se3").rmse_m


@pytest.fixture(scope="module")
def loop_log() -> Laser2DLog:
    return lab_loop()


@pytest.fixture(scope="module")
def loop_run(loop_log: Laser2DLog) -> Slam2DResult:
    return run_slam2d(loop_log, Slam2DConfig())


def test_loop_closes_on_the_laboratory_loop(loop_log: Laser2DLog, loop_run: Slam2DResult) -> None:
    odo = ate(loop_log, loop_log.odom_poses())
    full = ate(loop_log, loop_run.poses)
    assert odo > 2.0  # odometry alone drifts by metres
    assert full < 0.05  # the target: ATE after optimization < 5 cm
    assert loop_run.metrics()["loop_closures_accepted"] >= 5
    # every candidate is in the log with its scores and its outcome
    cand_lines = [line for line in loop_run.log if line.startswith("loop kf")]
    assert len(cand_lines) >= len(loop_run.candidates)
    assert all(
        ("corr" in line and ("accepted" in line or "rejected" in line or "verified" in line))
        for line in cand_lines
        if "distance" in line
    )


def test_each_level_adds_accuracy(loop_log: Laser2DLog, loop_run: Slam2DResult) -> None:
    s2s = run_slam2d(loop_log, Slam2DConfig(mode="scan_to_scan"))
    fe = run_slam2d(loop_log, Slam2DConfig(mode="frontend"))
    e_s2s, e_fe, e_full = ate(loop_log, s2s.poses), ate(loop_log, fe.poses), ate(loop_log, loop_run.poses)
    assert e_full < e_fe < e_s2s
    assert s2s.metrics()["loop_candidates"] == 0 and fe.metrics()["loop_candidates"] == 0


def test_same_run_twice_gives_the_same_result(loop_log: Laser2DLog) -> None:
    part = Laser2DLog(loop_log.scans[:450], loop_log.report, loop_log.odometry)
    first = run_slam2d(part, Slam2DConfig())
    again = run_slam2d(part, Slam2DConfig())
    assert first.metrics()["loop_candidates"] > 0
    assert np.array_equal(again.poses, first.poses)
    assert [c.status for c in again.candidates] == [c.status for c in first.candidates]
    # and the simulation itself is seeded
    assert np.array_equal(lab_loop().scans[100].ranges, loop_log.scans[100].ranges)


def test_frames_and_map_odom_correction(loop_log: Laser2DLog, loop_run: Slam2DResult) -> None:
    mo = loop_run.map_odom()
    assert mo is not None
    # T_map_base = T_map_odom T_odom_base for every scan
    back = se2.compose_poses(mo, loop_log.odom_poses())
    assert np.allclose(back[:, :2], loop_run.poses[:, :2], atol=1e-9)
    assert np.allclose(se2.wrap_angle(back[:, 2] - loop_run.poses[:, 2]), 0.0, atol=1e-9)
    # the correction grows with the odometry's drift
    assert np.hypot(*mo[-1, :2]) > 1.0


def test_outputs_are_written_and_reload(tmp_path: Path, loop_log: Laser2DLog, loop_run: Slam2DResult) -> None:
    from icpslam.datasets.carmen import read_carmen
    from icpslam.datasets.poses2d import read_trajectory2d
    from icpslam.mapping.mapfiles import load_ros_map
    from icpslam.posegraph.io import read_graph

    _, mres, _ = write_slam_outputs(loop_run, loop_log, tmp_path)
    for name in (
        "trajectory_tum.txt",
        "keyframes_tum.txt",
        "map_odom_tum.txt",
        "corrected.clf",
        "pose_graph.g2o",
        "map.pgm",
        "map.yaml",
        "map.png",
        "loop_candidates.csv",
    ):
        assert (tmp_path / name).is_file(), name
    stamps, poses = read_trajectory2d(tmp_path / "trajectory_tum.txt")
    assert np.allclose(poses, loop_run.poses, atol=1e-6) and stamps.shape == loop_run.stamps.shape
    graph, _ = read_graph(tmp_path / "pose_graph.g2o")
    assert len(graph) == len(loop_run.keyframe_scans)
    assert sum(e.kind.value == "loop" for e in graph.edges) == loop_run.metrics()["loop_closures_accepted"]
    # the corrected CARMEN log carries the corrected laser poses
    clog = read_carmen(tmp_path / "corrected.clf")
    assert clog.logged_poses is not None
    laser = se2.compose_poses(loop_run.poses, loop_log.scans[0].T_base_laser)
    assert np.allclose(clog.logged_poses, laser, atol=1e-9)
    # the saved map reloads and matches the world (IoU of occupied cells against the true occupancy)
    m = load_ros_map(tmp_path / "map.yaml")
    assert m.classes.shape == mres.grid.shape
    occ = m.classes == 100
    truth = laboratory_world().occupancy(m.resolution, m.origin[:2], m.classes.shape)
    seen = occ | (m.classes == 0)
    iou_slam = occupancy_iou(occ, truth, seen)
    assert iou_slam > 0.5


def test_corridor_is_handled_without_a_jump() -> None:
    rng = np.random.default_rng(3)
    world = long_corridor_world(60.0, 2.0)
    laser = laser_preset("sick_lms200", range_max=8.0)
    route = np.array([[2.0, 1.0], [40.0, 1.0]])
    log = simulate_run(world, route, laser, rng, odometry_error=BAD_ODOMETRY, robot=DiffDriveConfig(scan_rate=5.0))
    res = run_slam2d(log, Slam2DConfig(mode="frontend"))
    assert res.metrics().get("frontend_degenerate", 0) > 0
    assert any("degenerate match" in line and "weak along x" in line for line in res.log)
    truth = log.true_poses()
    step_est = np.hypot(*np.diff(res.poses[:, :2], axis=0).T)
    step_true = np.hypot(*np.diff(truth[:, :2], axis=0).T)
    assert np.max(np.abs(step_est - step_true)) < 0.03  # no jump along the corridor
    # across the corridor (observable) the estimate stays on the true line
    assert np.max(np.abs(res.poses[:, 1] - truth[:, 1])) < 0.05


def test_point_to_point_is_selectable(loop_log: Laser2DLog) -> None:
    short = Laser2DLog(loop_log.scans[:150], loop_log.report, loop_log.odometry)
    cfg = Slam2DConfig(mode="frontend")
    cfg = cfg.replace(
        frontend=cfg.frontend.replace(registration=cfg.frontend.registration.replace(method="point_to_point"))
    )
    res = run_slam2d(short, cfg)
    truth = short.true_poses()
    assert ate(short, res.poses) < 0.1
    assert np.hypot(*(res.poses[-1, :2] - truth[-1, :2])) < 0.2


def test_constant_velocity_without_odometry(loop_log: Laser2DLog) -> None:
    # inside lab S1: a corridor start would be degenerate, and without odometry nothing fills the weak axis
    lo = int(np.flatnonzero(loop_log.true_poses()[:, 1] < 8.0)[0])
    part = Laser2DLog(loop_log.scans[lo : lo + 150], loop_log.report)
    scans = [replace(s, odom_pose=None) for s in part.scans]
    res = run_slam2d(Laser2DLog(scans, loop_log.report), Slam2DConfig(mode="frontend"))
    assert res.odometry is None and res.map_odom() is None
    assert ate(part, res.poses) < 0.1
    with pytest.raises(InputError, match="no odometry"):
        run_slam2d(
            Laser2DLog(scans, loop_log.report),
            Slam2DConfig().replace(frontend=Slam2DConfig().frontend.replace(motion_model="odometry")),
        )


def test_bad_input_raises_clear_errors(tmp_path: Path, loop_log: Laser2DLog) -> None:
    with pytest.raises(InputError, match="no scans"):
        run_slam2d(Laser2DLog([], loop_log.report))
    dead = [
        LaserScan.from_ranges(
            s.stamp,
            np.full(s.count, np.nan),
            s.angle_min,
            s.angle_increment,
            s.range_min,
            s.range_max,
            odom_pose=s.odom_pose,
        )
        for s in loop_log.scans[:20]
    ]
    with pytest.raises(InputError, match="every range of every scan is invalid"):
        run_slam2d(Laser2DLog(dead, loop_log.report))
    # through the CLI: an empty log and a log without odometry fail with exit code 1 and leave no output folder
    empty = tmp_path / "empty.clf"
    empty.write_text("# nothing here\n")
    out = tmp_path / "out_empty"
    assert main(["slam2d", str(empty), "--out", str(out), "--quiet"]) == 1
    assert not out.exists()
    raw = tmp_path / "noodom.log"  # RAWLASER lines carry no odometry and there are no ODOM lines
    raw.write_text("RAWLASER1 0 -1.5707 3.1415 0.0174 10.0 0.01 0 5 1 1 1 1 1 0 1.0 host 1.0\n")
    out2 = tmp_path / "out_noodom"
    assert main(["slam2d", str(raw), "--out", str(out2), "--quiet"]) == 1
    assert not out2.exists()


def test_cli_maps_a_ros2_bag(tmp_path: Path, loop_log: Laser2DLog) -> None:
    from icpslam.sim.laser2d import export_rosbag

    short = Laser2DLog(loop_log.scans[:60], loop_log.report, loop_log.odometry, loop_log.ground_truth)
    bag = export_rosbag(short, tmp_path / "run_bag")
    out = tmp_path / "out"
    assert main(["slam2d", str(bag), "--out", str(out), "--quiet"]) == 0
    names = ("trajectory_tum.txt", "map.yaml", "map.pgm", "pose_graph.g2o", "config.yaml", "metrics.json", "log.txt")
    for name in names:
        assert (out / name).is_file(), name
    # the saved config reproduces the run's options
    assert main(["slam2d", str(bag), "--out", str(tmp_path / "again"), "--quiet", "--config",
                 str(out / "config.yaml")]) == 0  # fmt: skip
    assert (tmp_path / "again" / "trajectory_tum.txt").read_text() == (out / "trajectory_tum.txt").read_text()
