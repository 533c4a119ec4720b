"""``icpslam multirobot ...``: map alignment and merging on MR.CLAM, occupancy-grid merging, the options.

The paper's Monte Carlo study is ``icpslam experiment multirobot`` (:mod:`icpslam.experiments.multirobot`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer

from icpslam.errors import ConfigError

app = typer.Typer(no_args_is_help=True)


def _overrides(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """``alignment.NAME=V``, ``merge.NAME=V``, ``mrclam.NAME=V`` (noise models), ``fastslam.NAME=V``, or a field
    of :class:`MrclamAlignConfig` without prefix."""
    import yaml

    out: dict[str, dict[str, Any]] = {"align": {}, "alignment": {}, "merge": {}, "mrclam": {}, "fastslam": {}}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        if "." in key:
            prefix, name = key.split(".", 1)
            if prefix not in out or prefix == "align":
                raise ConfigError(f"--set {key}: unknown prefix {prefix!r}; use alignment, merge, mrclam, fastslam")
            out[prefix][name] = value
        else:
            out["align"][key] = value
    return out


@app.command("mrclam")
def mrclam(
    dataset: Annotated[
        Path, typer.Argument(help="MR.CLAM dataset folder, e.g. ../shared/data/multirobot/mrclam/Dataset6.")
    ],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/multirobot_mrclam"),
    particles: Annotated[int, typer.Option(help="FastSLAM particles per robot.")] = 100,
    duration: Annotated[float | None, typer.Option(help="Use only the first seconds of each log.")] = None,
    seed: Annotated[int, typer.Option(help="Robot r's filter is seeded with (seed, r).")] = 1,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="KEY=VALUE (see `icpslam multirobot options`).")
    ] = None,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write merged_map.png.")] = True,
) -> None:
    """Every robot pair of an MR.CLAM dataset aligned by rendezvous and by PLICP, the pose graph, the merged map."""
    from rich.console import Console

    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.multirobot.mrclam import MrclamAlignConfig, run_mrclam_alignment
    from icpslam.multirobot.report import result_metrics
    from icpslam.outputs import RunDir

    ov = _overrides(set_)
    base = MrclamAlignConfig()
    values: dict[str, Any] = {"n_particles": particles, "seed": seed, **ov["align"]}
    if ov["alignment"]:
        values["alignment"] = base.alignment.replace(**ov["alignment"])
    if ov["merge"]:
        values["merge"] = base.merge.replace(**ov["merge"])
    cfg = MrclamAlignConfig.create(**values)
    noise = MrclamConfig.create(**{"duration_s": duration, **ov["mrclam"]})
    fs_cfg = FastSLAMConfig.create(**ov["fastslam"])
    run = RunDir(out)
    console = Console()

    def say(line: str) -> None:
        run.log(line)
        console.log(line)

    res = run_mrclam_alignment(dataset, cfg, noise, fs_cfg, progress=say)
    run.save_config(cfg, noise, fs_cfg)
    md = write_alignment_products(run, res, result_metrics(res), plots)
    run.save_log()
    console.print(md, highlight=False)
    console.print(f"errors are (translation m, rotation deg) against the ground-truth start poses; written to {out}")


def write_alignment_products(run: Any, res: Any, metrics: dict[str, Any], plots: bool = True) -> str:
    """pairs.md (per pair: errors of every method), metrics.json (``metrics``), merged_map.csv (every merged map's
    landmarks with covariances and sources) and, with ``plots``, merged_map.png into ``run`` (a RunDir); returns
    the pairs markdown."""
    from icpslam.multirobot.report import pairs_markdown
    from icpslam.outputs import write_text

    md = pairs_markdown(res)
    write_text(run.file("pairs.md"), md)
    run.save_metrics(metrics)
    lines = ["frames,x_m,y_m,cov_xx_m2,cov_xy_m2,cov_yy_m2,sources"]
    for k, mm in res.merged.items():
        for mu, C, src in zip(mm.means, mm.covs, mm.sources, strict=True):
            s = " ".join(f"{r}:{i}" for r, i in src)
            lines.append(f"{k},{mu[0]:.4f},{mu[1]:.4f},{C[0, 0]:.6g},{C[0, 1]:.6g},{C[1, 1]:.6g},{s}")
    write_text(run.file("merged_map.csv"), "\n".join(lines) + "\n")
    if plots:
        _plot_merged(res, run.file("merged_map.png"))
    return md


def _plot_merged(res: Any, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icpslam.geometry import se2
    from icpslam.outputs import write_with

    ref = res.robots[0]
    T = se2.from_xytheta(res.runs[ref].start_pose)
    truth = res.runs[ref].true_landmarks
    keys = [k for k in res.merged if not k.endswith("_mahalanobis_association")]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 5.5), sharex=True, sharey=True)
    for ax, k in zip(np.atleast_1d(axes), keys, strict=True):
        P = se2.transform_points(T, res.merged[k].means)
        ax.scatter(truth[:, 0], truth[:, 1], marker="*", s=90, c="k", label="true landmarks")
        ax.scatter(P[:, 0], P[:, 1], s=14, c="tab:red", label="merged map")
        sc = res.merged_scores[k]
        ax.set_title(
            f"frames from {k}\nRMSE {sc['landmark_rmse_m']:.2f} m, {sc['n_landmarks']:.0f} landmarks", fontsize=9
        )
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.96))
    write_with(path, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)


@app.command("grid")
def grid(
    map_a: Annotated[Path, typer.Argument(help="Robot a's grid (.npz from `icpslam map2d`).")],
    map_b: Annotated[Path, typer.Argument(help="Robot b's grid (.npz).")],
    init: Annotated[str, typer.Option(help="Initial T_A_B as x,y,theta (m, m, rad), e.g. from a rendezvous.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/multirobot_grid"),
) -> None:
    """Align two occupancy grids with PLICP from an initial guess and write the merged grid (ROS map + npz)."""
    from rich.console import Console

    from icpslam.mapping.mapfiles import load_npz, save_npz, save_png, save_ros_map
    from icpslam.multirobot.estimate import AlignmentEstimate
    from icpslam.multirobot.grid import align_grids, default_grid_registration, merge_grids
    from icpslam.outputs import RunDir

    try:
        x0 = np.array([float(v) for v in init.split(",")])
    except ValueError:
        raise ConfigError(f"--init must be x,y,theta, got {init!r}") from None
    if x0.shape != (3,):
        raise ConfigError(f"--init must be x,y,theta, got {init!r}")
    ga, gb = load_npz(map_a), load_npz(map_b)
    reg_cfg = default_grid_registration(min(ga.resolution, gb.resolution))
    res = align_grids(ga, gb, AlignmentEstimate(x0), reg_cfg)
    merged = merge_grids(ga, gb, res.estimate)
    run = RunDir(out)
    save_npz(merged, run.file("merged.npz"))
    save_ros_map(merged, run.file("merged.yaml"))
    save_png(merged, run.file("merged.png"))
    reg = res.registration
    x = res.estimate.x
    run.save_config(reg_cfg, extra={"init": x0.tolist(), "map_a": str(map_a), "map_b": str(map_b)})
    run.save_metrics(
        {
            "t_x_m": x[0],
            "t_y_m": x[1],
            "theta_rad": x[2],
            "status": reg.status.value,
            "iterations": reg.iterations,
            "n_correspondences": reg.n_correspondences,
            "inlier_rmse_m": reg.inlier_rmse,
            "occupied_cells_a": res.n_points_a,
            "occupied_cells_b": res.n_points_b,
            "merged_occupied_cells": int(merged.occupied().sum()),
        }
    )
    run.log(reg.message)
    run.save_log()
    Console().print(
        f"T_A_B = ({x[0]:.3f} m, {x[1]:.3f} m, {math.degrees(x[2]):.2f} deg), {reg.status.value} after "
        f"{reg.iterations} iterations; merged grid {merged.shape} written to {out}"
    )


@app.command("options")
def options() -> None:
    """Every option of the alignment, merging, MR.CLAM pipeline and the study, with defaults and units."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.experiments.multirobot import StudyConfig
    from icpslam.multirobot.alignment import MapAlignmentConfig
    from icpslam.multirobot.merge import MergeConfig
    from icpslam.multirobot.mrclam import MrclamAlignConfig

    console = Console()
    for prefix, cls in (
        ("alignment.", MapAlignmentConfig),
        ("merge.", MergeConfig),
        ("", MrclamAlignConfig),
        ("(experiment) ", StudyConfig),
    ):
        table = Table(title=cls.__name__)
        for col in ("name", "default", "unit", "bounds", "description"):
            table.add_column(col)
        for row in cls.reference_table():
            table.add_row(prefix + row["name"], row["default"], row["unit"], row["bounds"], row["description"])
        console.print(table)
