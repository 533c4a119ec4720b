"""``icpslam benchmark lidar DATA... -o DIR [--scheduler tcp://HOST:PORT]``: MIM_SLAM on many LiDAR sequences at
once, on Dask distributed (:mod:`icpslam.runs.lidar_benchmark`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.command("lidar")
def lidar(
    data: Annotated[list[Path], typer.Argument(help="KITTI sequence folders, scan folders or bags.")],
    out: o.Out,
    scheduler: Annotated[
        str | None, typer.Option(help="Dask scheduler address (tcp://HOST:PORT); default: a LocalCluster.")
    ] = None,
    workers: Annotated[int, typer.Option(help="LocalCluster worker processes (0: no Dask).", min=0, max=256)] = 2,
    config: o.ConfigFile = None,
    levels: Annotated[
        int | None, typer.Option(min=1, max=3, help="1 scan-to-scan, 2 + keyframe map, 3 + loop closure. [default: 3]")
    ] = None,
    start: o.Start = 0,
    count: o.Count = None,
    stride: o.Stride = 1,
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
) -> None:
    """MIM_SLAM on many sequences at once (Dask distributed): one output folder each and a summary table."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.runs.lidar_benchmark import run_benchmark, summary_markdown
    from icpslam.runs.slam3d import load_config

    cfg = load_config(config, levels=levels)
    options: dict[str, Any] = {"start": start, "count": count, "stride": stride}
    results = run_benchmark(
        data, out, cfg, options, scheduler=scheduler, workers=workers, plots=plots, overwrite=overwrite
    )
    print(summary_markdown(results))
    print(f"outputs in {out}/")
