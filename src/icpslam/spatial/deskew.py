"""Motion compensation (deskewing) of a LiDAR sweep under a constant-velocity model.

A spinning LiDAR measures point i at time t_i, in the sensor frame of that instant. With the sensor moving at a
constant body-frame twist xi = (v, omega) (m/s, rad/s) over the sweep, T_world(t) = T_world(t_ref) exp((t - t_ref) xi),
so the point expressed in the frame at the reference time t_ref is

    p_ref = T_world(t_ref)^-1 T_world(t_i) p_i = exp((t_i - t_ref) xi) p_i.

The twist is usually the previous relative motion divided by its duration (:func:`twist_from_poses`). Poses are
computed once per distinct time (or per time bin of width span / ``max_poses`` when there are more distinct times:
the position error of that binning is at most |v| dt / 2 + |omega| r dt / 2, 0.25 mm at 10 m/s for a 0.1 s sweep
in 2048 bins). A cloud without per-point times cannot be deskewed: :func:`deskew_scan` raises instead of passing
it through unchanged.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, Literal

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.geometry import se3

if TYPE_CHECKING:
    from icpslam.datasets.lidar import LidarScan

FloatArray = NDArray[np.float64]
Reference = Literal["stamp", "start", "middle", "end"] | float


def reference_time(times: ArrayLike, reference: Reference = "start") -> float:
    """The reference time (s, on the same clock as ``times``): sweep start, middle, end, the stamp (0) or a value."""
    if isinstance(reference, int | float) and not isinstance(reference, bool):
        return float(reference)
    t = np.asarray(times, dtype=float)
    if reference == "stamp":
        return 0.0
    if t.size == 0:
        return 0.0
    lo, hi = float(np.min(t)), float(np.max(t))
    if reference == "start":
        return lo
    if reference == "end":
        return hi
    if reference == "middle":
        return 0.5 * (lo + hi)
    raise InputError(f"deskew reference must be 'stamp', 'start', 'middle', 'end' or seconds, got {reference!r}")


def twist_from_poses(T_prev: ArrayLike, T_curr: ArrayLike, dt: float) -> FloatArray:
    """Constant body-frame twist (v, omega) per second that moves ``T_prev`` to ``T_curr`` in ``dt`` seconds:
    xi = log(T_prev^-1 T_curr) / dt."""
    if not dt > 0:
        raise InputError(f"dt must be > 0 s, got {dt}")
    return se3.log(se3.inverse(np.asarray(T_prev, float)) @ np.asarray(T_curr, float)) / dt


def deskew(
    points: ArrayLike,
    times: ArrayLike,
    twist: ArrayLike,
    reference: Reference = "start",
    max_poses: int = 2048,
) -> FloatArray:
    """Points (N, 3) measured at ``times`` (N,) moved into the sensor frame at the reference time."""
    P = np.asarray(points, dtype=float)
    t = np.asarray(times, dtype=float).reshape(-1)
    xi = np.asarray(twist, dtype=float).reshape(-1)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"deskew needs (N, 3) points, got shape {P.shape}")
    if t.shape[0] != P.shape[0]:
        raise InputError(f"deskew: {P.shape[0]} points but {t.shape[0]} times")
    if xi.shape != (6,) or not np.all(np.isfinite(xi)):
        raise InputError(f"deskew: twist must be 6 finite numbers (v, omega), got {xi}")
    if not np.all(np.isfinite(t)):
        raise InputError("deskew: times contain NaN or inf")
    if P.shape[0] == 0:
        return P.copy()
    t_ref = reference_time(t, reference)
    dt = t - t_ref
    uniq, inv = np.unique(dt, return_inverse=True)
    if uniq.size > max_poses:
        lo, hi = float(uniq[0]), float(uniq[-1])
        width = (hi - lo) / max_poses
        k = np.minimum(((dt - lo) / width).astype(np.intp), max_poses - 1)
        uniq = np.asarray(lo + (np.arange(max_poses) + 0.5) * width, dtype=float)
        inv = k
    # Every pose is exp(s xi) for one twist xi = (v, omega): with K = hat(omega) and theta = |omega| |s|,
    # R(s) = I + A s K + B s^2 K^2 and its translation J(s omega) v s = s v + B s^2 K v + C s^3 K^2 v (A, B, C:
    # se3.exp_coefficients). So each point needs omega x p and omega x (omega x p), computed once, and three
    # scalars of its pose: no 3x3 matrix per pose or per point (a MIM_SLAM frame deskews seven times; this took
    # 3.3 ms -> about 1 ms on 19k points with 2034 distinct times).
    v, w = xi[:3], xi[3:]
    A, B, C = se3.exp_coefficients(np.linalg.norm(w) * np.abs(uniq))
    a, b, c = A * uniq, B * uniq**2, C * uniq**3
    wv = np.cross(w, v)
    shift = uniq[:, None] * v + b[:, None] * wv + c[:, None] * np.cross(w, wv)
    return _move_points(P, w, a, b, shift, np.ascontiguousarray(inv, dtype=np.intp))


@njit(cache=True)
def _move_points(
    P: FloatArray, w: FloatArray, a: FloatArray, b: FloatArray, shift: FloatArray, pose: NDArray[np.intp]
) -> FloatArray:  # pragma: no cover (compiled)
    """p + a (w x p) + b (w x (w x p)) + shift for each point, with its pose's a, b and shift."""
    out = np.empty_like(P)
    for i in range(P.shape[0]):
        k = pose[i]
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        cx, cy, cz = w[1] * z - w[2] * y, w[2] * x - w[0] * z, w[0] * y - w[1] * x
        dx, dy, dz = w[1] * cz - w[2] * cy, w[2] * cx - w[0] * cz, w[0] * cy - w[1] * cx
        out[i, 0] = x + a[k] * cx + b[k] * dx + shift[k, 0]
        out[i, 1] = y + a[k] * cy + b[k] * dy + shift[k, 1]
        out[i, 2] = z + a[k] * cz + b[k] * dz + shift[k, 2]
    return out


