"""Landmark worlds of Tim Bailey's SLAM simulator: ``example_webmap.mat`` and its CSV export.

The ``.mat`` (MATLAB 5, read by :mod:`icpslam.datasets.matfile`) holds ``lm`` (2 x L landmarks) and ``wp`` (2 x W
waypoints), metres. The CSV form is two files ``<name>_lm.csv`` and ``<name>_wp.csv``, one ``x,y`` row per point,
``#`` comment lines allowed. Either file of the pair, or a folder holding one ``.mat``, names the world.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.matfile import read_mat_matrices
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, DataNotFoundError
from icpslam.inputs import read_text

FloatArray = NDArray[np.float64]


def _is_world_csv(path: Path) -> bool:
    return path.name.endswith(("_lm.csv", "_wp.csv"))


def read_points_csv(path: str | Path) -> FloatArray:
    """``x,y`` rows (``#`` comments, blank lines skipped) -> (n, 2); errors name the file and line."""
    p = Path(path)
    rows: list[tuple[float, float]] = []
    for lineno, line in enumerate(read_text(p, "a CSV of x,y points").splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = [q.strip() for q in s.replace(";", ",").split(",")]
        if len(parts) != 2:
            raise DataFormatError(p, lineno, f"expected 'x,y', got {s!r}")
        try:
            x, y = float(parts[0]), float(parts[1])
        except ValueError:
            raise DataFormatError(p, lineno, f"not numbers: {s!r}") from None
        if not (np.isfinite(x) and np.isfinite(y)):
            raise DataFormatError(p, lineno, f"non-finite coordinate: {s!r}")
        rows.append((x, y))
    return np.asarray(rows, dtype=float).reshape(-1, 2)


def _read_mat(p: Path) -> tuple[FloatArray, FloatArray]:

    mat = read_mat_matrices(p)
    out = []
    for key in ("lm", "wp"):
        if key not in mat:
            raise DataFormatError(p, None, f"variable {key!r} missing (numeric variables found: {sorted(mat)})")
        a = np.asarray(mat[key], dtype=float)
        if a.ndim != 2 or 2 not in a.shape:
            raise DataFormatError(p, None, f"variable {key!r} must be 2 x n, got shape {a.shape}")
        a = a.T if a.shape[0] == 2 else a  # stored as 2 x n (one column per point)
        if not np.all(np.isfinite(a)):
            raise DataFormatError(p, None, f"variable {key!r} has non-finite values")
        out.append(np.ascontiguousarray(a))
    return out[0], out[1]


@register_reader(
    "bailey_world",
    kind="landmark_world",
    suffixes=(".mat",),
    matches=_is_world_csv,
    description="Bailey SLAM simulator world: example_webmap.mat (lm, wp) or <name>_lm.csv / <name>_wp.csv",
)
def read_landmark_world(path: str | Path) -> tuple[FloatArray, FloatArray, str]:
    """(landmarks (L, 2), waypoints (W, 2), name) of a Bailey world file (see the module docstring).

    A CSV pair may lack its waypoint file (then waypoints are empty: give routes per vehicle)."""
    p = Path(path)
    if p.is_dir():
        mats = sorted(p.glob("*.mat"))
        if not mats:
            raise DataNotFoundError(f"{p}: no .mat world file in this folder")
        p = mats[0]
    if not p.exists():
        raise DataNotFoundError(f"{p}: world file not found")
    if p.suffix.lower() == ".mat":
        lm, wp = _read_mat(p)
        return lm, wp, p.stem
    if _is_world_csv(p):
        stem = p.name[: -len("_lm.csv")]
        lm_path, wp_path = p.with_name(stem + "_lm.csv"), p.with_name(stem + "_wp.csv")
        lm = read_points_csv(lm_path)
        wp = read_points_csv(wp_path) if wp_path.exists() else np.zeros((0, 2))
        return lm, wp, stem
    raise DataFormatError(p, None, "expected a .mat file or a <name>_lm.csv / <name>_wp.csv file")
