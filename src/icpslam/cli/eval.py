"""``icpslam eval ...``: score trajectories against ground truth (KITTI odometry metric, ATE, RPE)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


class _Align(StrEnum):
    se3 = "se3"
    origin = "origin"
    none = "none"


class _Format(StrEnum):
    auto = "auto"
    kitti = "kitti"
    tum = "tum"


@app.command("kitti")
def kitti(
    est: Annotated[Path, typer.Argument(help="Estimated trajectory (KITTI or TUM pose file).")],
    gt: Annotated[Path, typer.Argument(help="Ground-truth trajectory, one pose per estimated pose.")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder for metrics.json and log.txt.")] = None,
    fmt: Annotated[_Format, typer.Option("--format", help="Pose file format (auto: from the column count).")] = (
        _Format.auto
    ),
    align: Annotated[_Align, typer.Option(help="ATE alignment: se3 (Umeyama, no scale), origin, none.")] = (_Align.se3),
    rpe_delta: Annotated[int, typer.Option(help="RPE step (frames).", min=1)] = 1,
    overwrite: o.Overwrite = False,
) -> None:
    """KITTI odometry metric (translational %, rotational deg/m over 100..800 m segments), ATE and RPE."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from rich.console import Console
    from rich.table import Table

    from icpslam.datasets.trajectory import read_trajectory
    from icpslam.eval.ate import trajectory_scores
    from icpslam.eval.kitti_metric import kitti_metric
    from icpslam.runs.folder import RunFolder

    folder = None if out is None else RunFolder(out, overwrite)

    G = read_trajectory(gt, fmt.value).poses
    E = read_trajectory(est, fmt.value).poses
    scores = trajectory_scores(G, E, align.value, rpe_delta)
    km = kitti_metric(G, E)
    console = Console()
    table = Table(title=f"{est.name} against {gt.name}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    table.add_column("unit")
    rows = [
        ("Average translation error", f"{scores['kitti_t_err_percent']:.3f}", "%"),
        ("Average rotational error", f"{scores['kitti_r_err_deg_per_m']:.3f}", "deg/m"),
        ("Average rotational error", f"{scores['kitti_r_err_deg_per_100m']:.3f}", "deg/100m"),
        ("KITTI segments", str(scores["kitti_segments"]), "-"),
        ("Absolute trajectory error (ATE)", f"{scores['ate_rmse_m']:.3f}", "m"),
        ("Absolute rotational error (ARE)", f"{scores['ate_rot_rmse_deg']:.3f}", "deg"),
        (
            f"RPE translation ({rpe_delta} frame)",
            f"{scores['rpe_trans_mean_m']:.4f} +- {scores['rpe_trans_std_m']:.4f}",
            "m",
        ),
        (
            f"RPE rotation ({rpe_delta} frame)",
            f"{scores['rpe_rot_mean_deg']:.4f} +- {scores['rpe_rot_std_deg']:.4f}",
            "deg",
        ),
        ("Path length", f"{scores['kitti_path_length_m']:.1f}", "m"),
    ]
    for r in rows:
        table.add_row(*r)
    console.print(table)
    if not km.valid:
        console.print(
            f"[yellow]the ground truth is {km.path_length_m:.1f} m long: no 100 m segment fits, the KITTI metric "
            "is undefined (NaN); use the RPE[/]"
        )
    if folder is not None:
        with folder:
            folder.save_metrics(scores)
            folder.log(f"icpslam eval kitti {est} {gt}")
            folder.log_lines([f"{name}: {value} {unit}" for name, value, unit in rows])


@app.command("relations")
def relations(
    trajectory: Annotated[Path, typer.Argument(help="TUM trajectory or a corrected CARMEN log.")],
    relations_file: Annotated[Path, typer.Argument(metavar="RELATIONS", help="Relations file (t1 t2 x y z r p y).")],
    out: Annotated[Path | None, typer.Option("--out", "-o", help="Run folder for metrics.json and log.txt.")] = None,
    tolerance: Annotated[float, typer.Option(callback=o.finite, min=0, help="Stamp matching tolerance (s).")] = 1e-4,
    overwrite: o.Overwrite = False,
) -> None:
    """Kuemmerle et al. 2009 relations metric: mean +- std of absolute / squared translational and rotational errors."""
    from icpslam.console import print_table
    from icpslam.datasets.poses2d import read_trajectory2d
    from icpslam.datasets.relations import read_relations
    from icpslam.eval.relations_metric import evaluate_relations
    from icpslam.runs.folder import RunFolder

    folder = None if out is None else RunFolder(out, overwrite)
    rel = read_relations(relations_file)
    stamps, poses = read_trajectory2d(trajectory)
    res = evaluate_relations(stamps, poses, rel, tolerance)
    if folder is not None:
        with folder:
            folder.save_metrics(res.to_metrics())
            folder.log(f"trajectory {trajectory}, relations {relations_file}: {len(res)} relations")
    title = f"relations metric: {trajectory.name} vs {relations_file.name} ({len(res)} relations)"
    print_table(title, ("quantity", "unit", "mean +- std"), res.summary_rows())
