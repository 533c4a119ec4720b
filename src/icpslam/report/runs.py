"""Reading run folders back: what kind of run a folder holds, and its trajectories, ground truth, maps and loops.

A run folder is what a pipeline command writes into ``--out`` (``config.yaml``, ``metrics.json``, ``log.txt`` and
its products). The kind is told by the config sections (``Slam2DConfig``, ``LocalizationConfig``,
``MimSlamConfig``, ``MrclamAlignConfig``, ``DemoConfig``) or, without a config, by the products (``status.txt``,
``frames.csv``, ``pairs.md``, ``map.yaml``). A folder whose sub-folders are runs (the demo's ``out/``) is a set of
runs, reported one section each.

Ground truth is found beside an estimate by name: ``trajectory<rest>`` -> ``ground_truth<rest>`` (e.g.
``trajectory_tum.txt`` / ``ground_truth_tum.txt``, ``trajectory_tum_robot1.txt`` / ``ground_truth_tum_robot1.txt``),
and wheel odometry as ``odometry<rest>``. Poses are
paired by stamp (within :data:`STAMP_TOLERANCE_S`).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from icpslam.datasets.pointcloud import read_ply
from icpslam.datasets.trajectory import Trajectory, read_trajectory
from icpslam.errors import DataFormatError, DataNotFoundError, InputError, brief
from icpslam.inputs import read_text
from icpslam.mapping.mapfiles import load_ros_map

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

STAMP_TOLERANCE_S = 1e-3
KIND_TITLES = {
    "demo": "Demo summary",
    "slam2d": "2D laser SLAM",
    "localize2d": "2D localization in a saved map",
    "multirobot": "Multi-robot map alignment and merging",
    "slam3d": "3D LiDAR SLAM (MIM_SLAM)",
    "registration": "Registration core",
    "run": "Run",
}
_CONFIG_KINDS = {
    "DemoConfig": "demo",
    "Slam2DConfig": "slam2d",
    "LocalizationConfig": "localize2d",
    "MimSlamConfig": "slam3d",
    "MrclamAlignConfig": "multirobot",
    "Table1Config": "registration",
}
# How the estimate is compared with the ground truth: the SLAM systems' own frames are arbitrary (rigid ATE
# alignment, as their metrics); localization and each robot's FastSLAM map have a defined frame (no alignment).
ALIGNMENT = {"slam2d": "se3", "slam3d": "se3", "localize2d": "none", "multirobot": "none", "run": "se3"}


@dataclass(frozen=True)
class RunFolder:
    """One run folder: its kind, config (parsed and as written) and metrics."""

    path: Path
    kind: str
    config: dict[str, Any] | None
    config_text: str | None
    metrics: dict[str, Any] | None

    def file(self, name: str) -> Path:
        return self.path / name

    @property
    def title(self) -> str:
        return KIND_TITLES[self.kind]


@dataclass(frozen=True)
class TrackedTrajectory:
    """An estimated trajectory with its ground truth and odometry (when the folder has them), paired by stamp."""

    path: Path
    estimate: Trajectory
    truth: Trajectory | None
    odometry: Trajectory | None
    alignment: str

    def pairs(self) -> tuple[IntArray, IntArray]:
        """Indices (estimate, truth) of the poses with the same stamp."""
        if self.truth is None:
            return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
        return match_stamps(self.estimate, self.truth)


def read_metrics(path: Path) -> dict[str, Any]:
    text = read_text(path, "a run's metrics.json")  # unreadable or binary: named with the path (and line)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, exc.lineno, f"invalid JSON: {exc.msg}") from None
    if not isinstance(doc, dict):
        raise DataFormatError(path, 1, "expected a JSON object of metrics")
    return doc


def read_config(path: Path) -> tuple[dict[str, Any], str]:

    text = read_text(path, "a run's config.yaml")
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise DataFormatError(path, None if mark is None else mark.line + 1, f"invalid YAML: {brief(exc)}") from None
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise DataFormatError(path, 1, "expected a mapping of config sections")
    return doc, text


def _has(path: Path, *names: str) -> bool:
    return all((path / n).is_file() for n in names)


def estimate_files(path: Path) -> list[Path]:
    """Estimated trajectories of a folder: ``trajectory_tum*.txt`` (TUM), else ``trajectory*.txt`` (KITTI)."""
    tum = sorted(p for p in path.glob("trajectory_tum*.txt") if p.is_file())
    if tum:
        return tum
    return sorted(p for p in path.glob("trajectory*.txt") if p.is_file())


def detect_kind(path: Path) -> str | None:
    """The kind of run in ``path`` (see the module docstring), or None when nothing there is recognizable."""
    if (path / "config.yaml").is_file():
        doc, _ = read_config(path / "config.yaml")
        for section, kind in _CONFIG_KINDS.items():
            if section in doc:
                return kind
    if _has(path, "status.txt"):
        return "localize2d"
    if _has(path, "frames.csv"):
        return "slam3d"
    if _has(path, "pairs.md") or _has(path, "merged_map.csv"):
        return "multirobot"
    if _has(path, "map.yaml", "loop_candidates.csv"):
        return "slam2d"
    if _has(path, "metrics.json") or _has(path, "config.yaml") or estimate_files(path) or any(path.glob("*.ply")):
        return "run"
    return None


def load_run(path: Path, kind: str) -> RunFolder:
    cfg, text = read_config(path / "config.yaml") if (path / "config.yaml").is_file() else (None, None)
    metrics = read_metrics(path / "metrics.json") if (path / "metrics.json").is_file() else None
    return RunFolder(path, kind, cfg, text, metrics)


def find_runs(root: str | Path) -> list[RunFolder]:
    """The runs in ``root``: ``root`` itself when it is one, then its sub-folders that are (demo's systems first in
    the order of :data:`KIND_TITLES`). Raises DataNotFoundError / InputError when there is nothing to report."""
    r = Path(root)
    if not r.exists():
        raise DataNotFoundError(f"{r}: no such run folder")
    if not r.is_dir():
        raise InputError(f"{r}: not a folder (give the --out folder of a run)")
    runs: list[RunFolder] = []
    kind = detect_kind(r)
    if kind is not None:
        runs.append(load_run(r, kind))
    subs = []
    for sub in sorted(p for p in r.iterdir() if p.is_dir() and not p.name.startswith(".")):
        k = detect_kind(sub)
        if k is not None:
            subs.append(load_run(sub, k))
    order = list(KIND_TITLES)
    runs += sorted(subs, key=lambda s: order.index(s.kind))
    if not runs:
        raise InputError(
            f"{r}: no recognizable run outputs (config.yaml, metrics.json, trajectory files or maps), nor sub-folders "
            "with any: give the --out folder of an icpslam run"
        )
    return runs


def match_stamps(a: Trajectory, b: Trajectory, tolerance: float = STAMP_TOLERANCE_S) -> tuple[IntArray, IntArray]:
    """Indices (i, j) with |stamp_a[i] - stamp_b[j]| <= tolerance (the nearest j); by index when unstamped."""
    if a.stamps is None or b.stamps is None:
        n = min(len(a), len(b))
        idx = np.arange(n, dtype=np.intp)
        return idx, idx.copy()
    sb = b.stamps
    order = np.argsort(sb, kind="stable")
    s_sorted = sb[order]
    if s_sorted.size == 0:
        return np.zeros(0, dtype=np.intp), np.zeros(0, dtype=np.intp)
    k = np.clip(np.searchsorted(s_sorted, a.stamps), 1, max(s_sorted.size - 1, 1))
    lo = np.clip(k - 1, 0, s_sorted.size - 1)
    hi = np.clip(k, 0, s_sorted.size - 1)
    pick = np.where(np.abs(s_sorted[lo] - a.stamps) <= np.abs(s_sorted[hi] - a.stamps), lo, hi)
    ok = np.abs(s_sorted[pick] - a.stamps) <= tolerance
    return np.flatnonzero(ok).astype(np.intp), order[pick[ok]].astype(np.intp)


def _sibling(est: Path, prefix: str) -> Path | None:
    p = est.with_name(prefix + est.name[len("trajectory") :])
    return p if p.is_file() else None


def trajectories(run: RunFolder) -> list[TrackedTrajectory]:
    out = []
    for est in estimate_files(run.path):
        traj = read_trajectory(est)
        if len(traj) == 0:
            continue
        gt_path, odo_path = _sibling(est, "ground_truth"), _sibling(est, "odometry")
        gt = read_trajectory(gt_path) if gt_path is not None else None
        odo = read_trajectory(odo_path) if odo_path is not None else None
        out.append(TrackedTrajectory(est, traj, gt, odo, ALIGNMENT.get(run.kind, "se3")))
    return out


def read_csv(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataFormatError(path, None, f"cannot read CSV: {brief(exc)}") from None


def loop_status(row: dict[str, str]) -> str:
    """accepted / rejected / ... of one loop-candidate row (2D: ``status``; 3D: ``verdict``)."""
    return (row.get("verdict") or row.get("status") or "").strip()


def loop_reason(row: dict[str, str]) -> str:
    """Why a candidate was rejected: the 2D gate or the 3D reason, without the numbers in brackets."""
    return (row.get("gate") or row.get("reason") or "").split(" (")[0].strip()


def _keyframe_positions(run: RunFolder, est: Trajectory) -> dict[int, FloatArray]:
    """Keyframe id -> position: 2D from keyframes_tum.txt, 3D from frames.csv's keyframe column and the trajectory."""
    kf_file = run.file("keyframes_tum.txt")
    if kf_file.is_file():
        kf = read_trajectory(kf_file)
        return {i: kf.positions[i] for i in range(len(kf))}
    out: dict[int, FloatArray] = {}
    processed = 0
    for row in read_csv(run.file("frames.csv")):
        if row.get("skipped"):
            continue
        key = (row.get("keyframe") or "").strip()
        if key and processed < len(est):
            try:
                out[int(key)] = est.positions[processed]
            except ValueError:
                raise DataFormatError(run.file("frames.csv"), None, f"keyframe {key!r} is not an integer") from None
        processed += 1
    return out


