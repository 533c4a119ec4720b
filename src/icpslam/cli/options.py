"""The options every pipeline command shares, defined once (docs/cli.md lists them).

| option | meaning |
|---|---|
| ``-o/--out DIR`` | the run folder (required); written whole or not at all |
| ``--overwrite`` | replace an existing non-empty ``--out`` whole |
| ``-c/--config FILE`` | a YAML of the config's fields, or a run's config.yaml |
| ``--set KEY=VALUE`` | change one config field (nested with dots), repeatable |
| ``--start/--count/--stride`` | which scans / frames of the input are used |
| ``-q/--quiet`` | no progress bar, no progress messages |
| ``--no-plots`` | no figures |
| ``--seed`` | the seed of every random draw |
| ``--viz VIEWER`` | stream the run live: ``rerun`` (the Rerun viewer) or ``foxglove`` (WebSocket), repeatable |
| ``--viz-save FILE.rrd`` | record the live view into a Rerun recording |
| ``--bag-out DIR`` | the run as a ROS 2 bag (mcap): input scans, estimated TF tree, map, path, loop closures |
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

Out = Annotated[Path, typer.Option("--out", "-o", help="Run folder to write (whole or not at all).")]
Overwrite = Annotated[bool, typer.Option("--overwrite", help="Replace an existing non-empty --out whole.")]
ConfigFile = Annotated[
    Path | None, typer.Option("--config", "-c", help="YAML of the config's fields, or a run's config.yaml.")
]
Set = Annotated[
    list[str] | None,
    typer.Option("--set", help="Change a config field: KEY=VALUE (nested fields with dots), repeatable."),
]
Quiet = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or progress messages.")]
Plots = Annotated[bool, typer.Option("--plots/--no-plots", help="Write the figures (matplotlib).")]
Start = Annotated[int, typer.Option("--start", help="First scan / frame of the input.", min=0)]
Count = Annotated[int | None, typer.Option("--count", "-n", help="Number of scans / frames (default: all).", min=1)]
Stride = Annotated[int, typer.Option("--stride", help="Use every n-th scan / frame.", min=1)]
Seed = Annotated[int, typer.Option("--seed", help="Seed of every random draw.")]
Viz = Annotated[
    list[str] | None,
    typer.Option("--viz", help="Stream the run live: rerun (spawns the Rerun viewer) or foxglove (WebSocket server)."),
]
VizSave = Annotated[Path | None, typer.Option("--viz-save", help="Record the live view into a Rerun .rrd file.")]
BagOut = Annotated[
    Path | None,
    typer.Option("--bag-out", help="Also write the run as a ROS 2 bag folder (mcap) for RViz / Foxglove."),
]
VizPort = Annotated[int, typer.Option("--viz-port", help="Port of the Foxglove WebSocket server (--viz foxglove).")]

# 2D laser input (CARMEN logs, ROS 1 / ROS 2 bags)
LaserReader = Annotated[str | None, typer.Option("--reader", help="Force a reader: carmen or rosbag2d.")]
RangeMax = Annotated[
    float | None, typer.Option("--range-max", help="CARMEN: readings at or beyond are no-returns (m).")
]
ScanTopic = Annotated[str | None, typer.Option("--scan-topic", help="Bag: LaserScan topic (default /scan or busiest).")]
OdomTopic = Annotated[str | None, typer.Option("--odom-topic", help="Bag: Odometry topic (default /odom or busiest).")]
TruthTopic = Annotated[
    str | None, typer.Option("--truth-topic", help="Bag: ground-truth Odometry topic (default: one named truth/gt).")
]
BaseFrame = Annotated[
    str | None, typer.Option("--base-frame", help="Bag: robot frame (default: the odometry's child frame).")
]


def parse_pose(text: str, option: str = "--initial") -> tuple[float, float, float]:
    """``x,y,theta`` (m, m, rad) -> a tuple; anything else is an InputError naming the option."""
    from icpslam.errors import InputError

    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"{option} expects x,y,theta (m, m, rad), got {text!r}") from None
    if len(vals) != 3 or not all(abs(v) < float("inf") for v in vals):
        raise InputError(f"{option} expects three finite numbers x,y,theta, got {text!r}")
    return vals[0], vals[1], vals[2]


# 3D LiDAR input (KITTI sequences, scan folders, ROS bags)
CloudTopic = Annotated[
    str | None, typer.Option("--cloud-topic", help="Bag: PointCloud2 topic (default: the bag's only one).")
]
GroundTruth = Annotated[
    Path | None,
    typer.Option("--ground-truth", help="Scan folder / bag: KITTI or TUM poses of the frames, to score against."),
]
