"""``icpslam experiment ...``: the reproducible studies, each writing its tables and metrics into ``--out``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(no_args_is_help=True)

OutOption = Annotated[Path, typer.Option("--out", help="Output folder (config.yaml, metrics.json, tables, log).")]


@app.command("table1")
def table1(
    out: OutOption = Path("out/table1"),
    trials: Annotated[int, typer.Option(help="Random clouds per cell.")] = 20,
    seed: Annotated[int, typer.Option(help="Seed of the random clouds.")] = 0,
    side: Annotated[float, typer.Option(help="Side of the square of random points (m).")] = 5.0,
) -> None:
    """The lab-robot paper's Table I: 500 / 1000 random points, 10 deg + 0.5 m, every ICP variant."""
    from rich.console import Console

    from icpslam.console import print_table
    from icpslam.experiments.table1 import Table1Config, run_table1, table1_markdown, table1_metrics
    from icpslam.outputs import RunDir, write_text

    cfg = Table1Config.create(trials=trials, seed=seed, side_m=side)
    run = RunDir(out)
    run.save_config(cfg)
    rows = run_table1(cfg)
    write_text(run.file("table1.md"), table1_markdown(rows))
    run.save_metrics(table1_metrics(rows))
    for r in rows:
        run.log(str(r))
    run.save_log()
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
    Console().print(f"paper: 31 / 44 iterations, 0.97 / 0.36 deg rotation error; written to {out}")


@app.command("uncertainty")
def uncertainty(
    out: OutOption = Path("out/uncertainty"),
    trials: Annotated[int, typer.Option(help="Monte Carlo trials per setting.")] = 150,
    seed: Annotated[int, typer.Option(help="Seed of the simulated noise.")] = 2024,
) -> None:
    """Predicted covariance (Censi, Hessian) against Monte Carlo spread; degeneracy in a room and a corridor."""
    import numpy as np
    from rich.console import Console

    from icpslam.experiments.uncertainty import covariance_monte_carlo, degeneracy_table, sick_like
    from icpslam.outputs import RunDir, write_text

    run = RunDir(out)
    lines = [
        "| covariance | noise model | beam spacing (deg) | range noise (m) | MC std x, y (mm), theta (mrad) "
        "| predicted std | predicted / MC |",
        "|---|---|---|---|---|---|---|",
    ]
    metrics: dict[str, float] = {}
    settings = [(1.0, 0.01), (1.0, 0.005), (0.5, 0.01), (0.5, 0.002), (0.25, 0.01)]
    for covariance in ("censi", "hessian"):
        for spacing, noise in settings:
            chk = covariance_monte_carlo(
                sick_like(spacing, noise), trials, np.random.default_rng([seed, round(spacing * 100)]), covariance
            )
            mc = np.asarray(chk.mc_std) * 1e3
            pr = np.asarray(chk.predicted_std) * 1e3
            ratio = ", ".join(f"{r:.2f}" for r in chk.ratio)
            lines.append(
                f"| {covariance} | {chk.noise_model if covariance == 'censi' else '-'} | {spacing:g} | {noise:g} "
                f"| {mc[0]:.2f}, {mc[1]:.2f}, {mc[2]:.2f} | {pr[0]:.2f}, {pr[1]:.2f}, {pr[2]:.2f} | {ratio} |"
            )
            key = f"{covariance}_{spacing:g}deg_{round(noise * 1000)}mm"
            for axis, r in zip(("x", "y", "theta"), chk.ratio, strict=True):
                metrics[f"{key}_ratio_{axis}"] = r
            run.log(f"{key}: {chk}")
    deg_lines = [
        "| scene | method | status | degenerate axes | relative eigenvalues | error along x (m) |",
        "|---|---|---|---|---|---|",
    ]
    for row in degeneracy_table(np.random.default_rng(seed)):
        ev = ", ".join(f"{v:.4f}" for v in row.relative_eigenvalues)
        deg_lines.append(
            f"| {row.scene} | {row.method} | {row.status} | {','.join(row.degenerate_axes) or '-'} | {ev} "
            f"| {row.error_along_x_m:.3f} |"
        )
        metrics[f"degeneracy_{row.scene}_{row.method}_min_rel_eigenvalue"] = min(row.relative_eigenvalues)
    write_text(run.file("covariance.md"), "\n".join(lines) + "\n")
    write_text(run.file("degeneracy.md"), "\n".join(deg_lines) + "\n")
    run.save_config(extra={"trials": trials, "seed": seed, "settings": [list(s) for s in settings]})
    run.save_metrics(metrics)
    run.save_log()
    Console().print("\n".join(lines + [""] + deg_lines), highlight=False)


