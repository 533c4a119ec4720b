"""2D laser simulator: worlds made of line segments, vectorized ray casting, laser presets, ground truth.

A world is an (M, 4) array of segments (x1, y1, x2, y2) in metres. ``cast_rays`` intersects every beam with every
segment at once (M x B): for beam origin o, direction d and segment a + s (b - a), s in [0, 1], the hit distance
solves o + r d = a + s (b - a) by Cramer's rule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.config import Config, field
from icpslam.errors import InputError

FloatArray = NDArray[np.float64]


class LaserModel(Config):
    """A 2D laser scanner: beams from ``angle_min`` in steps of ``angle_increment``."""

    angle_min: float = field(-np.pi / 2, "Bearing of the first beam in the sensor frame", "rad")
    angle_increment: float = field(np.deg2rad(0.5), "Angle between consecutive beams", "rad", gt=0)
    beams: int = field(361, "Number of beams", "beams", ge=1)
    range_min: float = field(0.02, "Readings below this are invalid", "m", ge=0)
    range_max: float = field(8.0, "Maximum range; beams that hit nothing return no reading", "m", gt=0)
    range_noise_std: float = field(0.01, "Standard deviation of the Gaussian range noise", "m", ge=0)

    @property
    def angles(self) -> FloatArray:
        return np.asarray(self.angle_min + self.angle_increment * np.arange(self.beams), dtype=float)


def segments_from_polygon(vertices: ArrayLike, closed: bool = True) -> FloatArray:
    """Segments (M, 4) joining consecutive vertices of a polygon (closed by default)."""
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2 or V.shape[0] < 2:
        raise InputError(f"polygon needs at least 2 vertices as (N, 2), got shape {V.shape}")
    W = np.vstack([V, V[:1]]) if closed else V
    return np.hstack([W[:-1], W[1:]])


def cast_rays(segments: ArrayLike, origin: ArrayLike, directions: ArrayLike, max_range: float = np.inf) -> FloatArray:
    """Distance along each unit direction (B, 2) from ``origin`` to the nearest segment; inf where none is hit."""
    S = np.asarray(segments, dtype=float)
    o = np.asarray(origin, dtype=float)
    d = np.asarray(directions, dtype=float)
    if S.ndim != 2 or S.shape[1] != 4:
        raise InputError(f"segments must be (M, 4) arrays of x1 y1 x2 y2, got shape {S.shape}")
    a = S[:, None, :2]  # (M, 1, 2)
    e = S[:, None, 2:] - S[:, None, :2]  # segment direction b - a
    dd = d[None, :, :]  # (1, B, 2)
    # Solve r d - s e = a - o: det = cross(d, -e) = -(d_x e_y - d_y e_x)
    denom = dd[..., 0] * e[..., 1] - dd[..., 1] * e[..., 0]  # cross(d, e)
    ao = a - o  # (M, 1, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (ao[..., 0] * e[..., 1] - ao[..., 1] * e[..., 0]) / denom
        s = (ao[..., 0] * dd[..., 1] - ao[..., 1] * dd[..., 0]) / denom
    hit = (np.abs(denom) > 1e-12) & (r > 1e-9) & (s >= 0.0) & (s <= 1.0)
    r = np.where(hit, r, np.inf)
    best = r.min(axis=0)
    return np.where(best <= max_range, best, np.inf)


@dataclass(frozen=True)
class SimScan:
    """One simulated scan: ranges (inf = no return), validity, beam angles, and the true sensor pose."""

    ranges: FloatArray
    valid: NDArray[np.bool_]
    angles: FloatArray
    pose: FloatArray  # true (x, y, theta) of the sensor in the world

    def points(self) -> FloatArray:
        """Valid returns as (N, 2) points in the sensor frame, in beam order."""
        r = self.ranges[self.valid]
        a = self.angles[self.valid]
        return np.column_stack([r * np.cos(a), r * np.sin(a)])


def simulate_scan(
    segments: ArrayLike, pose: ArrayLike, laser: LaserModel, rng: np.random.Generator | None = None
) -> SimScan:
    """Scan of the world from the sensor pose (x, y, theta), with Gaussian range noise drawn from ``rng``."""
    p = np.asarray(pose, dtype=float)
    ang = laser.angles
    world_ang = p[2] + ang
    dirs = np.column_stack([np.cos(world_ang), np.sin(world_ang)])
    true_r = cast_rays(segments, p[:2], dirs, laser.range_max)
    ranges = true_r.copy()
    if laser.range_noise_std > 0:
        if rng is None:
            raise InputError("simulate_scan needs a numpy Generator when range noise is on")
        finite = np.isfinite(ranges)
        ranges[finite] += rng.normal(0.0, laser.range_noise_std, int(finite.sum()))
    valid = np.isfinite(ranges) & (ranges >= laser.range_min) & (ranges <= laser.range_max)
    return SimScan(ranges=ranges, valid=valid, angles=ang, pose=p.copy())


def room_world(width: float = 8.0, height: float = 6.0) -> FloatArray:
    """A rectangular room with a box and an L-shaped bench: structured in every direction."""
    walls = segments_from_polygon(np.array([[0.0, 0.0], [width, 0.0], [width, height], [0.0, height]]))
    box = segments_from_polygon([[1.5, 1.0], [2.5, 1.0], [2.5, 1.8], [1.5, 1.8]])
    bench = segments_from_polygon([[5.0, 4.0], [6.8, 4.0], [6.8, 4.6], [5.6, 4.6], [5.6, 5.2], [5.0, 5.2]])
    return np.vstack([walls, box, bench])


def corridor_world(length: float = 200.0, width: float = 2.0) -> FloatArray:
    """A long featureless corridor along x: two parallel walls (the degenerate case for scan matching)."""
    return np.array([[0.0, 0.0, length, 0.0], [0.0, width, length, width]])
