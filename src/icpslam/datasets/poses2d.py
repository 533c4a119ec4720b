"""Planar trajectory files for mapping with known poses, and matching poses to scans.

Read (the layout is chosen from the number of columns; ``#`` comments and blank lines skipped, commas allowed):

- 3 columns ``x y theta``: one pose per scan, in scan order (no stamps);
- 4 columns ``stamp x y theta`` (what :func:`write_poses2d` writes; the simulator's ground truth);
- 8 columns TUM ``stamp tx ty tz qx qy qz qw`` and 12 columns KITTI (via :mod:`icpslam.datasets.trajectory`),
  reduced to (x, y, yaw).

:func:`poses_for_scans` gives each scan its pose: by index for stamp-less files, else the pose with the same
stamp (within a tolerance) or, failing that, interpolated between the bracketing stamps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from icpslam.datasets.carmen import read_carmen
from icpslam.datasets.laserscan import FloatArray, PoseSeries
from icpslam.datasets.registry import strip_compression
from icpslam.datasets.trajectory import read_trajectory
from icpslam.errors import DataFormatError, InputError
from icpslam.geometry import se2
from icpslam.inputs import iter_lines
from icpslam.outputs import atomic_open


@dataclass(frozen=True, eq=False)
class Poses2D:
    """Planar poses (N, 3) with stamps (N,) or None (one pose per scan, by index)."""

    poses: FloatArray
    stamps: FloatArray | None = None
    path: str = ""

    def __len__(self) -> int:
        return int(self.poses.shape[0])


def read_poses2d(path: str | Path) -> Poses2D:
    """Read a 3-, 4-, 8- (TUM) or 12- (KITTI) column trajectory file as planar poses."""
    p = Path(path)
    rows: list[list[float]] = []
    width = None
    for lineno, line in iter_lines(p, "a trajectory file (x y theta, t x y theta, TUM or KITTI per line)"):
        text = line.split("#", 1)[0].replace(",", " ").strip()
        if not text:
            continue
        tokens = text.split()
        if width is None:
            if len(tokens) not in (3, 4, 8, 12):
                raise DataFormatError(
                    p, lineno, f"expected 3 (x y theta), 4 (stamp x y theta), 8 (TUM) or 12 (KITTI) columns, "
                    f"found {len(tokens)}"
                )  # fmt: skip
            width = len(tokens)
        if len(tokens) != width:
            raise DataFormatError(p, lineno, f"expected {width} columns like the first line, found {len(tokens)}")
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            raise DataFormatError(p, lineno, "expected numbers") from None
        if not all(math.isfinite(v) for v in vals):
            raise DataFormatError(p, lineno, "pose values must be finite")
        rows.append(vals)
    if not rows:
        raise DataFormatError(p, None, "no poses in file")
    a = np.array(rows, dtype=float)
    if width == 3:
        return Poses2D(a, None, str(p))
    if width == 4:
        return Poses2D(a[:, 1:4], a[:, 0], str(p))

    traj = read_trajectory(p, "tum" if width == 8 else "kitti")
    T = traj.poses
    yaw = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    return Poses2D(np.column_stack([T[:, 0, 3], T[:, 1, 3], yaw]), traj.stamps, str(p))


def write_poses2d(path: str | Path, stamps: ArrayLike, poses: ArrayLike, header: str = "stamp x y theta") -> Path:
    """Write ``stamp x y theta`` lines (full float precision), atomically."""
    t = np.asarray(stamps, dtype=float).reshape(-1)
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if t.shape[0] != P.shape[0]:
        raise InputError(f"{t.shape[0]} stamps but {P.shape[0]} poses")
    with atomic_open(path, "w") as fh:
        if header:
            fh.write(f"# {header}\n")
        for ti, (x, y, th) in zip(t.tolist(), P.tolist(), strict=True):
            fh.write(f"{ti!r} {x!r} {y!r} {th!r}\n")
    return Path(path)


def poses_for_scans(
    poses: Poses2D | PoseSeries, scan_stamps: ArrayLike, tolerance: float = 1e-4, max_gap: float = 1.0
) -> FloatArray:
    """(N, 3) pose for each scan stamp, NaN rows where none can be given.

    Stamp-less files must have exactly one pose per scan. Otherwise a pose whose stamp is within ``tolerance``
    of the scan's is taken as is (so logs whose stamps go backwards still match), and the others are
    interpolated between the bracketing poses if they are at most ``max_gap`` apart.
    """
    s = np.asarray(scan_stamps, dtype=float).reshape(-1)
    if isinstance(poses, Poses2D) and poses.stamps is None:
        if len(poses) != s.shape[0]:
            raise InputError(f"{poses.path}: {len(poses)} poses without stamps for {s.shape[0]} scans")
        return poses.poses.copy()
    series = poses if isinstance(poses, PoseSeries) else PoseSeries(poses.stamps, poses.poses)  # type: ignore[arg-type]
    series = series.sorted()
    out, status = series.interpolate(s, max_gap=max_gap)
    out[status != 0] = np.nan
    t = series.stamps
    if t.size:
        pos = np.clip(np.searchsorted(t, s), 0, t.size - 1)
        prev = np.clip(pos - 1, 0, t.size - 1)
        near = np.where(np.abs(t[pos] - s) <= np.abs(t[prev] - s), pos, prev)
        exact = np.abs(t[near] - s) <= tolerance
        out[exact] = series.poses[near[exact]]
    return out


def read_trajectory2d(path: str | Path) -> tuple[FloatArray, FloatArray]:
    """(stamps, (N, 3) poses) of a stamped planar trajectory: a TUM / KITTI-with-stamps / ``stamp x y theta`` file
    (:func:`read_poses2d`, TUM projected to the plane: x, y, yaw), or a CARMEN (corrected) log, whose logged laser
    poses are turned into base poses (the trajectory a SLAM output carries)."""
    p = Path(path)
    if strip_compression(p) in (".clf", ".log", ".carmen"):
        log = read_carmen(p)
        if log.logged_poses is None:
            raise InputError(f"{p}: the log's laser lines carry no logged poses")
        # Laser pose -> base pose (T_world_base = T_world_laser T_base_laser^-1), per scan.
        base = np.array(
            [
                se2.to_xytheta(se2.from_xytheta(lp) @ se2.inverse(s.T_base_laser_matrix))
                for lp, s in zip(log.logged_poses, log.scans, strict=True)
            ]
        ).reshape(-1, 3)
        return log.stamps, base
    traj = read_poses2d(p)
    if traj.stamps is None:
        raise InputError(f"{p}: no stamped poses (a trajectory needs a stamp per pose)")
    return traj.stamps, traj.poses
