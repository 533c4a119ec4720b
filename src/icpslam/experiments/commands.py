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
    from rich.table import Table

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
    table = Table(title=f"Table I reproduction ({trials} clouds per row)")
    for col in ("method", "points", "noise m", "iters", "max |rot err| deg", "max |t err| m", "ms"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r.method,
            str(r.n_points),
            f"{r.noise_m:g}",
            f"{r.iterations_median:g}",
            f"{r.max_abs_rot_err_deg:.1e}",
            f"{r.max_abs_trans_err_m:.1e}",
            f"{r.ms_median:.2f}",
        )
    Console().print(table)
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
