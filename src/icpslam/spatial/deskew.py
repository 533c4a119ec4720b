"""Motion compensation (deskewing) of a LiDAR sweep under a constant-velocity model.

A spinning LiDAR measures point i at time t_i, in the sensor frame of that instant. With the sensor moving at a
constant body-frame twist xi = (v, omega) (m/s, rad/s) over the sweep, T_world(t) = T_world(t_ref) exp((t - t_ref) xi),
so the point expressed in the frame at the reference time t_ref is

    p_ref = T_world(t_ref)^-1 T_world(t_i) p_i = exp((t_i - t_ref) xi) p_i.

Two models of that motion (``model``): ``"screw"``, the above, a constant twist in the body frame, whose path is a
helix (a car turning: its velocity turns with its heading); ``"decoupled"``, the translation along a straight line
in the world and the rotation about the sensor, T_world(t) = (R_ref Exp((t - t_ref) omega), p_ref + (t - t_ref)
R_ref v), so p_ref = Exp((t_i - t_ref) omega) p_i + (t_i - t_ref) v with v the velocity in the frame at t_ref
(CT-ICP's interpolation: translation linear, rotation by slerp; a sensor swinging on a vehicle that drives
straight, whose velocity stays put in the world while the sensor turns). ``rate`` lets the twist change linearly
over the sweep (:func:`deskew`).

The twist is usually the previous relative motion divided by its duration (:func:`twist_from_poses`). Poses are
computed once per distinct time (or per time bin of width span / ``max_poses`` when there are more distinct times:
the position error of that binning is at most |v| dt / 2 + |omega| r dt / 2, 0.25 mm at 10 m/s for a 0.1 s sweep
in 2048 bins). A cloud without per-point times cannot be deskewed: :func:`deskew_scan` raises instead of passing
it through unchanged.
"""

from __future__ import annotations

import math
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


MotionModel = Literal["screw", "decoupled"]
MOTION_MODELS: tuple[MotionModel, ...] = ("screw", "decoupled")


def _check_model(model: str) -> None:
    if model not in MOTION_MODELS:
        raise InputError(f"unknown motion model {model!r}; known: {', '.join(MOTION_MODELS)}")


def motion_exp(D: ArrayLike, model: MotionModel = "screw") -> FloatArray:
    """The poses (..., 4, 4) that displacements D (..., 6) = (translation, rotation vector) give under ``model``:
    se3.exp for ``"screw"``; (Exp(D_omega), D_v) for ``"decoupled"``."""
    _check_model(model)
    D = np.asarray(D, dtype=float)
    if model == "screw":
        return se3.exp(D)
    T = np.zeros((*D.shape[:-1], 4, 4))
    T[..., :3, :3] = se3.so3_exp(D[..., 3:])
    T[..., :3, 3] = D[..., :3]
    T[..., 3, 3] = 1.0
    return T


def twist_from_poses(T_prev: ArrayLike, T_curr: ArrayLike, dt: float, model: MotionModel = "screw") -> FloatArray:
    """The twist (v, omega) per second that moves ``T_prev`` to ``T_curr`` in ``dt`` seconds, to deskew the sweep
    that starts at ``T_curr``: ``"screw"``, the constant body twist log(T_prev^-1 T_curr) / dt; ``"decoupled"``,
    the straight line's velocity in ``T_curr``'s frame, R_curr^T (p_curr - p_prev) / dt, and the rotation rate
    Log(R_prev^T R_curr) / dt."""
    if not dt > 0:
        raise InputError(f"dt must be > 0 s, got {dt}")
    _check_model(model)
    A, B = np.asarray(T_prev, float), np.asarray(T_curr, float)
    if model == "decoupled":
        v = B[:3, :3].T @ (B[:3, 3] - A[:3, 3])
        return np.concatenate([v, se3.so3_log(A[:3, :3].T @ B[:3, :3])]) / dt
    return se3.log(se3.inverse(A) @ B) / dt


