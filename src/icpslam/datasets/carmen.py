"""CARMEN log files (``.clf``, ``.log``, optionally ``.bz2`` / ``.gz``): streaming reader and atomic writer.

One message per line, ``TYPE fields... ipc_timestamp hostname logger_timestamp``. Read here:

- ``FLASER n r1..rn x y theta odom_x odom_y odom_theta ts host logger`` (front laser; ``RLASER`` = rear):
  x y theta is the laser pose as logged (corrected in a corrected log), odom_* the raw robot odometry. FLASER
  carries no field of view: it comes from the options, else PARAM ``laser_front_laser_fov``, else the beam-count
  convention (180 -> 1 deg steps, 360/361 -> 0.5 deg, over 180 deg, first beam at -fov/2).
- ``ROBOTLASER1 type start_angle fov resolution max_range accuracy remission_mode n r1..rn m i1..im
  laser_x laser_y laser_theta robot_x robot_y robot_theta tv rv forward_safety side_safety turn_axis ts host
  logger`` (``ROBOTLASER2`` = rear): its own geometry, and the laser offset as laser pose vs robot pose.
- ``RAWLASER1..4 type start_angle fov resolution max_range accuracy remission_mode n r.. m i.. ts host logger``:
  no pose; the odometry pose is interpolated from the ODOM lines at the scan stamp.
- ``ODOM x y theta tv rv accel ts host logger``, ``TRUEPOS true_x true_y true_theta odom_x odom_y odom_theta ts
  host logger``, ``PARAM name value ts host logger`` (laser offsets, fov, max range).

Every other line type (SYNC, NMEA-GGA, ...) is counted in the report as unknown and skipped, never fatal. The
file is read as a stream (constant memory in :func:`iter_carmen`); a malformed line raises
:class:`DataFormatError` with the file, the line number and what was expected. Scans keep file order (the Intel
log's timestamps go backwards 631 times).
"""

from __future__ import annotations

import bz2
import gzip
import math
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import numpy as np

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.laserscan import (
    FloatArray,
    Laser2DLog,
    LaserScan,
    PoseSeries,
    ReadReport,
    classify_ranges,
)
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, InputError
from icpslam.geometry import se2
from icpslam.inputs import is_float, iter_lines
from icpslam.outputs import atomic_open

CARMEN_DEFAULT_RANGE_MAX = 80.0  # SICK LMS 2xx maximum range (m); Intel logs no-returns as 81.83
# Largest coordinate (m) taken as a pose: UTM northings stay below 1e7 m; a pose beyond 1e8 m is a corrupt field,
# which would otherwise overflow the trigonometry and the map's extent far downstream.
MAX_COORDINATE = 1e8
LASER_TYPES = {
    "FLASER": "front",
    "RLASER": "rear",
    "ROBOTLASER1": "front",
    "ROBOTLASER2": "rear",
    "RAWLASER1": "raw1",
    "RAWLASER2": "raw2",
    "RAWLASER3": "raw3",
    "RAWLASER4": "raw4",
}
OTHER_TYPES = ("ODOM", "TRUEPOS", "PARAM")
RANGE_MIN_PARAM = "icpslam_laser_range_min"  # CARMEN lines carry no minimum range: written as a PARAM


class CarmenReadOptions(Config):
    """How to turn a CARMEN log into scans."""

    laser: Literal["auto", "front", "rear", "raw1", "raw2", "raw3", "raw4"] = cfield(
        "auto",
        "Which laser becomes scans: front (FLASER, ROBOTLASER1), rear (RLASER, ROBOTLASER2), rawN (RAWLASERn); "
        "auto = the laser of the first laser line. Lines of other lasers are counted as ignored",
    )
    range_max: float | None = cfield(
        None,
        "Readings at or beyond this are no-returns (max-range readings). Default: the line's own maximum "
        "range (ROBOTLASER/RAWLASER), else PARAM robot_front_laser_max, else 80 m",
        "m",
        gt=0,
    )
    range_min: float | None = cfield(
        None,
        "Readings below this are invalid; default PARAM icpslam_laser_range_min (written by icpslam), else 0",
        "m",
        ge=0,
    )
    fov_deg: float | None = cfield(
        None,
        "Field of view of FLASER/RLASER lines (they carry none); default from PARAM or beam count",
        "deg",
        gt=0,
        le=360,
    )
    angle_min_deg: float | None = cfield(
        None, "Bearing of the first FLASER/RLASER beam; default -fov/2", "deg", ge=-360, le=360
    )
    bad_ranges: Literal["mask", "error"] = cfield(
        "mask", "NaN / negative ranges: mask them (counted in the report) or raise DataFormatError"
    )
    max_odometry_gap: float = cfield(
        1.0, "Largest ODOM/TRUEPOS spacing to interpolate across (RAWLASER odometry, ground truth)", "s", gt=0
    )
    saturation_fraction: float = cfield(
        0.001,
        "A log that declares no maximum range (FLASER/RLASER without PARAM, range_max not given) and whose largest "
        "reading repeats exactly on at least this fraction of the beams (and at least 20 times) stores its "
        "no-returns as that value (the ACES log writes 50.0): those readings become no-returns (free space along "
        "the beam, no endpoint). 0 disables",
        "-",
        ge=0,
        le=1,
    )


