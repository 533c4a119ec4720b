"""What a fine level-2 registration buys on real KITTI frames and what it costs on dense scans (issue 18, item 7).

Issue 18 asks that on kitti_mini 01/03/05 the mean frame-to-frame translation error of the default configuration be
at or below small_gicp GICP's frame to frame (0.25 m voxels), while the simulated 2 km benchmark keeps >= 10
frames/s. This script measures, in one run, for each configuration below:

1. the mean frame-to-frame translation error (RPE over consecutive frames) on kitti_mini 01, 03 and 05 (10 real
   HDL-64E frames each, no per-point time), next to small_gicp GICP frame to frame with its ``align`` defaults and
   with the neighbouring voxel sizes and pair gates (how much its own figure moves);
2. the ATE of the real FAST-LIO keyframe sequences (HKU_MB 95 m, HKU_1 63.5 m; issue 18 asks below 1 % of the
   path) for a few of them;
3. frames/s on the first ``--frames`` frames of the cached simulated urban and sparse 2 km sequences (HDL-64E, about
   130k points per scan; ``benchmarks/slam3d.py`` simulates them into the cache), every configuration side by side
   in this run with the default first and again last (the machine is shared: the two default rows bound the drift
   of the load).

The refinement's subset is random: its seeds 0-2 show how far a draw moves the figures.

    nice -n 10 .venv/bin/python benchmarks/kitti_fine.py [--frames 300] [--cache /tmp/icpslam-bench]
        [--out benchmarks/results/kitti_fine.md]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from _machine import load_average, provenance
from icpslam.data import data_root
from icpslam.datasets.kitti import KittiSequence
from icpslam.outputs import write_text
from icpslam.slam3d.mim_slam import MimSlamConfig
from slam3d import run_mim, scores, simulate

SEQUENCES = ("01", "03", "05")
REFINE = {"map_voxel": 0.25, "level2_refine_points": 8000}
CONFIGS: dict[str, dict[str, Any]] = {
    "default": {},
    "source_voxel 0.5": {"source_voxel": 0.5},
    "method gicp": {"method": "gicp"},
    "method gicp, source_voxel 0.5": {"method": "gicp", "source_voxel": 0.5},
    "method gicp, source_voxel 0.25, map_voxel 0.25": {"method": "gicp", "source_voxel": 0.25, "map_voxel": 0.25},
    "map_voxel 0.25": {"map_voxel": 0.25},
    "level2_refine_points 4000 (map_voxel 0.5)": {"level2_refine_points": 4000},
    "level2_refine_points 8000 (map_voxel 0.5)": {"level2_refine_points": 8000},
    "level2_refine_points 8000 (map_voxel 0.5), seed 1": {"level2_refine_points": 8000, "level2_refine_seed": 1},
    "map_voxel 0.25, level2_refine_points 4000": {"map_voxel": 0.25, "level2_refine_points": 4000},
    "map_voxel 0.25, level2_refine_points 8000": REFINE,
    "map_voxel 0.25, level2_refine_points 8000, seed 1": {**REFINE, "level2_refine_seed": 1},
    "map_voxel 0.25, level2_refine_points 8000, seed 2": {**REFINE, "level2_refine_seed": 2},
}
SPEED = [
    "default",
    "method gicp",
    "method gicp, source_voxel 0.25, map_voxel 0.25",
    "map_voxel 0.25",
    "level2_refine_points 4000 (map_voxel 0.5)",
    "level2_refine_points 8000 (map_voxel 0.5)",
    "map_voxel 0.25, level2_refine_points 4000",
    "map_voxel 0.25, level2_refine_points 8000",
]
FASTLIO = {"HKU_MB": "HKU_MB_2020-09-20-13-34-51_bag", "HKU_1": "HKU_1_bag"}
FASTLIO_CONFIGS = [
    "default",
    "method gicp, source_voxel 0.5",
    "level2_refine_points 8000 (map_voxel 0.5)",
    "map_voxel 0.25, level2_refine_points 8000",
]


def small_gicp_errors(frames: list[Any], gt: np.ndarray, resolution: float, gate: float) -> float:
    """small_gicp GICP frame to frame (each scan onto the previous from the last relative motion, one thread)."""
    import small_gicp

    poses, prev, V = [np.eye(4)], None, np.eye(4)
    for f in frames:
        P = np.ascontiguousarray(f.points, dtype=np.float64)
        if prev is not None:
            res = small_gicp.align(
                prev, P, init_T_target_source=V, registration_type="GICP", downsampling_resolution=resolution,
                max_correspondence_distance=gate, num_threads=1,
            )  # fmt: skip
            V = np.asarray(res.T_target_source)
            poses.append(poses[-1] @ V)
        prev = P
    return float(scores(gt, {"poses": np.array(poses), "ms": np.ones(1), "result": None}, None)["rpe_t_mean_m"])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/icpslam-bench"))
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "kitti_fine.md")
    args = ap.parse_args(argv)
    start = provenance()
    raw: dict[str, Any] = {"provenance": start, "kitti_mini": {}, "speed": {}}
    md = [
        "# A fine level-2 refinement: real KITTI frames against frames/s on dense scans",
        "",
        f"Command: `nice -n 10 .venv/bin/python benchmarks/kitti_fine.py --frames {args.frames}`. Commit "
        f"{start['commit']} ({start['date']}), {start['cpu']}, load average at start {start['load_1min']}.",
        "",
        "## kitti_mini: mean frame-to-frame translation error (m)",
        "",
        "| configuration | 01 | 03 | 05 | all three at or below small_gicp |",
        "|---|---|---|---|---|",
    ]
    root = data_root() / "lidar3d" / "kitti_mini" / "sequences"
    seqs = {s: KittiSequence(root / s) for s in SEQUENCES}
    frames = {s: [ks[i] for i in range(len(ks))] for s, ks in seqs.items()}
    peer = {s: small_gicp_errors(frames[s], seqs[s].ground_truth, 0.25, 1.0) for s in SEQUENCES}
    for name, over in CONFIGS.items():
        errs = {}
        for s in SEQUENCES:
            out = run_mim(lambda s=s: frames[s], MimSlamConfig(**over))
            errs[s] = float(scores(seqs[s].ground_truth, out, None)["rpe_t_mean_m"])
        raw["kitti_mini"][name] = errs
        ok = all(errs[s] <= peer[s] for s in SEQUENCES)
        md.append(f"| {name} | " + " | ".join(f"{errs[s]:.4f}" for s in SEQUENCES) + f" | {'yes' if ok else 'no'} |")
        print(md[-1], flush=True)
    for res, gate in ((0.25, 1.0), (0.2, 1.0), (0.3, 1.0), (0.25, 0.5), (0.2, 0.5), (0.3, 0.5)):
        errs = {s: small_gicp_errors(frames[s], seqs[s].ground_truth, res, gate) for s in SEQUENCES}
        raw["kitti_mini"][f"small_gicp {res} {gate}"] = errs
        label = f"small_gicp GICP, {res} m voxels, {gate} m gate"
        if (res, gate) == (0.25, 1.0):
            label = "small_gicp GICP (its defaults: 0.25 m voxels, 1 m gate): the target"
        md.append(f"| {label} | " + " | ".join(f"{errs[s]:.4f}" for s in SEQUENCES) + " | |")
        print(md[-1], flush=True)
    from icpslam.datasets.scan_folder import ScanFolder
    from icpslam.datasets.trajectory import read_kitti_trajectory

    md += [
        "",
        "## FAST-LIO keyframe sequences: ATE (m) against the reference, and ms per frame (median)",
        "",
        "| configuration | " + " | ".join(f"{k} ATE | {k} ms" for k in FASTLIO) + " |",
        "|---|" + "---|---|" * len(FASTLIO),
    ]
    fl_root = data_root() / "lidar3d" / "fastlio_keyframes"
    fl = {}
    for key, folder in FASTLIO.items():
        sf = ScanFolder(fl_root / folder / "scans", warn_no_time=False)
        fl[key] = (
            [sf[i] for i in range(len(sf))],
            read_kitti_trajectory(fl_root / folder / "poses_reference_kitti.txt").poses,
        )
    raw["fastlio"] = {}
    for name in FASTLIO_CONFIGS:
        cells = []
        for key, (scans_fl, gt_fl) in fl.items():
            out = run_mim(lambda scans_fl=scans_fl: scans_fl, MimSlamConfig(**CONFIGS[name]))
            s = scores(gt_fl, out, None)
            raw["fastlio"].setdefault(name, {})[key] = {"ate_m": s["ate_m"], "ms_median": s["ms_median"]}
            cells += [f"{s['ate_m']:.3f}", f"{s['ms_median']:.0f}"]
        md.append(f"| {name} | " + " | ".join(cells) + " |")
        print(md[-1], flush=True)
    md += [
        "",
        f"## Frames/s on the first {args.frames} frames of the simulated 2 km sequences (HDL-64E, dense)",
        "",
        "The default runs first and last: the machine is shared, the two rows bound the load's drift. ATE (m) of the "
        "prefix after SE(3) alignment; load = 1-minute load average after the row.",
        "",
        "| configuration | urban frames/s | urban ms (median) | urban ATE | sparse frames/s | sparse ms (median) "
        "| sparse ATE | load |",
        "|---|---|---|---|---|---|---|---|",
    ]
    worlds = {}
    for preset in ("urban", "sparse"):
        ks = KittiSequence(simulate(preset, 2000.0, args.cache, 1))
        worlds[preset] = (ks, [ks[i] for i in range(min(args.frames, len(ks)))])
    for name in [*SPEED, "default"]:
        cells, row = [], {}
        for preset, (ks, scans) in worlds.items():
            out = run_mim(lambda scans=scans: scans, MimSlamConfig(**CONFIGS[name]))
            s = scores(ks.ground_truth[: len(scans)], out, ks.Tr)
            row[preset] = {"fps": s["fps"], "ms_median": s["ms_median"], "ate_m": s["ate_m"]}
            cells += [f"{s['fps']:.1f}", f"{s['ms_median']:.0f}", f"{s['ate_m']:.4f}"]
        load = load_average()
        raw["speed"].setdefault(name, []).append({**row, "load": load})
        md.append(f"| {name} | " + " | ".join(cells) + f" | {load:.2f} |")
        print(md[-1], flush=True)
    md.append("")
    write_text(args.out, "\n".join(md))
    write_text(args.out.with_suffix(".json"), json.dumps(raw, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
