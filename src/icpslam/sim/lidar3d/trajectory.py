"""The vehicle's route: closed laps (a figure eight on a street grid with filleted corners, or a lemniscate),
driven several times with a lane offset between laps, at a speed limited in curves; the true LiDAR pose follows
the terrain (roll and pitch from its normal)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import InputError
from icpslam.sim.lidar3d.terrain import Terrain

FloatArray = NDArray[np.float64]


def fillet_closed(waypoints: FloatArray, radius: float, step: float) -> FloatArray:
    """Dense points (spacing ~``step``) along a closed polyline whose corners are rounded by arcs of ``radius``."""
    W = np.asarray(waypoints, dtype=float)
    n = W.shape[0]
    pieces: list[FloatArray] = []
    # Corner k: incoming direction from W[k-1], outgoing to W[k+1]. Straight-through corners need no arc.
    entries: list[FloatArray] = []
    exits: list[FloatArray] = []
    arcs: list[FloatArray | None] = []
    for k in range(n):
        a, b, c = W[k - 1], W[k], W[(k + 1) % n]
        u = (b - a) / np.linalg.norm(b - a)
        v = (c - b) / np.linalg.norm(c - b)
        turn = math.atan2(u[0] * v[1] - u[1] * v[0], float(u @ v))
        if abs(turn) < 1e-6:
            entries.append(b)
            exits.append(b)
            arcs.append(None)
            continue
        cut = radius * math.tan(abs(turn) / 2)
        p_in, p_out = b - u * cut, b + v * cut
        normal = np.array([-u[1], u[0]]) * math.copysign(1.0, turn)  # towards the arc centre
        centre = p_in + normal * radius
        a0 = math.atan2(p_in[1] - centre[1], p_in[0] - centre[0])
        m = max(2, math.ceil(abs(turn) * radius / step))
        ang = a0 + np.linspace(0, turn, m)
        arcs.append(centre + radius * np.column_stack([np.cos(ang), np.sin(ang)]))
        entries.append(p_in)
        exits.append(p_out)
    for k in range(n):
        arc = arcs[k]
        pieces.append(arc[:-1] if arc is not None else entries[k][None, :])
        # straight from this corner's exit to the next corner's entry
        p, q = exits[k], entries[(k + 1) % n]
        length = float(np.linalg.norm(q - p))
        m = max(1, math.ceil(length / step))
        s = np.linspace(0, 1, m, endpoint=False)[:, None]
        pieces.append(p + s * (q - p))
    return np.vstack(pieces)


def grid_eight(W: float) -> FloatArray:
    """Figure eight on a street grid: two W x W squares sharing the intersection at the origin."""
    return np.array([[0, 0], [W, 0], [W, W], [0, W], [0, 0], [0, -W], [-W, -W], [-W, 0]], dtype=float)


def lemniscate(a: float, step: float) -> FloatArray:
    """Lemniscate of Bernoulli with half-width ``a``, densely sampled (one lap)."""
    u = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    d = 1 + np.sin(u) ** 2
    P = np.column_stack([a * np.cos(u) / d, a * np.sin(u) * np.cos(u) / d])
    seg = np.linalg.norm(np.diff(np.vstack([P, P[:1]]), axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    targets = np.arange(0, s[-1], step)
    closed = np.vstack([P, P[:1]])
    return np.column_stack([np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])])


LEMNISCATE_PERIMETER = 5.244115109  # perimeter of the lemniscate of Bernoulli with a = 1


@dataclass(frozen=True)
class VehicleTrajectory:
    """A ground vehicle on a dense 2D path: arc length s, positions xy, heading, and time of each sample.

    ``poses_at(t)`` is the true LiDAR pose T_world_lidar at time t: heading from the path, roll and pitch from
    the smooth terrain normal, the sensor ``mount_height`` above the ground along the vehicle's z axis.
    """

    s: FloatArray
    xy: FloatArray
    heading: FloatArray  # unwrapped (rad)
    t: FloatArray
    terrain: Terrain
    mount_height: float
    lap_length: float
    sway_amplitude: float = 0.0
    """The sensor turns back and forth about its vertical axis by this much (rad) on top of the heading."""
    sway_period: float = 2.0
    """Period of that swing (s): its peak yaw rate is 2 pi amplitude / period."""

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def poses_at(self, times: FloatArray) -> FloatArray:
        tt = np.clip(np.asarray(times, dtype=float), self.t[0], self.t[-1])
        x = np.interp(tt, self.t, self.xy[:, 0])
        y = np.interp(tt, self.t, self.xy[:, 1])
        yaw = np.interp(tt, self.t, self.heading)
        if self.sway_amplitude:
            yaw = yaw + self.sway_amplitude * np.sin(2.0 * np.pi * tt / self.sway_period)
        z, gx, gy = self.terrain.height_and_gradient(x, y, smooth=True)
        n = np.column_stack([-gx, -gy, np.ones_like(gx)])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        f = np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)])
        fx = f - np.sum(f * n, axis=1, keepdims=True) * n
        fx /= np.linalg.norm(fx, axis=1, keepdims=True)
        fy = np.cross(n, fx)
        T = np.zeros((tt.size, 4, 4))
        T[:, :3, 0], T[:, :3, 1], T[:, :3, 2] = fx, fy, n
        T[:, :3, 3] = np.column_stack([x, y, z]) + self.mount_height * n
        T[:, 3, 3] = 1.0
        return T

    def speed_at(self, times: FloatArray) -> FloatArray:
        ds = np.gradient(self.s)
        dt = np.gradient(self.t)
        return np.interp(np.asarray(times, float), self.t, ds / np.maximum(dt, 1e-9))


def make_trajectory(
    lap_path: FloatArray,
    terrain: Terrain,
    *,
    laps: int,
    length: float,
    speed: float,
    lap_offset: float,
    mount_height: float,
    lateral_accel: float = 2.0,
    long_accel: float = 1.5,
    step: float = 0.25,
    smoothing: float = 3.0,
    sway_rate: float = 0.0,
    sway_period: float = 2.0,
) -> VehicleTrajectory:
    """Drive ``lap_path`` (dense, closed) ``laps`` times, alternate laps shifted sideways by ``lap_offset``, up to
    ``length`` metres, at ``speed`` slowed in curves to keep |lateral acceleration| <= ``lateral_accel``.

    The lap is smoothed by a periodic Gaussian of ``smoothing`` metres, so that its curvature (and the yaw rate)
    is continuous, as a steered vehicle's is: a circular fillet would make the yaw rate jump at its ends.
    ``sway_rate`` (rad/s): the sensor also turns back and forth about its vertical axis, sinusoidally with period
    ``sway_period``, up to that yaw rate (a handheld or pan-head sensor)."""
    closed = np.vstack([lap_path, lap_path[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s_lap = np.concatenate([[0], np.cumsum(seg)])
    lap_len = float(s_lap[-1])
    # Resample uniformly, smooth, then unit tangents and normals by central differences.
    u = np.arange(0, lap_len, step)
    base = np.column_stack([np.interp(u, s_lap, closed[:, 0]), np.interp(u, s_lap, closed[:, 1])])
    if smoothing > 0 and base.shape[0] > 8:
        sig = smoothing / step
        half = min(int(4 * sig), base.shape[0] // 2 - 1)
        ker = np.exp(-0.5 * (np.arange(-half, half + 1) / sig) ** 2)
        ker /= ker.sum()
        wrapped = np.vstack([base[-half:], base, base[:half]])
        base = np.column_stack([np.convolve(wrapped[:, d], ker, mode="valid") for d in range(2)])
    tang = np.roll(base, -1, axis=0) - np.roll(base, 1, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    parts = []
    # The lane changes over the first ``blend`` metres of a lap along a quintic smoothstep (continuous curvature).
    blend = min(40.0, lap_len / 4)
    ramp = np.clip(u / blend, 0.0, 1.0)
    ramp = ramp**3 * (10 - 15 * ramp + 6 * ramp**2)
    for k in range(laps):
        prev, cur = lap_offset * ((k - 1) % 2) if k else 0.0, lap_offset * (k % 2)
        off = prev + (cur - prev) * ramp
        parts.append(base + off[:, None] * nrm)
    xy = np.vstack(parts)
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    keep = s <= length
    xy, s = xy[keep], s[keep]
    if xy.shape[0] < 3:
        raise InputError(f"trajectory length {length} m is too short")
    d = np.gradient(xy, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    curv = np.abs(np.gradient(heading) / np.maximum(np.gradient(s), 1e-9))
    # Curvature of the discretized fillets is noisy: smooth it over ~2 m.
    w = max(1, int(2.0 / step))
    curv = np.convolve(curv, np.ones(2 * w + 1) / (2 * w + 1), mode="same")
    v = np.minimum(speed, np.sqrt(lateral_accel / np.maximum(curv, 1e-9)))
    v[0] = min(v[0], speed)
    ds = np.diff(s)
    for i in range(1, v.size):  # forward pass: acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * long_accel * ds[i - 1]))
    for i in range(v.size - 2, -1, -1):  # backward pass: braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * long_accel * ds[i]))
    v = np.maximum(v, 0.5)
    t = np.concatenate([[0], np.cumsum(ds / (0.5 * (v[1:] + v[:-1])))])
    sway = sway_rate * sway_period / (2.0 * np.pi)
    return VehicleTrajectory(s, xy, heading, t, terrain, mount_height, lap_len, sway, sway_period)
