"""``icpslam experiment ...``: the reproducible studies, each writing its tables and metrics into ``--out``."""

from __future__ import annotations

from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


@app.command("table1")
def table1(
    out: o.Out,
    trials: Annotated[int, typer.Option(min=1, max=1_000_000, help="Random clouds per cell.")] = 20,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the random clouds.")] = 0,
    side: Annotated[float, typer.Option(callback=o.finite, help="Side of the square of random points (m).")] = 5.0,
    overwrite: o.Overwrite = False,
) -> None:
    """The lab-robot paper's Table I: 500 / 1000 random points, 10 deg + 0.5 m, every ICP variant."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.console import print_table
    from icpslam.experiments.table1 import Table1Config, table1_study
    from icpslam.runs.folder import RunFolder

    cfg = Table1Config.create(trials=trials, seed=seed, side_m=side)
    with RunFolder(out, overwrite) as folder:
        rows = table1_study(cfg, folder)
    print_table(
        f"Table I reproduction ({trials} clouds per row)",
        ("method", "points", "noise m", "iters", "max |rot err| deg", "max |t err| m", "ms"),
        [
            (
                r.method,
                r.n_points,
                f"{r.noise_m:g}",
                f"{r.iterations_median:g}",
                f"{r.max_abs_rot_err_deg:.1e}",
                f"{r.max_abs_trans_err_m:.1e}",
                f"{r.ms_median:.2f}",
            )
            for r in rows
        ],
    )
    print(f"paper: 31 / 44 iterations, 0.97 / 0.36 deg rotation error; written to {out}")


@app.command("uncertainty")
def uncertainty(
    out: o.Out,
    trials: Annotated[int, typer.Option(min=1, max=1_000_000, help="Monte Carlo trials per setting.")] = 150,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulated noise.")] = 2024,
    overwrite: o.Overwrite = False,
) -> None:
    """Predicted covariance (Censi, Hessian) against Monte Carlo spread; degeneracy in a room and a corridor."""
    from icpslam.experiments.uncertainty import uncertainty_study
    from icpslam.runs.folder import RunFolder

    with RunFolder(out, overwrite) as folder:
        tables = uncertainty_study(trials, seed, folder)
    print(tables)


@app.command("laserazos")
def laserazos(
    out: o.Out,
    pairs: Annotated[str, typer.Option(help="Pair set: xy0.1_th5, xy0.3_th15 or both.")] = "both",
    every: Annotated[int, typer.Option(min=1, help="Use every n-th pair (1 = all 778).")] = 1,
    repeats: Annotated[
        int, typer.Option(min=1, max=1000, help="Runs per match; the fastest is the time reported.")
    ] = 1,
    restarts: Annotated[
        bool, typer.Option(help="CSM's restart heuristic where tuning chose it (point-to-point); off: none.")
    ] = True,
    tune: Annotated[
        bool, typer.Option("--tune", help="Also run the settings grid on xy0.1_th5 and check the best on xy0.3_th15.")
    ] = False,
    overwrite: o.Overwrite = False,
) -> None:
    """Laserazos displaced-copy pairs: point-to-point ICP and PLICP beside CSM's reference figures."""

    from icpslam.console import print_table
    from icpslam.errors import ConfigError
    from icpslam.experiments import laserazos as lz
    from icpslam.runs.folder import RunFolder

    choices = {"xy0.1_th5": ("xy0.1_th5",), "xy0.3_th15": ("xy0.3_th15",), "both": ("xy0.1_th5", "xy0.3_th15")}
    if pairs not in choices:
        raise ConfigError(f"--pairs must be one of {', '.join(choices)}, got {pairs!r}")
    cfg = lz.LaserazosConfig.create(pair_sets=choices[pairs], every=every, repeats=repeats)
    if not restarts:
        cfg = cfg.replace(restart_methods=())
    with RunFolder(out, overwrite) as folder:
        summaries = lz.laserazos_study(cfg, folder, tune)
    table_rows = []
    for s in summaries:
        ref = lz.CSM_REFERENCE[(s.pair_set, s.method)]
        table_rows.append(
            (
                s.pair_set,
                s.method,
                f"{s.success_pct:.1f} %",
                f"{ref[2]:.1f} %",
                f"{s.mean_iterations:.1f}",
                f"{ref[1]:.1f}",
                f"{s.median_ms:.2f}",
                f"{ref[0]:.2f}",
            )
        )
    print_table(
        "laserazos pairs: ours beside CSM (success = error < 1 cm and < 0.1 deg)",
        ("pairs", "method", "success", "CSM", "mean it.", "CSM it.", "median ms", "CSM ms"),
        table_rows,
    )
    print(f"written to {out}")