# --------------------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True, eq=False)
class CarmenLaser:
    """A laser line, geometry resolved except for FLASER/RLASER field of view (``fov`` None)."""

    kind: str
    lineno: int
    stamp: float
    ranges: FloatArray
    remissions: FloatArray | None
    start_angle: float | None  # rad; None for FLASER/RLASER
    fov: float | None  # rad
    resolution: float | None  # rad
    max_range: float | None  # m
    laser_pose: FloatArray | None  # laser pose as logged (x, y, theta)
    odom_pose: FloatArray | None  # robot (base) odometry pose


@dataclass(frozen=True, eq=False)
class CarmenOdom:
    lineno: int
    stamp: float
    pose: FloatArray
    velocity: FloatArray  # tv (m/s), rv (rad/s), accel (m/s^2)


@dataclass(frozen=True, eq=False)
class CarmenTruePos:
    lineno: int
    stamp: float
    true_pose: FloatArray
    odom_pose: FloatArray


@dataclass(frozen=True)
class CarmenParam:
    lineno: int
    name: str
    value: str


CarmenRecord = CarmenLaser | CarmenOdom | CarmenTruePos | CarmenParam


@dataclass
class _Line:
    path: Path
    lineno: int
    kind: str
    tokens: list[str]

    def fail(self, what: str) -> DataFormatError:
        return DataFormatError(self.path, self.lineno, f"{self.kind}: {what}")

    def need(self, count: int, layout: str) -> None:
        if len(self.tokens) < count:
            raise self.fail(f"expected at least {count} fields ({layout}), found {len(self.tokens)}")

    def floats(self, start: int, stop: int, what: str) -> FloatArray:
        try:
            return np.array(self.tokens[start:stop], dtype=np.float64)
        except ValueError:
            bad = next(t for t in self.tokens[start:stop] if not is_float(t))
            raise self.fail(f"expected numbers for {what}, found {bad!r}") from None

    def finite(self, start: int, stop: int, what: str, bound: float = math.inf) -> FloatArray:
        """Numbers that must be finite (and at most ``bound`` in magnitude): poses, stamps, geometry."""
        v = self.floats(start, stop, what)
        bad = np.flatnonzero(~(np.abs(v) <= bound))
        if bad.size:
            k = int(bad[0])
            limit = "" if math.isinf(bound) else f" (at most {bound:g} in magnitude)"
            raise self.fail(f"{what}: field {start + k} is {self.tokens[start + k]!r}, expected a finite number{limit}")
        return v

    def trailer(self, end: int, layout: str) -> None:
        """The line ends at field ``end`` (just after its ipc_timestamp), or two fields later (hostname,
        logger_timestamp): anything else means a count field disagrees with the data, which would shift every
        field after it."""
        extra = len(self.tokens) - end
        if extra not in (0, 2):
            raise self.fail(
                f"{len(self.tokens)} fields, expected {end} or {end + 2} ({layout} [ipc_hostname logger_timestamp]):"
                " a count field disagrees with the data"
            )

    def integer(self, index: int, what: str, minimum: int = 0) -> int:
        try:
            value = int(self.tokens[index])
        except (ValueError, IndexError):
            got = self.tokens[index] if index < len(self.tokens) else "end of line"
            raise self.fail(f"expected an integer {what}, found {got!r}") from None
        if value < minimum:
            raise self.fail(f"{what} must be >= {minimum}, found {value}")
        return value

    def stamp(self, index: int) -> float:
        return float(self.finite(index, index + 1, "ipc_timestamp")[0])

    def poses(self, start: int, stop: int, what: str) -> FloatArray:
        return self.finite(start, stop, what, MAX_COORDINATE)


