"""``icpslam report RUN_DIR [--out FILE] [--rerun FILE.rrd]``: a run folder as one self-contained HTML page."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(no_args_is_help=True)


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def report(
    run_dir: Annotated[
        Path,
        typer.Argument(
            help="The --out folder of a run (slam2d, localize2d, slam3d, multirobot, demo: one section per run)."
        ),
    ],
    out: Annotated[Path | None, typer.Option("--out", help="HTML file to write (default RUN_DIR/report.html).")] = None,
    rerun: Annotated[
        Path | None,
        typer.Option("--rerun", help="Also write a Rerun recording (.rrd; needs the rerun extra: rerun-sdk)."),
    ] = None,
    title: Annotated[str | None, typer.Option(help="Page title (default: icpslam report: FOLDER).")] = None,
) -> None:
    """Maps and trajectories against ground truth, error against time, loop candidates, metrics, the config."""
    from rich.console import Console

    from icpslam.outputs import check_output_file
    from icpslam.report.html import write_report
    from icpslam.report.runs import find_runs

    console = Console(highlight=False)
    for target in (out or run_dir / "report.html", rerun):  # both checked before any work
        if target is not None:
            check_output_file(target)
    if rerun is not None:  # first, so that a missing extra fails before any file is written
        from icpslam.report.rerun_export import export_rerun

        rrd, entities = export_rerun(run_dir, rerun)
        console.print(
            f"Rerun recording written to {rrd} ({len(entities)} entities; open it with: rerun {rrd})", markup=False
        )
    path = write_report(run_dir, out, title)
    n = len(find_runs(run_dir))
    console.print(f"report of {n} run(s) written to {path} (self-contained: open it in any browser)", markup=False)