@app.command("multirobot")
def multirobot(
    out: o.Out,
    trials: Annotated[int, typer.Option(min=1, max=1_000_000, help="Trials per setting (the paper: 200).")] = 200,
    seed: Annotated[int, typer.Option(min=0, help="Study seed: trial i is seeded with (seed, i).")] = 2012,
    settings: Annotated[str, typer.Option(help="Comma-separated: paper, obs_xN (Table II), ctrl_xN (Table III).")] = (
        "paper,obs_x2,obs_x4,obs_x8,ctrl_x2,ctrl_x4,ctrl_x8"
    ),
    methods: Annotated[str, typer.Option(help="Comma-separated alignment methods, or 'all'.")] = "all",
    mode: Annotated[str, typer.Option(help="Rendezvous: always (1.6 Hz, the paper) or sensor (range and FOV).")] = (
        "always"
    ),
    workers: Annotated[
        int, typer.Option(min=0, max=256, help="LocalCluster worker processes (0 = in this process, no Dask).")
    ] = 2,
    scheduler: Annotated[
        str | None, typer.Option(help="Address of a running Dask scheduler, e.g. tcp://HOST:8786.")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="KEY=VALUE for StudyConfig, alignment.KEY for Table I.")
    ] = None,
    restart: Annotated[
        bool, typer.Option("--restart", help="Start from scratch: discard the trials already in --out.")
    ] = False,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write fig3.png (needs matplotlib).")] = True,
    quiet: o.Quiet = False,
) -> None:
    """The multi-robot PLICP paper's Monte Carlo study on Dask: MAE, Fig. 3, Tables II-III (resumable: an interrupted
    study continues from OUT.incomplete, a finished one is extended with more trials or settings)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    from icpslam.config import parse_overrides
    from icpslam.experiments import multirobot as mr
    from icpslam.runs.folder import RunFolder

    values = parse_overrides(set_, {"study": mr.StudyConfig})["study"]
    values.update(trials=trials, seed=seed, settings=tuple(s.strip() for s in settings.split(",") if s.strip()))
    values["rendezvous_mode"] = mode
    if methods != "all":
        values["methods"] = tuple(m.strip() for m in methods.split(",") if m.strip())
    cfg = mr.study_config(**values)
    console = Console()
    # --restart replaces the folder whole at the end; otherwise the study resumes (records appended as trials end).
    folder = RunFolder(out, overwrite=restart, resumable=not restart, resume_marker="study.json")
    with folder, Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TimeRemainingColumn(), console=console, disable=quiet,
    ) as bar:  # fmt: skip
        task = bar.add_task("trials", total=None)
        run = mr.run_study(
            cfg, folder.staging, scheduler=scheduler, workers=workers,
            progress=lambda done, total: bar.update(task, completed=done, total=total),
            log=(lambda _line: None) if quiet else console.log,
        )  # fmt: skip
        m = mr.write_products(run, cfg, folder, plots)
    console.print(mr.tables_markdown(run.records, cfg).split("\n\n### Table II")[0], highlight=False)
    console.print(
        f"paper: rendezvous {list(mr.PAPER_MAE['rendezvous'])}, PLICP {list(mr.PAPER_MAE['plicp'])}; "
        f"ours: {m.get('mae_rendezvous')}, {m.get('mae_plicp')}; written to {out}"
    )


@app.command("kitti-pairs")
def kitti_pairs(
    out: o.Out,
    voxel: Annotated[float, typer.Option(callback=o.finite, help="Voxel size of the downsampling (m).")] = 1.0,
    pyramid: Annotated[
        str, typer.Option(help="Comma-separated coarse voxel sizes (m) of the multi-level rows; '' for none.")
    ] = "2.0",
    overwrite: o.Overwrite = False,
) -> None:
    """KITTI consecutive frame pairs (sequences 01, 03, 05; 27 pairs) against LiDAR-frame ground truth."""

    from icpslam.console import print_table
    from icpslam.errors import ConfigError
    from icpslam.experiments import kitti_pairs as kp
    from icpslam.runs.folder import RunFolder

    try:
        levels = tuple(float(v) for v in pyramid.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--pyramid must be comma-separated voxel sizes in metres, got {pyramid!r}") from None
    cfg = kp.KittiPairsConfig.create(voxel_size=voxel, pyramid_voxel_sizes=levels)
    with RunFolder(out, overwrite) as folder:
        summaries = kp.kitti_pairs_study(cfg, folder)
    # The console shows a narrower table than results.md: short names, valid/pairs in one column.
    columns = {"method": "method", "levels": "levels", "valid": "valid", "median t err (cm)": "med t cm"}
    columns |= {"max t err (cm)": "max t cm", "median r err (deg)": "med r deg", "max r err (deg)": "max r deg"}
    columns |= {"mean iterations": "iters", "median ms": "ms"}
    rows = []
    for s in summaries:
        c = kp.summary_cells(s)
        c["valid"] = f"{c['valid']}/{c['pairs']}"
        rows.append([c[k] for k in columns])
    print_table(f"KITTI pairs, voxel {voxel:g} m, from the identity", list(columns.values()), rows)
    print(f"written to {out}")
