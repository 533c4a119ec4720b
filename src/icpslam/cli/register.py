"""``icpslam register ...`` subcommands."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.command("methods")
def methods() -> None:
    """List the registration methods and every option (name, default, unit, bounds, description)."""
    from rich.console import Console
    from rich.markup import escape

    from icpslam.registration.config import RegistrationConfig
    from icpslam.registration.icp import METHODS

    console = Console()
    console.print(f"[bold]methods:[/] {', '.join(METHODS)}\n")
    for row in RegistrationConfig.reference_table():
        bounds = f", {row['bounds']}" if row["bounds"] else ""
        unit = f" {row['unit']}" if row["unit"] != "-" else ""
        console.print(f"[bold cyan]{row['name']}[/] = {escape(row['default'])}{unit}{bounds}")
        console.print(f"    {escape(row['description'])}", highlight=False)


@app.command("pair")
def pair(
    source: Annotated[Path, typer.Argument(help="Source cloud: .pcd .ply .npy .bin, or text x y [z] per line.")],
    target: Annotated[Path, typer.Argument(help="Target cloud, same formats.")],
    method: Annotated[str, typer.Option(help="point_to_point, point_to_line (2D), point_to_plane or gicp.")] = "",
    config: Annotated[Path | None, typer.Option(help="RegistrationConfig YAML (as written in config.yaml).")] = None,
    init: Annotated[
        str, typer.Option(help="First guess: 'x y theta' (2D) or 'x y z rx ry rz' (3D, rotation vector, rad).")
    ] = "",
    voxel: Annotated[
        float,
        typer.Option(callback=o.finite, min=0, help="Voxel-downsample both clouds first (m); 0 keeps every point."),
    ] = 0.0,
    max_distance: Annotated[
        float, typer.Option(callback=o.finite, min=0, help="max_correspondence_distance (m); 0 keeps the config's.")
    ] = 0.0,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Run folder: transform.txt, metrics.json, config.yaml, log.")
    ] = None,
    overwrite: o.Overwrite = False,
) -> None:
    """Register SOURCE onto TARGET and print T_target_source with the result's diagnostics."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.datasets.pointcloud import read_points
    from icpslam.errors import InputError
    from icpslam.geometry import se2, se3
    from icpslam.registration import RegistrationConfig, register
    from icpslam.runs.folder import RunFolder
    from icpslam.spatial import voxel_downsample

    folder = None if out is None else RunFolder(out, overwrite)
    cfg = RegistrationConfig.from_file(config)
    changes: dict[str, object] = {}
    if method:
        changes["method"] = method
    if max_distance > 0:
        changes["max_correspondence_distance"] = max_distance
    cfg = cfg.replace(**changes) if changes else cfg
    src, tgt = read_points(source), read_points(target)
    if voxel > 0:
        src, tgt = voxel_downsample(src, voxel, "closest"), voxel_downsample(tgt, voxel, "closest")
    for path, cloud in ((source, src), (target, tgt)):
        if cloud.shape[0] < 3:
            after = f" after the {voxel:g} m voxel filter" if voxel > 0 else ""
            raise InputError(f"{path}: {cloud.shape[0]} points{after}; registration needs at least 3")
    T0 = None
    if init:
        try:
            vals = [float(v) for v in init.replace(",", " ").split()]
        except ValueError:
            raise InputError(f"--init must be numbers, got {init!r}") from None
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"--init must be finite numbers, got {init!r}")
        if len(vals) == 3:
            T0 = se2.from_xytheta(vals)
        elif len(vals) == 6:
            T0 = se3.from_rt(se3.so3_exp(vals[3:]), vals[:3])
        else:
            raise InputError(f"--init takes 3 numbers (2D) or 6 (3D), got {len(vals)}")
    res = register(src, tgt, init=T0, config=cfg)
    table = Table(title=f"{cfg.method}: {source.name} -> {target.name}")
    table.add_column("quantity")
    table.add_column("value")
    for name, value in (
        ("status", res.status.value),
        ("iterations", str(res.iterations)),
        ("pairs", str(res.n_correspondences)),
        ("fitness (inlier fraction)", f"{res.fitness:.3f}"),
        ("inlier RMSE (m)", f"{res.inlier_rmse:.4g}"),
        ("degenerate axes", ", ".join(res.degenerate_axes) or "-"),
    ):
        table.add_row(name, value)
    console = Console()
    console.print(table)
    console.print("T_target_source =")
    console.print(np.array2string(res.T_target_source, precision=6, suppress_small=True), highlight=False)
    if folder is not None:
        with folder as run:
            run.save_config(cfg)
            run.write_text(
                "transform.txt", "\n".join(" ".join(f"{v:.12g}" for v in row) for row in res.T_target_source) + "\n"
            )
            run.save_metrics(
                {
                    "status": res.status.value,
                    "iterations": res.iterations,
                    "n_correspondences": res.n_correspondences,
                    "fitness": res.fitness,
                    "fitness_score_m2": res.fitness_score,
                    "inlier_rmse_m": res.inlier_rmse,
                }
            )
            run.log(res.message)
