"""The 2D laser data types every reader returns and the 2D SLAM pipeline consumes.

Frames follow the lab service-robot paper (Fig. 4): ``laser`` (the scanner), ``base_link`` (the robot), ``odom``
(where wheel odometry integrates) and ``map`` / world. Poses are (x, y, theta) vectors; ``T_a_b`` maps frame b
into frame a (see :mod:`icpslam.geometry.se2`).

- :class:`LaserScan`: one scan with its beam geometry, raw ranges, validity mask, range limits, the odometry
  pose ``T_odom_base`` at the scan stamp, the mounting pose ``T_base_laser``, optional intensities and ground
  truth ``T_world_base``; converts its returns to points in the laser, base and world frames (the paper's
  eqs 8-10 applied twice: laser -> base -> world).
- :class:`PoseSeries`: stamped poses (odometry, ground truth) with interpolation at arbitrary stamps.
- :class:`ReadReport`: what a reader read, skipped and dropped, and why (never silent).
- :class:`Laser2DLog`: a whole log: scans, odometry and ground-truth streams, parameters, report.

Range conventions (the same for every reader): a beam is a usable return iff its range is finite and
``range_min <= r < range_max``. A reading ``r >= range_max`` (including +inf) is a *no-return* (max-range
reading): it carries no hit but says the beam travelled freely, which the occupancy grid uses up to a cap.
NaN, negative, zero and below-``range_min`` readings are invalid and ignored (a zero range is no return at the
sensor's origin but a driver's "no measurement"). (REP 117 counts ``r == range_max`` as
valid; CARMEN logs store no-returns as the maximum value itself, so the boundary is excluded here.)
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.registry import reader_for
from icpslam.errors import InputError
from icpslam.geometry import se2

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

BAD_RANGE_POLICIES = ("mask", "error")


def classify_ranges(
    ranges: ArrayLike, range_min: float, range_max: float
) -> tuple[BoolArray, BoolArray, dict[str, int]]:
    """(valid, no_return, counts) for raw ranges under the module's range conventions.

    ``counts`` has the number of beams per class: ``valid``, ``no_return``, ``nan``, ``negative`` (< 0 or -inf)
    and ``below_min`` (0 <= r < range_min, and r == 0 whatever range_min).
    """
    r = np.asarray(ranges, dtype=float)
    nan = np.isnan(r)
    negative = r < 0.0
    no_return = r >= range_max  # +inf included; NaN compares False
    below = (r >= 0.0) & ((r < range_min) | (r == 0.0))
    valid = ~(nan | negative | no_return | below)
    counts = {
        "valid": int(valid.sum()),
        "no_return": int(no_return.sum()),
        "nan": int(nan.sum()),
        "negative": int(negative.sum()),
        "below_min": int(below.sum()),
    }
    return valid, no_return, counts


def _pose3(value: ArrayLike | None, name: str) -> FloatArray | None:
    if value is None:
        return None
    p = np.asarray(value, dtype=float)
    if p.shape == (3, 3):
        p = se2.to_xytheta(p)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"{name} must be a finite (x, y, theta) pose or a 3x3 matrix, got {p!r}")
    return p


@dataclass(frozen=True, eq=False)
class LaserScan:
    """One 2D laser scan.

    Attributes:
        stamp: acquisition time (s); for bags the message header stamp, for CARMEN the ipc timestamp.
        angle_min: bearing of beam 0 in the laser frame (rad, counter-clockwise, 0 = laser x axis).
        angle_increment: bearing step between consecutive beams (rad; negative for clockwise scanners).
        ranges: (B,) raw ranges as delivered (m), NaN / inf kept.
        valid: (B,) usable returns (see the module's range conventions, plus any reader-specific flags).
        range_min, range_max: the range limits used to classify the readings (m).
        odom_pose: T_odom_base at ``stamp`` as (x, y, theta), or None when the source has no odometry.
        T_base_laser: the laser's mounting pose in the base frame (x, y, theta); zeros = laser at base origin.
        intensities: (B,) intensities / remissions, or None.
        true_pose: ground-truth T_world_base at ``stamp`` (simulation, TRUEPOS), or None.
        seq: index of the scan in its source (line or message order, before any drop).
        frame_id: the laser's frame name.
    """

    stamp: float
    angle_min: float
    angle_increment: float
    ranges: FloatArray
    valid: BoolArray
    range_min: float
    range_max: float
    odom_pose: FloatArray | None = None
    T_base_laser: FloatArray = field(default_factory=lambda: np.zeros(3))
    intensities: FloatArray | None = None
    true_pose: FloatArray | None = None
    seq: int = 0
    frame_id: str = "laser"

    def __post_init__(self) -> None:
        r = np.asarray(self.ranges, dtype=float)
        v = np.asarray(self.valid, dtype=bool)
        if r.ndim != 1 or v.shape != r.shape:
            raise InputError(f"ranges (B,) and valid (B,) must match, got {r.shape} and {v.shape}")
        if not (np.isfinite(self.angle_min) and np.isfinite(self.angle_increment) and self.angle_increment != 0):
            raise InputError("angle_min must be finite and angle_increment finite and non-zero")
        if not (0.0 <= self.range_min < self.range_max):
            raise InputError(f"need 0 <= range_min < range_max, got {self.range_min}, {self.range_max}")
        object.__setattr__(self, "ranges", r)
        object.__setattr__(self, "valid", v)
        object.__setattr__(self, "odom_pose", _pose3(self.odom_pose, "odom_pose"))
        object.__setattr__(self, "true_pose", _pose3(self.true_pose, "true_pose"))
        tbl = _pose3(self.T_base_laser, "T_base_laser")
        object.__setattr__(self, "T_base_laser", tbl if tbl is not None else np.zeros(3))
        if self.intensities is not None:
            it = np.asarray(self.intensities, dtype=float)
            if it.shape != r.shape:
                raise InputError(f"intensities shape {it.shape} differs from ranges {r.shape}")
            object.__setattr__(self, "intensities", it)

    @classmethod
    def from_ranges(
        cls,
        stamp: float,
        ranges: ArrayLike,
        angle_min: float,
        angle_increment: float,
        range_min: float,
        range_max: float,
        **kwargs: Any,
    ) -> LaserScan:
        """A scan whose validity mask follows the module's range conventions."""
        r = np.asarray(ranges, dtype=float)
        valid, _, _ = classify_ranges(r, range_min, range_max)
        return cls(stamp, angle_min, angle_increment, r, valid, range_min, range_max, **kwargs)

    @property
    def count(self) -> int:
        """Number of beams."""
        return int(self.ranges.shape[0])

    @property
    def angles(self) -> FloatArray:
        """(B,) bearing of every beam in the laser frame (rad)."""
        return self.angle_min + self.angle_increment * np.arange(self.count, dtype=np.float64)

    @property
    def angle_max(self) -> float:
        """Bearing of the last beam (rad)."""
        return float(self.angle_min + self.angle_increment * (self.count - 1))

    @property
    def no_return(self) -> BoolArray:
        """(B,) max-range readings: no hit, free space along the beam (r >= range_max, +inf)."""
        return self.ranges >= self.range_max

    @property
    def T_base_laser_matrix(self) -> FloatArray:
        return se2.from_xytheta(self.T_base_laser)

    def points_sensor(self) -> FloatArray:
        """Valid returns as (N, 2) points in the laser frame, in beam order."""
        r = self.ranges[self.valid]
        a = self.angles[self.valid]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])

    def points_base(self) -> FloatArray:
        """Valid returns in the base_link frame: p_base = R_l p_laser + t_l (paper eqs 8-10)."""
        return se2.transform_points(self.T_base_laser_matrix, self.points_sensor())

    def points_world(self, T_world_base: ArrayLike | None = None) -> FloatArray:
        """Valid returns in the world frame of ``T_world_base`` ((x, y, theta) or 3x3).

        Without a pose the odometry pose is used, which gives the points in the odom frame.
        """
        pose = self._base_pose(T_world_base)
        return se2.transform_points(se2.from_xytheta(pose) @ self.T_base_laser_matrix, self.points_sensor())

    def sensor_pose(self, T_world_base: ArrayLike | None = None) -> FloatArray:
        """T_world_laser = T_world_base T_base_laser as (x, y, theta) (odometry pose when none is given)."""
        return se2.compose_poses(self._base_pose(T_world_base), self.T_base_laser)

    def _base_pose(self, T_world_base: ArrayLike | None) -> FloatArray:
        if T_world_base is None:
            if self.odom_pose is None:
                raise InputError(f"scan {self.seq} at {self.stamp}: no pose given and no odometry pose")
            return self.odom_pose
        pose = _pose3(T_world_base, "T_world_base")
        assert pose is not None
        return pose


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Stamped SE(2) poses (N,) + (N, 3), e.g. odometry T_odom_base or ground truth T_world_base."""

    stamps: FloatArray
    poses: FloatArray
    frame_id: str = ""
    child_frame_id: str = ""

    def __post_init__(self) -> None:
        t = np.asarray(self.stamps, dtype=float).reshape(-1)
        p = np.asarray(self.poses, dtype=float).reshape(-1, 3)
        if t.shape[0] != p.shape[0]:
            raise InputError(f"PoseSeries needs as many stamps as poses, got {t.shape[0]} and {p.shape[0]}")
        object.__setattr__(self, "stamps", t)
        object.__setattr__(self, "poses", p)

    def __len__(self) -> int:
        return int(self.stamps.shape[0])

    def sorted(self) -> PoseSeries:
        """The series in stamp order (stable: equal stamps keep their order)."""
        order = np.argsort(self.stamps, kind="stable")
        return PoseSeries(self.stamps[order], self.poses[order], self.frame_id, self.child_frame_id)

    def interpolate(
        self, stamps: ArrayLike, max_gap: float = np.inf, tolerance: float = 1e-9
    ) -> tuple[FloatArray, NDArray[np.int8]]:
        """Poses at ``stamps``: linear in position, shortest arc in heading, between the bracketing samples.

        Returns (poses (K, 3), status (K,)) with status 0 = ok, -1 = before the first sample, +1 = after the last,
        2 = the bracketing samples are more than ``max_gap`` s apart. Stamps within ``tolerance`` of the first or
        last sample take that sample. Poses are NaN where status != 0.
        """
        s = self.sorted() if np.any(np.diff(self.stamps) < 0) else self
        q = np.asarray(stamps, dtype=float).reshape(-1)
        out = np.full((q.shape[0], 3), np.nan)
        status = np.zeros(q.shape[0], dtype=np.int8)
        n = len(s)
        if n == 0:
            status[:] = -1
            return out, status
        t = s.stamps
        qc = np.where(np.abs(q - t[0]) <= tolerance, t[0], q)
        qc = np.where(np.abs(qc - t[-1]) <= tolerance, t[-1], qc)
        status[qc < t[0]] = -1
        status[qc > t[-1]] = 1
        inside = status == 0
        hi = np.searchsorted(t, qc[inside], side="left")  # first sample with t >= q
        hi = np.clip(hi, 0, n - 1)
        exact = t[hi] == qc[inside]
        lo = np.where(exact, hi, np.maximum(hi - 1, 0))
        gap = t[hi] - t[lo]
        with np.errstate(divide="ignore", invalid="ignore"):
            alpha = np.where(gap > 0, (qc[inside] - t[lo]) / np.where(gap > 0, gap, 1.0), 0.0)
        res = se2.interpolate(s.poses[lo], s.poses[hi], alpha)
        res[exact] = s.poses[hi[exact]]  # a sample at the very stamp is returned bit for bit
        too_far = (gap > max_gap) & ~exact
        st = np.where(too_far, 2, 0).astype(np.int8)
        res[too_far] = np.nan
        out[inside] = res
        status[inside] = st
        return out, status


@dataclass
class ReadReport:
    """What a reader did: counts per message type, unknown types, ignored lines, dropped scans, beam classes."""

    path: str
    format: str
    counts: Counter[str] = field(default_factory=Counter)
    unknown: Counter[str] = field(default_factory=Counter)
    ignored: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    beams: Counter[str] = field(default_factory=Counter)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """A few human-readable lines (what the CLI prints and logs)."""
        lines = [f"{self.path} ({self.format})"]
        if self.counts:
            lines.append("  read: " + ", ".join(f"{k} {v}" for k, v in sorted(self.counts.items())))
        if self.unknown:
            lines.append(
                f"  unknown line types skipped ({sum(self.unknown.values())}): "
                + ", ".join(f"{k} {v}" for k, v in sorted(self.unknown.items()))
            )
        if self.ignored:
            lines.append("  ignored: " + ", ".join(f"{k} {v}" for k, v in sorted(self.ignored.items())))
        if self.dropped:
            lines.append(
                f"  scans dropped ({sum(self.dropped.values())}): "
                + ", ".join(f"{k} {v}" for k, v in sorted(self.dropped.items()))
            )
        beams = {k: v for k, v in self.beams.items() if v}
        if beams:
            lines.append("  beams: " + ", ".join(f"{k} {v}" for k, v in sorted(beams.items())))
        lines.extend(f"  note: {n}" for n in self.notes)
        return "\n".join(lines)

    def to_metrics(self, prefix: str = "read") -> dict[str, int]:
        """Flat counters for metrics.json (``read_count_FLASER``, ``read_dropped_no_odometry`` ...)."""
        out: dict[str, int] = {}
        for name, ctr in (
            ("count", self.counts),
            ("unknown", self.unknown),
            ("ignored", self.ignored),
            ("dropped", self.dropped),
            ("beams", self.beams),
        ):
            for k, v in ctr.items():
                out[f"{prefix}_{name}_{k}"] = int(v)
        return out


@dataclass
class Laser2DLog:
    """A whole 2D laser log: scans in source order, odometry / ground-truth streams, parameters, report.

    ``logged_poses`` is format-specific: for CARMEN, the laser pose field of each scan line (x y theta), which
    in a *corrected* log (e.g. a SLAM output) holds the corrected laser pose T_world_laser.
    """

    scans: list[LaserScan]
    report: ReadReport
    odometry: PoseSeries | None = None
    ground_truth: PoseSeries | None = None
    params: dict[str, str] = field(default_factory=dict)
    logged_poses: FloatArray | None = None

    def __len__(self) -> int:
        return len(self.scans)

    @property
    def stamps(self) -> FloatArray:
        return np.array([s.stamp for s in self.scans], dtype=float)

    def select(self, start: int = 0, count: int | None = None, stride: int = 1) -> Laser2DLog:
        """The scans ``start``, ``start + stride``, ... (at most ``count`` of them), in file order; the odometry
        and ground-truth streams are kept whole (they are looked up by stamp). The whole log when nothing is
        selected away."""
        if start < 0 or stride < 1 or (count is not None and count < 1):
            raise InputError(
                f"scan selection needs start >= 0, stride >= 1, count >= 1 (got {start}, {stride}, {count})"
            )
        if start == 0 and stride == 1 and (count is None or count >= len(self.scans)):
            return self
        stop = None if count is None else start + count * stride
        keep = range(len(self.scans))[start:stop:stride]
        logged = None if self.logged_poses is None else self.logged_poses[start:stop:stride]
        return Laser2DLog(
            [self.scans[i] for i in keep], self.report, self.odometry, self.ground_truth, self.params, logged
        )

    def odom_poses(self) -> FloatArray:
        """(N, 3) odometry pose of every scan (NaN rows where a scan has none)."""
        return np.array(
            [s.odom_pose if s.odom_pose is not None else (np.nan, np.nan, np.nan) for s in self.scans],
            dtype=float,
        ).reshape(-1, 3)

    def true_poses(self) -> FloatArray:
        """(N, 3) ground-truth pose of every scan (NaN rows where a scan has none)."""
        return np.array(
            [s.true_pose if s.true_pose is not None else (np.nan, np.nan, np.nan) for s in self.scans],
            dtype=float,
        ).reshape(-1, 3)


def load_laser2d(path: str | Path, reader: str | None = None, **options: Any) -> Laser2DLog:
    """Read any supported 2D laser log (CARMEN text, ROS 1 / ROS 2 bag), the reader chosen from the path."""
    info = reader_for(path, kind="laser2d", name=reader)
    result = info.func(path, **options)
    assert isinstance(result, Laser2DLog)
    return result


def stack_ranges(scans: Sequence[LaserScan]) -> FloatArray:
    """(N, B) ranges of scans that all have B beams (raises InputError otherwise)."""
    counts = {s.count for s in scans}
    if len(counts) > 1:
        raise InputError(f"scans have different beam counts: {sorted(counts)}")
    return np.array([s.ranges for s in scans], dtype=float)