@app.command("laserazos")
def laserazos(
    out: OutOption = Path("out/laserazos"),
    pairs: Annotated[str, typer.Option(help="Pair set: xy0.1_th5, xy0.3_th15 or both.")] = "both",
    every: Annotated[int, typer.Option(help="Use every n-th pair (1 = all 778).")] = 1,
    repeats: Annotated[int, typer.Option(help="Runs per match; the fastest is the time reported.")] = 1,
    restarts: Annotated[
        bool, typer.Option(help="CSM's restart heuristic where tuning chose it (point-to-point); off: none.")
    ] = True,
    tune: Annotated[
        bool, typer.Option("--tune", help="Also run the settings grid on xy0.1_th5 and check the best on xy0.3_th15.")
    ] = False,
) -> None:
    """Laserazos displaced-copy pairs: point-to-point ICP and PLICP beside CSM's reference figures."""
    from rich.console import Console

    from icpslam.console import print_table
    from icpslam.errors import ConfigError
    from icpslam.experiments import laserazos as lz
    from icpslam.outputs import RunDir, write_text

    choices = {"xy0.1_th5": ("xy0.1_th5",), "xy0.3_th15": ("xy0.3_th15",), "both": ("xy0.1_th5", "xy0.3_th15")}
    if pairs not in choices:
        raise ConfigError(f"--pairs must be one of {', '.join(choices)}, got {pairs!r}")
    cfg = lz.LaserazosConfig.create(pair_sets=choices[pairs], every=every, repeats=repeats)
    if not restarts:
        cfg = cfg.replace(restart_methods=())
    run = RunDir(out)
    run.save_config(cfg)
    log: list[str] = []
    summaries, records = lz.run_laserazos(cfg, log)
    write_text(run.file("results.md"), lz.results_markdown(summaries))
    write_text(run.file("matches.csv"), lz.records_csv(records))
    metrics = lz.metrics(summaries)
    if tune:
        rows = lz.tune(cfg, log=log)
        write_text(run.file("tuning.md"), lz.tune_markdown(rows, "xy0.1_th5", "xy0.3_th15"))
        for r in rows:
            if r.check is not None:
                metrics[f"tuned_{r.method}_xy0.1_th5_success_pct"] = r.tune.success_pct
                metrics[f"tuned_{r.method}_xy0.3_th15_success_pct"] = r.check.success_pct
    run.save_metrics(metrics)
    for line in log:
        run.log(line)
    run.save_log()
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
    Console().print(f"written to {out}")


