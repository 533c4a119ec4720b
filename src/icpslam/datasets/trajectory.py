"""Trajectory files: KITTI (12 numbers per pose) and TUM (stamp tx ty tz qx qy qz qw), read and written atomically.

These are the two plain-text formats ``evo`` reads (``evo_ape kitti gt.txt est.txt``, ``evo_ape tum ...``).

- KITTI: one pose per line, the first three rows of the 4x4 T_world_body in row-major order; no stamps.
- TUM: ``timestamp tx ty tz qx qy qz qw`` with the quaternion scalar **last** (icpslam's own quaternions are
  (w, x, y, z): the conversion happens here, nowhere else). Lines starting with ``#`` are comments.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DataFormatError, InputError
from icpslam.geometry import se3
from icpslam.inputs import read_text
from icpslam.outputs import atomic_open

FloatArray = NDArray[np.float64]
TrajectoryFormat = Literal["auto", "kitti", "tum"]


@dataclass(frozen=True)
class Trajectory:
    """Poses T_world_body (N, 4, 4) and, when known, their stamps (N,) in seconds."""

    poses: FloatArray
    stamps: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4):
            raise InputError(f"trajectory poses must be (N, 4, 4), got shape {self.poses.shape}")
        if self.stamps is not None and self.stamps.shape != (self.poses.shape[0],):
            raise InputError(f"trajectory has {self.poses.shape[0]} poses but {self.stamps.shape} stamps")

    def __len__(self) -> int:
        return int(self.poses.shape[0])

    @property
    def positions(self) -> FloatArray:
        return self.poses[:, :3, 3]

    def path_length(self) -> float:
        """Total distance travelled (m)."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())


