"""Simulated datasets with ground truth, written as run folders (``icpslam sim laser2d`` / ``sim lidar3d``).

2D laser (``sim laser2d``):

| file | content |
|---|---|
| ``sim.clf`` | the run as a CARMEN log (FLASER + ODOM + TRUEPOS lines) |
| ``sim_bag/`` or ``sim.bag`` | the run as a ROS 2 (sqlite3 / mcap) or ROS 1 bag: scans, odometry, TF, truth |
| ``ground_truth_tum.txt`` | T_world_base at every odometry sample (TUM) |
| ``odometry_tum.txt`` | T_odom_base at every odometry sample (TUM) |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the laser, robot and odometry-error models; scans, path, drift |

3D LiDAR (``sim lidar3d``): ``sequences/<seq>/`` in KITTI's layout (``velodyne/``, ``velodyne_times/``,
``velodyne_rings/``, ``labels/``, ``calib.txt``, ``times.txt``; the ground truth as ``poses.txt``, KITTI cam0, and
``poses_lidar_tum.txt``, TUM), ``world.png`` and ``scan.png``, ``config.yaml``, ``metrics.json``, ``log.txt``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.config import check_memory
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.errors import DataFormatError, InputError
from icpslam.geometry import se2
from icpslam.inputs import read_table, table_row_line
from icpslam.runs.folder import RunFolder
from icpslam.sim import laser2d as sim2d
from icpslam.sim.lidar3d import SensorModel, WorldConfig, make_scenario, plot_scan, plot_world, write_kitti_sequence

FloatArray = NDArray[np.float64]
BAG_STORAGES = ("sqlite3", "mcap", "ros1")


@dataclass
class SimRun:
    metrics: dict[str, Any]
    files: list[Path]


def laser2d_world(world: str, rooms: list[str] | None, waypoints: str | Path | None) -> tuple[Any, FloatArray]:
    """The world and the route of ``sim laser2d``: laboratory (its rooms), corridor, room, or an occupancy image /
    map_server YAML (with ``waypoints``, a text file of ``x y`` rows)."""
    route: FloatArray | None
    if world == "laboratory":
        w = sim2d.laboratory_world()
        route = sim2d.laboratory_route(rooms) if rooms else w.route
    elif world == "corridor":
        w = sim2d.long_corridor_world()
        route = w.route
    elif world == "room":
        w = sim2d.as_world(sim2d.room_world())
        route = np.array([[1.0, 3.0], [7.0, 3.0], [7.0, 1.0], [4.0, 0.6], [1.0, 3.0]])
    else:
        w = sim2d.world_from_image(world)
        route = None
    if waypoints is not None:
        route = read_table(waypoints, (2, 16), "x y per waypoint, in metres")[:, :2]
        if route.shape[0] < 2:
            raise DataFormatError(waypoints, None, f"{route.shape[0]} waypoints: a route needs at least 2")
        x0, y0, x1, y1 = w.bounds
        outside = np.flatnonzero((route[:, 0] < x0) | (route[:, 0] > x1) | (route[:, 1] < y0) | (route[:, 1] > y1))
        if outside.size:
            k = int(outside[0])
            raise DataFormatError(
                waypoints, table_row_line(waypoints, k), f"waypoint ({route[k, 0]:g}, {route[k, 1]:g}) is outside "
                f"the world {world!r} (x {x0:g}..{x1:g} m, y {y0:g}..{y1:g} m): the robot would scan nothing",
            )  # fmt: skip
    if route is None:
        raise InputError(f"world {world!r} has no route: pass --waypoints FILE")
    return w, route


def sim_laser2d(
    out: str | Path,
    *,
    world: str = "laboratory",
    rooms: list[str] | None = None,
    waypoints: str | Path | None = None,
    laser: sim2d.LaserModel,
    robot: sim2d.DiffDriveConfig,
    errors: sim2d.OdometryErrorConfig,
    people: bool = False,
    seed: int = 0,
    start_stamp: float = 1.7e9,
    carmen: bool = True,
    bag: bool = True,
    storage: str = "sqlite3",
    overwrite: bool = False,
) -> SimRun:
    """Simulate a differential-drive robot with a 2D laser through ``world``; write the run folder above."""
    if storage not in BAG_STORAGES:
        raise InputError(f"bag storage must be one of {', '.join(BAG_STORAGES)}, got {storage!r}")
    folder = RunFolder(out, overwrite)
    w, route = laser2d_world(world, rooms, waypoints)
    # The log is kept in memory, then written: about 48 bytes a beam (ranges, masks, the text of the CARMEN line).
    seconds = min(robot.max_duration, float(np.hypot(*np.diff(route, axis=0).T).sum()) / robot.speed)
    check_memory(seconds * robot.scan_rate * laser.beams * 48.0, f"a simulated log of {seconds:.0f} s",
                 "are the waypoints far apart, or the scan rate too high?")  # fmt: skip
    rng = np.random.default_rng(seed)
    walkers = sim2d.laboratory_people() if people and w.name == "laboratory" else []
    log = sim2d.simulate_run(
        w, route, laser, rng, robot=robot, odometry_error=errors, people=walkers, start_stamp=start_stamp
    )
    gt, odo = log.ground_truth, log.odometry
    assert gt is not None and odo is not None  # the simulator always writes both
    drift = np.hypot(*(odo.poses[-1, :2] - gt.poses[-1, :2]))
    metrics = {
        "scans": len(log.scans),
        "beams_per_scan": log.scans[0].count,
        "duration_s": float(log.params["duration_s"]),
        "path_length_m": float(log.params["path_length_m"]),
        "final_odometry_error_m": float(drift),
        "seed": seed,
    }
    files = []
    with folder:
        if carmen:
            files.append(sim2d.export_carmen(log, folder.file("sim.clf")))
        if bag:
            name = "sim.bag" if storage == "ros1" else "sim_bag"
            files.append(sim2d.export_rosbag(log, folder.file(name), storage=storage, overwrite=True))
        files.append(write_tum_trajectory(folder.file("ground_truth_tum.txt"), se2.to_se3(gt.poses), gt.stamps))
        files.append(write_tum_trajectory(folder.file("odometry_tum.txt"), se2.to_se3(odo.poses), odo.stamps))
        folder.save_config(laser, robot, errors, extra={"world": world, "rooms": rooms, "people": len(walkers)})
        folder.save_metrics(metrics)
        folder.log(log.report.summary())
        folder.log("files: " + ", ".join(p.name for p in files))
    return SimRun(metrics, [folder.final(p.name) for p in files])


def sim_lidar3d(
    out: str | Path,
    config: WorldConfig,
    sensor: SensorModel,
    seed: int = 0,
    frames: int | None = None,
    stride: int = 1,
    sequence: str = "00",
    plot: bool = True,
    overwrite: bool = False,
) -> dict[str, Any]:
    """``icpslam sim lidar3d``: build the scenario, write the KITTI-layout sequence (table above) and the run files
    (config.yaml, metrics.json, log.txt, world.png and scan.png of the first frame) into ``out``, whole or not at
    all; returns the metrics."""
    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    with RunFolder(out, overwrite) as run:
        return _sim_lidar3d(run, config, sensor, seed, frames, stride, sequence, plot)


def _sim_lidar3d(
    run: RunFolder,
    config: WorldConfig,
    sensor: SensorModel,
    seed: int,
    frames: int | None,
    stride: int,
    sequence: str,
    plot: bool,
) -> dict[str, Any]:
    t0 = time.perf_counter()
    sc = make_scenario(config, sensor, seed)
    sim = sc.simulator()
    t_world = time.perf_counter() - t0
    ks = range(0, sim.n_frames, stride)
    if frames is not None:
        ks = ks[:frames]
    run.log(
        f"world {sc.world.name}: {sc.world.counts()} in {t_world:.2f} s; trajectory {sc.trajectory.length:.1f} m, "
        f"{sc.trajectory.duration:.1f} s; {len(ks)} frames of {sim.n_frames}"
    )
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)

    t1 = time.perf_counter()
    stats = write_kitti_sequence(run.staging, sim, ks, sequence, log=log)
    wall = time.perf_counter() - t1
    for k, line in enumerate(lines):
        if k % 100 == 0 or k == len(lines) - 1:
            run.log(line)
    if plot and len(ks):
        first = sim.frame(ks[0])
        plot_world(sc, run.file("world.png"), first)
        plot_scan(first, run.file("scan.png"))
    metrics = {
        "frames": stats["frames"],
        "points_per_frame_mean": stats["points_per_frame_mean"],
        "sim_ms_per_frame_median": stats["sim_ms_per_frame_median"],
        "wall_s_per_frame_mean": wall / max(stats["frames"], 1),
        "path_length_m": stats["path_length_m"],
        "duration_s": float(len(ks) * stride * sensor.period),
        "revisit_frames": stats["revisit_frames"],
        "world_width_m": float(sc.world.bounds[1] - sc.world.bounds[0]),
        "world_boxes": len(sc.world.boxes),
        "world_cylinders": len(sc.world.cylinders),
        "world_ellipsoids": len(sc.world.ellipsoids),
        "seed": seed,
    }
    run.save_config(
        config,
        sensor,
        extra={
            "seed": seed,
            "stride": stride,
            "sequence": sequence,
            "T_world_lidar0": stats["T_world_lidar0"],
            "layout": f"sequences/{sequence}/ (velodyne, velodyne_times, velodyne_rings, labels, calib.txt, "
            "times.txt, poses.txt, poses_lidar_tum.txt)",
        },
    )
    run.save_metrics(metrics)
    return metrics
