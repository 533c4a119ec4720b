"""``icpslam map2d LOG --poses POSES --out DIR``: an occupancy grid from a 2D laser log at known poses."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(no_args_is_help=True)


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def map2d(
    log: Annotated[Path, typer.Argument(help="CARMEN log (.clf/.log, .bz2/.gz) or ROS 1 / ROS 2 bag.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (map.pgm/.yaml/.png/.npz, metrics).")],
    poses: Annotated[
        str, typer.Option("--poses", help="odom, truth, logged (a corrected CARMEN log) or a trajectory file.")
    ] = "odom",
    resolution: Annotated[float | None, typer.Option(help="Cell size (m); default 0.05.")] = None,
    max_range: Annotated[float | None, typer.Option(help="Cut hits beyond this (m); default 30.")] = None,
    miss_range: Annotated[float | None, typer.Option(help="Free space of no-return beams (m); default 5.")] = None,
    config: Annotated[Path | None, typer.Option(help="YAML with OccupancyGridConfig fields.")] = None,
    reader: Annotated[str | None, typer.Option(help="Force a reader: carmen or rosbag2d.")] = None,
    range_max: Annotated[
        float | None, typer.Option(help="CARMEN: readings at or beyond are no-returns (m), e.g. 50 for ACES.")
    ] = None,
    mode: Annotated[str, typer.Option(help="PGM mode: trinary or scale.")] = "trinary",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:
    """Map a 2D laser log with known poses (ground truth, odometry, a corrected log or a trajectory file)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
    from rich.table import Table

    from icpslam.datasets.laserscan import load_laser2d
    from icpslam.mapping.grid import OccupancyGridConfig
    from icpslam.mapping.map2d import build_map, scan_poses, write_map
    from icpslam.outputs import RunDir

    cfg = OccupancyGridConfig.from_yaml(config) if config is not None else OccupancyGridConfig()
    changes = {"resolution": resolution, "max_range": max_range, "miss_range": miss_range}
    cfg = cfg.replace(**{k: v for k, v in changes.items() if v is not None})
    options: dict[str, Any] = {} if range_max is None else {"range_max": range_max}
    run = RunDir(out)
    console = Console()
    data = load_laser2d(log, reader=reader, **options)
    run.log(data.report.summary())
    P = scan_poses(data, poses)
    with Progress(
        TextColumn("[bold]map2d[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=console,
        disable=not progress,
        transient=True,
    ) as bar:
        task = bar.add_task("scans", total=len(data.scans))
        n = len(data.scans)

        def tick(i: int) -> None:
            if i % 50 == 0 or i == n:  # a redraw per scan would cost more than the scan
                bar.update(task, completed=i)

        result = build_map(data, P, cfg, progress=tick if progress else None)
    files = write_map(result, out, mode=mode)
    metrics = {**result.metrics(), **data.report.to_metrics()}
    run.save_config(cfg, extra={"input": {"log": str(log), "poses": poses, "reader": reader, **options}})
    run.save_metrics(metrics)
    run.log(f"integrated {result.scans_used} of {len(data.scans)} scans in {result.seconds:.2f} s")
    run.log("files: " + ", ".join(str(p) for p in files.values()))
    run.save_log()
    table = Table(title=f"icpslam map2d: {log.name}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key in ("scans_integrated", "scans_without_pose", "cells_occupied", "cells_free", "map_width_m",
                "map_height_m", "integrate_s", "scans_per_s"):  # fmt: skip
        val = metrics[key]
        table.add_row(key, f"{val:.3g}" if isinstance(val, float) else str(val))
    unknown = sum(data.report.unknown.values())
    if unknown:
        table.add_row("unknown lines skipped", str(unknown))
    dropped = sum(data.report.dropped.values())
    if dropped:
        table.add_row("scans dropped by reader", str(dropped))
    console.print(table)
    console.print(f"map: {files['yaml']}  png: {files['png']}")