# Parameters that shape the scans, by the end of their name: each must be a number within (lo, hi] (a negative
# field of view would mirror every scan, a zero one collapse it onto one bearing).
_PARAM_BOUNDS: dict[str, tuple[float, float, str]] = {
    "_laser_fov": (0.0, 360.0, "a field of view in degrees, in (0, 360]"),
    "_laser_max": (0.0, math.inf, "a maximum range in metres, above 0"),
    "_laser_max_range": (0.0, math.inf, "a maximum range in metres, above 0"),
    RANGE_MIN_PARAM: (-1e-300, math.inf, "a minimum range in metres, at least 0"),
}


def _check_param(ln: _Line) -> None:
    name = ln.tokens[1]
    rule = next((r for end, r in _PARAM_BOUNDS.items() if name.endswith(end)), None)
    if rule is None:
        return
    lo, hi, what = rule
    value = float(ln.finite(2, 3, f"PARAM {name}")[0])
    if not lo < value <= hi:
        raise ln.fail(f"{name} = {value:g}: expected {what}")


def _parse_laser(ln: _Line) -> CarmenLaser:
    kind = ln.kind
    if kind in ("FLASER", "RLASER"):
        n = ln.integer(1, "number of readings", minimum=1)
        ln.need(2 + n + 7, f"type, count, {n} ranges, x y theta, odom_x odom_y odom_theta, ipc_timestamp")
        ln.trailer(2 + n + 7, f"type, count, {n} ranges, x y theta, odom_x odom_y odom_theta, ipc_timestamp")
        ranges = ln.floats(2, 2 + n, "ranges")
        poses = ln.poses(2 + n, 8 + n, "the laser and odometry poses")
        return CarmenLaser(kind, ln.lineno, ln.stamp(8 + n), ranges, None, None, None, None, None, poses[:3], poses[3:])
    # ROBOTLASERn / RAWLASERn share the geometry header
    ln.need(9, "type, laser_type, start_angle, fov, resolution, max_range, accuracy, remission_mode, count")
    head = ln.finite(2, 8, "the laser geometry")
    n = ln.integer(8, "number of readings", minimum=1)
    ln.need(10 + n, f"{n} ranges and the number of remissions")
    ranges = ln.floats(9, 9 + n, "ranges")
    m = ln.integer(9 + n, "number of remissions")
    rem_stop = 10 + n + m
    ln.need(rem_stop, f"{m} remissions")
    remissions = ln.floats(10 + n, rem_stop, "remissions") if m else None
    if remissions is not None and m != n:
        remissions = None  # a remission count that differs from the beams cannot be attached per beam
    start, fov, res, max_range = head[0], head[1], head[2], head[3]
    if not 0.0 < fov <= 2.0 * math.pi + 1e-9 or res < 0.0 or max_range < 0.0:
        raise ln.fail(
            f"field of view {fov:g} rad (expected (0, 2 pi]), resolution {res:g} rad and maximum range {max_range:g} m "
            "(expected >= 0)"
        )
    if kind.startswith("ROBOTLASER"):
        layout = "laser pose, robot pose, tv rv, safety distances, turn axis, ipc_timestamp"
        ln.need(rem_stop + 12, layout)
        ln.trailer(rem_stop + 12, f"{n} ranges, {m} remissions, {layout}")
        poses = ln.poses(rem_stop, rem_stop + 6, "the laser and robot poses")
        return CarmenLaser(
            kind, ln.lineno, ln.stamp(rem_stop + 11), ranges, remissions, start, fov, res, max_range, poses[:3],
            poses[3:],
        )  # fmt: skip
    ln.need(rem_stop + 1, "ipc_timestamp")
    ln.trailer(rem_stop + 1, f"{n} ranges, {m} remissions, ipc_timestamp")
    return CarmenLaser(kind, ln.lineno, ln.stamp(rem_stop), ranges, remissions, start, fov, res, max_range, None, None)