def deskew_scan(scan: LidarScan, twist: ArrayLike, reference: Reference = "start", max_poses: int = 2048) -> LidarScan:
    """The scan with its points in the sensor frame at the reference time.

    The returned scan's ``stamp`` is the reference time and its ``times`` are relative to it, so "points are in
    the sensor frame at ``stamp``" holds after deskewing. When the reference is not the original stamp,
    ``T_world_lidar`` is moved along the same constant twist (``meta["T_world_lidar_extrapolated"] = True``).
    """
    if scan.times is None:
        raise InputError(
            f"{scan.source or 'scan'}: no per-point times, so the sweep cannot be deskewed (KITTI .bin files and "
            "clouds without a t/time/timestamp/offset_time field carry none; disable deskewing or estimate times "
            "with icpslam.spatial.deskew.azimuth_times)"
        )
    t_ref = reference_time(scan.times, reference)
    pts = deskew(scan.points, scan.times, twist, t_ref, max_poses)
    T = scan.T_world_lidar
    meta = dict(scan.meta)
    meta["deskewed"] = True
    if T is not None and t_ref != 0.0:
        T = T @ se3.exp(t_ref * np.asarray(twist, dtype=float))
        meta["T_world_lidar_extrapolated"] = True
    return replace(scan, points=pts, times=scan.times - t_ref, stamp=scan.stamp + t_ref, T_world_lidar=T, meta=meta)


def azimuth_times(
    points: ArrayLike, period: float = 0.1, clockwise: bool = True, start_azimuth: float = np.pi
) -> FloatArray:
    """Estimated per-point times (s from the sweep start) of a spinning sensor, from each point's azimuth.

    An approximation for clouds that carry no time (e.g. KITTI .bin): it assumes the sweep starts at
    ``start_azimuth`` (rad, sensor frame) and turns at a constant rate; the seam and the sensor's real firing
    order are not known from the points.
    """
    P = np.asarray(points, dtype=float)
    az = np.arctan2(P[:, 1], P[:, 0])
    turned = (start_azimuth - az) if clockwise else (az - start_azimuth)
    return np.mod(turned, 2 * np.pi) / (2 * np.pi) * period
