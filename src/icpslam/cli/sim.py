"""``icpslam sim ...``: simulators with ground truth, one command per simulator."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.command("laser2d")
def laser2d(
    out: o.Out,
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
    scan_rate: Annotated[float, typer.Option(callback=o.finite, help="Scans per second.")] = 10.0,
    dropout: Annotated[float, typer.Option(callback=o.finite, help="Probability of a beam returning nothing.")] = 0.0,
    mixed_pixels: Annotated[
        float, typer.Option(callback=o.finite, help="Probability of a mixed pixel at a depth edge.")
    ] = 0.0,
    people: Annotated[bool, typer.Option("--people/--no-people", help="People walking the corridor.")] = False,
    perfect_odometry: Annotated[bool, typer.Option(help="Odometry without systematic or random error.")] = False,
    seed: o.Seed = 0,
    start_stamp: Annotated[
        float,
        typer.Option(
            callback=o.finite, min=0, max=4294967295, help="Stamp of the first scan (s; ROS treats 0 as unset)."
        ),
    ] = (1.7e9),
    carmen: Annotated[bool, typer.Option("--carmen/--no-carmen", help="Write sim.clf (CARMEN).")] = True,
    bag: Annotated[bool, typer.Option("--bag/--no-bag", help="Write the ROS 2 bag folder sim_bag/.")] = True,
    storage: Annotated[str, typer.Option(help="Bag storage: sqlite3, mcap or ros1 (a .bag file).")] = "sqlite3",
    overwrite: o.Overwrite = False,
) -> None:
    """Simulate a differential-drive robot with a 2D laser; write CARMEN, a ROS bag and the ground truth (TUM)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.console import format_value, print_table
    from icpslam.runs.sim import sim_laser2d
    from icpslam.sim import laser2d as sim

    model = sim.laser_preset(laser, dropout_prob=dropout, mixed_pixel_prob=mixed_pixels)
    robot = sim.DiffDriveConfig(scan_rate=scan_rate)
    errors = sim.OdometryErrorConfig.perfect() if perfect_odometry else sim.OdometryErrorConfig()
    run = sim_laser2d(
        out, world=world, rooms=rooms.split(",") if rooms else None, waypoints=waypoints, laser=model, robot=robot,
        errors=errors, people=people, seed=seed, start_stamp=start_stamp, carmen=carmen, bag=bag, storage=storage,
        overwrite=overwrite,
    )  # fmt: skip
    rows = [(k, format_value(v, ".3f")) for k, v in run.metrics.items()]
    print_table(f"icpslam sim laser2d: {world}", ("quantity", "value"), rows)
    for p in run.files:
        print(p)


@app.command("lidar3d")
def lidar3d(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder (KITTI layout under sequences/<seq>/).")],
    preset: Annotated[str, typer.Option(help="World: urban, sparse or campus.")] = "sparse",
    length: Annotated[float, typer.Option(callback=o.finite, help="Trajectory length (m).")] = 2000.0,
    sensor: Annotated[str, typer.Option(help="LiDAR preset: hdl64e, vlp16 or os1-64.")] = "hdl64e",
    laps: Annotated[int, typer.Option(min=1, max=1000, help="Laps of the figure eight.")] = 2,
    speed: Annotated[
        float | None, typer.Option(callback=o.finite, help="Cruise speed (m/s; default from the preset).")
    ] = None,
    extent: Annotated[float, typer.Option(callback=o.finite, help="Minimum world width (m).")] = 2000.0,
    frames: Annotated[int | None, typer.Option(min=1, help="Write at most this many frames.")] = None,
    stride: Annotated[int, typer.Option(min=1, help="Keep every stride-th sweep.")] = 1,
    sequence: Annotated[str, typer.Option(help="Sequence folder name.")] = "00",
    range_noise: Annotated[
        float | None, typer.Option(callback=o.finite, help="Range noise std (m; default from the sensor).")
    ] = None,
    dropout: Annotated[
        float | None, typer.Option(callback=o.finite, help="Random dropout probability (default: sensor).")
    ] = None,
    stamp_at: Annotated[str, typer.Option(help="Stamp = start, middle or end of the sweep.")] = "start",
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the world, trajectory and sensor noise.")] = 0,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write world.png (top view).")] = True,
    overwrite: o.Overwrite = False,
) -> None:
    """Simulate a 3D LiDAR driving a procedural world; write KITTI-layout scans and the ground truth."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.runs.sim import sim_lidar3d
    from icpslam.sim import lidar3d as sim3d

    changes: dict[str, object] = {"stamp_at": stamp_at}
    if range_noise is not None:
        changes["range_noise_std"] = range_noise
    if dropout is not None:
        changes["dropout_prob"] = dropout
    model = sim3d.sensor_preset(sensor, **changes)
    cfg = sim3d.WorldConfig.create(preset=preset, length=length, laps=laps, speed=speed, extent=extent)
    metrics = sim_lidar3d(
        out, cfg, model, seed=seed, frames=frames, stride=stride, sequence=sequence, plot=plots, overwrite=overwrite
    )
    table = Table(title=f"icpslam sim lidar3d: {preset}, {model.name}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in metrics.items():
        table.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    Console().print(table)
    Console().print(str(Path(out) / "sequences" / sequence))