def iter_carmen(path: str | Path, report: ReadReport | None = None) -> Iterator[CarmenRecord]:
    """Stream the records of a CARMEN log (laser, ODOM, TRUEPOS, PARAM), counting every line in ``report``.

    Blank and ``#`` comment lines are counted as ``comment``; other line types as ``unknown`` and skipped.
    """
    p = Path(path)
    rep = report if report is not None else ReadReport(str(p), "carmen")
    for lineno, raw in iter_lines(p, "a CARMEN log"):
        tokens = raw.split()
        if not tokens or tokens[0].startswith("#"):
            rep.ignored["comment"] += 1
            continue
        kind = tokens[0]
        ln = _Line(p, lineno, kind, tokens)
        if kind in LASER_TYPES:
            rec: CarmenRecord = _parse_laser(ln)
        elif kind == "ODOM":
            ln.need(8, "x y theta tv rv accel ipc_timestamp")
            ln.trailer(8, "ODOM x y theta tv rv accel ipc_timestamp")
            v = ln.poses(1, 7, "x y theta tv rv accel")
            rec = CarmenOdom(lineno, ln.stamp(7), v[:3], v[3:])
        elif kind == "TRUEPOS":
            ln.need(8, "true_x true_y true_theta odom_x odom_y odom_theta ipc_timestamp")
            ln.trailer(8, "TRUEPOS true_x true_y true_theta odom_x odom_y odom_theta ipc_timestamp")
            v = ln.poses(1, 7, "true and odometry poses")
            rec = CarmenTruePos(lineno, ln.stamp(7), v[:3], v[3:])
        elif kind == "PARAM":
            ln.need(3, "name value")
            _check_param(ln)
            rec = CarmenParam(lineno, tokens[1], tokens[2])
        else:
            rep.unknown[kind] += 1
            continue
        rep.counts[kind] += 1
        yield rec


# --------------------------------------------------------------------------------------------------------
# Records -> scans


def flaser_geometry(n: int, fov_deg: float | None = None, angle_min_deg: float | None = None) -> tuple[float, float]:
    """(angle_min, angle_increment) in rad of an n-beam FLASER line.

    The convention for lines without a field of view: 180 deg, increment fov / n for even n (180 beams -> 1 deg)
    and fov / (n - 1) for odd n (361 beams -> 0.5 deg, both ends included), first beam at -fov / 2.
    """
    if n < 1:
        raise InputError("a laser line needs at least one reading")
    fov = math.radians(180.0 if fov_deg is None else fov_deg)
    inc = fov / n if (n % 2 == 0 or n == 1) else fov / (n - 1)
    start = -fov / 2.0 if angle_min_deg is None else math.radians(angle_min_deg)
    return start, inc


@dataclass
class _Context:
    """Parameters seen so far that shape the scans (PARAM lines normally precede the data)."""

    options: CarmenReadOptions
    params: dict[str, str] = field(default_factory=dict)
    chosen: str | None = None
    declared_range_max: bool = False
    """Some scan took its maximum range from the options, its own line or a PARAM (not the fallback)."""

    def takes(self, rec: CarmenLaser, report: ReadReport) -> bool:
        """Whether ``rec`` is a line of the chosen laser (the first laser seen, unless the options name one);
        other lasers' lines are counted as ignored."""
        side = LASER_TYPES[rec.kind]
        if self.chosen is None:
            self.chosen = side if self.options.laser == "auto" else self.options.laser
        if side != self.chosen:
            report.ignored[rec.kind] += 1
            return False
        return True

    def param_float(self, *names: str) -> float | None:
        for name in names:
            if name in self.params:
                try:
                    return float(self.params[name])
                except ValueError:
                    continue
        return None

    def mount(self, side: str) -> FloatArray:
        """T_base_laser of the front / rear laser from the PARAM offsets (rear laser faces backwards)."""
        if side == "rear":
            x = self.param_float("robot_rearlaser_offset") or 0.0
            y = self.param_float("robot_rearlaser_sideoffset") or 0.0
            th = (self.param_float("robot_rearlaser_angular_offset") or 0.0) + math.pi
        else:
            x = self.param_float("robot_frontlaser_offset") or 0.0
            y = self.param_float("robot_frontlaser_sideoffset") or 0.0
            th = self.param_float("robot_frontlaser_angular_offset") or 0.0
        return np.array([x, y, float(se2.wrap_angle(th))])


