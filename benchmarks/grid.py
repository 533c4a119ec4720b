"""Occupancy-grid integration speed: all 13,631 Intel scans into a 5 cm grid, ours side by side with OpenCV.

Every engine integrates the same scans at the same poses (the log's own odometry: the speed does not depend on
which poses) with the same range caps (hits beyond 30 m cut, no-returns free to 5 m), into a grid that starts
empty and grows. Timed: from the scan's ranges and pose to the updated log-odds (the CARMEN reading is timed
separately). Each engine runs ``--repeats`` times over the whole log; the table gives the fastest total (other
processes share this machine) and the median per-scan time of that run.

- ``icpslam majority`` (the default) and ``icpslam hit_wins``: :class:`icpslam.mapping.grid.OccupancyGrid`,
  the vectorized NumPy Bresenham traversal of all beams of a scan at once.
- ``opencv polylines``: the usual OpenCV way, per scan: the beams drawn as 8-connected lines (one
  ``cv2.polylines`` call) on a uint8 mask over the scan's bounding box, the end cells set as hits, then the
  log-odds of that window updated (hit_wins semantics, like ours with ``scan_rule="hit_wins"``); its agreement
  with our hit_wins map is reported (OpenCV's line rasterization breaks ties differently).

    .venv/bin/python benchmarks/grid.py [--repeats 3] [--out benchmarks/results/grid.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from _machine import cpu_model, load_average
from icpslam.data import data_path
from icpslam.datasets.carmen import read_carmen
from icpslam.datasets.laserscan import Laser2DLog
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig


def run_icpslam(log: Laser2DLog, poses: np.ndarray, rule: str) -> tuple[OccupancyGrid, list[float]]:
    grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05, scan_rule=rule))  # type: ignore[arg-type]
    per_scan = []
    for scan, pose in zip(log.scans, poses, strict=True):
        t0 = time.perf_counter()
        grid.integrate(scan, pose)
        per_scan.append(time.perf_counter() - t0)
    return grid, per_scan


def run_opencv(log: Laser2DLog, poses: np.ndarray) -> tuple[OccupancyGrid, list[float]]:
    import cv2

    grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05, scan_rule="hit_wins"))
    d_hit, d_miss, l_min, l_max = grid._d_hit, grid._d_miss, grid._l_min, grid._l_max
    per_scan = []
    for scan, pose in zip(log.scans, poses, strict=True):
        t0 = time.perf_counter()
        origin, ends, hit = grid.scan_beams(scan, pose)  # the same beam geometry and range caps
        r = grid.resolution
        g0 = np.floor(origin / r).astype(np.int64)
        ge = np.floor(ends / r).astype(np.int64)
        lo = np.minimum(ge.min(axis=0), g0)
        hi = np.maximum(ge.max(axis=0), g0)
        grid._ensure(int(lo[0]), int(lo[1]), int(hi[0]), int(hi[1]))
        ox, oy = grid.offset
        w, h = int(hi[0] - lo[0] + 1), int(hi[1] - lo[1] + 1)
        free = np.zeros((h, w), dtype=np.uint8)
        s = (g0 - lo).astype(np.int32)
        e = (ge - lo).astype(np.int32)
        lines = np.stack([np.broadcast_to(s, e.shape), e], axis=1).reshape(-1, 2, 2)
        cv2.polylines(free, list(lines), False, 1, 1, cv2.LINE_8)
        hits = np.zeros_like(free)
        hits[e[hit, 1], e[hit, 0]] = 1
        free[hits == 1] = 0
        win = grid.log_odds[lo[1] - oy : lo[1] - oy + h, lo[0] - ox : lo[0] - ox + w]
        f, k = free.astype(bool), hits.astype(bool)
        win[f] = np.maximum(win[f] + d_miss, l_min)
        win[k] = np.minimum(win[k] + d_hit, l_max)
        per_scan.append(time.perf_counter() - t0)
    return grid, per_scan


def machine() -> str:
    cpu = cpu_model()
    load = load_average()
    cv = _opencv()
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"OpenCV {getattr(cv, '__version__', 'not installed')}; "
        f"load average at start {load:.1f} (the machine is shared)"
    )


def _opencv() -> object | None:
    try:
        import cv2
    except ImportError:
        return None
    return cv2


def agreement(a: OccupancyGrid, b: OccupancyGrid) -> float:
    """Fraction of the cells known (occupied or free) in either map that have the same class in both."""
    x0, y0 = min(a.offset[0], b.offset[0]), min(a.offset[1], b.offset[1])
    x1 = max(a.offset[0] + a.shape[1], b.offset[0] + b.shape[1])
    y1 = max(a.offset[1] + a.shape[0], b.offset[1] + b.shape[0])

    def classes(g: OccupancyGrid) -> np.ndarray:
        out = np.full((y1 - y0, x1 - x0), -1, dtype=np.int8)
        out[g.offset[1] - y0 : g.offset[1] - y0 + g.shape[0], g.offset[0] - x0 : g.offset[0] - x0 + g.shape[1]] = (
            g.classes()
        )
        return out

    ca, cb = classes(a), classes(b)
    known = (ca != -1) | (cb != -1)
    return float(np.mean(ca[known] == cb[known]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "grid.md")
    args = ap.parse_args(argv)
    info = machine()
    t0 = time.perf_counter()
    log = read_carmen(data_path("laser2d", "intel", "intel.clf.bz2"))
    read_s = time.perf_counter() - t0
    poses = log.odom_poses()
    n = len(log.scans)
    engines: list[tuple[str, Callable[[], tuple[OccupancyGrid, list[float]]]]] = [
        ("icpslam majority (default)", lambda: run_icpslam(log, poses, "majority")),
        ("icpslam hit_wins", lambda: run_icpslam(log, poses, "hit_wins")),
    ]
    if _opencv() is not None:
        engines.append(("opencv polylines (hit_wins)", lambda: run_opencv(log, poses)))
    else:
        print("opencv-python-headless not installed: the OpenCV peer is skipped", file=sys.stderr)
    rows = []
    grids: dict[str, OccupancyGrid] = {}
    for name, fn in engines:
        best: tuple[float, list[float]] | None = None
        for _ in range(args.repeats):
            grid, per_scan = fn()
            total = float(np.sum(per_scan))
            if best is None or total < best[0]:
                best = (total, per_scan)
                grids[name] = grid
        assert best is not None
        rows.append((name, best[0], float(np.median(best[1]) * 1e3)))
        print(f"{name}: {best[0]:.2f} s, {n / best[0]:.0f} scans/s", file=sys.stderr)
    ref = rows[0][1]
    peer = "opencv polylines (hit_wins)"
    agree = agreement(grids["icpslam hit_wins"], grids[peer]) if peer in grids else float("nan")
    lines = [
        "# Occupancy-grid integration: Intel Research Lab, 13,631 scans x 180 beams, 5 cm",
        "",
        f"Machine: {info}.",
        "",
        f"Command: `.venv/bin/python benchmarks/grid.py --repeats {args.repeats}` (fastest of {args.repeats} "
        "runs per engine; per-scan median from that run).",
        "",
        f"Reading `intel.clf.bz2` (CARMEN, bz2, {n} scans, {log.report.counts['ODOM']} ODOM lines): {read_s:.2f} s.",
        "",
        "| engine | whole log (s) | scans/s | median ms/scan | time vs icpslam default |",
        "|---|---|---|---|---|",
    ]
    for name, total, med in rows:
        lines.append(f"| {name} | {total:.2f} | {n / total:.0f} | {med:.3f} | {total / ref:.2f} |")
    lines += [
        "",
        f"Target: the whole log in under 20 s. Final grid {grids[rows[0][0]].shape[1]} x "
        f"{grids[rows[0][0]].shape[0]} cells (grown as the odometry wandered; hits cut at 30 m, no-returns free "
        "to 5 m).",
        f"Our hit_wins map and the OpenCV map give the same class to {100 * agree:.2f} % of the cells known in "
        "either (the difference: line rasterization ties).",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, "\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
