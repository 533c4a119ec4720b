"""Mapping with known poses: a 2D laser log and a pose source -> an occupancy grid and its map files
(``icpslam map2d``).

| file | content |
|---|---|
| ``map.pgm`` + ``map.yaml`` | the grid in ROS ``map_server`` format (trinary or scale) |
| ``map.png`` / ``map.npz`` | a picture with the trajectory / the raw log-odds |
| ``map_points.ply`` / ``.pcd`` | the returns at the poses, one point per cell, with intensity when the log has it |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the grid options and the input's, the figures, the log |
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icpslam.datasets.laserscan import Laser2DLog
from icpslam.errors import InputError
from icpslam.mapping.grid import OccupancyGridConfig
from icpslam.mapping.map2d import MapResult, build_map, scan_poses, write_map, write_point_map
from icpslam.runs.folder import Progress, RunFolder
from icpslam.runs.slam2d import LaserInput, open_laser_log

PGM_MODES = ("trinary", "scale")


@dataclass
class MapRun:
    result: MapResult
    log: Laser2DLog
    metrics: dict[str, Any]
    files: dict[str, Path]

    def summary(self) -> list[tuple[str, str]]:
        keys = ("scans_integrated", "scans_without_pose", "cells_occupied", "cells_free", "map_width_m",
                "map_height_m", "integrate_s", "scans_per_s")  # fmt: skip
        rows = [
            (k, f"{self.metrics[k]:.3g}" if isinstance(self.metrics[k], float) else str(self.metrics[k])) for k in keys
        ]
        unknown = sum(self.log.report.unknown.values())
        if unknown:
            rows.append(("unknown lines skipped", str(unknown)))
        dropped = sum(self.log.report.dropped.values())
        if dropped:
            rows.append(("scans dropped by reader", str(dropped)))
        return rows


def map2d(
    inp: LaserInput,
    poses: str,
    config: OccupancyGridConfig | None = None,
    out: str | Path | None = None,
    *,
    mode: str = "trinary",
    overwrite: bool = False,
    progress: Progress | None = None,
) -> MapRun:
    """The grid of the selected scans of ``inp`` at the poses ``poses`` (odom, truth, logged or a trajectory file),
    written (with ``out``) as map files into the run folder."""
    if mode not in PGM_MODES:
        raise InputError(f"map mode must be one of {', '.join(PGM_MODES)}, got {mode!r}")
    folder = None if out is None else RunFolder(out, overwrite)
    cfg = config or OccupancyGridConfig()
    log = open_laser_log(inp)
    P = scan_poses(log, poses)
    n = len(log.scans)
    tick = None if progress is None else (lambda i: progress(i, n))
    result = build_map(log, P, cfg, progress=tick)
    metrics = {**result.metrics(), **log.report.to_metrics()}
    run = MapRun(result, log, metrics, {})
    if folder is not None:
        with folder:
            run.files = write_map(result, folder.staging, mode=mode)
            run.files.update(write_point_map(log, P, folder.staging, cfg.resolution))
            folder.log(log.report.summary())
            folder.log(f"integrated {result.scans_used} of {n} scans in {result.seconds:.2f} s")
            folder.log("files: " + ", ".join(p.name for p in run.files.values()))
            folder.save_config(cfg, extra={"input": {**inp.to_dict(), "poses": poses, "mode": mode}})
            folder.save_metrics(metrics)
        run.files = {k: folder.final(p.name) for k, p in run.files.items()}
    return run