def _to_scan(rec: CarmenLaser, ctx: _Context, seq: int, report: ReadReport, path: Path) -> LaserScan:
    opts = ctx.options
    side = LASER_TYPES[rec.kind]
    n = rec.ranges.shape[0]
    if rec.start_angle is None:  # FLASER / RLASER
        fov = opts.fov_deg
        if fov is None:
            fov = ctx.param_float(f"laser_{side}_laser_fov")
        a0, inc = flaser_geometry(n, fov, opts.angle_min_deg)
        rmax_line = ctx.param_float(f"robot_{side}_laser_max", f"laser_{side}_laser_max_range")
        T_base_laser = ctx.mount(side)
        odom = rec.odom_pose
    else:
        a0, inc = float(rec.start_angle), float(rec.resolution or 0.0)
        if inc == 0.0 and n > 1 and rec.fov:
            inc = rec.fov / (n - 1)
        if inc == 0.0:
            raise DataFormatError(path, rec.lineno, f"{rec.kind}: angular resolution is 0")
        rmax_line = rec.max_range if rec.max_range and rec.max_range > 0 else None
        if rec.laser_pose is not None and rec.odom_pose is not None:  # ROBOTLASER: offset = robot^-1 laser
            T_base_laser = se2.relative_pose(rec.odom_pose, rec.laser_pose)
        else:
            T_base_laser = ctx.mount("rear" if rec.kind == "ROBOTLASER2" else "front")
        odom = rec.odom_pose
    range_max = opts.range_max or rmax_line or CARMEN_DEFAULT_RANGE_MAX
    ctx.declared_range_max |= bool(opts.range_max or rmax_line)
    range_min = opts.range_min if opts.range_min is not None else (ctx.param_float(RANGE_MIN_PARAM) or 0.0)
    if range_min >= range_max:
        raise DataFormatError(path, rec.lineno, f"range_min {range_min} >= range_max {range_max}")
    valid, _, counts = classify_ranges(rec.ranges, range_min, range_max)
    if opts.bad_ranges == "error" and (counts["nan"] or counts["negative"]):
        raise DataFormatError(
            path,
            rec.lineno,
            f"{rec.kind}: {counts['nan']} NaN and {counts['negative']} negative ranges "
            "(bad_ranges='mask' would mask and count them)",
        )
    for k, v in counts.items():
        report.beams[k] += v
    return LaserScan(
        stamp=rec.stamp,
        angle_min=a0,
        angle_increment=inc,
        ranges=rec.ranges,
        valid=valid,
        range_min=range_min,
        range_max=range_max,
        odom_pose=odom,
        T_base_laser=T_base_laser,
        intensities=rec.remissions,
        seq=seq,
        frame_id=f"{side}_laser",
    )


def _options(options: CarmenReadOptions | None, overrides: dict[str, Any]) -> CarmenReadOptions:
    base = options if options is not None else CarmenReadOptions()
    return base.replace(**overrides) if overrides else base


def iter_carmen_scans(
    path: str | Path,
    options: CarmenReadOptions | None = None,
    report: ReadReport | None = None,
    **overrides: Any,
) -> Iterator[tuple[LaserScan, FloatArray | None]]:
    """Stream (scan, logged laser pose) pairs of the chosen laser, in file order, in constant memory.

    RAWLASER scans come without odometry (``odom_pose`` None): :func:`read_carmen` interpolates it. Streaming
    sees one line at a time, so the saturation test of ``saturation_fraction`` (a whole-log statistic) is
    :func:`read_carmen`'s only.
    """
    p = Path(path)
    opts = _options(options, overrides)
    rep = report if report is not None else ReadReport(str(p), "carmen")
    ctx = _Context(opts)
    seq = 0
    for rec in iter_carmen(p, rep):
        if isinstance(rec, CarmenParam):
            ctx.params[rec.name] = rec.value
            continue
        if not isinstance(rec, CarmenLaser):
            continue
        if not ctx.takes(rec, rep):
            continue
        yield _to_scan(rec, ctx, seq, rep, p), rec.laser_pose
        seq += 1


