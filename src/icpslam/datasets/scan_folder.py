"""A folder of scans (.bin, .npy, .pcd, .ply; one file per sweep, in natural name order) with optional poses.

Stamps, in order of preference: a TUM pose file's stamps, ``times.txt`` in the folder (one stamp per scan), a
``times.txt`` beside the folder with one stamp per scan (a recording laid out as ``RUN/scans/*.pcd`` with
``RUN/times.txt``, as the FAST-LIO keyframe sequences are), else ``index * period`` (these file formats store no
stamp; ``stamp_source`` says which was used).
Ground truth: ``poses=`` a KITTI (one pose per scan) or TUM file, or ``poses.txt`` / ``poses_tum.txt`` found in
the folder; poses are taken as T_world_lidar as written (no camera-frame conversion: use the KITTI reader for
KITTI's cam0 poses).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.kitti import read_times
from icpslam.datasets.lidar import FileSequence, FrameRange, LidarScan, NanPolicy, TimeUnit, natural_key
from icpslam.datasets.pointcloud import CLOUD_SUFFIXES, read_scan_file
from icpslam.datasets.registry import register_reader
from icpslam.datasets.trajectory import TrajectoryFormat, read_trajectory
from icpslam.errors import DataFormatError, DataNotFoundError, InputError

FloatArray = NDArray[np.float64]


def _scan_files(p: Path) -> list[Path]:
    return sorted((f for f in p.iterdir() if f.is_file() and f.suffix.lower() in CLOUD_SUFFIXES), key=natural_key)


def is_scan_folder(path: Path) -> bool:
    """A folder holding scan files (and not a KITTI sequence or a ROS 2 bag, which have their own readers)."""
    p = Path(path)
    if not p.is_dir() or (p / "velodyne").is_dir() or (p / "metadata.yaml").is_file():
        return False
    return any(f.suffix.lower() in CLOUD_SUFFIXES for f in p.iterdir() if f.is_file())


class ScanFolder(FileSequence):
    """The scans of one folder as :class:`LidarScan` frames.

    ``suffix`` picks one kind of file when the folder mixes them (default: the most common). ``bin_columns`` is
    the number of float32 values per point in .bin files (4 for KITTI). ``time_field`` / ``time_unit`` override
    the per-point time detection.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        start: int = 0,
        count: int | None = None,
        stride: int = 1,
        poses: str | Path | bool | None = None,
        pose_format: TrajectoryFormat = "auto",
        suffix: str | None = None,
        period: float = 0.1,
        bin_columns: int = 4,
        time_field: str | None = None,
        time_unit: TimeUnit = "auto",
        nan_policy: NanPolicy = "drop",
        warn_no_time: bool = True,
    ) -> None:
        self.dir = Path(path)
        if not self.dir.is_dir():
            raise DataNotFoundError(f"{self.dir}: no such scan folder")
        if period <= 0:
            raise InputError(f"period must be > 0 s, got {period}")
        self.name = self.dir.name
        self.source = str(self.dir)
        files = _scan_files(self.dir)
        if suffix is not None:
            want = suffix.lower() if suffix.startswith(".") else f".{suffix.lower()}"
            files = [f for f in files if f.suffix.lower() == want]
        elif files:
            kinds, counts = np.unique([f.suffix.lower() for f in files], return_counts=True)
            want = str(kinds[int(np.argmax(counts))])
            files = [f for f in files if f.suffix.lower() == want]
        if not files:
            raise DataNotFoundError(f"{self.dir}: no scan files ({' '.join(CLOUD_SUFFIXES)})")
        n_all = len(files)
        sel = FrameRange(start, count, stride).select(n_all)
        self.files = [files[i] for i in sel]
        self._ids = sel
        self._opts: dict[str, Any] = {
            "time_field": time_field,
            "time_unit": time_unit,
            "nan_policy": nan_policy,
            "bin_columns": bin_columns,
            "warn_no_time": warn_no_time,
        }

        self.pose_file: Path | None = None
        gt: FloatArray | None = None
        stamps: FloatArray | None = None
        if poses is not False:
            pf: Path | None
            if poses is None or poses is True:
                pf = next((self.dir / n for n in ("poses.txt", "poses_tum.txt") if (self.dir / n).is_file()), None)
                if pf is None and poses is True:
                    raise DataNotFoundError(f"{self.dir}: no poses.txt or poses_tum.txt")
            else:
                pf = Path(poses)
            if pf is not None:
                traj = read_trajectory(pf, pose_format)
                if len(traj) != n_all:
                    raise DataFormatError(pf, None, f"{len(traj)} poses for {n_all} scans in {self.dir}")
                self.pose_file = pf
                gt = traj.poses[sel]
                if traj.stamps is not None:
                    stamps = traj.stamps[sel]
                    self.stamp_source = f"stamps of {pf.name}"
        times_path = self.dir / "times.txt"
        if stamps is None and times_path.is_file():
            t = read_times(times_path)
            if t.shape[0] != n_all:
                raise DataFormatError(times_path, None, f"{t.shape[0]} stamps for {n_all} scans")
            stamps = t[sel]
            self.stamp_source = "times.txt"
        beside = self.dir.parent / "times.txt"
        if stamps is None and beside.is_file():
            # Beside the folder it may belong to something else: used only when it has one stamp per scan.
            t = read_times(beside)
            if t.shape[0] == n_all and np.all(np.diff(t) > 0):
                stamps = t[sel]
                self.stamp_source = f"{beside} (beside the folder)"
        if stamps is None:
            stamps = sel.astype(float) * period
            self.stamp_source = f"assumed {1 / period:g} Hz (no stamps in the folder)"
        self._stamps = stamps
        self._gt = gt

    def _load(self, i: int) -> LidarScan:
        scan = read_scan_file(self.files[i], stamp=float(self._stamps[i]), index=int(self._ids[i]), **self._opts)
        return scan if self._gt is None else scan.with_pose(self._gt[i])


@register_reader(
    "scan_folder",
    kind="lidar3d",
    matches=is_scan_folder,
    description="folder of .bin/.npy/.pcd/.ply scans, optional KITTI/TUM poses",
)
def read_scan_folder(path: str | Path, **options: Any) -> ScanFolder:
    """Open a folder of scans (see :class:`ScanFolder` for the options)."""
    return ScanFolder(path, **options)
