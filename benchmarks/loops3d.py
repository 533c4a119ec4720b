"""What MIM_SLAM's loop closure fixes and what it leaves, on a simulated sequence with ground truth.

For one run of the full pipeline (default configuration) on a KITTI-layout sequence with poses:

- every loop candidate scored against the truth: a candidate whose registered relative pose is off by 0.5 m or
  more is false; the fitness score, inlier RMSE, overlap and correction of the true and of the false ones, and
  which gate rejected each;
- the remaining error after SE(3) alignment per axis, the error of 100-frame windows aligned on their own (the
  local noise), and how alike the error is at the same place on the first and second lap (a deformation both laps
  share is one the loop edges cannot see);
- the same graph re-optimized in batch (Levenberg-Marquardt from the incremental solution): whether ISAM2's
  incremental solution left anything on the table.

    python benchmarks/loops3d.py [SEQUENCE_DIR ...] [--cache /tmp/icpslam-bench] [--out benchmarks/results/loops3d.md]

The benchmark's sequences are simulated by ``benchmarks/slam3d.py`` into /tmp/icpslam-bench/<preset>_2000m_seed1.
"""

from __future__ import annotations

import argparse
import collections
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from _machine import cpu_model, load_average
from icpslam.datasets.lidar import open_lidar
from icpslam.eval.ate import absolute_trajectory_error, align_trajectories
from icpslam.outputs import markdown_table, write_text
from icpslam.posegraph.graph import to_matrix
from icpslam.posegraph.optimizer import GtsamOptimizer
from icpslam.runs.slam3d import candidate_errors, ground_truth_for
from icpslam.slam3d.loop_closure import LoopClosure3DConfig
from icpslam.slam3d.mim_slam import MimSlamConfig, default_optimizer_config, run_mim_slam
from slam3d import add_sequence_arguments, sequences_of

RESULTS = Path(__file__).resolve().parent / "results"
FALSE_M = 0.5


def _aligned_positions(G: np.ndarray, E: np.ndarray) -> np.ndarray:
    """E's positions after the rigid (SE(3), no scale) alignment onto G's that the ATE uses."""
    return (align_trajectories(G, E) @ E)[:, :3, 3]


def _pct(v: list[float]) -> str:
    a = np.array([x for x in v if np.isfinite(x)])
    return "-" if a.size == 0 else " / ".join(f"{x:.3f}" for x in np.percentile(a, [0, 50, 100]))


