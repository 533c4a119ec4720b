"""Pose-graph optimization: icpslam (GTSAM underneath) side by side with g2opy on the same files, in one run.

    .venv/bin/python benchmarks/posegraph.py [--repeats 3] [--only intel,garage] [--out benchmarks/results/posegraph.md]

For every file in ../shared/data/posegraph: both solvers start from the same initial guess (the file's vertices,
or the odometry chain for edges-only files), with the file's information matrices and the first node fixed, and
run Levenberg-Marquardt with the same relative stopping rule (cost decrease below 1e-6: GTSAM's relativeErrorTol,
g2o's SparseOptimizerTerminateAction gain threshold). Times are wall-clock medians over the repeats of the solve
alone (ours: ``GtsamOptimizer.optimize``, which includes building the GTSAM graph and the checks; g2o:
``initialize_optimization`` + ``optimize``, file loading excluded). chi^2 of both solutions is evaluated by the
same code with both error definitions (Lie logarithm as GTSAM minimizes, and g2o's own).

Then: the SE-Sync global-optimum check (``--reweight sesync --init chordal``) against the published f*, the error
against ground truth for ring / olson3500 / M3500 / sphere2500, and ISAM2 replays against the batch solution.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from _machine import cpu_model, load_average
from icpslam.data import data_root
from icpslam.outputs import write_text
from icpslam.posegraph.graph import PoseGraph, chi2, from_matrix
from icpslam.posegraph.io import read_graph, read_poses, write_graph
from icpslam.posegraph.metrics import pose_errors
from icpslam.posegraph.optimizer import GtsamOptimizer, IncrementalOptimizer, OptimizationResult, OptimizerConfig
from icpslam.posegraph.sesync import PUBLISHED_OPTIMA, reweight_sesync, sesync_objective

COMMAND = "benchmarks/posegraph.py"


@dataclass(frozen=True)
class Dataset:
    name: str
    path: str
    truth: str | None = None
    fstar: str | None = None


DATASETS = [
    Dataset("intel", "intel/intel.g2o", fstar="intel"),
    Dataset("M3500", "manhattan/M3500.g2o", truth="manhattan/olson3500_nodes_groundtruth.dat"),
    Dataset("olson3500", "manhattan/olson3500.g2o", truth="manhattan/olson3500_nodes_groundtruth.dat"),
    Dataset("manhattan_sesync", "manhattan/manhattan_sesync.g2o", fstar="manhattan"),
    Dataset("csail (TORO)", "csail/csail.toro.graph"),
    Dataset("csail_sesync", "csail/csail_sesync.g2o", fstar="csail"),
    Dataset("ring", "ring/ring.g2o", truth="ring/ring_groundtruth.g2o"),
    Dataset("garage", "garage/parking-garage.g2o", fstar="garage"),
    Dataset(
        "sphere2500",
        "sphere2500/sphere2500.g2o",
        truth="sphere2500/sphere2500_groundtruth_edges_isam.txt",
        fstar="sphere",
    ),
]
REPLAYS = ("intel", "M3500", "csail_sesync", "ring")


def machine_info() -> str:
    cpu = cpu_model()
    from importlib.metadata import version

    load = load_average()
    return (
        f"{cpu}, {os.cpu_count()} logical cores, {platform.system()} {platform.release()}; Python "
        f"{platform.python_version()}, numpy {np.__version__}, gtsam {version('gtsam')}, g2opy {version('g2opy')}; "
        f"1-minute load average {load:.1f} at the start (a shared machine: times are indicative)"
    )


def run_ours(graph: PoseGraph, config: OptimizerConfig, repeats: int) -> tuple[list[float], OptimizationResult]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = GtsamOptimizer(config).optimize(graph)
        times.append(time.perf_counter() - t0)
    return times, result


def run_g2o(
    graph: PoseGraph, repeats: int, max_iterations: int
) -> tuple[list[float], int, float, dict[int, np.ndarray]]:
    import g2opy as g2o

    with tempfile.TemporaryDirectory() as tmp:
        path = write_graph(graph, Path(tmp) / "in.g2o", "g2o")
        times: list[float] = []
        iterations, own_chi2 = 0, float("nan")
        poses: dict[int, np.ndarray] = {}
        for _ in range(repeats):
            opt = g2o.SparseOptimizer()
            # The fixed-size SE2/SE3 block solvers measured slower here than the dynamic one.
            opt.set_algorithm(g2o.OptimizationAlgorithmLevenberg(g2o.BlockSolverX(g2o.LinearSolverEigenX())))
            if not opt.load(str(path)):
                raise RuntimeError("g2opy could not load the graph")
            opt.vertex(graph.node_ids[0]).set_fixed(True)
            stop = g2o.SparseOptimizerTerminateAction()
            stop.set_gain_threshold(1e-6)
            opt.add_post_iteration_action(stop)
            t0 = time.perf_counter()
            opt.initialize_optimization()
            iterations = int(opt.optimize(max_iterations))
            times.append(time.perf_counter() - t0)
            opt.compute_active_errors()
            own_chi2 = float(opt.chi2())
            poses = {}
            for k in graph.node_ids:
                est = opt.vertex(k).estimate()
                poses[k] = np.asarray(est.to_vector()) if graph.dim == 2 else from_matrix(np.asarray(est.matrix()))
    return times, iterations, own_chi2, poses


def finite(poses: dict[int, np.ndarray]) -> bool:
    return all(np.all(np.isfinite(p)) for p in poses.values())


def fmt(x: float, digits: int = 6) -> str:
    return "nan" if not np.isfinite(x) else f"{x:.{digits}g}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--only", default="", help="comma-separated dataset names")
    ap.add_argument("--g2o-max-iterations", type=int, default=100)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "posegraph.md")
    args = ap.parse_args(argv)
    root = data_root() / "posegraph"
    if not root.is_dir():
        print(f"pose-graph data not found at {root} (set ICPSLAM_DATA)", file=sys.stderr)
        return 1
    wanted = {s.strip() for s in args.only.split(",") if s.strip()}
    datasets = [d for d in DATASETS if not wanted or d.name in wanted]
    cfg_file = OptimizerConfig(init="file")

    machine = machine_info()
    rows, opt_rows, gt_rows, inc_rows = [], [], [], []
    warm, _ = read_graph(root / datasets[0].path)
    run_ours(warm, cfg_file, 1)
    for d in datasets:
        graph, report = read_graph(root / d.path)
        t_ours, ours = run_ours(graph, cfg_file, args.repeats)
        t_g2o, it_g2o, _g2o_own_chi2, poses_g2o = run_g2o(graph, args.repeats, args.g2o_max_iterations)
        ok = finite(poses_g2o)
        lie_ours, g2o_ours = chi2(graph, ours.poses), chi2(graph, ours.poses, error="g2o")
        lie_g2o = chi2(graph, poses_g2o) if ok else float("nan")
        g2o_g2o = chi2(graph, poses_g2o, error="g2o") if ok else float("nan")
        _, chordal = run_ours(graph, OptimizerConfig(init="chordal"), 1)
        m_ours, m_g2o = statistics.median(t_ours) * 1e3, statistics.median(t_g2o) * 1e3
        note = "" if ok and g2o_g2o <= 1.001 * g2o_ours else (" (diverged)" if not ok else " (worse optimum)")
        rows.append(
            f"| {d.name} | {report.format} SE({graph.dim}) | {len(graph)} / {len(graph.edges)} | {m_ours:.1f} | "
            f"{ours.iterations} | {fmt(lie_ours)} | {fmt(g2o_ours)} | {m_g2o:.1f} | {it_g2o}{note} | "
            f"{fmt(lie_g2o)} | {fmt(g2o_g2o)} | {m_g2o / m_ours:.1f} | {fmt(chordal.final_chi2)} |"
        )
        print(rows[-1], flush=True)
        if d.truth:
            truth = read_poses(root / d.truth)
            e_in = pose_errors({k: graph.pose(k) for k in graph.node_ids}, truth)
            e_ours = pose_errors(ours.poses, truth)
            e_g2o = pose_errors(poses_g2o, truth) if ok else None
            g2o_txt = (
                f"{e_g2o.translation_rmse_m:.4g} / {e_g2o.rotation_rmse_deg:.4g}" if e_g2o is not None else "diverged"
            )
            gt_rows.append(
                f"| {d.name} | {Path(d.truth).name} | {e_in.translation_rmse_m:.4g} / {e_in.rotation_rmse_deg:.4g} | "
                f"{e_ours.translation_rmse_m:.4g} / {e_ours.rotation_rmse_deg:.4g} | "
                f"{e_ours.translation_max_m:.4g} / {e_ours.rotation_max_deg:.4g} | {g2o_txt} |"
            )
            print(gt_rows[-1], flush=True)
        if d.fstar:
            rw = reweight_sesync(graph)
            t_rw, best = run_ours(rw, OptimizerConfig(init="chordal"), args.repeats)
            f = sesync_objective(graph, best.poses)
            fstar = PUBLISHED_OPTIMA[d.fstar]
            _, from_file = run_ours(rw, cfg_file, 1)
            f_file = sesync_objective(graph, from_file.poses)
            opt_rows.append(
                f"| {d.name} | `{d.path}` | {fstar:g} | {f:.6g} | {100 * (f - fstar) / fstar:+.4f} % | "
                f"{best.iterations} | {statistics.median(t_rw) * 1e3:.1f} | {100 * (f_file - fstar) / fstar:+.4f} % |"
            )
            print(opt_rows[-1], flush=True)
        if d.name in REPLAYS:
            t0 = time.perf_counter()
            inc = IncrementalOptimizer(graph.dim, cfg_file).optimize(graph)
            t_inc = time.perf_counter() - t0
            dev = max(np.linalg.norm(inc.poses[k][: graph.dim] - ours.poses[k][: graph.dim]) for k in graph.node_ids)
            inc_rows.append(
                f"| {d.name} | {len(graph)} | {t_inc * 1e3:.0f} | {t_inc / len(graph) * 1e3:.2f} | {inc.iterations} | "
                f"{fmt(inc.final_chi2)} | {fmt(lie_ours)} | {dev:.2g} |"
            )
            print(inc_rows[-1], flush=True)

    cmd = f".venv/bin/python {COMMAND} --repeats {args.repeats}" + (f" --only {args.only}" if args.only else "")
    md = [
        "# Pose-graph optimization: icpslam (GTSAM) vs g2opy",
        "",
        f"Command: `{cmd}` (one run produced every number below).",
        "",
        f"Machine: {machine}.",
        "",
        "## Same problem, two solvers",
        "",
        "Both start from the same guess (file vertices; odometry chain for edges-only files), the file's "
        "information, first node fixed, Levenberg-Marquardt stopping at a relative cost decrease below 1e-6. "
        f"Median wall time of {args.repeats} runs of the solve alone. chi^2 of each solution evaluated by the same "
        "code: *Lie* = Log(Z^-1 Xi^-1 Xj) (what GTSAM minimizes), *g2o* = g2o's own error (translation of the "
        "delta, angle / 2 x quaternion vector). Last column: ours from the chordal initialization "
        "(`--init chordal`), chi^2 (Lie).",
        "",
        "| dataset | format | nodes / edges | ours ms | ours iters | ours chi2 (Lie) | ours chi2 (g2o) | g2opy ms | "
        "g2opy iters | g2opy chi2 (Lie) | g2opy chi2 (g2o) | time g2opy / ours | ours, chordal init: chi2 |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "## SE-Sync global optimum (`icpslam graph optimize FILE --reweight sesync --init chordal`)",
        "",
        "Each edge's information replaced by diag(tau I, 2 kappa I); the SE-Sync objective f evaluated at the "
        "solution with the weights of the file (see docs/pose-graph.md). f* from Rosen et al. 2019, Tables 1-2. "
        "Last column: the same from the file / odometry guess (`--init file`).",
        "",
        "| dataset | file | f* | f at our solution | f / f* - 1 | iterations | ms | from file guess: f / f* - 1 |",
        "|---|---|---|---|---|---|---|---|",
        *opt_rows,
        "",
        "## Error against ground truth (after a rigid alignment), translation RMSE m / rotation RMSE deg",
        "",
        "| dataset | ground truth | input guess | ours | ours max (m / deg) | g2opy |",
        "|---|---|---|---|---|---|",
        *gt_rows,
        "",
        "## Incremental (ISAM2 replay, one update per node) vs batch",
        "",
        "`IncrementalOptimizer.optimize`: nodes added in order, each initialized from its odometry neighbour's "
        "estimate, one ISAM2 update per node, then updates until chi^2 settles. Default thresholds "
        "(relinearize 0.01, wildfire 0.001).",
        "",
        "| dataset | nodes | total ms | ms per node | updates | chi2 ISAM2 | chi2 batch | max position diff. (m) |",
        "|---|---|---|---|---|---|---|---|",
        *inc_rows,
        "",
    ]
    write_text(args.out, "\n".join(md))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
