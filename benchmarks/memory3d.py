"""MIM_SLAM's memory on a long run: resident set size and keyframe storage against distance travelled.

The issue asks that memory stay bounded on a 5 km sequence and that peak memory be reported. MIM_SLAM keeps, per
frame, one pose relative to its keyframe plus a few numbers; per keyframe (one every ``keyframe_distance`` m), its
cloud, archived at ``archive_voxel`` once it leaves the local map. So memory should grow linearly with distance at
about the keyframe store's rate, with no per-frame growth; this script measures both along the run.

Default sequence: the ``sparse`` preset of ``icpslam.sim.lidar3d`` (HDL-64E, 5 km, two laps of a 2.5 km figure
eight), every second sweep (5 Hz: the keyframes, which set the memory, are made by distance, not by frame),
simulated once into ``--cache``.

    python benchmarks/memory3d.py [--length 5000] [--preset sparse] [--stride 2] [--seed 1] [--cache DIR]
        [--data KITTI_SEQUENCE_DIR] [--every 200]

Writes ``benchmarks/results/memory3d.md`` (and ``.json``) with the machine and the command.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _machine import cpu_model, current_rss_mb, load_average, peak_rss_mb, provenance
from icpslam.datasets.lidar import open_lidar
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.outputs import markdown_table, write_text
from icpslam.runs.slam3d import ground_truth_for, loop_truth
from icpslam.slam3d.mim_slam import MimSlam
from slam3d import simulate

RESULTS = Path(__file__).resolve().parent / "results"


def run(seq_dir: Path, every: int) -> dict[str, Any]:
    seq = open_lidar(seq_dir)
    slam = MimSlam()
    samples: list[dict[str, float]] = []
    rss0 = current_rss_mb()
    t0 = time.perf_counter()
    n = 0
    for scan in seq:
        slam.process(scan)
        n += 1
        if n % every == 0:
            samples.append(
                {
                    "frame": n,
                    "path_km": slam.keyframes.last.path_m / 1e3,
                    "keyframes": len(slam.keyframes),
                    "keyframe_store_mb": slam.keyframes.nbytes / 2**20,
                    "rss_mb": current_rss_mb(),
                    "wall_s": time.perf_counter() - t0,
                }
            )
    res = slam.result()
    wall = time.perf_counter() - t0
    gt = ground_truth_for(res, seq)
    out: dict[str, Any] = {
        "frames": n,
        "keyframes": len(res.keyframes),
        "path_km": res.keyframes.last.path_m / 1e3,
        "keyframe_store_mb": res.keyframes.nbytes / 2**20,
        "rss_start_mb": rss0,
        "rss_end_mb": current_rss_mb(),
        "peak_rss_mb": peak_rss_mb(),
        "wall_s": wall,
        "frames_per_s": n / wall,
        "loops": res.n_loops,
        "samples": samples,
    }
    if gt is not None:
        out["ate_rmse_m"] = absolute_trajectory_error(gt, res.poses).rmse_m
        out["ate_odometry_rmse_m"] = absolute_trajectory_error(gt, res.poses_odometry).rmse_m
        out.update(loop_truth(res, gt))
    return out


def growth(samples: list[dict[str, float]], key: str) -> tuple[float, float]:
    """Least-squares slope (MB/km) of ``key`` against distance over the second half of the run, and over the first."""
    s = np.array([[x["path_km"], x[key]] for x in samples])
    half = s.shape[0] // 2
    slopes = []
    for part in (s[half:], s[:half]):
        slopes.append(float(np.polyfit(part[:, 0], part[:, 1], 1)[0]) if part.shape[0] >= 2 else float("nan"))
    return slopes[0], slopes[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--length", type=float, default=5000.0, help="simulated sequence length (m)")
    ap.add_argument("--preset", default="sparse", help="world preset (sparse, urban, campus)")
    ap.add_argument("--stride", type=int, default=2, help="simulate every n-th sweep")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/icpslam-bench"))
    ap.add_argument("--data", type=Path, default=None, help="a KITTI sequence directory instead of the simulation")
    ap.add_argument("--every", type=int, default=200, help="memory sample every n frames")
    args = ap.parse_args(argv)
    start = provenance()  # at the start: the commit whose code the run measures
    load0 = load_average()
    seq_dir = args.data or simulate(args.preset, args.length, args.cache, args.seed, args.stride)
    r = run(seq_dir, args.every)
    load1 = load_average()
    kf_late, kf_early = growth(r["samples"], "keyframe_store_mb")
    rss_late, rss_early = growth(r["samples"], "rss_mb")
    r.update(
        keyframe_store_mb_per_km=kf_late,
        keyframe_store_mb_per_km_first_half=kf_early,
        rss_mb_per_km=rss_late,
        rss_mb_per_km_first_half=rss_early,
    )
    cmd = "python benchmarks/memory3d.py " + " ".join(argv if argv is not None else sys.argv[1:])
    what = str(args.data)
    if args.data is None:
        what = (
            f"simulated `{args.preset}` world, {args.length / 1e3:g} km (two laps), HDL-64E, every {args.stride} "
            f"sweep(s), seed {args.seed}"
        )
    header = ["frames", "keyframes", "distance (km)", "peak RSS (MB)", "RSS start / end (MB)", "keyframe store (MB)",
              "keyframe store growth (MB/km, 2nd half / 1st half)", "RSS growth (MB/km, 2nd half / 1st half)",
              "frames/s", "loops (false)", "ATE (m)", "ATE front end (m)"]  # fmt: skip
    summary = [str(r["frames"]), str(r["keyframes"]), f"{r['path_km']:.2f}", f"{r['peak_rss_mb']:.0f}",
               f"{r['rss_start_mb']:.0f} / {r['rss_end_mb']:.0f}", f"{r['keyframe_store_mb']:.1f}",
               f"{kf_late:.1f} / {kf_early:.1f}", f"{rss_late:.1f} / {rss_early:.1f}", f"{r['frames_per_s']:.1f}",
               f"{r['loops']} ({r.get('loop_closures_false', '-')})", f"{r.get('ate_rmse_m', float('nan')):.3f}",
               f"{r.get('ate_odometry_rmse_m', float('nan')):.3f}"]  # fmt: skip
    step = max(1, len(r["samples"]) // 12)
    rows = [
        [f"{x['path_km']:.2f}", str(int(x["frame"])), str(int(x["keyframes"])), f"{x['keyframe_store_mb']:.1f}",
         f"{x['rss_mb']:.0f}"]
        for x in r["samples"][::step]
    ]  # fmt: skip
    lines = [
        "# MIM_SLAM memory on a long run",
        "",
        f"Command: `{cmd}`. Commit {start['commit']} ({start['date']}). Sequence: {what}. Machine: {cpu_model()}, "
        f"{platform.machine()}, Python "
        f"{platform.python_version()}, NumPy {np.__version__}; load average {load0:.1f} at the start, {load1:.1f} at "
        "the end. Default MIM_SLAM configuration (3 levels).",
        "",
        markdown_table(header, [summary]),
        "Along the run (every sample would be too long a table; the JSON file has them all):",
        "",
        markdown_table(["distance (km)", "frame", "keyframes", "keyframe store (MB)", "RSS (MB)"], rows),
    ]
    RESULTS.mkdir(parents=True, exist_ok=True)
    write_text(RESULTS / "memory3d.md", "\n".join(lines))
    write_text(
        RESULTS / "memory3d.json", json.dumps({"provenance": start, "command": cmd, "sequence": what, **r}, indent=1)
    )
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