def analyse(seq_dir: Path, loop: LoopClosure3DConfig) -> dict[str, Any]:
    seq = open_lidar(seq_dir)
    t0 = time.perf_counter()
    res = run_mim_slam(seq, MimSlamConfig(loop=loop))
    wall = time.perf_counter() - t0
    gt = ground_truth_for(res, seq)
    if gt is None:
        raise SystemExit(f"{seq_dir}: no ground truth")
    E = res.poses
    kf_frames = np.array([k.frame for k in res.keyframes.keyframes])
    cands = candidate_errors(res, gt)
    true_c = [c for c, e in cands if e < FALSE_M]
    false_c = [c for c, e in cands if e >= FALSE_M]
    reasons: collections.Counter[str] = collections.Counter()
    for c in res.candidates:
        if not c.accepted:
            for part in c.reason.split("; "):
                reasons[" ".join(part.split()[:2])] += 1
    # Error decomposition.
    A = _aligned_positions(gt, E)
    e = A - gt[:, :3, 3]
    windows = []
    for s in range(0, len(E) - 100, 50):
        Aw = _aligned_positions(gt[s : s + 100], E[s : s + 100])
        windows.append(float(np.sqrt(((Aw - gt[s : s + 100, :3, 3]) ** 2).sum(1).mean())))
    n2 = len(gt) // 2
    d, i = cKDTree(gt[:n2, :2, 3]).query(gt[n2:, :2, 3])
    same = d < 3.0
    lap_corr = [float(np.corrcoef(e[:n2][i[same], k], e[n2:][same, k])[0, 1]) for k in range(3)]
    # Batch re-optimization of the final graph from the incremental solution.
    ob = GtsamOptimizer(default_optimizer_config()).optimize(res.graph)
    K_old = res.keyframes.poses()
    K_new = np.array([np.asarray(to_matrix(ob.poses[k])) for k in range(len(K_old))])
    ref = np.searchsorted(kf_frames, np.arange(len(E)), side="right") - 1
    E_batch = K_new[ref] @ np.linalg.inv(K_old[ref]) @ E
    return {
        "sequence": str(seq_dir),
        "fitness_ratio": loop.fitness_ratio,
        "frames": len(E),
        "wall_s": wall,
        "ate_rmse_m": absolute_trajectory_error(gt, E).rmse_m,
        "ate_batch_rmse_m": absolute_trajectory_error(gt, E_batch).rmse_m,
        "loops": res.n_loops,
        "loops_false": sum(1 for c, err in cands if c.accepted and err >= FALSE_M),
        "candidates": len(cands),
        "candidates_true": len(true_c),
        "candidates_false": len(false_c),
        "true_accepted": sum(c.accepted for c in true_c),
        "false_accepted": sum(c.accepted for c in false_c),
        "fit_true": _pct([c.fitness_score for c in true_c]),
        "fit_false": _pct([c.fitness_score for c in false_c]),
        "rmse_true": _pct([c.inlier_rmse_m for c in true_c]),
        "rmse_false": _pct([c.inlier_rmse_m for c in false_c]),
        "gate": _pct([c.fitness_gate_m2 for c in res.candidates]),
        "correction_true": _pct([c.correction_m for c in true_c]),
        "correction_false": _pct([c.correction_m for c in false_c]),
        "rejections": dict(reasons.most_common(6)),
        "error_rms_xyz_m": [float(x) for x in np.sqrt((e**2).mean(0))],
        "window100_ate_median_m": float(np.median(windows)),
        "lap_error_correlation_xyz": lap_corr,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_sequence_arguments(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "loops3d.md")
    ap.add_argument(
        "--fitness-ratio", default=None, help="LoopClosure3DConfig.fitness_ratio values to run with, comma-separated"
    )
    args = ap.parse_args(argv)
    args.sequences = sequences_of(args)
    load0 = load_average()
    loops = [LoopClosure3DConfig()]
    if args.fitness_ratio:
        loops = [LoopClosure3DConfig(fitness_ratio=float(v)) for v in args.fitness_ratio.split(",")]
    runs = [analyse(p, loop) for p in args.sequences for loop in loops]
    cmd = "python benchmarks/loops3d.py " + " ".join(argv if argv is not None else sys.argv[1:])
    header = ["sequence", "fitness_ratio", "ATE (m)", "ATE batch re-opt. (m)", "loops (false)",
              "candidates: true / false",
              "accepted: true / false", "fitness true (min / median / max, m^2)", "fitness false",
              "inlier RMSE true (m)", "inlier RMSE false", "gate (m^2)", "correction true (m)", "correction false",
              "rejections"]  # fmt: skip
    rows = [[Path(r["sequence"]).parent.parent.name, f"{r['fitness_ratio']:g}", f"{r['ate_rmse_m']:.4f}",
             f"{r['ate_batch_rmse_m']:.4f}",
             f"{r['loops']} ({r['loops_false']})", f"{r['candidates_true']} / {r['candidates_false']}",
             f"{r['true_accepted']} / {r['false_accepted']}", r["fit_true"], r["fit_false"], r["rmse_true"],
             r["rmse_false"], r["gate"], r["correction_true"], r["correction_false"],
             ", ".join(f"{k}: {v}" for k, v in r["rejections"].items()) or "-"]
            for r in runs]  # fmt: skip
    rows2 = [[Path(r["sequence"]).parent.parent.name, " / ".join(f"{x:.4f}" for x in r["error_rms_xyz_m"]),
              f"{r['window100_ate_median_m']:.4f}", " / ".join(f"{x:.4f}" for x in r["lap_error_correlation_xyz"])]
             for r in runs]  # fmt: skip
    lines = [
        "# MIM_SLAM loop closure against ground truth",
        "",
        f"Command: `{cmd}`. Machine: {cpu_model()}, {platform.machine()}, Python {platform.python_version()}, NumPy "
        f"{np.__version__}; load average {load0:.1f} at the start. Default configuration except `fitness_ratio` "
        "where the table says. A candidate is false when "
        f"its registered relative pose is {FALSE_M} m or more from the truth.",
        "",
        markdown_table(header, rows),
        "Where the remaining error is (after SE(3) alignment): RMS per axis; the median ATE of 100-frame windows "
        "aligned on their own (local noise); the correlation of the error at the same place (within 3 m) on the "
        "first and the second lap, per axis (near 1: a deformation both laps share, which loop edges cannot see).",
        "",
        markdown_table(
            ["sequence", "error RMS x / y / z (m)", "100-frame window ATE (m)", "lap correlation x / y / z"], rows2
        ),
    ]
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_text(args.out, "\n".join(lines))
    write_text(args.out.with_suffix(".json"), json.dumps({"command": cmd, "runs": runs}, indent=1))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
