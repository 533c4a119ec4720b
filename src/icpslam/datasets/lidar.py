"""The common 3D LiDAR data model: one :class:`LidarScan` per sweep, one :class:`ScanSequence` per recording.

Every 3D reader (KITTI sequences, scan folders, PointCloud2 bags) and the simulator produce the same objects, so a
pipeline reads real and simulated data the same way::

    from icpslam.datasets.lidar import open_lidar

    seq = open_lidar("../shared/data/lidar3d/kitti_mini/sequences/05", count=5)
    for scan in seq:
        scan.points          # (N, 3) float64, metres, sensor frame (raw: not motion-compensated)
        scan.times           # (N,) seconds relative to scan.stamp, or None when the source has no per-point time
        scan.stamp           # seconds
        scan.T_world_lidar   # (4, 4) ground truth, or None

Conventions
- ``points`` are in the LiDAR frame (x forward, y left, z up), each point in the frame the sensor had when it
  measured that point: a moving sensor's sweep is distorted until :func:`icpslam.spatial.deskew.deskew` is applied.
- ``times[i]`` is the acquisition time of point i minus ``stamp`` (s); it may be negative when the stamp is the
  end or the middle of the sweep. ``None`` means unknown, never "all zero".
- ``T_world_lidar`` maps LiDAR points into the world frame of the sequence (for KITTI: the LiDAR frame of frame 0
  of the whole sequence), at time ``stamp``.
- ``ring`` is the laser index (0 = lowest beam) when known.
"""

from __future__ import annotations

import re
import warnings
from abc import ABC, abstractmethod
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.registry import reader_for
from icpslam.errors import DataFormatError, InputError

FloatArray = NDArray[np.float64]
NanPolicy = Literal["drop", "raise"]
TimeUnit = Literal["auto", "s", "ms", "us", "ns"]

# Field names used by common drivers, in order of preference.
INTENSITY_FIELDS = ("intensity", "reflectance", "reflectivity", "remission", "i")
TIME_FIELDS = ("t", "time", "timestamp", "offset_time", "time_stamp", "timeOffset")
RING_FIELDS = ("ring", "channel", "line", "laser_id")

ABSOLUTE_TIME_THRESHOLD_S = 2.0
_UNIT_SCALE = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


class NoPointTimeWarning(UserWarning):
    """A cloud carries no usable per-point time: it cannot be deskewed (``LidarScan.times is None``)."""


@dataclass(frozen=True)
class LidarScan:
    """One LiDAR sweep. Arrays are aligned: row i of every per-point array describes the same point."""

    points: FloatArray
    stamp: float
    index: int = 0
    times: FloatArray | None = None
    intensity: FloatArray | None = None
    ring: NDArray[np.int16] | None = None
    labels: NDArray[np.uint32] | None = None
    T_world_lidar: FloatArray | None = None
    source: str = ""
    skipped_nonfinite: int = 0
    meta: Mapping[str, Any] = field(default_factory=dict)
    raw_spinning_sweep: bool = False
    """The reader knows the points to be one turn of a spinning sensor as it recorded them, stored without
    per-point times and not motion-compensated (KITTI's HDL-64E ``.bin`` scans): their times follow from each
    point's azimuth, so MIM_SLAM's ``deskew: auto`` estimates them (:func:`icpslam.spatial.deskew.azimuth_times`).
    False for a cloud whose reader cannot tell (a PCD keyframe may already be deskewed)."""

    def __post_init__(self) -> None:
        P = self.points
        if P.ndim != 2 or P.shape[1] != 3:
            raise InputError(f"{self.source or 'scan'}: points must be (N, 3), got shape {P.shape}")
        n = P.shape[0]
        for name in ("times", "intensity", "ring", "labels"):
            arr = getattr(self, name)
            if arr is not None and arr.shape != (n,):
                raise InputError(f"{self.source or 'scan'}: {name} has shape {arr.shape}, expected ({n},)")
        if self.T_world_lidar is not None and self.T_world_lidar.shape != (4, 4):
            raise InputError(f"{self.source or 'scan'}: T_world_lidar must be 4x4")

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def has_times(self) -> bool:
        return self.times is not None

    def subset(self, keep: ArrayLike) -> LidarScan:
        """The scan restricted to ``keep`` (boolean mask or index array), every per-point array alike."""
        k = np.asarray(keep)

        def take(a: Any) -> Any:
            return None if a is None else a[k]

        return replace(
            self,
            points=self.points[k],
            times=take(self.times),
            intensity=take(self.intensity),
            ring=take(self.ring),
            labels=take(self.labels),
        )

    def with_pose(self, T_world_lidar: FloatArray | None) -> LidarScan:
        return replace(self, T_world_lidar=None if T_world_lidar is None else np.asarray(T_world_lidar, float))


