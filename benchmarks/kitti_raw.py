"""KITTI's raw sweeps on kitti_mini: what the reader's raw-sweep flag (azimuth times under ``deskew: auto``) and
KITTI's vertical-angle correction do to the mean frame-to-frame error (issue 18, item 7).

For each angle of :func:`icpslam.datasets.kitti.correct_vertical_angle` (0; KITTI's 0.205 deg of IMLS-SLAM and
KISS-ICP; and -0.205 deg, the same change with the wrong sign, as a control: a correction that helps should beat
it), the mean frame-to-frame translation error on kitti_mini 01/03/05 of MIM_SLAM's default, of ``deskew: off``
(the default before the flag) and of two finer level-2 configurations, next to small_gicp GICP frame to frame
(its ``align`` defaults; the issue's target is its figure on the uncorrected scans).

    nice -n 10 .venv/bin/python benchmarks/kitti_raw.py [--out benchmarks/results/kitti_raw.md]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from _machine import load_average, provenance
from icpslam.data import data_root
from icpslam.datasets.kitti import KITTI_VERTICAL_OFFSET_DEG, KittiSequence
from icpslam.outputs import write_text
from icpslam.slam3d.mim_slam import MimSlamConfig
from kitti_fine import SEQUENCES, small_gicp_errors
from slam3d import run_mim, scores

ANGLES = {"none": 0.0, "KITTI's": KITTI_VERTICAL_OFFSET_DEG, "control (wrong sign)": -KITTI_VERTICAL_OFFSET_DEG}
CONFIGS: dict[str, dict[str, Any]] = {
    "default (deskew auto: azimuth times)": {},
    "deskew off": {"deskew": "off"},
    "map_voxel 0.25, level2_refine_points 4000": {"map_voxel": 0.25, "level2_refine_points": 4000},
    "map_voxel 0.25, level2_refine_points 8000": {"map_voxel": 0.25, "level2_refine_points": 8000},
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "kitti_raw.md")
    args = ap.parse_args(argv)
    start = provenance()
    raw: dict[str, Any] = {"provenance": start, "kitti_mini": {}}
    md = [
        "# kitti_mini: raw sweeps (azimuth times) and KITTI's vertical-angle correction",
        "",
        f"Command: `nice -n 10 .venv/bin/python benchmarks/kitti_raw.py`. Commit {start['commit']} ({start['date']}), "
        f"{start['cpu']}, load average at start {start['load_1min']}.",
        "",
        "Mean frame-to-frame translation error (m). The target (issue 18): at or below small_gicp GICP on the "
        "uncorrected scans on every sequence.",
        "",
        "| vertical correction | method | 01 | 03 | 05 | all three at or below the target |",
        "|---|---|---|---|---|---|",
    ]
    root = data_root() / "lidar3d" / "kitti_mini" / "sequences"
    target: dict[str, float] = {}
    for angle_name, angle in ANGLES.items():
        seqs = {s: KittiSequence(root / s, vertical_correction_deg=angle) for s in SEQUENCES}
        frames = {s: [ks[i] for i in range(len(ks))] for s, ks in seqs.items()}
        rows: dict[str, dict[str, float]] = {}
        rows["small_gicp GICP (frame to frame)"] = {
            s: small_gicp_errors(frames[s], seqs[s].ground_truth, 0.25, 1.0) for s in SEQUENCES
        }
        if angle == 0.0:
            target = rows["small_gicp GICP (frame to frame)"]
        for name, over in CONFIGS.items():
            cfg = MimSlamConfig(**over)
            rows[name] = {}
            for s in SEQUENCES:
                out = run_mim(lambda scans=frames[s]: scans, cfg)
                rows[name][s] = float(scores(seqs[s].ground_truth, out, None)["rpe_t_mean_m"])
        for name, errs in rows.items():
            raw["kitti_mini"].setdefault(angle_name, {})[name] = errs
            ok = all(errs[s] <= target[s] for s in SEQUENCES)
            md.append(
                f"| {angle_name} ({angle:+.3f} deg) | {name} | " + " | ".join(f"{errs[s]:.4f}" for s in SEQUENCES)
                + f" | {'yes' if ok else 'no'} |"
            )  # fmt: skip
            print(md[-1], flush=True)
    raw["load_end"] = load_average()
    md += ["", f"Load average at the end {raw['load_end']:.2f}.", ""]
    write_text(args.out, "\n".join(md))
    write_text(args.out.with_suffix(".json"), json.dumps(raw, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
