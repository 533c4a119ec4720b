"""KITTI odometry: Velodyne ``.bin`` scans, ``calib.txt`` and ground-truth poses in the LiDAR frame.

Ground truth is given as T_cam0(0)_cam0(k) (3x4 row-major per line). With Tr = T_cam0_velo from calib.txt, the
LiDAR pose in the LiDAR frame of frame 0 is T_velo0_velok = Tr^-1 P_k Tr.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import DataFormatError, DataNotFoundError

FloatArray = NDArray[np.float64]


def read_velodyne_bin(path: str | Path) -> NDArray[np.float32]:
    """(N, 4) float32 x y z reflectance of one KITTI Velodyne scan."""
    p = Path(path)
    if not p.is_file():
        raise DataNotFoundError(f"{p}: no such scan file")
    size = p.stat().st_size
    if size % 16 != 0:
        raise DataFormatError(p, None, f"size {size} bytes is not a multiple of 16 (4 float32 per point)")
    pts = np.fromfile(p, dtype=np.float32).reshape(-1, 4)
    return pts


def _parse_matrix_line(path: Path, lineno: int, values: list[str], n: int) -> FloatArray:
    if len(values) != n:
        raise DataFormatError(path, lineno, f"expected {n} numbers, found {len(values)}")
    try:
        return np.array([float(v) for v in values])
    except ValueError:
        raise DataFormatError(path, lineno, "expected numbers") from None


def read_calib(path: str | Path) -> dict[str, FloatArray]:
    """calib.txt as 4x4 matrices (P0..P3 padded, Tr = T_cam0_velo)."""
    p = Path(path)
    out: dict[str, FloatArray] = {}
    for i, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        key, _, rest = line.partition(":")
        vals = _parse_matrix_line(p, i, rest.split(), 12)
        M = np.eye(4)
        M[:3, :4] = vals.reshape(3, 4)
        out[key.strip()] = M
    if "Tr" not in out:
        raise DataFormatError(p, None, "no 'Tr:' line (velodyne -> cam0 transform)")
    return out


def read_kitti_poses(path: str | Path) -> FloatArray:
    """(N, 4, 4) poses from a KITTI pose file (12 numbers per line, 3x4 row-major)."""
    p = Path(path)
    rows = []
    for i, line in enumerate(p.read_text().splitlines(), 1):
        if not line.strip():
            continue
        rows.append(_parse_matrix_line(p, i, line.split(), 12))
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        T[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
    return T


def poses_in_lidar_frame(T_cam: FloatArray, Tr: FloatArray) -> FloatArray:
    """T_velo0_velok = Tr^-1 P_k Tr for every pose."""
    return np.linalg.inv(Tr) @ T_cam @ Tr