@dataclass(frozen=True)
class FrameRange:
    """Which frames of a sequence to read: ``start``, then every ``stride``-th, at most ``count`` frames."""

    start: int = 0
    count: int | None = None
    stride: int = 1

    def __post_init__(self) -> None:
        if self.start < 0:
            raise InputError(f"start must be >= 0, got {self.start}")
        if self.stride < 1:
            raise InputError(f"stride must be >= 1, got {self.stride}")
        if self.count is not None and self.count < 0:
            raise InputError(f"count must be >= 0, got {self.count}")

    def select(self, n_total: int) -> NDArray[np.intp]:
        """Positions (0 .. n_total-1) selected by this range."""
        idx = np.arange(self.start, n_total, self.stride, dtype=np.intp)
        return idx if self.count is None else idx[: self.count]


class ScanSequence(ABC):
    """A recording of LiDAR sweeps, indexable and iterable, with optional ground truth.

    Subclasses list their frames once (cheap: file names or message indices) and load a frame on access.
    """

    name: str = ""
    source: str = ""

    @abstractmethod
    def __len__(self) -> int: ...

    @abstractmethod
    def _load(self, i: int) -> LidarScan: ...

    def __getitem__(self, i: int) -> LidarScan:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range for a sequence of {n} frames")
        return self._load(i % n)

    def __iter__(self) -> Iterator[LidarScan]:
        for i in range(len(self)):
            yield self._load(i)

    @property
    @abstractmethod
    def stamps(self) -> FloatArray:
        """(M,) stamps of the selected frames (s)."""

    @property
    def ground_truth(self) -> FloatArray | None:
        """(M, 4, 4) T_world_lidar of the selected frames, or None."""
        return None

    @property
    def frame_ids(self) -> NDArray[np.intp]:
        """Frame number of each selected frame in the full recording."""
        return np.arange(len(self), dtype=np.intp)


class FileSequence(ScanSequence):
    """A sequence with one file per frame: the selected ``files`` with their ``_stamps``, frame ids ``_ids`` and
    optional ground truth ``_gt``, all set by the subclass's constructor."""

    files: list[Path]
    _stamps: FloatArray
    _ids: NDArray[np.intp]
    _gt: FloatArray | None

    def __len__(self) -> int:
        return len(self.files)

    @property
    def stamps(self) -> FloatArray:
        return self._stamps

    @property
    def ground_truth(self) -> FloatArray | None:
        return self._gt

    @property
    def frame_ids(self) -> NDArray[np.intp]:
        return self._ids


# --------------------------------------------------------------------------------------------------- fields


def _find_field(names: list[str], candidates: tuple[str, ...]) -> str | None:
    low = {n.lower(): n for n in names}
    for c in candidates:
        if c.lower() in low:
            return low[c.lower()]
    return None


def point_times_seconds(
    name: str,
    values: ArrayLike,
    stamp: float | None,
    unit: TimeUnit = "auto",
    source: str = "",
) -> FloatArray | None:
    """Per-point times (s, relative to ``stamp``) from a raw time field, or None when the field is unusable.

    Units (``unit="auto"``): integer fields are nanoseconds (Ouster ``t``, Livox ``offset_time``); float fields are
    seconds unless their spread only makes sense in ms/us/ns (a sweep lasts 1 ms to 2 s). Values whose median exceeds
    2 s once converted are absolute times (so absolute clocks that start below 2 s are misread): the stamp is
    subtracted (or, when the stamp is on another clock, the first point's time, with a warning). A constant field
    (all zero, a driver that does not fill it) yields None.
    """
    v = np.asarray(values)
    if v.size == 0:
        return np.zeros(0)
    raw = v.astype(np.float64)
    finite = np.isfinite(raw)
    if not np.any(finite):
        return None
    span = float(raw[finite].max() - raw[finite].min())
    if span == 0.0 and v.size > 1:
        warnings.warn(
            NoPointTimeWarning(
                f"{source}: per-point time field {name!r} is constant ({raw[finite][0]:g}): treated as absent, "
                "the cloud cannot be deskewed"
            ),
            stacklevel=3,
        )
        return None
    if unit == "auto":
        if np.issubdtype(v.dtype, np.integer):
            unit = "ns"
        else:
            unit = "s"
            candidates: tuple[TimeUnit, ...] = ("s", "ms", "us", "ns")
            for u in candidates:
                if 1e-3 <= span * _UNIT_SCALE[u] <= 2.0:
                    unit = u
                    break
    t = raw * _UNIT_SCALE[unit]
    # An offset within a sweep never exceeds 2 s, so larger values are absolute times.
    med = float(np.median(t[finite]))
    if abs(med) > ABSOLUTE_TIME_THRESHOLD_S:
        # Integers like uint64 ns since the epoch lose precision as float64 (~256 ns): subtract in integers.
        if stamp is not None and abs(med - stamp) < 3600.0:
            if np.issubdtype(v.dtype, np.integer) and unit == "ns":
                t = (v.astype(np.int64) - np.int64(round(stamp * 1e9))).astype(np.float64) * 1e-9
            else:
                t = t - stamp
        else:
            warnings.warn(
                NoPointTimeWarning(
                    f"{source}: absolute per-point times in {name!r} are far from the stamp "
                    f"({med:.3f} s vs {stamp}): made relative to the first point instead"
                ),
                stacklevel=3,
            )
            t = t - float(np.min(t[finite]))
    return t


