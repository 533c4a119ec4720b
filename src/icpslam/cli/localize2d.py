"""``icpslam localize2d INPUT --map map.yaml [--initial x,y,theta] --out DIR``: localization in a saved map."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(no_args_is_help=True)


def parse_pose(text: str) -> tuple[float, float, float]:
    """``x,y,theta`` (m, m, rad) -> a tuple; a bad value raises InputError."""
    from icpslam.errors import InputError

    parts = [p for p in text.replace(" ", "").split(",") if p]
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise InputError(f"--initial expects x,y,theta (m, m, rad), got {text!r}") from None
    if len(vals) != 3 or not all(abs(v) < float("inf") for v in vals):
        raise InputError(f"--initial expects three finite numbers x,y,theta, got {text!r}")
    return vals[0], vals[1], vals[2]


def save_localization_run(out: Path, res: Any, cfg: Any, metrics: dict[str, Any], input_info: dict[str, Any]) -> Any:
    """Write a localization run into ``out``: trajectory.tum (the localized scans), status.txt (per scan: stamp,
    status, fitness), config.yaml (with ``input_info``), metrics.json, log.txt; returns the RunDir."""
    import numpy as np

    from icpslam.eval.trajectory import write_tum_trajectory
    from icpslam.outputs import RunDir, write_text
    from icpslam.runs.slam2d import se2_to_se3

    run = RunDir(out)
    ok = np.all(np.isfinite(res.poses), axis=1)
    if ok.any():
        write_tum_trajectory(run.file("trajectory.tum"), se2_to_se3(res.poses[ok]), res.stamps[ok])
    status = "\n".join(
        f"{i} {float(t)!r} {s} {f:.4f}"
        for i, (t, s, f) in enumerate(zip(res.stamps, res.status, res.fitness, strict=True))
    )
    write_text(run.file("status.txt"), "# scan stamp status fitness\n" + status + "\n")
    for line in res.log:
        run.log(line)
    run.save_config(cfg, extra={"input": input_info})
    run.save_metrics(metrics)
    run.save_log()
    return run


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def localize2d(
    input: Annotated[Path, typer.Argument(help="CARMEN log or ROS bag to localize.")],
    map_yaml: Annotated[Path, typer.Option("--map", help="map_server YAML of the saved map.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (trajectory.tum, metrics, log).")],
    initial: Annotated[
        str | None, typer.Option(help="Initial pose x,y,theta (m, m, rad); omitted = global relocalization.")
    ] = None,
    config: Annotated[Path | None, typer.Option(help="YAML with LocalizationConfig fields.")] = None,
    reader: Annotated[str | None, typer.Option(help="Force a reader: carmen or rosbag2d.")] = None,
    max_scans: Annotated[int | None, typer.Option(help="Use only the first N scans.", min=1)] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:
    """Track the robot in a saved map by scan-to-map matching; relocalize globally when lost or unknown."""
    import numpy as np
    from rich.console import Console
    from rich.table import Table

    from icpslam.cli.slam2d import _load_log, load_config, scan_progress
    from icpslam.slam2d.localization import LocalizationConfig, MapModel, run_localization

    cfg = load_config(LocalizationConfig, config)
    init = None if initial is None else np.array(parse_pose(initial))
    model = MapModel.load(map_yaml)
    log = _load_log(input, reader, None, max_scans)
    with scan_progress("localize2d", len(log.scans), progress) as tick:
        res = run_localization(log, model, cfg, init, progress=tick)
    truth = log.true_poses()
    metrics: dict[str, Any] = res.metrics(truth if np.isfinite(truth).any() else None)
    save_localization_run(out, res, cfg, metrics, {"path": str(input), "map": str(map_yaml), "initial": initial})
    table = Table(title=f"icpslam localize2d: {input.name} in {map_yaml.name}")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for k, v in metrics.items():
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    Console().print(table)