@register_reader(
    "carmen",
    kind="laser2d",
    suffixes=(".clf", ".log", ".carmen"),
    description="CARMEN log (FLASER/RLASER, ROBOTLASER1/2, RAWLASER1-4, ODOM, TRUEPOS, PARAM)",
)
def read_carmen(path: str | Path, options: CarmenReadOptions | None = None, **overrides: Any) -> Laser2DLog:
    """Read a CARMEN log into a :class:`Laser2DLog` (scans in file order, ODOM / TRUEPOS streams, PARAMs).

    Scans without odometry on their own line (RAWLASER) get it interpolated from the ODOM lines; those outside
    the ODOM span or across a gap longer than ``max_odometry_gap`` are dropped and counted. Ground truth from
    TRUEPOS lines is interpolated at each scan stamp (None where unavailable).
    """
    p = Path(path)
    opts = _options(options, overrides)
    report = ReadReport(str(p), "carmen")
    ctx = _Context(opts)
    scans: list[LaserScan] = []
    logged: list[FloatArray | None] = []
    odo_t: list[float] = []
    odo_p: list[FloatArray] = []
    tru_t: list[float] = []
    tru_p: list[FloatArray] = []
    for rec in iter_carmen(p, report):
        if isinstance(rec, CarmenOdom):
            odo_t.append(rec.stamp)
            odo_p.append(rec.pose)
        elif isinstance(rec, CarmenTruePos):
            tru_t.append(rec.stamp)
            tru_p.append(rec.true_pose)
        elif isinstance(rec, CarmenParam):
            ctx.params[rec.name] = rec.value
        else:
            if not ctx.takes(rec, report):
                continue
            scans.append(_to_scan(rec, ctx, len(scans), report, p))
            logged.append(rec.laser_pose)

    odometry = PoseSeries(np.array(odo_t), np.array(odo_p).reshape(-1, 3), "odom", "base_link") if odo_t else None
    truth = PoseSeries(np.array(tru_t), np.array(tru_p).reshape(-1, 3), "world", "base_link") if tru_t else None

    need_odom = [i for i, s in enumerate(scans) if s.odom_pose is None]
    keep = np.ones(len(scans), dtype=bool)
    if need_odom:
        stamps = np.array([scans[i].stamp for i in need_odom])
        if odometry is None:
            poses = np.full((len(need_odom), 3), np.nan)
            status = np.full(len(need_odom), -1, dtype=np.int8)
        else:
            poses, status = odometry.interpolate(stamps, max_gap=opts.max_odometry_gap)
        for j, i in enumerate(need_odom):
            if status[j] == 0:
                scans[i] = _replace(scans[i], odom_pose=poses[j])
            else:
                keep[i] = False
                reason = {-1: "before_first_odometry", 1: "after_last_odometry", 2: "odometry_gap"}[int(status[j])]
                report.dropped[reason] += 1
    if truth is not None and scans:
        poses, status = truth.interpolate(np.array([s.stamp for s in scans]), max_gap=opts.max_odometry_gap)
        for i in range(len(scans)):
            if status[i] == 0:
                scans[i] = _replace(scans[i], true_pose=poses[i])
    if not keep.all():
        scans = [s for s, k in zip(scans, keep, strict=True) if k]
        logged = [lp for lp, k in zip(logged, keep, strict=True) if k]
    if not ctx.declared_range_max and opts.saturation_fraction > 0:
        scans = _saturated_as_no_return(scans, opts.saturation_fraction, report)
    report.counts["scans"] = len(scans)
    if scans and all(s.stamp == 0.0 for s in scans):
        report.notes.append("all scan timestamps are 0 (a log without timestamps)")
    logged_arr = None
    if logged and all(lp is not None for lp in logged):
        logged_arr = np.array(logged, dtype=float).reshape(-1, 3)
    return Laser2DLog(scans, report, odometry, truth, dict(ctx.params), logged_arr)


SATURATION_MIN_COUNT = 20  # fewer repeats of the largest reading can be chance at CARMEN's centimetre resolution


def saturation_value(scans: list[LaserScan], fraction: float) -> float | None:
    """The reading a log stores its no-returns as, or None: the largest valid reading when it repeats exactly on
    at least ``fraction`` of the valid beams (and ``SATURATION_MIN_COUNT`` times). Real returns spread over
    their values; a scanner or logger that writes a no-return as a fixed maximum piles them up on it."""
    valid = [s.ranges[s.valid] for s in scans]
    R = np.concatenate(valid) if valid else np.zeros(0)
    if R.size == 0:
        return None
    top = float(R.max())
    n = int(np.count_nonzero(R == top))
    return top if n >= max(fraction * R.size, SATURATION_MIN_COUNT) else None


