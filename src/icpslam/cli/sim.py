"""``icpslam sim ...``: simulators with ground truth, one command per simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(no_args_is_help=True)


@app.command("laser2d")
def laser2d(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    world: Annotated[
        str, typer.Option(help="laboratory, corridor, room, or an occupancy image / map_server YAML.")
    ] = "laboratory",
    rooms: Annotated[
        str | None, typer.Option(help="Laboratory rooms to visit, e.g. N1,S1 (default: all seven).")
    ] = None,
    waypoints: Annotated[Path | None, typer.Option(help="Text file of 'x y' waypoints (overrides the route).")] = None,
    laser: Annotated[str, typer.Option(help="hokuyo_ust10lx, sick_lms200, sick_lms200_0.5deg, rplidar_a1.")] = (
        "hokuyo_ust10lx"
    ),
    scan_rate: Annotated[float, typer.Option(help="Scans per second.")] = 10.0,
    dropout: Annotated[float, typer.Option(help="Probability of a beam returning nothing.")] = 0.0,
    mixed_pixels: Annotated[float, typer.Option(help="Probability of a mixed pixel at a depth edge.")] = 0.0,
    people: Annotated[bool, typer.Option("--people/--no-people", help="People walking the corridor.")] = False,
    perfect_odometry: Annotated[bool, typer.Option(help="Odometry without systematic or random error.")] = False,
    seed: Annotated[int, typer.Option(help="Seed of every random draw.")] = 0,
    start_stamp: Annotated[float, typer.Option(help="Stamp of the first scan (s; ROS treats 0 as unset).")] = (1.7e9),
    carmen: Annotated[bool, typer.Option("--carmen/--no-carmen", help="Write sim.clf (CARMEN).")] = True,
    bag: Annotated[bool, typer.Option("--bag/--no-bag", help="Write the ROS 2 bag folder sim_bag/.")] = True,
    storage: Annotated[str, typer.Option(help="Bag storage: sqlite3, mcap or ros1 (a .bag file).")] = "sqlite3",
) -> None:
    """Simulate a differential-drive robot with a 2D laser; write CARMEN, a ROS bag and the ground truth."""
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from icpslam.datasets.poses2d import write_poses2d
    from icpslam.errors import InputError
    from icpslam.outputs import RunDir
    from icpslam.sim import laser2d as sim

    if world == "laboratory":
        w = sim.laboratory_world()
        route = sim.laboratory_route(rooms.split(",")) if rooms else w.route
    elif world == "corridor":
        w = sim.long_corridor_world()
        route = w.route
    elif world == "room":
        w = sim.as_world(sim.room_world())
        route = np.array([[1.0, 3.0], [7.0, 3.0], [7.0, 1.0], [4.0, 0.6], [1.0, 3.0]])
    else:
        w = sim.world_from_image(world)
        route = None
    if waypoints is not None:
        route = np.loadtxt(waypoints, ndmin=2)[:, :2]
    if route is None:
        raise InputError(f"world {world!r} has no route: pass --waypoints FILE")
    model = sim.laser_preset(laser, dropout_prob=dropout, mixed_pixel_prob=mixed_pixels)
    robot = sim.DiffDriveConfig(scan_rate=scan_rate)
    errors = sim.OdometryErrorConfig.perfect() if perfect_odometry else sim.OdometryErrorConfig()
    rng = np.random.default_rng(seed)
    walkers = sim.laboratory_people() if people and w.name == "laboratory" else []
    log = sim.simulate_run(
        w, route, model, rng, robot=robot, odometry_error=errors, people=walkers, start_stamp=start_stamp
    )
    run = RunDir(out)
    products = []
    if carmen:
        products.append(sim.export_carmen(log, run.file("sim.clf")))
    if bag:
        name = "sim.bag" if storage == "ros1" else "sim_bag"
        products.append(sim.export_rosbag(log, run.file(name), storage=storage, overwrite=True))
    gt = log.ground_truth
    assert gt is not None and log.odometry is not None
    products.append(write_poses2d(run.file("ground_truth.txt"), gt.stamps, gt.poses))
    products.append(write_poses2d(run.file("odometry.txt"), log.odometry.stamps, log.odometry.poses))
    drift = np.hypot(*(log.odometry.poses[-1, :2] - gt.poses[-1, :2]))
    metrics = {
        "scans": len(log.scans),
        "beams_per_scan": log.scans[0].count,
        "duration_s": float(log.params["duration_s"]),
        "path_length_m": float(log.params["path_length_m"]),
        "final_odometry_error_m": float(drift),
        "seed": seed,
    }
    run.save_config(model, robot, errors, extra={"world": world, "rooms": rooms, "people": len(walkers)})
    run.save_metrics(metrics)
    run.log(log.report.summary())
    run.log("files: " + ", ".join(str(p) for p in products))
    run.save_log()
    table = Table(title=f"icpslam sim laser2d: {w.name or world}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in metrics.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    console = Console()
    console.print(table)
    for p in products:
        console.print(str(p))


@app.command("lidar3d")
def lidar3d(
    out: Annotated[Path, typer.Option("--out", help="Output folder (KITTI layout under sequences/<seq>/).")],
    preset: Annotated[str, typer.Option(help="World: urban, sparse or campus.")] = "sparse",
    length: Annotated[float, typer.Option(help="Trajectory length (m).")] = 2000.0,
    sensor: Annotated[str, typer.Option(help="LiDAR preset: hdl64e, vlp16 or os1-64.")] = "hdl64e",
    laps: Annotated[int, typer.Option(help="Laps of the figure eight.")] = 2,
    speed: Annotated[float | None, typer.Option(help="Cruise speed (m/s; default from the preset).")] = None,
    extent: Annotated[float, typer.Option(help="Minimum world width (m).")] = 2000.0,
    frames: Annotated[int | None, typer.Option(help="Write at most this many frames.")] = None,
    stride: Annotated[int, typer.Option(help="Keep every stride-th sweep.")] = 1,
    sequence: Annotated[str, typer.Option(help="Sequence folder name.")] = "00",
    range_noise: Annotated[float | None, typer.Option(help="Range noise std (m; default from the sensor).")] = None,
    dropout: Annotated[float | None, typer.Option(help="Random dropout probability (default: sensor).")] = None,
    stamp_at: Annotated[str, typer.Option(help="Stamp = start, middle or end of the sweep.")] = "start",
    seed: Annotated[int, typer.Option(help="Seed of the world, trajectory and sensor noise.")] = 0,
    plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Write world.png (top view).")] = True,
) -> None:
    """Simulate a 3D LiDAR driving a procedural world; write KITTI-layout scans and the ground truth."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.sim import lidar3d as sim3d

    changes: dict[str, object] = {"stamp_at": stamp_at}
    if range_noise is not None:
        changes["range_noise_std"] = range_noise
    if dropout is not None:
        changes["dropout_prob"] = dropout
    model = sim3d.sensor_preset(sensor, **changes)
    cfg = sim3d.WorldConfig.create(preset=preset, length=length, laps=laps, speed=speed, extent=extent)
    metrics = sim3d.simulate_kitti(out, cfg, model, seed=seed, frames=frames, stride=stride, sequence=sequence,
                                   plot=plot)  # fmt: skip
    table = Table(title=f"icpslam sim lidar3d: {preset}, {model.name}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in metrics.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    Console().print(table)
    Console().print(str(Path(out) / "sequences" / sequence))
