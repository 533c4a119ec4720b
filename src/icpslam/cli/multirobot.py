"""``icpslam multirobot ...``: map alignment and merging on MR.CLAM, occupancy-grid merging, the options.

The paper's Monte Carlo study is ``icpslam experiment multirobot``; the run folders are described in
:mod:`icpslam.runs.multirobot`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.command("mrclam")
def mrclam(
    dataset: Annotated[
        Path, typer.Argument(help="MR.CLAM dataset folder, e.g. ../shared/data/multirobot/mrclam/Dataset6.")
    ],
    out: o.Out,
    particles: Annotated[int, typer.Option(help="FastSLAM particles per robot.")] = 100,
    duration: Annotated[float | None, typer.Option(help="Use only the first seconds of each log.")] = None,
    seed: Annotated[int, typer.Option(help="Robot r's filter is seeded with (seed, r).")] = 1,
    set_: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            help="KEY=VALUE: a MrclamAlignConfig field (alignment.*, merge.* nested), "
            "mrclam.* (noise model), fastslam.* (see `icpslam multirobot options`).",
        ),
    ] = None,
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
    viz: o.Viz = None,
    viz_save: o.VizSave = None,
    viz_port: o.VizPort = 8765,
) -> None:
    """Every robot pair of an MR.CLAM dataset aligned by rendezvous and by PLICP, the pose graph, the merged map."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from rich.console import Console

    from icpslam.cli.progress import live_view, messages
    from icpslam.config import parse_overrides
    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.multirobot.mrclam import MrclamAlignConfig
    from icpslam.runs.multirobot import multirobot_mrclam

    ov = parse_overrides(set_, {"align": MrclamAlignConfig, "mrclam": MrclamConfig, "fastslam": FastSLAMConfig})
    cfg = MrclamAlignConfig(n_particles=particles, seed=seed).with_overrides(ov["align"])
    noise = MrclamConfig.create(**{"duration_s": duration, **ov["mrclam"]})
    fs_cfg = FastSLAMConfig.create(**ov["fastslam"])
    with live_view(viz, viz_save, viz_port) as observer:
        run = multirobot_mrclam(
            dataset, cfg, noise, fs_cfg, out, plots=plots, overwrite=overwrite, say=messages(quiet), observer=observer
        )
    Console().print(run.pairs, highlight=False)
    Console().print(f"errors are (translation m, rotation deg) against the ground-truth start poses; written to {out}")


@app.command("grid")
def grid(
    map_a: Annotated[
        Path,
        typer.Argument(
            help="Robot a's grid: .npz from `icpslam map2d`, or a map_server YAML (ours, slam_toolbox, Cartographer)."
        ),
    ],
    map_b: Annotated[Path, typer.Argument(help="Robot b's grid (.npz or map_server YAML).")],
    init: Annotated[str, typer.Option(help="Initial T_A_B as x,y,theta (m, m, rad), e.g. from a rendezvous.")],
    out: o.Out,
    overwrite: o.Overwrite = False,
) -> None:
    """Align two occupancy grids with PLICP from an initial guess and write the merged grid (ROS map + npz)."""
    import numpy as np

    from icpslam.runs.multirobot import multirobot_grid

    x0 = np.array(o.parse_pose(init, "--init"))
    run = multirobot_grid(map_a, map_b, x0, out, overwrite=overwrite)
    m = run.metrics
    print(
        f"T_A_B = ({m['t_x_m']:.3f} m, {m['t_y_m']:.3f} m, {math.degrees(m['theta_rad']):.2f} deg), {m['status']} "
        f"after {m['iterations']} iterations; merged grid {run.merged_shape} written to {out}"
    )


@app.command("options")
def options() -> None:
    """Every option of the alignment, merging, MR.CLAM pipeline and the study, with defaults and units."""
    from icpslam.console import print_table
    from icpslam.experiments.multirobot import StudyConfig
    from icpslam.multirobot.alignment import MapAlignmentConfig
    from icpslam.multirobot.merge import MergeConfig
    from icpslam.multirobot.mrclam import MrclamAlignConfig

    columns = ("name", "default", "unit", "bounds", "description")
    for prefix, cls in (
        ("alignment.", MapAlignmentConfig),
        ("merge.", MergeConfig),
        ("", MrclamAlignConfig),
        ("(experiment) ", StudyConfig),
    ):
        rows = [[prefix + row["name"], *(row[c] for c in columns[1:])] for row in cls.reference_table()]
        print_table(cls.__name__, columns, rows)
