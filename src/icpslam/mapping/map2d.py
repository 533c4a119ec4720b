"""Mapping with known poses: a 2D laser log + a trajectory -> occupancy grid and its map files.

Pose sources: ``odom`` (the scans' odometry poses), ``truth`` (ground truth: simulation, TRUEPOS lines, a bag's
ground-truth topic), ``logged`` (the pose field of a CARMEN laser line, which a *corrected* log fills with the
corrected laser pose), or a trajectory file (see :mod:`icpslam.datasets.poses2d`) matched to the scans by stamp.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from icpslam.datasets.laserscan import FloatArray, Laser2DLog
from icpslam.datasets.pointcloud import write_map as write_cloud_map
from icpslam.datasets.poses2d import poses_for_scans, read_poses2d
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig
from icpslam.mapping.mapfiles import save_npz, save_png, save_ros_map
from icpslam.spatial.voxel import voxel_indices

POSE_SOURCES = ("odom", "truth", "logged")


def scan_poses(log: Laser2DLog, source: str, *, tolerance: float = 1e-4, max_gap: float = 1.0) -> FloatArray:
    """(N, 3) base pose T_world_base of every scan of ``log`` from ``source`` (NaN rows: no pose)."""
    if source == "odom":
        poses = log.odom_poses()
    elif source == "truth":
        poses = log.true_poses()
    elif source == "logged":
        if log.logged_poses is None:
            raise InputError(f"{log.report.path}: this log has no logged laser poses (use odom, truth or a file)")
        # the logged pose is the laser's: T_world_base = T_world_laser T_base_laser^-1
        mounts = np.array([s.T_base_laser for s in log.scans]).reshape(-1, 3)
        inv = se2.to_xytheta(se2.inverse(se2.from_xytheta(mounts)))
        poses = se2.compose_poses(log.logged_poses, inv)
    else:
        path = Path(source)
        if not path.exists():
            raise InputError(f"poses {source!r}: not one of {', '.join(POSE_SOURCES)} and not an existing file")
        poses = poses_for_scans(read_poses2d(path), log.stamps, tolerance=tolerance, max_gap=max_gap)
    if len(log.scans) and not np.isfinite(poses).all(axis=1).any():
        raise InputError(f"no scan of {log.report.path} has a {source} pose")
    return poses


@dataclass
class MapResult:
    grid: OccupancyGrid
    poses: FloatArray
    scans_used: int
    seconds: float
    files: dict[str, Path] = field(default_factory=dict)

    def metrics(self) -> dict[str, Any]:
        g = self.grid
        s = g.stats
        occ, free = int(g.occupied().sum()), int(g.free().sum())
        return {
            "scans_total": int(self.poses.shape[0]),
            "scans_integrated": self.scans_used,
            "scans_without_pose": int(self.poses.shape[0] - self.scans_used),
            "beams_hit": s.beams_hit,
            "beams_no_return_free": s.beams_free,
            "beams_cut_at_max_range": s.beams_cut,
            "beams_ignored": s.beams_ignored,
            "cell_updates": s.cell_updates,
            "cells_occupied": occ,
            "cells_free": free,
            "cells_unknown": int(g.log_odds.size - occ - free),
            "map_width_m": g.shape[1] * g.resolution,
            "map_height_m": g.shape[0] * g.resolution,
            "integrate_s": self.seconds,
            "scans_per_s": self.scans_used / self.seconds if self.seconds > 0 else float("nan"),
        }


def build_map(
    log: Laser2DLog,
    poses: FloatArray,
    config: OccupancyGridConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> MapResult:
    """Integrate every scan with a pose into a new grid (cropped to what was seen)."""
    grid = OccupancyGrid(config)
    t0 = time.perf_counter()
    used = grid.integrate_all(log.scans, poses, progress)
    seconds = time.perf_counter() - t0
    cropped = grid.crop()
    cropped.stats = grid.stats
    return MapResult(cropped, poses, used, seconds)


def write_map(
    result: MapResult, out: str | Path, name: str = "map", mode: str = "trinary", trajectory: bool = True
) -> dict[str, Path]:
    """``<name>.pgm`` + ``<name>.yaml`` (map_server), ``<name>.png`` (with the trajectory), ``<name>.npz``."""
    out = Path(out)
    if mode not in ("trinary", "scale"):
        raise InputError(f"map mode must be trinary or scale, got {mode!r}")
    yp, ip = save_ros_map(result.grid, out / f"{name}.yaml", mode=mode)  # type: ignore[arg-type]
    files = {"yaml": yp, "pgm": ip}
    traj = result.poses if trajectory else None
    files["png"] = save_png(result.grid, out / f"{name}.png", trajectory=traj)
    files["npz"] = save_npz(result.grid, out / f"{name}.npz")
    result.files.update(files)
    return files


def point_map(log: Laser2DLog, poses: FloatArray, voxel: float) -> tuple[FloatArray, FloatArray | None]:
    """Every usable return of the scans with a pose, in the map frame at z = 0, one point per ``voxel`` (the mean
    of its returns), and the mean intensity per point when every scan carries intensities (else None)."""
    pts, inten = [], []
    with_intensity = all(s.intensities is not None for s in log.scans)
    for scan, pose in zip(log.scans, poses, strict=True):
        if not np.all(np.isfinite(pose)):
            continue
        pts.append(scan.points_world(pose))
        if with_intensity:
            assert scan.intensities is not None
            inten.append(scan.intensities[scan.valid])
    if not pts:
        return np.zeros((0, 3)), None
    P = np.vstack(pts)
    _, inverse = voxel_indices(P, voxel)
    n = int(inverse.max()) + 1 if inverse.size else 0
    count = np.bincount(inverse, minlength=n)
    mean = np.column_stack([np.bincount(inverse, P[:, k], n) / count for k in range(2)])
    out = np.column_stack([mean, np.zeros(n)])
    if not with_intensity:
        return out, None
    return out, np.bincount(inverse, np.concatenate(inten), n) / count


def write_point_map(log: Laser2DLog, poses: FloatArray, out: str | Path, voxel: float, name: str = "map_points"
                    ) -> dict[str, Path]:  # fmt: skip
    """``<name>.ply`` and ``<name>.pcd``: :func:`point_map` with its intensity field when the input has one."""
    P, intensity = point_map(log, poses, voxel)
    o = Path(out)
    return {
        "points_ply": write_cloud_map(o / f"{name}.ply", P, intensity),
        "points_pcd": write_cloud_map(o / f"{name}.pcd", P, intensity),
    }