def loop_edges(run: RunFolder, est: Trajectory) -> FloatArray:
    """(E, 2, 3) the two keyframe positions of every accepted loop closure (in the estimate's frame)."""
    rows = [r for r in read_csv(run.file("loop_candidates.csv")) if loop_status(r) == "accepted"]
    if not rows:
        return np.zeros((0, 2, 3))
    kf = _keyframe_positions(run, est)
    edges = []
    for r in rows:
        try:
            a = int(r.get("current") or r.get("query") or "")
            b = int(r.get("candidate") or "")
        except ValueError:
            continue
        if a in kf and b in kf:
            edges.append([kf[a], kf[b]])
    return np.asarray(edges, dtype=float).reshape(-1, 2, 3)


def point_maps(run: RunFolder) -> list[tuple[Path, FloatArray]]:
    """(path, (N, 3) points) of every PLY point map in the folder."""

    out = []
    for p in sorted(run.path.glob("*.ply")):
        f = read_ply(p)
        if not {"x", "y", "z"} <= set(f):
            raise DataFormatError(p, None, "PLY point map without x, y, z")
        out.append((p, np.column_stack([f["x"], f["y"], f["z"]]).astype(float)))
    return out


def grid_maps(run: RunFolder) -> list[tuple[Path, Any]]:
    """(path, RosMap) of every map_server map (``*.yaml`` with an image) in the folder."""

    out = []
    for p in sorted(run.path.glob("*.yaml")):
        if p.name == "config.yaml":
            continue
        out.append((p, load_ros_map(p)))
    return out


def landmark_maps(run: RunFolder) -> dict[str, FloatArray]:
    """Merged landmark maps (``merged_map.csv``): frames method -> (L, 2) landmark positions."""
    path = run.file("merged_map.csv")
    out: dict[str, list[tuple[float, float]]] = {}
    for i, row in enumerate(read_csv(path), start=2):
        try:
            out.setdefault(row["frames"], []).append((float(row["x_m"]), float(row["y_m"])))
        except (KeyError, ValueError, TypeError):
            raise DataFormatError(path, i, "expected frames, x_m, y_m columns with numbers") from None
    return {k: np.asarray(v, dtype=float) for k, v in out.items()}