def _saturated_as_no_return(scans: list[LaserScan], fraction: float, report: ReadReport) -> list[LaserScan]:
    """Scans whose readings at the log's saturation value (see :func:`saturation_value`) are no-returns: their
    ``range_max`` becomes that value, so ``r >= range_max`` classifies them (free space, no endpoint)."""
    top = saturation_value(scans, fraction)
    if top is None:
        return scans
    out = []
    moved = 0
    for s in scans:
        if top <= s.range_min:
            out.append(s)
            continue
        hit = s.valid & (s.ranges >= top)
        moved += int(hit.sum())
        out.append(_replace(s, valid=s.valid & ~hit, range_max=top))
    report.beams["valid"] -= moved
    report.beams["no_return"] += moved
    report.notes.append(
        f"readings of {top:g} m (the largest, on {moved} beams) are taken as no-returns: the log declares no "
        "maximum range and stores its no-returns as that value"
    )
    return out


def _replace(scan: LaserScan, **changes: Any) -> LaserScan:

    return replace(scan, **changes)


# --------------------------------------------------------------------------------------------------------
# Writer


def _num(value: float) -> str:
    """Shortest text that reads back to the same float64."""
    return repr(float(value))


def _fmt(values: FloatArray) -> str:
    """Shortest text that reads back to the same float64 (exact round trip)."""
    return " ".join(repr(float(v)) for v in values)


def _is_flaser_geometry(scan: LaserScan) -> bool:
    a0, inc = flaser_geometry(scan.count)
    return bool(
        abs(scan.angle_min - a0) < 1e-9
        and abs(scan.angle_increment - inc) < 1e-12
        and scan.intensities is None
        and abs(scan.T_base_laser[1]) < 1e-12
        and abs(scan.T_base_laser[2]) < 1e-12
    )


