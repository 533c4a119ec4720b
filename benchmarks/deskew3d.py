"""Which rates of the deskew twist matter, on the first frames of a simulated sequence (levels 1 and 2 only).

The front end deskews each sweep under a constant body twist estimated from its own recent poses
(``slam3d.frontend.deskew_twist``). This compares, on the same frames:

- ``one-frame``: all six rates from the last frame's motion (``deskew_tilt_window: 1``, KISS-ICP's deskew);
- ``tilt 10`` (the default): roll and pitch rates averaged over 10 frames, speed and yaw rate from the last one;
- ``all 10``: all six rates averaged over 10 frames;
- ``translation 10``: only the three translation rates averaged over 10 frames;
- ``oracle``: the true twist of the sweep, from the ground truth (frame k to k+1), as a bound;
- ``oracle one frame late``: the true twist of the previous frame (k-1 to k): what lag alone costs.

For each, the RMS over 200-frame windows of the error of the relative motion, per world axis (the drift that
accumulates), and the ATE of the prefix.

    python benchmarks/deskew3d.py [SEQUENCE_DIR ...] [--cache /tmp/icpslam-bench] [--frames 800] [--variants ...]
        [--out benchmarks/results/deskew3d.md]

The sequences are simulated by ``benchmarks/slam3d.py`` into /tmp/icpslam-bench/<preset>_2000m_seed1.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _machine import cpu_model, load_average
from icpslam.datasets.lidar import LidarScan, open_lidar
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.outputs import markdown_table, write_text
from icpslam.slam3d.frontend import FrontEnd, window_twist
from icpslam.slam3d.keyframes import KeyframeStore
from icpslam.slam3d.mim_slam import FrameResult, MimSlam, MimSlamConfig
from icpslam.spatial.deskew import twist_from_poses
from slam3d import add_sequence_arguments, sequences_of

RESULTS = Path(__file__).resolve().parent / "results"
VARIANTS = ("one-frame", "tilt 10", "all 10", "translation 10", "oracle", "oracle one frame late")
WINDOW = 200


class _VariantFrontEnd(FrontEnd):
    """The front end whose deskew twist is one of the variants above (the pipeline is otherwise unchanged)."""

    def __init__(self, config: MimSlamConfig, keyframes: KeyframeStore, variant: str, truth: np.ndarray,
                 stamps: np.ndarray) -> None:  # fmt: skip
        super().__init__(config, keyframes)
        self.variant, self.truth, self.truth_stamps = variant, truth, stamps
        self.frame = 0

    def _twist(self, T_end: np.ndarray, stamp_end: float, ago: int = 0) -> np.ndarray | None:
        if self.variant in ("one-frame", "tilt 10"):
            return super()._twist(T_end, stamp_end, ago)
        if self.variant.startswith("oracle"):
            k = self.frame - (1 if self.variant == "oracle one frame late" else 0)
            k = min(max(k, 0), len(self.truth) - 2)
            G, t = self.truth, self.truth_stamps
            return twist_from_poses(G[k], G[k + 1], t[k + 1] - t[k])
        recent = self.state.recent
        hist = list(recent)[: len(recent) - ago]
        last, mean = window_twist(hist, T_end, stamp_end, 1), window_twist(hist, T_end, stamp_end, 10)
        if last is None or mean is None:
            return last
        return mean if self.variant == "all 10" else np.r_[mean[:3], last[3:]]


class _Variant(MimSlam):
    """MimSlam with the variant's front end."""

    def __init__(self, variant: str, truth: np.ndarray, stamps: np.ndarray) -> None:
        super().__init__(MimSlamConfig(levels=2, deskew_tilt_window=1 if variant == "one-frame" else 10))
        self.front = self.variant_front = _VariantFrontEnd(self.config, self.keyframes, variant, truth, stamps)

    def process(self, scan: LidarScan, *args: Any, **kwargs: Any) -> FrameResult:
        self.variant_front.frame = scan.index
        return super().process(scan, *args, **kwargs)


def drift(G: np.ndarray, P: np.ndarray, K: int = WINDOW) -> np.ndarray:
    """RMS (m) per world axis of the relative-motion error over K-frame windows (half-overlapping; one window of
    the whole run when it is shorter)."""
    K = max(1, min(K, len(G) - 1))
    e = []
    for i in range(0, len(G) - K, max(1, K // 2)):
        dG, dP = np.linalg.inv(G[i]) @ G[i + K], np.linalg.inv(P[i]) @ P[i + K]
        e.append(G[i][:3, :3] @ (dP[:3, 3] - dG[:3, 3]))
    return np.sqrt(np.mean(np.square(e), axis=0))


def run(seq_dir: Path, variant: str, frames: int) -> dict[str, Any]:
    seq = open_lidar(seq_dir)
    G = np.asarray(seq.ground_truth, dtype=float)
    stamps = np.asarray(seq.stamps, dtype=float)
    slam = _Variant(variant, G, stamps)
    t0 = time.perf_counter()
    for scan in itertools.islice(iter(seq), frames):
        slam.process(scan)
    res = slam.result()
    wall = time.perf_counter() - t0
    n = len(res.poses)
    d = drift(G[:n], res.poses)
    return {
        "sequence": str(seq_dir),
        "variant": variant,
        "frames": n,
        "drift_x_m": float(d[0]),
        "drift_y_m": float(d[1]),
        "drift_z_m": float(d[2]),
        "ate_m": float(absolute_trajectory_error(G[:n], res.poses).rmse_m),
        "wall_s": wall,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_sequence_arguments(ap)
    ap.add_argument("--frames", type=int, default=800)
    ap.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated, from: " + ", ".join(VARIANTS))
    ap.add_argument("--out", type=Path, default=RESULTS / "deskew3d.md")
    args = ap.parse_args(argv)
    args.sequences = sequences_of(args)
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in variants if v not in VARIANTS]
    if unknown:
        ap.error(f"unknown variants {unknown}")
    cmd = "python benchmarks/deskew3d.py " + " ".join(sys.argv[1:] if argv is None else argv)
    load0 = load_average()
    runs = []
    for seq_dir in args.sequences:
        for v in variants:
            r = run(seq_dir, v, args.frames)
            print(json.dumps(r), flush=True)
            runs.append(r)
    rows = [
        [
            Path(r["sequence"]).parts[-3] if len(Path(r["sequence"]).parts) >= 3 else r["sequence"],
            r["variant"],
            r["frames"],
            f"{r['drift_x_m']:.4f}",
            f"{r['drift_y_m']:.4f}",
            f"{r['drift_z_m']:.4f}",
            f"{r['ate_m']:.4f}",
        ]
        for r in runs
    ]
    lines = [
        "# Deskew twist variants (MIM_SLAM levels 1+2)",
        "",
        f"Command: `{cmd}`. Machine: {cpu_model()}, {platform.machine()}, Python {platform.python_version()}, NumPy "
        f"{np.__version__}; load average at start {load0:.2f}, at the end {load_average():.2f}.",
        "",
        f"Drift: RMS over {WINDOW}-frame windows (half-overlapping) of the error of the relative motion, per world "
        "axis. ATE after SE(3) alignment of the prefix.",
        "",
        markdown_table(
            ["sequence", "deskew twist", "frames", "drift x (m)", "drift y (m)", "drift z (m)", "ATE (m)"], rows
        ),
    ]
    write_text(args.out, "\n".join(lines))
    write_text(args.out.with_suffix(".json"), json.dumps({"command": cmd, "runs": runs}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
