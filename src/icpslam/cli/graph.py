"""``icpslam graph ...``: optimize (:mod:`icpslam.runs.posegraph`), inspect and convert pose-graph files."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)


class _Robust(StrEnum):
    none = "none"
    huber = "huber"
    cauchy = "cauchy"
    dcs = "dcs"


class _Reweight(StrEnum):
    none = "none"
    sesync = "sesync"


class _Init(StrEnum):
    auto = "auto"
    file = "file"
    odometry = "odometry"
    chordal = "chordal"


class _Algorithm(StrEnum):
    lm = "lm"
    gn = "gn"
    isam2 = "isam2"


class _Repair(StrEnum):
    clip = "clip"
    keep = "keep"
    raise_ = "raise"


class _Format(StrEnum):
    g2o = "g2o"
    toro = "toro"
    isam = "isam"


InputPath = Annotated[Path, typer.Argument(help="Pose-graph file (g2o, TORO .graph, iSAM; .bz2 is fine).")]
FormatOpt = Annotated[_Format | None, typer.Option("--format", help="Input format (default: from suffix/content).")]


@app.command("optimize")
def optimize(
    graph_file: InputPath,
    output: Annotated[Path | None, typer.Option("--output", help="Write the optimized graph here.")] = None,
    fmt: FormatOpt = None,
    output_format: Annotated[
        _Format | None,
        typer.Option("--output-format", help="Output format (default: from --output's suffix, else g2o)."),
    ] = None,
    robust: Annotated[_Robust, typer.Option(help="Robust kernel on loop / inter-robot edges.")] = _Robust.none,
    robust_width: Annotated[
        float | None,
        typer.Option(
            callback=o.finite, min=0, help="Kernel width (Huber/Cauchy: sigma; DCS: Phi). Default per kernel."
        ),
    ] = None,
    reweight: Annotated[
        _Reweight, typer.Option(help="sesync: solve with SE-Sync's isotropic weights diag(tau I, 2 kappa I).")
    ] = _Reweight.none,
    init: Annotated[_Init, typer.Option(help="Initial guess (auto: chordal, or file with a robust kernel).")] = (
        _Init.auto
    ),
    algorithm: Annotated[_Algorithm, typer.Option(help="lm, gn (batch) or isam2 (incremental replay).")] = (
        _Algorithm.lm
    ),
    max_iterations: Annotated[int, typer.Option(min=1, max=1_000_000, help="Maximum iterations.")] = 100,
    repair: Annotated[_Repair, typer.Option(help="Non positive-definite information: clip, keep, raise.")] = (
        _Repair.clip
    ),
    ground_truth: Annotated[
        Path | None, typer.Option(help="True poses: a graph file or an 'x y theta' table (.dat).")
    ] = None,
    f_star: Annotated[
        float | None,
        typer.Option(
            callback=o.finite, min=0, help="Published SE-Sync optimum to compare with (default: known files)."
        ),
    ] = None,
    plot: Annotated[Path | None, typer.Option(help="Plot the graph before and after (PNG).")] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Run folder: config.yaml, metrics.json, log.txt, graph, plot.")
    ] = None,
    overwrite: o.Overwrite = False,
) -> None:
    """Optimize a pose graph and print a summary (chi^2 before / after, iterations, time)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from rich.console import Console
    from rich.table import Table

    from icpslam.posegraph.optimizer import OptimizerConfig
    from icpslam.runs.posegraph import optimize_graph

    config = OptimizerConfig.create(
        algorithm="gn" if algorithm is _Algorithm.gn else "lm",
        max_iterations=max_iterations,
        robust=robust.value,
        robust_width=robust_width,
        init=init.value,
    )
    run = optimize_graph(
        graph_file, config, out, fmt=fmt.value if fmt else None, repair=repair.value,
        incremental=algorithm is _Algorithm.isam2, sesync_weights=reweight is _Reweight.sesync,
        ground_truth=ground_truth, f_star=f_star, output=output,
        output_format=output_format.value if output_format else None, plot=plot, overwrite=overwrite,
    )  # fmt: skip
    graph, report, result, metrics, truth = run.graph, run.report, run.result, run.metrics, run.truth
    f = metrics["sesync_objective"]
    f_star = metrics.get("sesync_f_star")
    table = Table(title=f"icpslam graph optimize: {graph_file.name}", show_header=False)
    table.add_column("quantity")
    table.add_column("value", justify="right")
    kinds = graph.count_kinds()
    table.add_row("graph", f"{report.format} SE({graph.dim}), {len(graph)} nodes, {len(graph.edges)} edges")
    table.add_row("edges by kind", ", ".join(f"{k} {v}" for k, v in kinds.items() if v))
    if report.skipped:
        table.add_row("skipped lines", ", ".join(f"{k} x{v}" for k, v in sorted(report.skipped.items())))
    if report.not_positive_definite:
        table.add_row("information not PD", f"{len(report.not_positive_definite)} ({report.repair})")
    if report.initialized_from_edges:
        table.add_row("vertices", "none in file: chained from odometry edges")
    table.add_row("solver / init", f"{result.algorithm} / {result.init} ({result.init_time_s * 1e3:.1f} ms)")
    if reweight is _Reweight.sesync:
        table.add_row("information", "SE-Sync isotropic re-weighting")
    table.add_row("chi^2 input", f"{result.input_chi2:.6g}")
    table.add_row("chi^2 initial -> final", f"{result.initial_chi2:.6g} -> {result.final_chi2:.6g}")
    if robust is not _Robust.none:
        table.add_row("robust cost final", f"{result.final_cost:.6g}")
        table.add_row("edges down-weighted (w < 0.5)", str(metrics["downweighted_edges"]))
    table.add_row("iterations", f"{result.iterations}" + ("" if result.converged else " (not converged)"))
    table.add_row("time", f"{result.time_s * 1e3:.1f} ms")
    row = f"{f:.6g}"
    if f_star is not None:
        row += f"  (f* {f_star:g}: {metrics['sesync_rel_diff_pct']:+.3f} %)"
        if reweight is not _Reweight.sesync:
            row += " with the file's weights; --reweight sesync for f*"
    table.add_row("SE-Sync objective", row)
    if truth is not None:
        table.add_row(
            "vs ground truth",
            f"{metrics['gt_translation_rmse_m']:.4g} m, {metrics['gt_rotation_rmse_deg']:.4g} deg RMSE "
            f"({metrics['gt_nodes']} nodes)",
        )
    Console().print(table)


