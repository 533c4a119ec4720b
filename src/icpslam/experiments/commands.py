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
