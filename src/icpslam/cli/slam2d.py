"""``icpslam slam2d INPUT -o DIR``: 2D ICP-SLAM on a CARMEN log or a ROS bag (the reader chosen from the path)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def slam2d(
    input: Annotated[Path, typer.Argument(help="CARMEN log (.clf/.log, .bz2/.gz) or ROS 1 / ROS 2 bag.")],
    out: o.Out,
    config: o.ConfigFile = None,
    set_: o.Set = None,
    mode: Annotated[
        str | None,
        typer.Option(help="full, frontend (no loop closure), scan_to_scan (the paper), odometry. [default: full]"),
    ] = None,
    method: Annotated[
        str | None,
        typer.Option(help="Front-end registration: point_to_line or point_to_point. [default: point_to_line]"),
    ] = None,
    relations: Annotated[
        Path | None, typer.Option(help="A relations file to score the trajectory with (Kuemmerle et al. 2009).")
    ] = None,
    reader: o.LaserReader = None,
    range_max: o.RangeMax = None,
    scan_topic: o.ScanTopic = None,
    odom_topic: o.OdomTopic = None,
    truth_topic: o.TruthTopic = None,
    base_frame: o.BaseFrame = None,
    start: o.Start = 0,
    count: o.Count = None,
    stride: o.Stride = 1,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
    viz: o.Viz = None,
    viz_save: o.VizSave = None,
    viz_port: o.VizPort = 8765,
    bag_out: o.BagOut = None,
) -> None:
    """Map a building from a 2D laser log: trajectory (TUM, corrected CARMEN), map (PGM/YAML/PNG), graph (g2o)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.cli.progress import counter, live_view
    from icpslam.config import parse_overrides
    from icpslam.console import print_table
    from icpslam.runs.slam2d import LaserInput, slam2d
    from icpslam.slam2d.pipeline import Slam2DConfig

    cfg = Slam2DConfig.from_file(config).with_overrides(parse_overrides(set_, {"slam2d": Slam2DConfig})["slam2d"])
    if mode is not None:
        cfg = cfg.replace(mode=mode)
    if method is not None:
        cfg = cfg.with_overrides({"frontend": {"registration": {"method": method}}})
    inp = LaserInput(input, reader, range_max, scan_topic, odom_topic, truth_topic, base_frame, start, count, stride)
    with counter("slam2d", quiet) as tick, live_view(viz, viz_save, viz_port) as observer:
        run = slam2d(
            inp, cfg, out, relations=relations, overwrite=overwrite, progress=tick, observer=observer, bag_out=bag_out
        )
    print_table(f"icpslam slam2d: {input.name} ({cfg.mode})", ("quantity", "value"), run.summary())
    for line in run.warnings():
        typer.secho(f"warning: {line}", fg="yellow", err=True)
    print(f"written to {out}/ (trajectory_tum.txt, corrected.clf, map.pgm/.yaml/.png, pose_graph.g2o)")