def convert_twist(xi: ArrayLike, span: float, source: MotionModel, target: MotionModel) -> FloatArray:
    """The twist under ``target`` that moves the sensor, over ``span`` seconds from the sweep's stamp, to the pose
    ``xi`` reaches under ``source`` (:func:`motion_exp`): a sweep's twist carried over a change of motion model
    (``sweep_motion: auto``). Equal end poses; the paths between differ (a helix against a straight line)."""
    if not span > 0:
        raise InputError(f"span must be > 0 s, got {span}")
    _check_model(source)
    _check_model(target)
    xi = np.asarray(xi, dtype=float)
    if source == target:
        return xi.copy()
    P = motion_exp(span * xi, source)
    if target == "screw":
        return se3.log(P) / span
    # (Exp(t omega), t v): the straight line's velocity in the frame at the stamp, as motion_exp reads it.
    return np.concatenate([P[:3, 3], se3.so3_log(P[:3, :3])]) / span


def deskew(
    points: ArrayLike,
    times: ArrayLike,
    twist: ArrayLike,
    reference: Reference = "start",
    max_poses: int = 2048,
    rate: tuple[ArrayLike, float] | None = None,
    model: MotionModel = "screw",
) -> FloatArray:
    """Points (N, 3) measured at ``times`` (N,) moved into the sensor frame at the reference time, under the motion
    ``model`` (the module's docstring). ``rate``: (alpha, t_c), the twist changing linearly over the sweep,
    xi + (t - t_c) alpha (t_c on the times' clock): a point at dt from the reference is moved by the displacement
    dt xi + (dt^2 / 2 - (t_c - t_ref) dt) alpha, the integral of that twist."""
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
    if rate is None:
        T = motion_exp(uniq[:, None] * xi[None, :], model)  # (K, 4, 4)
    else:
        alpha = np.asarray(rate[0], dtype=float).reshape(-1)
        if alpha.shape != (6,) or not np.all(np.isfinite(alpha)) or not math.isfinite(float(rate[1])):
            raise InputError(f"deskew: rate must be (6 finite numbers, a finite time), got {rate}")
        c = float(rate[1]) - t_ref
        T = motion_exp(uniq[:, None] * xi[None, :] + (0.5 * uniq**2 - c * uniq)[:, None] * alpha[None, :], model)
    # Each point moved by its pose in a compiled loop instead of gathering a 3x3 matrix per point for einsum (3.3
    # -> 2.0 ms on 19k points with 2034 distinct times). The sums are taken in the order NumPy 2.4's einsum takes
    # them, so the points are the same to the bit as before: building the poses from three scalars instead of
    # se3.exp was faster again but moved points by rounding (under 1e-10 m), and that changed the chaotic cone70
    # stress preset's ATE on all six seeds (median 2.50 m against 1.15 m) and turns60's on one.
    return _move_points(P, np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(T[:, :3, 3]), inv)


@njit(cache=True)
def _move_points(
    P: FloatArray, R: FloatArray, t: FloatArray, pose: NDArray[np.intp]
) -> FloatArray:  # pragma: no cover (compiled)
    """R_k p + t_k for each point p, with k = pose[p]."""
    out = np.empty_like(P)
    for i in range(P.shape[0]):
        k = pose[i]
        x, y, z = P[i, 0], P[i, 1], P[i, 2]
        for r in range(3):
            out[i, r] = (R[k, r, 0] * x + R[k, r, 2] * z) + R[k, r, 1] * y + t[k, r]
    return out


def deskew_scan(
    scan: LidarScan, twist: ArrayLike, reference: Reference = "start", max_poses: int = 2048,
    model: MotionModel = "screw",
) -> LidarScan:  # fmt: skip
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
    pts = deskew(scan.points, scan.times, twist, t_ref, max_poses, model=model)
    T = scan.T_world_lidar
    meta = dict(scan.meta)
    meta["deskewed"] = True
    if T is not None and t_ref != 0.0:
        T = T @ motion_exp(t_ref * np.asarray(twist, dtype=float), model)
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
