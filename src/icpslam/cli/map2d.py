"""``icpslam map2d LOG --poses POSES -o DIR``: an occupancy grid from a 2D laser log at known poses."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def map2d(
    log: Annotated[Path, typer.Argument(help="CARMEN log (.clf/.log, .bz2/.gz) or ROS 1 / ROS 2 bag.")],
    out: o.Out,
    poses: Annotated[
        str, typer.Option("--poses", help="odom, truth, logged (a corrected CARMEN log) or a trajectory file.")
    ] = "odom",
    resolution: Annotated[float | None, typer.Option(callback=o.finite, help="Cell size (m). [default: 0.05]")] = None,
    max_range: Annotated[
        float | None, typer.Option(callback=o.finite, help="Cut hits beyond this (m). [default: 30]")
    ] = None,
    miss_range: Annotated[
        float | None, typer.Option(callback=o.finite, help="Free space of no-return beams (m). [default: 5]")
    ] = None,
    config: o.ConfigFile = None,
    set_: o.Set = None,
    mode: Annotated[str, typer.Option(help="PGM mode: trinary or scale.")] = "trinary",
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
) -> None:
    """Map a 2D laser log with known poses (ground truth, odometry, a corrected log or a trajectory file)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.cli.progress import counter, warn
    from icpslam.config import parse_overrides
    from icpslam.console import print_table
    from icpslam.mapping.grid import OccupancyGridConfig
    from icpslam.runs.map2d import map2d as run_map2d
    from icpslam.runs.slam2d import LaserInput

    cfg = OccupancyGridConfig.from_file(config).with_overrides(
        parse_overrides(set_, {"grid": OccupancyGridConfig})["grid"]
    )
    changes = {"resolution": resolution, "max_range": max_range, "miss_range": miss_range}
    cfg = cfg.replace(**{k: v for k, v in changes.items() if v is not None})
    inp = LaserInput(log, reader, range_max, scan_topic, odom_topic, truth_topic, base_frame, start, count, stride)
    with counter("map2d", quiet) as tick:
        run = run_map2d(inp, poses, cfg, out, mode=mode, overwrite=overwrite, progress=tick)
    warn(run.log.report.notes)
    print_table(f"icpslam map2d: {log.name}", ("quantity", "value"), run.summary())
    print(f"map: {run.files['yaml']}  png: {run.files['png']}")