def _check_poses(poses: ArrayLike) -> FloatArray:
    T = np.asarray(poses, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"poses must be (N, 4, 4), got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError("poses contain NaN or inf")
    return T


def _rows(path: Path) -> list[tuple[int, list[str]]]:
    text = read_text(path, "a trajectory file (numbers, one pose per line)")
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        out.append((i, s.replace(",", " ").split()))
    return out


def _floats(path: Path, lineno: int, vals: list[str], n: int, what: str = "") -> list[float]:
    if len(vals) != n:
        raise DataFormatError(path, lineno, f"expected {n} numbers{what}, found {len(vals)}")
    out = []
    for col, v in enumerate(vals, 1):
        try:
            out.append(float(v))
        except ValueError:
            raise DataFormatError(path, lineno, f"expected a number in column {col}, found {v!r}") from None
    if not all(np.isfinite(out)):
        col = next(c for c, x in enumerate(out, 1) if not np.isfinite(x))
        raise DataFormatError(path, lineno, f"NaN or inf in a pose (column {col}: {vals[col - 1]!r})")
    return out


def read_kitti_trajectory(path: str | Path) -> Trajectory:
    """Poses from a KITTI pose file (12 numbers per line, 3x4 row-major); a 3x3 block that is not a rotation
    (within :data:`icpslam.geometry.se3.RIGID_TOLERANCE`) is a DataFormatError naming its line."""
    p = Path(path)
    lines = _rows(p)
    rows = [_floats(p, i, v, 12, " (a KITTI pose: 3x4 row-major)") for i, v in lines]
    T = np.tile(np.eye(4), (len(rows), 1, 1))
    if rows:
        T[:, :3, :4] = np.asarray(rows).reshape(-1, 3, 4)
        ortho, det, not_rigid = se3.rigidity_defects(T)
        bad = np.flatnonzero(not_rigid)
        if bad.size:
            k = int(bad[0])
            raise DataFormatError(
                p, lines[k][0], f"the 3x3 block is not a rotation (|R^T R - I| = {ortho[k]:.2g}, det R = {det[k]:.3g})"
            )
    return Trajectory(T)


def read_tum_trajectory(path: str | Path, *, increasing: bool = False) -> Trajectory:
    """Stamped poses from a TUM file (``t tx ty tz qx qy qz qw``); with ``increasing``, a stamp that is not after
    the previous one is a DataFormatError naming its line."""
    p = Path(path)
    lines = _rows(p)
    rows = [_floats(p, i, v, 8, " (TUM: t tx ty tz qx qy qz qw)") for i, v in lines]
    if not rows:
        return Trajectory(np.zeros((0, 4, 4)), np.zeros(0))
    A = np.asarray(rows)
    q_wxyz = A[:, [7, 4, 5, 6]]
    norms = np.linalg.norm(q_wxyz, axis=1)
    bad = np.flatnonzero(norms < 1e-9)
    if bad.size:
        raise DataFormatError(p, lines[int(bad[0])][0], f"zero quaternion in pose {int(bad[0])}")
    if increasing:
        back = np.flatnonzero(np.diff(A[:, 0]) <= 0)
        if back.size:
            k = int(back[0]) + 1
            raise DataFormatError(
                p,
                lines[k][0],
                f"stamp {A[k, 0]:.9f} is not after {A[k - 1, 0]:.9f} (line {lines[k - 1][0]}): "
                "stamps must be strictly increasing",
            )
    T = se3.from_rt(se3.quat_to_matrix(q_wxyz), A[:, 1:4])
    return Trajectory(T, A[:, 0].copy())


def read_trajectory(path: str | Path, format: TrajectoryFormat = "auto", *, increasing: bool = False) -> Trajectory:
    """A KITTI or TUM trajectory; ``auto`` decides from the number of columns (12 or 8). ``increasing``: a TUM
    file's stamps must be strictly increasing."""
    p = Path(path)
    if format == "kitti":
        return read_kitti_trajectory(p)
    if format == "tum":
        return read_tum_trajectory(p, increasing=increasing)
    rows = _rows(p)
    if not rows:
        raise DataFormatError(p, None, "empty trajectory file")
    n = len(rows[0][1])
    if n == 12:
        return read_kitti_trajectory(p)
    if n == 8:
        return read_tum_trajectory(p, increasing=increasing)
    raise DataFormatError(p, rows[0][0], f"{n} columns: neither KITTI (12) nor TUM (8)")


def write_kitti_trajectory(path: str | Path, poses: ArrayLike) -> Path:
    """Write (N, 4, 4) poses as a KITTI pose file, atomically."""
    T = _check_poses(poses)
    with atomic_open(path, "w") as fh:
        np.savetxt(fh, T[:, :3, :4].reshape(-1, 12), fmt="%.9e")
    return Path(path)


def write_tum_trajectory(path: str | Path, poses: ArrayLike, stamps: ArrayLike) -> Path:
    """Write stamped poses as a TUM file (quaternion x y z w), atomically."""
    T = _check_poses(poses)
    t = np.asarray(stamps, dtype=float).reshape(-1)
    if t.shape[0] != T.shape[0]:
        raise InputError(f"{T.shape[0]} poses but {t.shape[0]} stamps")
    q = se3.matrix_to_quat(T[:, :3, :3])  # (w, x, y, z)
    A = np.column_stack([t, T[:, :3, 3], q[:, 1:4], q[:, 0]])
    with atomic_open(path, "w") as fh:
        fh.write("# timestamp tx ty tz qx qy qz qw\n")
        np.savetxt(fh, A, fmt=["%.9f"] + ["%.9f"] * 3 + ["%.12f"] * 4)
    return Path(path)


def write_trajectory(path: str | Path, trajectory: Trajectory, format: TrajectoryFormat = "auto") -> Path:
    """Write a trajectory; ``auto`` writes TUM when it has stamps and the suffix is not ``.kitti``."""
    fmt = format
    if fmt == "auto":
        fmt = "tum" if trajectory.stamps is not None and Path(path).suffix.lower() != ".kitti" else "kitti"
    if fmt == "tum":
        if trajectory.stamps is None:
            raise InputError("a TUM trajectory needs stamps")
        return write_tum_trajectory(path, trajectory.poses, trajectory.stamps)
    return write_kitti_trajectory(path, trajectory.poses)