@app.command("multirobot")
def multirobot(
    out: OutOption = Path("out/multirobot"),
    trials: Annotated[int, typer.Option(help="Trials per setting (the paper: 200).")] = 200,
    seed: Annotated[int, typer.Option(help="Study seed: trial i is seeded with (seed, i).")] = 2012,
    settings: Annotated[str, typer.Option(help="Comma-separated: paper, obs_xN (Table II), ctrl_xN (Table III).")] = (
        "paper,obs_x2,obs_x4,obs_x8,ctrl_x2,ctrl_x4,ctrl_x8"
    ),
    methods: Annotated[str, typer.Option(help="Comma-separated alignment methods, or 'all'.")] = "all",
    mode: Annotated[str, typer.Option(help="Rendezvous: always (1.6 Hz, the paper) or sensor (range and FOV).")] = (
        "always"
    ),
    workers: Annotated[int, typer.Option(help="LocalCluster worker processes (0 = in this process, no Dask).")] = 2,
    scheduler: Annotated[
        str | None, typer.Option(help="Address of a running Dask scheduler, e.g. tcp://HOST:8786.")
    ] = None,
    set_: Annotated[
        list[str] | None, typer.Option("--set", help="KEY=VALUE for StudyConfig, alignment.KEY for Table I.")
    ] = None,
    restart: Annotated[bool, typer.Option("--restart", help="Discard the trials already in --out.")] = False,
    plots: Annotated[bool, typer.Option("--plots/--no-plots", help="Write fig3.png (needs matplotlib).")] = True,
    quiet: Annotated[bool, typer.Option("--quiet", help="No progress bar.")] = False,
) -> None:
    """The multi-robot PLICP paper's Monte Carlo study on Dask: MAE, Fig. 3, Tables II-III (resumable)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn, TimeRemainingColumn

    from icpslam.experiments import multirobot as mr

    values = mr.parse_overrides(set_ or [])
    values.update(trials=trials, seed=seed, settings=tuple(s.strip() for s in settings.split(",") if s.strip()))
    values["rendezvous_mode"] = mode
    if methods != "all":
        values["methods"] = tuple(m.strip() for m in methods.split(",") if m.strip())
    cfg = mr.study_config(**values)
    console = Console()
    with Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TimeRemainingColumn(), console=console, disable=quiet,
    ) as bar:  # fmt: skip
        task = bar.add_task("trials", total=None)
        run = mr.run_study(
            cfg, out, scheduler=scheduler, workers=workers, restart=restart,
            progress=lambda done, total: bar.update(task, completed=done, total=total), log=console.log,
        )  # fmt: skip
    m = mr.write_products(run, cfg, out, plots)
    console.print(mr.tables_markdown(run.records, cfg).split("\n\n### Table II")[0], highlight=False)
    console.print(
        f"paper: rendezvous {list(mr.PAPER_MAE['rendezvous'])}, PLICP {list(mr.PAPER_MAE['plicp'])}; "
        f"ours: {m.get('mae_rendezvous')}, {m.get('mae_plicp')}; written to {out}"
    )


@app.command("kitti-pairs")
def kitti_pairs(
    out: OutOption = Path("out/kitti_pairs"),
    voxel: Annotated[float, typer.Option(help="Voxel size of the downsampling (m).")] = 1.0,
    pyramid: Annotated[
        str, typer.Option(help="Comma-separated coarse voxel sizes (m) of the multi-level rows; '' for none.")
    ] = "2.0",
) -> None:
    """KITTI consecutive frame pairs (sequences 01, 03, 05; 27 pairs) against LiDAR-frame ground truth."""
    from rich.console import Console

    from icpslam.console import print_table
    from icpslam.errors import ConfigError
    from icpslam.experiments import kitti_pairs as kp
    from icpslam.outputs import RunDir, write_text

    try:
        levels = tuple(float(v) for v in pyramid.split(",") if v.strip())
    except ValueError:
        raise ConfigError(f"--pyramid must be comma-separated voxel sizes in metres, got {pyramid!r}") from None
    cfg = kp.KittiPairsConfig.create(voxel_size=voxel, pyramid_voxel_sizes=levels)
    run = RunDir(out)
    run.save_config(cfg)
    log: list[str] = []
    summaries, records = kp.run_kitti_pairs(cfg, log)
    write_text(run.file("results.md"), kp.results_markdown(summaries, cfg.voxel_size, cfg.pyramid_voxel_sizes))
    write_text(run.file("pairs.csv"), kp.records_csv(records))
    run.save_metrics(kp.metrics(summaries))
    for line in log:
        run.log(line)
    run.save_log()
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
    Console().print(f"written to {out}")