@app.command("info")
def info(graph_file: InputPath, fmt: FormatOpt = None) -> None:
    """Counts, skipped tags, non positive-definite information and connected components of a graph file."""
    from rich.console import Console

    from icpslam.posegraph.graph import chi2
    from icpslam.posegraph.io import read_graph

    graph, report = read_graph(graph_file, fmt.value if fmt else None, repair="keep")
    console = Console()
    for line in report.lines():
        console.print(line, highlight=False)
    comps = graph.components()
    console.print(f"  connected components: {len(comps)} (sizes {[len(c) for c in comps[:5]]})", highlight=False)
    if not report.not_positive_definite:
        console.print(f"  chi^2 at the file's poses: {chi2(graph):.6g}", highlight=False)


@app.command("convert")
def convert(
    graph_file: InputPath,
    output: Annotated[Path, typer.Argument(help="Output file (format from suffix unless --output-format).")],
    fmt: FormatOpt = None,
    output_format: Annotated[_Format | None, typer.Option("--output-format", help="Output format.")] = None,
) -> None:
    """Convert between g2o, TORO and iSAM (information matrices converted exactly as documented)."""
    from icpslam.outputs import check_output_file
    from icpslam.posegraph.io import read_graph, write_graph

    check_output_file(output)
    graph, _ = read_graph(graph_file, fmt.value if fmt else None, repair="keep")
    write_graph(graph, output, output_format.value if output_format else None)
    typer.echo(f"wrote {output} ({len(graph)} nodes, {len(graph.edges)} edges)")
