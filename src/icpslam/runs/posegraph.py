"""Pose-graph optimization as a run (``icpslam graph optimize``): read, optimize on GTSAM, score against the
SE-Sync optimum and ground truth, write the optimized graph and (with ``out``) the run folder.

| file | content |
|---|---|
| ``optimized.g2o`` (or ``.graph`` / ``.isam``) | the optimized graph |
| ``graph.png`` | the graph before and after |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the options; chi^2, SE-Sync objective, errors; the log |
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from icpslam.errors import InputError
from icpslam.outputs import check_output_file
from icpslam.posegraph.graph import PoseGraph, chi2
from icpslam.posegraph.io import ReadReport, default_suffix, read_graph, read_poses, write_graph
from icpslam.posegraph.metrics import pose_errors
from icpslam.posegraph.optimizer import GtsamOptimizer, IncrementalOptimizer, OptimizationResult, OptimizerConfig
from icpslam.posegraph.sesync import PUBLISHED_OPTIMA, reweight_sesync, sesync_objective
from icpslam.runs.folder import RunFolder

KNOWN_FSTAR = {
    "intel.g2o": "intel",
    "manhattan_sesync.g2o": "manhattan",
    "csail_sesync.g2o": "csail",
    "parking-garage.g2o": "garage",
    "sphere2500.g2o": "sphere",
}
"""File names whose SE-Sync optimum is published (../shared/data/README.md); used when no f* is given."""


@dataclass
class GraphRun:
    graph: PoseGraph
    optimized: PoseGraph
    report: ReadReport
    result: OptimizationResult
    metrics: dict[str, Any]
    truth: Any = None


def optimize_graph(
    graph_file: str | Path,
    config: OptimizerConfig,
    out: str | Path | None = None,
    *,
    fmt: str | None = None,
    repair: Literal["clip", "keep", "raise"] = "clip",
    incremental: bool = False,
    sesync_weights: bool = False,
    ground_truth: str | Path | None = None,
    f_star: float | None = None,
    output: str | Path | None = None,
    output_format: str | None = None,
    plot: str | Path | None = None,
    overwrite: bool = False,
) -> GraphRun:
    """Optimize the graph in ``graph_file``; ``output`` (a graph file), ``plot`` (a PNG) and ``out`` (a run folder)
    are written atomically, the run folder whole or not at all."""
    if f_star is not None and not f_star > 0:
        raise InputError(f"f* must be a positive objective value, got {f_star:g}")
    folder = None if out is None else RunFolder(out, overwrite)
    for single in (output, plot):  # checked before the work, like the run folder
        if single is not None:
            check_output_file(single)
    graph_file = Path(graph_file)
    graph, report = read_graph(graph_file, fmt, repair=repair)
    # SE-Sync's weights (and so its objective and f*) come from the file's own information entries: a repaired
    # (eigenvalue-clipped) matrix would change the problem, so they are taken from the graph as read, unrepaired.
    raw = graph
    if report.not_positive_definite and repair == "clip":
        raw, _ = read_graph(graph_file, fmt, repair="keep")
    try:
        solve = reweight_sesync(raw) if sesync_weights else graph
    except InputError as exc:
        raise InputError(f"{graph_file}: --reweight sesync: {exc}") from None
    if incremental:
        result = IncrementalOptimizer(graph.dim, config).optimize(solve)
    else:
        result = GtsamOptimizer(config).optimize(solve)
    optimized = graph.with_poses(result.poses)
    metrics: dict[str, Any] = {
        "nodes": len(graph),
        "edges": len(graph.edges),
        "loop_edges": sum(1 for e in graph.edges if e.kind.value != "odometry"),
        "skipped_lines": sum(report.skipped.values()),
        "information_not_pd": len(report.not_positive_definite),
        **result.metrics(),
    }
    if sesync_weights:
        metrics["file_information_final_chi2"] = chi2(graph, result.poses)
    try:
        f = sesync_objective(raw, result.poses)
    except InputError:  # blocks that are not positive definite in the file: SE-Sync's objective is undefined
        f = float("nan")
    metrics["sesync_objective"] = f
    if f_star is None and graph_file.name in KNOWN_FSTAR:
        f_star = PUBLISHED_OPTIMA[KNOWN_FSTAR[graph_file.name]]
    if f_star is not None:
        metrics["sesync_f_star"] = f_star
        metrics["sesync_rel_diff_pct"] = 100.0 * (f - f_star) / f_star
    truth = None
    if ground_truth is not None:
        truth = read_poses(ground_truth)
        metrics.update(pose_errors(result.poses, truth).metrics("gt_"))
        metrics.update(pose_errors({k: graph.pose(k) for k in graph.node_ids}, truth).metrics("gt_input_"))
    run = GraphRun(graph, optimized, report, result, metrics, truth)
    if output is not None:
        write_graph(optimized, output, output_format)
    if plot is not None:
        _plot(run, Path(plot), graph_file.name)
    if folder is not None:
        with folder:
            suffix = default_suffix(output_format) if output_format else ".g2o"
            write_graph(optimized, folder.file(f"optimized{suffix}"), output_format or "g2o")
            info = {"input": str(graph_file), "format": report.format, "sesync_weights": sesync_weights,
                    "repair": repair, "incremental": incremental,
                    "ground_truth": str(ground_truth) if ground_truth else None}  # fmt: skip
            folder.save_config(config, extra=info)
            folder.save_metrics(metrics)
            folder.log_lines(report.lines())
            folder.log(f"init {result.init}: chi2 {result.initial_chi2:.6g} -> {result.final_chi2:.6g}")
            folder.log(f"{result.algorithm}: {result.iterations} iterations, {result.time_s * 1e3:.1f} ms")
            _plot(run, folder.file("graph.png"), graph_file.name)
    return run


def _plot(run: GraphRun, path: Path, title: str) -> None:
    from icpslam.posegraph.plot import plot_graphs  # lazy: matplotlib

    plot_graphs([("input", run.graph), ("optimized", run.optimized)], path, title=title, ground_truth=run.truth)
