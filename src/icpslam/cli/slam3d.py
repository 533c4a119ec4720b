"""``icpslam slam3d DATA -o DIR``: MIM_SLAM multi-level ICP LiDAR SLAM on a KITTI sequence, scan folder or bag.

The run folder (trajectories, map.ply, pose graph, loop candidates, frames.csv, figures, config, metrics, log) is
described in :mod:`icpslam.runs.slam3d`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True, invoke_without_command=True, context_settings={"allow_interspersed_args": True})


@app.callback()
def slam3d(
    data: Annotated[Path, typer.Argument(help="KITTI sequence folder, folder of scans, or ROS bag.")],
    out: o.Out,
    config: o.ConfigFile = None,
    set_: o.Set = None,
    levels: Annotated[
        int | None, typer.Option(min=1, max=3, help="1 scan-to-scan, 2 + keyframe map, 3 + loop closure. [default: 3]")
    ] = None,
    planar: Annotated[
        bool | None, typer.Option("--planar/--no-planar", help="Ground robot: planar motion. [default: no-planar]")
    ] = None,
    reader: Annotated[str | None, typer.Option(help="Force a reader: kitti, scan_folder, rosbag.")] = None,
    sequence: Annotated[str | None, typer.Option(help="KITTI sequence number when DATA is the dataset root.")] = None,
    start: o.Start = 0,
    count: o.Count = None,
    stride: o.Stride = 1,
    cloud_topic: o.CloudTopic = None,
    ground_truth: o.GroundTruth = None,
    prior: Annotated[
        Path | None,
        typer.Option(
            help="Odometry / IMU trajectory of the LiDAR (TUM: interpolated at the scan stamps; KITTI: one "
            "pose per frame): its relative motion is level 1's initial guess and, with level 3, a pose-graph edge "
            "between keyframes (MimSlamConfig.prior_factor and prior_sigma_*)."
        ),
    ] = None,
    prior_format: Annotated[str, typer.Option(help="Format of --prior: auto, kitti, tum.")] = "auto",
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
    viz: o.Viz = None,
    viz_save: o.VizSave = None,
    viz_port: o.VizPort = 8765,
    bag_out: o.BagOut = None,
) -> None:
    """Multi-level ICP LiDAR SLAM (MIM_SLAM): scan-to-scan, scan-to-keyframe, area-neighbour loop closure."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.cli.progress import counter, live_view, warn
    from icpslam.config import parse_overrides
    from icpslam.console import print_table
    from icpslam.runs.slam3d import load_config
    from icpslam.runs.slam3d import slam3d as run_slam3d
    from icpslam.slam3d.config import MimSlamConfig

    cfg = load_config(config, levels=levels, planar=planar)
    cfg = cfg.with_overrides(parse_overrides(set_, {"slam3d": MimSlamConfig})["slam3d"])
    options: dict[str, Any] = {"start": start, "count": count, "stride": stride}
    for key, value in (("sequence", sequence), ("topic", cloud_topic), ("poses", ground_truth)):
        if value is not None:
            options[key] = str(value) if isinstance(value, Path) else value
    with counter("slam3d", quiet, unit="frames") as tick, live_view(viz, viz_save, viz_port) as observer:
        run = run_slam3d(
            data, cfg, out, options=options, reader=reader, prior=prior, prior_format=prior_format, plots=plots,
            overwrite=overwrite, progress=tick, observer=observer, bag_out=bag_out,
        )  # fmt: skip
    warn(line.removeprefix("warning: ") for line in run.log if line.startswith("warning: "))
    title = f"slam3d: {data.name} ({run.metrics['frames_processed']} frames)"
    print_table(title, ("metric", "value"), run.summary())
    print(f"outputs in {out}/")
