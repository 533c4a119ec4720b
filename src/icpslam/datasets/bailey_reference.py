"""Reference runs of Bailey and Nieto's MATLAB FastSLAM 2.0 (``fastslam2_sim.m`` under GNU Octave), one seed per
folder (``shared/data/multirobot/bailey_reference/seedN/``, described by that folder's README).

Each folder holds CSV files with a header line (``k`` is the 1-based control step; the pose at step k is the pose
after the k-th motion, the start pose at k = 0 is the origin):

- ``truth.csv``: k, time_s, x_m, y_m, phi_rad (true pose after step k);
- ``controls.csv``: k, Vn_mps, Gn_rad, V_true_mps, G_true_rad (noisy controls the filter got, and the true ones);
- ``observations.csv``: k, time_s, landmark_id (1-based), range_m, bearing_rad (noisy, bearing *not* wrapped),
  is_new, filter_slot, range_true_m, bearing_true_rad; rows of one step in the order the filter processed them;
- ``observation_steps.csv``: k, time_s, n_visible, n_reobserved, n_new, update_performed (every observation
  step, also those that saw nothing);
- ``estimate.csv``: k, time_s, x/y/phi of the max-weight particle (``*_best``) and of the weighted mean
  (``*_wmean``), best_particle_index, at the end of every step;
- ``landmarks_estimate.csv``: landmark_id, x/y_best_m (final map of the max-weight particle, NaN = never seen),
  x/y_true_m, x/y_wmean_m, filter_slot, best_particle_index;
- ``resampling.csv``: k, time_s, Neff, resampled, weight_sum_before_norm, nonfinite_weights, n_reobserved (every
  update step);
- ``summary.json``: the reference's own metrics (``final_pose_error_m``, ``pose_rmse_m``,
  ``landmark_rmse_unaligned_m``, ``landmark_rmse_aligned_m``, ...).

:func:`read_bailey_reference` checks every file's header, column count, numbers, step indices and ordering, and
raises :class:`~icpslam.errors.DataFormatError` naming the file and line (or
:class:`~icpslam.errors.DataNotFoundError` for a missing file). Landmark ids are returned 0-based.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, DataNotFoundError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
BoolArray = NDArray[np.bool_]

# Header of every CSV file, and the columns that may hold NaN (a landmark never observed).
_COLUMNS: dict[str, tuple[str, ...]] = {
    "truth.csv": ("k", "time_s", "x_m", "y_m", "phi_rad"),
    "controls.csv": ("k", "Vn_mps", "Gn_rad", "V_true_mps", "G_true_rad"),
    "observations.csv": (
        "k",
        "time_s",
        "landmark_id",
        "range_m",
        "bearing_rad",
        "is_new",
        "filter_slot",
        "range_true_m",
        "bearing_true_rad",
    ),
    "observation_steps.csv": ("k", "time_s", "n_visible", "n_reobserved", "n_new", "update_performed"),
    "estimate.csv": (
        "k",
        "time_s",
        "x_best_m",
        "y_best_m",
        "phi_best_rad",
        "x_wmean_m",
        "y_wmean_m",
        "phi_wmean_rad",
        "best_particle_index",
    ),
    "landmarks_estimate.csv": (
        "landmark_id",
        "x_best_m",
        "y_best_m",
        "x_true_m",
        "y_true_m",
        "x_wmean_m",
        "y_wmean_m",
        "filter_slot",
        "best_particle_index",
    ),
    "resampling.csv": (
        "k",
        "time_s",
        "Neff",
        "resampled",
        "weight_sum_before_norm",
        "nonfinite_weights",
        "n_reobserved",
    ),
}
_NAN_OK = {"landmarks_estimate.csv": ("x_best_m", "y_best_m", "x_wmean_m", "y_wmean_m")}
_SUMMARY_KEYS = ("final_pose_error_m", "pose_rmse_m", "landmark_rmse_unaligned_m", "landmark_rmse_aligned_m")


@dataclass(frozen=True)
class BaileyReference:
    """One reference run (see the module docstring); K control steps, S observation steps, M observations, L
    landmarks. Poses are (x m, y m, phi rad) in the world frame, which is the vehicle's start frame."""

    path: Path
    seed: int
    dt: FloatArray  # (K,) control periods, s (time_s differences; 0.025 s)
    true_poses: FloatArray  # (K+1, 3), row 0 = the start pose (0, 0, 0)
    controls: FloatArray  # (K, 2) noisy (V m/s, G rad), as given to the filter's predict at step k = row + 1
    true_controls: FloatArray  # (K, 2)
    observation_steps: IntArray  # (S,) control step k of every observation step (also those that saw nothing)
    obs_step: IntArray  # (M,) control step k of each observation row
    obs_ids: IntArray  # (M,) landmark id, 0-based
    obs_z: FloatArray  # (M, 2) noisy (range m, bearing rad, not wrapped)
    obs_z_true: FloatArray  # (M, 2)
    obs_new: BoolArray  # (M,) first sighting of the landmark (the filter added it)
    estimate_best: FloatArray  # (K+1, 3) max-weight particle at the end of every step; row 0 = the start pose
    estimate_wmean: FloatArray  # (K+1, 3) weighted mean pose
    true_landmarks: FloatArray  # (L, 2)
    landmarks_best: FloatArray  # (L, 2) final map of the max-weight particle; NaN = never observed
    landmarks_wmean: FloatArray  # (L, 2)
    resample_step: IntArray  # (U,) control step of every update step
    resample_n_eff: FloatArray  # (U,) N_eff before resampling
    resampled: BoolArray  # (U,)
    summary: dict[str, Any]  # summary.json as read

    @property
    def n_steps(self) -> int:
        return int(self.controls.shape[0])

    @property
    def n_landmarks(self) -> int:
        return int(self.true_landmarks.shape[0])

    @property
    def t(self) -> FloatArray:
        """(K+1,) time of every pose, s."""
        return np.concatenate([[0.0], np.cumsum(self.dt)])