def write_carmen(
    path: str | Path,
    log: Laser2DLog,
    *,
    laser_message: Literal["auto", "FLASER", "ROBOTLASER1"] = "auto",
    hostname: str = "icpslam",
) -> Path:
    """Write ``log`` as a CARMEN log, atomically (compressed when the name ends in .bz2 / .gz).

    Laser lines are FLASER when every scan has the FLASER convention's geometry, no intensities and a
    forward-only laser offset (written as PARAM robot_frontlaser_offset), else ROBOTLASER1 (which carries its
    own geometry, maximum range and laser offset). ODOM lines come from ``log.odometry`` (tv / rv from finite
    differences), TRUEPOS lines from each scan's ground truth. Lines are in stamp order (stable: ODOM, TRUEPOS,
    then the laser line at equal stamps). Numbers are written with full precision, so reading back gives the
    same floats; +inf ranges are written as ``range_max`` (a no-return either way).
    """
    p = Path(path)
    if not log.scans:
        raise InputError("write_carmen: the log has no scans")
    if not hostname or len(hostname.split()) != 1:
        raise InputError(f"hostname must be one non-empty token, got {hostname!r}")
    for s in log.scans:
        if s.odom_pose is None:
            raise InputError(f"scan {s.seq} at {s.stamp} has no odometry pose; CARMEN laser lines need one")
    kind = laser_message
    if kind == "auto":
        first = log.scans[0].T_base_laser
        same_mount = all(np.allclose(s.T_base_laser, first, atol=1e-12, rtol=0) for s in log.scans)
        kind = "FLASER" if same_mount and all(_is_flaser_geometry(s) for s in log.scans) else "ROBOTLASER1"
    range_maxes = {s.range_max for s in log.scans}
    if kind == "FLASER" and len(range_maxes) > 1:
        raise InputError("FLASER lines need one range_max for the whole log (use ROBOTLASER1)")

    events: list[tuple[float, int, int, str]] = []  # (stamp, priority, order, line)
    order = 0

    def add(stamp: float, prio: int, line: str) -> None:
        nonlocal order
        events.append((stamp, prio, order, line))
        order += 1

    tail = f"{hostname}"
    if log.odometry is not None and len(log.odometry):
        odo = log.odometry
        t = odo.stamps
        dt = np.diff(t)
        ds = np.hypot(np.diff(odo.poses[:, 0]), np.diff(odo.poses[:, 1]))
        dth = se2.wrap_angle(np.diff(odo.poses[:, 2]))
        with np.errstate(divide="ignore", invalid="ignore"):
            tv = np.concatenate([[0.0], np.where(dt > 0, ds / np.where(dt > 0, dt, 1), 0.0)])
            rv = np.concatenate([[0.0], np.where(dt > 0, dth / np.where(dt > 0, dt, 1), 0.0)])
        for i in range(len(odo)):
            vals = np.concatenate([odo.poses[i], [tv[i], rv[i], 0.0]])
            add(float(t[i]), 0, f"ODOM {_fmt(vals)} {_num(t[i])} {tail} {_num(t[i])}")
    for i, s in enumerate(log.scans):
        assert s.odom_pose is not None
        if s.true_pose is not None:
            add(s.stamp, 1, f"TRUEPOS {_fmt(s.true_pose)} {_fmt(s.odom_pose)} {_num(s.stamp)} {tail} {_num(s.stamp)}")
        r = np.where(np.isposinf(s.ranges), s.range_max, s.ranges)
        if log.logged_poses is not None and len(log.logged_poses) == len(log.scans):
            laser_pose = log.logged_poses[i]
        else:
            laser_pose = se2.compose_poses(s.odom_pose, s.T_base_laser)
        if kind == "FLASER":
            stamps = f"{_num(s.stamp)} {tail} {_num(s.stamp)}"
            line = f"FLASER {s.count} {_fmt(r)} {_fmt(laser_pose)} {_fmt(s.odom_pose)} {stamps}"
        else:
            fov = s.angle_increment * (s.count - 1)
            rem = "0" if s.intensities is None else f"{s.count} {_fmt(s.intensities)}"
            line = (
                f"ROBOTLASER1 0 {_num(s.angle_min)} {_num(fov)} {_num(s.angle_increment)} {_num(s.range_max)} "
                f"0.0 0 {s.count} "
                f"{_fmt(r)} {rem} {_fmt(laser_pose)} {_fmt(s.odom_pose)} 0.0 0.0 0.0 0.0 0.0 "
                f"{_num(s.stamp)} {tail} {_num(s.stamp)}"
            )
        add(s.stamp, 2, line)
    events.sort(key=lambda e: (e[0], e[1], e[2]))

    header = [
        "# CARMEN log written by icpslam",
        "# message_name [message contents] ipc_timestamp ipc_hostname logger_timestamp",
        "# ODOM x y theta tv rv accel",
        "# TRUEPOS true_x true_y true_theta odom_x odom_y odom_theta",
    ]
    if kind == "FLASER":
        header.append("# FLASER num_readings [range_readings] x y theta odom_x odom_y odom_theta")
        params: list[tuple[str, str]] = [
            ("robot_frontlaser_offset", _num(log.scans[0].T_base_laser[0])),
            ("robot_front_laser_max", _num(log.scans[0].range_max)),
        ]
    else:
        header.append(
            "# ROBOTLASER1 laser_type start_angle field_of_view angular_resolution maximum_range accuracy "
            "remission_mode num_readings [range_readings] num_remissions [remissions] laser_pose_x laser_pose_y "
            "laser_pose_theta robot_pose_x robot_pose_y robot_pose_theta laser_tv laser_rv forward_safety_dist "
            "side_safty_dist turn_axis"
        )
        params = []
    range_mins = {s.range_min for s in log.scans}
    if len(range_mins) > 1:
        raise InputError("all scans of a CARMEN log must share one range_min (it is written as one PARAM)")
    params.append((RANGE_MIN_PARAM, _num(range_mins.pop())))
    t0 = events[0][0] if events else 0.0
    lines = header + [f"PARAM {k} {v} {_num(t0)} {tail} 0.0" for k, v in params] + [e[3] for e in events]

    with atomic_open(p, "wb") as fh:
        stream: Any
        suffix = p.suffix.lower()
        if suffix == ".bz2":
            stream = bz2.BZ2File(fh, "wb")
        elif suffix == ".gz":
            stream = gzip.GzipFile(fileobj=fh, mode="wb", mtime=0)
        else:
            stream = fh
        for line in lines:
            stream.write(line.encode("ascii") + b"\n")
        if stream is not fh:
            stream.close()
    return p