def scan_from_fields(
    fields: Mapping[str, NDArray[Any]],
    *,
    source: str,
    stamp: float,
    index: int = 0,
    time_field: str | None = None,
    time_unit: TimeUnit = "auto",
    nan_policy: NanPolicy = "drop",
    T_world_lidar: FloatArray | None = None,
    warn_no_time: bool = True,
    meta: Mapping[str, Any] | None = None,
) -> LidarScan:
    """Build a :class:`LidarScan` from named per-point arrays (x, y, z and optional intensity/time/ring fields).

    Non-finite points are dropped and counted in ``skipped_nonfinite`` (``nan_policy="drop"``) or raise a
    :class:`DataFormatError` naming ``source`` (``"raise"``).
    """
    names = list(fields)
    low = {n.lower(): n for n in names}
    missing = [a for a in ("x", "y", "z") if a not in low]
    if missing:
        raise DataFormatError(source, None, f"no {'/'.join(missing)} field; fields are {names}")
    P = np.column_stack([np.asarray(fields[low[a]], dtype=np.float64).reshape(-1) for a in ("x", "y", "z")])
    n = P.shape[0]

    def col(name: str | None) -> NDArray[Any] | None:
        if name is None:
            return None
        a = np.asarray(fields[name]).reshape(n, -1)[:, 0]
        return a

    inten_name = _find_field(names, INTENSITY_FIELDS)
    intensity = col(inten_name)
    ring_name = _find_field(names, RING_FIELDS)
    ring = col(ring_name)
    if time_field is not None and time_field not in fields:
        raise DataFormatError(source, None, f"no time field {time_field!r}; fields are {names}")
    tname = time_field or _find_field(names, TIME_FIELDS)
    times: FloatArray | None = None
    if tname is not None:
        raw = col(tname)
        assert raw is not None
        times = point_times_seconds(tname, raw, stamp, time_unit, source)
    elif warn_no_time:
        warnings.warn(
            NoPointTimeWarning(
                f"{source}: no per-point time field (looked for {', '.join(TIME_FIELDS)}; fields are {names}): "
                "this cloud cannot be deskewed"
            ),
            stacklevel=2,
        )
    ok = np.all(np.isfinite(P), axis=1)
    skipped = int(n - np.count_nonzero(ok))
    if skipped:
        if nan_policy == "raise":
            first = int(np.flatnonzero(~ok)[0])
            raise DataFormatError(source, None, f"{skipped} of {n} points are NaN/inf (first: point {first})")
    arrays: dict[str, Any] = {
        "times": times,
        "intensity": None if intensity is None else intensity.astype(np.float64),
        "ring": None if ring is None else ring.astype(np.int16),
    }
    if skipped:
        P = P[ok]
        arrays = {k: (None if a is None else a[ok]) for k, a in arrays.items()}
    return LidarScan(
        points=P,
        stamp=float(stamp),
        index=index,
        times=arrays["times"],
        intensity=arrays["intensity"],
        ring=arrays["ring"],
        T_world_lidar=T_world_lidar,
        source=source,
        skipped_nonfinite=skipped,
        meta=dict(meta or {}),
    )


def natural_key(path: Path) -> tuple[Any, ...]:
    """Sort key that orders ``scan_2`` before ``scan_10`` (numbers compared as numbers)."""
    parts = re.split(r"(\d+)", path.name)
    return tuple(int(p) if p.isdigit() else p.lower() for p in parts)


def open_lidar(path: str | Path, reader: str | None = None, **options: Any) -> ScanSequence:
    """Open a 3D LiDAR recording: a KITTI sequence, a folder of scans or a ROS 1 / ROS 2 bag.

    The reader is chosen from the path (``reader`` forces one: ``kitti``, ``scan_folder``, ``rosbag``); options
    go to it (``start``, ``count``, ``stride``, ``poses``, ``topic``, ...).
    """
    info = reader_for(path, kind="lidar3d", name=reader)
    seq = info.func(path, **options)
    assert isinstance(seq, ScanSequence)
    return seq