def _is_reference_dir(path: Path) -> bool:
    return path.is_dir() and (path / "observation_steps.csv").is_file() and (path / "estimate.csv").is_file()


def read_reference_csv(path: Path, columns: tuple[str, ...], nan_ok: tuple[str, ...] = ()) -> dict[str, FloatArray]:
    """A numeric CSV file with exactly the header ``columns``; every value finite except in ``nan_ok`` columns
    (where NaN is allowed); no blank line inside (row r is line r + 2). Returns one array per column; errors name
    the file and line."""
    if not path.is_file():
        raise DataNotFoundError(f"{path}: reference file missing")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise DataFormatError(path, None, f"cannot read as text: {exc}") from None
    lines = text.splitlines()
    if not lines:
        raise DataFormatError(path, None, f"empty file; expected the header {','.join(columns)}")
    header = tuple(c.strip() for c in lines[0].split(","))
    if header != columns:
        raise DataFormatError(path, 1, f"expected the header {','.join(columns)}, got {lines[0].strip()!r}")
    while len(lines) > 1 and not lines[-1].strip():
        lines.pop()
    blank = [i for i, ln in enumerate(lines[1:], start=2) if not ln.strip()]
    if blank:  # row r of the table is line r + 2 of the file (the line numbers of every later error rely on it)
        raise DataFormatError(path, blank[0], "blank line inside the table")
    n = len(columns)
    nan_cols = np.array([c in nan_ok for c in columns])
    try:  # the fast path (NumPy's C parser); any problem is located line by line below
        fast = np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1 else np.zeros((0, n))
    except ValueError:
        fast = None
    if (
        fast is not None
        and fast.shape[0]
        and fast.shape[1] == n
        and np.all(np.isfinite(fast) | (np.isnan(fast) & nan_cols))
    ):
        return {c: fast[:, i].copy() for i, c in enumerate(columns)}
    rows: list[list[float]] = []
    for lineno, line in enumerate(lines[1:], start=2):
        s = line.strip()
        parts = s.split(",")
        if len(parts) != n:
            raise DataFormatError(
                path, lineno, f"expected {n} comma-separated values ({','.join(columns)}), got {len(parts)}"
            )
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise DataFormatError(path, lineno, f"not numbers: {s!r}") from None
        a = np.asarray(vals)
        bad = ~np.isfinite(a) & ~(np.isnan(a) & nan_cols)
        if bad.any():
            raise DataFormatError(path, lineno, f"non-finite {columns[int(np.flatnonzero(bad)[0])]}: {s!r}")
        rows.append(vals)
    if not rows:
        raise DataFormatError(path, None, "no data rows after the header")
    table = np.asarray(rows, dtype=float)
    return {c: table[:, i].copy() for i, c in enumerate(columns)}


