"""``icpslam eval ...``: score trajectories against ground truth (KITTI odometry metric, ATE, RPE)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(no_args_is_help=True)


class _Align(StrEnum):
    se3 = "se3"
    origin = "origin"
    none = "none"


class _Format(StrEnum):
    auto = "auto"
    kitti = "kitti"
    tum = "tum"


def trajectory_scores(gt: Any, est: Any, alignment: str = "se3", rpe_delta: int = 1) -> dict[str, Any]:
    """KITTI metric, ATE and RPE of ``est`` against ``gt`` as one flat metrics dict."""
    from icpslam.eval.ate import absolute_trajectory_error, relative_pose_error
    from icpslam.eval.kitti_metric import kitti_metric

    out: dict[str, Any] = {"frames": len(gt)}
    out.update(kitti_metric(gt, est).metrics())
    out.update(absolute_trajectory_error(gt, est, alignment).metrics())  # type: ignore[arg-type]
    out.update(relative_pose_error(gt, est, rpe_delta).metrics())
    return out


@app.command("kitti")
def kitti(
    est: Annotated[Path, typer.Argument(help="Estimated trajectory (KITTI or TUM pose file).")],
    gt: Annotated[Path, typer.Argument(help="Ground-truth trajectory, one pose per estimated pose.")],
    out: Annotated[Path | None, typer.Option("--out", help="Write metrics.json and log.txt here.")] = None,
    fmt: Annotated[_Format, typer.Option("--format", help="Pose file format (auto: from the column count).")] = (
        _Format.auto
    ),
    align: Annotated[_Align, typer.Option(help="ATE alignment: se3 (Umeyama, no scale), origin, none.")] = (_Align.se3),
    rpe_delta: Annotated[int, typer.Option(help="RPE step (frames).", min=1)] = 1,
) -> None:
    """KITTI odometry metric (translational %, rotational deg/m over 100..800 m segments), ATE and RPE."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.eval.kitti_metric import kitti_metric
    from icpslam.eval.trajectory import read_trajectory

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
    if out is not None:
        from icpslam.outputs import RunDir

        run = RunDir(out)
        run.save_metrics(scores)
        run.log(f"icpslam eval kitti {est} {gt}")
        for name, value, unit in rows:
            run.log(f"{name}: {value} {unit}")
        run.save_log()