def _integers(path: Path, table: dict[str, FloatArray], column: str, lo: int, hi: int) -> IntArray:
    """Column ``column`` as integers in [lo, hi]; the first offending row is reported with its line number."""
    v = table[column]
    bad = (v != np.round(v)) | (v < lo) | (v > hi)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataFormatError(path, i + 2, f"{column} must be an integer in [{lo}, {hi}], got {v[i]:g}")
    return v.astype(np.intp)


def _consecutive_steps(path: Path, k: IntArray) -> None:
    bad = k != np.arange(1, k.size + 1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise DataFormatError(path, i + 2, f"expected control step k = {i + 1} (one row per step from 1), got {k[i]}")


def _increasing(path: Path, k: IntArray, strict: bool) -> None:
    d = np.diff(k)
    bad = d <= 0 if strict else d < 0
    if bad.any():
        i = int(np.flatnonzero(bad)[0]) + 1
        raise DataFormatError(path, i + 2, f"step k = {k[i]} after {k[i - 1]}: steps must be increasing")


@register_reader(
    "bailey_reference",
    kind="landmark_reference",
    matches=_is_reference_dir,
    description="Bailey-Nieto FastSLAM 2.0 reference run folder (truth, controls, observations, estimate CSVs)",
)
def read_bailey_reference(path: str | Path) -> BaileyReference:
    """Read one reference seed folder (see the module docstring)."""
    root = Path(path)
    if not root.is_dir():
        raise DataNotFoundError(f"{root}: Bailey reference folder not found")
    tabs = {name: read_reference_csv(root / name, cols, _NAN_OK.get(name, ())) for name, cols in _COLUMNS.items()}
    truth, ctrl = tabs["truth.csv"], tabs["controls.csv"]
    K = truth["k"].size
    for name in ("truth.csv", "controls.csv", "estimate.csv"):
        p = root / name
        k = _integers(p, tabs[name], "k", 1, 10**9)
        _consecutive_steps(p, k)
        if k.size != K:
            raise DataFormatError(p, None, f"{k.size} steps, but truth.csv has {K}")
    t = np.concatenate([[0.0], truth["time_s"]])
    dt = np.diff(t)
    if np.any(dt <= 0):
        i = int(np.flatnonzero(dt <= 0)[0])
        raise DataFormatError(root / "truth.csv", i + 2, "time_s must be increasing and positive")

    est, lms = tabs["estimate.csv"], tabs["landmarks_estimate.csv"]
    lm_path = root / "landmarks_estimate.csv"
    lm_id = _integers(lm_path, lms, "landmark_id", 1, 10**6)
    _consecutive_steps(lm_path, lm_id)  # ids 1..L, one row each
    L = lm_id.size

    obs, op = tabs["observations.csv"], root / "observations.csv"
    obs_k = _integers(op, obs, "k", 1, K)
    _increasing(op, obs_k, strict=False)
    obs_ids = _integers(op, obs, "landmark_id", 1, L) - 1
    obs_new = _integers(op, obs, "is_new", 0, 1).astype(bool)
    if np.any(obs["range_m"] < 0):
        i = int(np.flatnonzero(obs["range_m"] < 0)[0])
        raise DataFormatError(op, i + 2, f"negative range {obs['range_m'][i]}")

    steps, sp = tabs["observation_steps.csv"], root / "observation_steps.csv"
    obs_steps = _integers(sp, steps, "k", 1, K)
    _increasing(sp, obs_steps, strict=True)
    n_vis = _integers(sp, steps, "n_visible", 0, L)
    counts = np.zeros(K + 1, dtype=np.intp)
    np.add.at(counts, obs_k, 1)
    missing = np.setdiff1d(np.unique(obs_k), obs_steps)
    if missing.size:
        i = int(np.flatnonzero(obs_k == missing[0])[0])
        raise DataFormatError(op, i + 2, f"step {missing[0]} is not an observation step of observation_steps.csv")
    mism = counts[obs_steps] != n_vis
    if mism.any():
        i = int(np.flatnonzero(mism)[0])
        raise DataFormatError(
            sp,
            i + 2,
            f"n_visible = {n_vis[i]} at step {obs_steps[i]}, but observations.csv has {counts[obs_steps[i]]} rows",
        )

    res, rp = tabs["resampling.csv"], root / "resampling.csv"
    res_k = _integers(rp, res, "k", 1, K)
    _increasing(rp, res_k, strict=True)
    resampled = _integers(rp, res, "resampled", 0, 1).astype(bool)

    summary_path = root / "summary.json"
    if not summary_path.is_file():
        raise DataNotFoundError(f"{summary_path}: reference file missing")
    try:
        summary = json.loads(summary_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataFormatError(summary_path, getattr(exc, "lineno", None), f"not valid JSON: {exc}") from None
    if not isinstance(summary, dict):
        raise DataFormatError(summary_path, None, "expected a JSON object")
    for key in _SUMMARY_KEYS:
        if not isinstance(summary.get(key), (int, float)):
            raise DataFormatError(summary_path, None, f"missing the number {key!r}")
    seed = summary.get("seed")
    if not isinstance(seed, int):
        raise DataFormatError(summary_path, None, "missing the integer 'seed'")

    start = np.zeros((1, 3))

    def poses(tab: dict[str, FloatArray], x: str, y: str, phi: str) -> FloatArray:
        return np.vstack([start, np.column_stack([tab[x], tab[y], tab[phi]])])

    return BaileyReference(
        path=root,
        seed=seed,
        dt=dt,
        true_poses=poses(truth, "x_m", "y_m", "phi_rad"),
        controls=np.column_stack([ctrl["Vn_mps"], ctrl["Gn_rad"]]),
        true_controls=np.column_stack([ctrl["V_true_mps"], ctrl["G_true_rad"]]),
        observation_steps=obs_steps,
        obs_step=obs_k,
        obs_ids=obs_ids,
        obs_z=np.column_stack([obs["range_m"], obs["bearing_rad"]]),
        obs_z_true=np.column_stack([obs["range_true_m"], obs["bearing_true_rad"]]),
        obs_new=obs_new,
        estimate_best=poses(est, "x_best_m", "y_best_m", "phi_best_rad"),
        estimate_wmean=poses(est, "x_wmean_m", "y_wmean_m", "phi_wmean_rad"),
        true_landmarks=np.column_stack([lms["x_true_m"], lms["y_true_m"]]),
        landmarks_best=np.column_stack([lms["x_best_m"], lms["y_best_m"]]),
        landmarks_wmean=np.column_stack([lms["x_wmean_m"], lms["y_wmean_m"]]),
        resample_step=res_k,
        resample_n_eff=res["Neff"],
        resampled=resampled,
        summary=summary,
    )
