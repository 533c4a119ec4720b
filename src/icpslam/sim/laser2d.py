"""2D laser simulator: worlds made of line segments, vectorized ray casting, laser presets, ground truth.

A world is an (M, 4) array of segments (x1, y1, x2, y2) in metres. ``cast_rays`` intersects every beam with every
segment at once (M x B): for beam origin o, direction d and segment a + s (b - a), s in [0, 1], the hit distance
solves o + r d = a + s (b - a) by Cramer's rule.

On top of that:

- :class:`LabWorld`: segments plus the solid polygons (or occupancy image) they outline, used to rasterize the true
  occupancy (:meth:`LabWorld.occupancy`) a mapped grid is compared with. Built-in worlds: :func:`room_world`,
  :func:`corridor_world` (segment arrays), :func:`laboratory_world` (about 40 m x 25 m of corridor and rooms
  with benches, after the paper's experiment building, with a route through it), :func:`world_from_image`
  (a PGM / PNG occupancy image or a ROS map_server YAML).
- Laser presets (:func:`laser_preset`): Hokuyo UST-10LX (the paper's sensor), SICK LMS200 (1 and 0.5 deg),
  RPLIDAR A1; every field overridable. Range noise (absolute + proportional), dropouts (a beam returns no
  reading: a max-range reading), mixed pixels at depth edges, people walking through the scene.
- :func:`simulate_run`: a differential-drive robot follows waypoints at 0.5 m/s (the paper's speed) with wheel
  odometry carrying systematic (wheel-scale, wheelbase) and random errors; returns a
  :class:`~icpslam.datasets.laserscan.Laser2DLog` with ground truth, exportable to CARMEN and ROS 2 bags.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.carmen import write_carmen
from icpslam.datasets.laserscan import Laser2DLog, LaserScan, PoseSeries, ReadReport, classify_ranges
from icpslam.datasets.mapfiles import read_image, read_map_yaml
from icpslam.datasets.rosbag2d import write_rosbag
from icpslam.errors import InputError
from icpslam.geometry import se2

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class LaserModel(Config):
    """A 2D laser scanner: beams from ``angle_min`` in steps of ``angle_increment``."""

    angle_min: float = cfield(-np.pi / 2, "Bearing of the first beam in the sensor frame", "rad", ge=-np.pi, le=np.pi)
    angle_increment: float = cfield(np.deg2rad(0.5), "Angle between consecutive beams", "rad", gt=0)
    beams: int = cfield(361, "Number of beams", "beams", ge=1)
    range_min: float = cfield(0.02, "Readings below this are invalid", "m", ge=0)
    range_max: float = cfield(8.0, "Maximum range; beams that hit nothing return no reading", "m", gt=0)
    range_noise_std: float = cfield(0.01, "Standard deviation of the Gaussian range noise", "m", ge=0)
    range_noise_frac: float = cfield(
        0.0, "Range-proportional noise: the standard deviation grows by this fraction of the range", "-", ge=0
    )
    dropout_prob: float = cfield(
        0.0, "Probability that a beam returns no reading (reported as a max-range reading)", "-", ge=0, le=1
    )
    mixed_pixel_prob: float = cfield(
        0.0,
        "Probability that a beam at a depth edge returns a range between the two surfaces (mixed pixel)",
        "-",
        ge=0,
        le=1,
    )
    mixed_pixel_gap: float = cfield(0.3, "Range jump between neighbouring beams that counts as a depth edge", "m", gt=0)

    @property
    def angles(self) -> FloatArray:
        return self.angle_min + self.angle_increment * np.arange(self.beams, dtype=np.float64)


_PRESETS: dict[str, dict[str, float | int]] = {
    # Hokuyo UST-10LX, the paper's sensor: 270 deg at 0.25 deg, 10 m, accuracy +-40 mm (taken as 2 sigma).
    "hokuyo_ust10lx": {
        "angle_min": math.radians(-135.0),
        "angle_increment": math.radians(0.25),
        "beams": 1081,
        "range_min": 0.06,
        "range_max": 10.0,
        "range_noise_std": 0.02,
    },
    # SICK LMS200: 180 deg at 1 deg (181 beams) or 0.5 deg (361 beams), 80 m, statistical error 5 mm (1 sigma).
    "sick_lms200": {
        "angle_min": math.radians(-90.0),
        "angle_increment": math.radians(1.0),
        "beams": 181,
        "range_min": 0.1,
        "range_max": 80.0,
        "range_noise_std": 0.005,
    },
    "sick_lms200_0.5deg": {
        "angle_min": math.radians(-90.0),
        "angle_increment": math.radians(0.5),
        "beams": 361,
        "range_min": 0.1,
        "range_max": 80.0,
        "range_noise_std": 0.005,
    },
    # Slamtec RPLIDAR A1: 360 deg at 1 deg, 0.15-12 m, accuracy about 1 % of the range.
    "rplidar_a1": {
        "angle_min": math.radians(-180.0),
        "angle_increment": math.radians(1.0),
        "beams": 360,
        "range_min": 0.15,
        "range_max": 12.0,
        "range_noise_std": 0.0,
        "range_noise_frac": 0.01,
    },
}
LASER_PRESETS: Mapping[str, Mapping[str, float | int]] = MappingProxyType(
    {k: MappingProxyType(v) for k, v in _PRESETS.items()}
)


def laser_preset(name: str, **overrides: Any) -> LaserModel:
    """A :class:`LaserModel` preset (``hokuyo_ust10lx``, ``sick_lms200``, ``sick_lms200_0.5deg``, ``rplidar_a1``)
    with any field overridden."""
    key = name.lower().replace("-", "_")
    if key not in LASER_PRESETS:
        raise InputError(f"unknown laser preset {name!r}; known: {', '.join(LASER_PRESETS)}")
    return LaserModel.create(**{**LASER_PRESETS[key], **overrides})


def segments_from_polygon(vertices: ArrayLike, closed: bool = True) -> FloatArray:
    """Segments (M, 4) joining consecutive vertices of a polygon (closed by default)."""
    V = np.asarray(vertices, dtype=float)
    if V.ndim != 2 or V.shape[1] != 2 or V.shape[0] < 2:
        raise InputError(f"polygon needs at least 2 vertices as (N, 2), got shape {V.shape}")
    W = np.vstack([V, V[:1]]) if closed else V
    return np.hstack([W[:-1], W[1:]])


def _segment_distances(S: FloatArray, o: FloatArray) -> FloatArray:
    """Distance from point o to each segment (M, 4)."""
    a, b = S[:, :2], S[:, 2:]
    e = b - a
    L2 = np.einsum("ij,ij->i", e, e)
    t = np.where(L2 > 0, np.einsum("ij,ij->i", o - a, e) / np.where(L2 > 0, L2, 1.0), 0.0)
    closest = a + np.clip(t, 0.0, 1.0)[:, None] * e
    return np.hypot(*(closest - o).T)


_CAST_CHUNK = 1 << 21  # segment x beam pairs per chunk: bounds memory for large (image) worlds


def cast_rays(segments: ArrayLike, origin: ArrayLike, directions: ArrayLike, max_range: float = np.inf) -> FloatArray:
    """Distance along each unit direction (B, 2) from ``origin`` to the nearest segment; inf where none is hit.

    Segments farther than ``max_range`` from the origin are culled first, and the M x B intersection runs in
    chunks of segments, so large worlds stay within a bounded memory; results are identical either way.
    """
    S = np.asarray(segments, dtype=float)
    o = np.asarray(origin, dtype=float)
    d = np.asarray(directions, dtype=float)
    if S.ndim != 2 or S.shape[1] != 4:
        raise InputError(f"segments must be (M, 4) arrays of x1 y1 x2 y2, got shape {S.shape}")
    if np.isfinite(max_range) and S.shape[0] > 64:
        S = S[_segment_distances(S, o) <= max_range * (1.0 + 1e-9) + 1e-9]
    if S.shape[0] == 0:
        return np.full(d.shape[0], np.inf)
    step = max(1, _CAST_CHUNK // max(1, d.shape[0]))
    best = np.full(d.shape[0], np.inf)
    for k in range(0, S.shape[0], step):
        best = np.minimum(best, _cast_chunk(S[k : k + step], o, d))
    return np.where(best <= max_range, best, np.inf)


def _cast_chunk(S: FloatArray, o: FloatArray, d: FloatArray) -> FloatArray:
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
    return np.asarray(r.min(axis=0), dtype=float)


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


def _apply_mixed_pixels(ranges: FloatArray, laser: LaserModel, rng: np.random.Generator) -> None:
    """At each depth edge between neighbouring finite beams, with probability p, one of the two beams (chosen at
    random) returns a range uniformly between the two surfaces: its footprint straddled both."""
    r = ranges
    both = np.isfinite(r[:-1]) & np.isfinite(r[1:])
    jump = np.zeros(both.shape, dtype=bool)
    jump[both] = np.abs(r[1:][both] - r[:-1][both]) > laser.mixed_pixel_gap
    edges = np.flatnonzero(jump)
    if edges.size == 0:
        return
    chosen = edges[rng.random(edges.size) < laser.mixed_pixel_prob]
    if chosen.size == 0:
        return
    lo, hi = r[chosen].copy(), r[chosen + 1].copy()
    u = rng.random(chosen.size)
    side = rng.random(chosen.size) < 0.5
    target = np.where(side, chosen, chosen + 1)
    r[target] = lo + u * (hi - lo)


def simulate_scan(
    segments: ArrayLike, pose: ArrayLike, laser: LaserModel, rng: np.random.Generator | None = None
) -> SimScan:
    """Scan of the world from the sensor pose (x, y, theta), with Gaussian range noise drawn from ``rng``.

    Optional effects, in this order, when the laser model enables them: range-proportional noise, mixed pixels
    at depth edges, dropouts (the beam returns nothing: range inf, invalid). Random draws happen in that order,
    so a model without them reproduces the plain noisy scan exactly.
    """
    p = np.asarray(pose, dtype=float)
    ang = laser.angles
    world_ang = p[2] + ang
    dirs = np.column_stack([np.cos(world_ang), np.sin(world_ang)])
    true_r = cast_rays(segments, p[:2], dirs, laser.range_max)
    ranges = true_r.copy()
    effects = laser.range_noise_frac > 0 or laser.dropout_prob > 0 or laser.mixed_pixel_prob > 0
    if (laser.range_noise_std > 0 or effects) and rng is None:
        raise InputError("simulate_scan needs a numpy Generator when range noise / dropouts / mixed pixels are on")
    finite = np.isfinite(ranges)
    if laser.range_noise_std > 0 and laser.range_noise_frac == 0:
        assert rng is not None
        ranges[finite] += rng.normal(0.0, laser.range_noise_std, int(finite.sum()))
    elif laser.range_noise_frac > 0:
        assert rng is not None
        sigma = laser.range_noise_std + laser.range_noise_frac * ranges[finite]
        ranges[finite] += sigma * rng.standard_normal(int(finite.sum()))
    if laser.mixed_pixel_prob > 0:
        assert rng is not None
        _apply_mixed_pixels(ranges, laser, rng)
    if laser.dropout_prob > 0:
        assert rng is not None
        ranges[rng.random(ranges.shape[0]) < laser.dropout_prob] = np.inf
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


# --------------------------------------------------------------------------------------------------------
# Worlds with ground-truth occupancy


@dataclass(frozen=True, eq=False)
class LabWorld:
    """A simulation world: the segments the laser sees and the solid geometry they outline.

    ``solids`` are closed polygons of solid material (walls with thickness, benches); ``image`` is an occupancy
    image (mask, resolution, origin of its lower-left corner) for worlds loaded from a map. ``route`` is a
    suggested collision-free waypoint list (K, 2). Thin segments with no solid behind them (e.g.
    :func:`corridor_world`) are their own geometry.
    """

    segments: FloatArray
    solids: tuple[FloatArray, ...] = ()
    name: str = ""
    route: FloatArray | None = None
    image: tuple[BoolArray, float, tuple[float, float]] | None = None
    places: Mapping[str, FloatArray] = field(default_factory=dict)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the segments."""
        S = self.segments
        xs, ys = S[:, [0, 2]], S[:, [1, 3]]
        return float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())

    def translated(self, dx: float, dy: float) -> LabWorld:
        """The same world moved by (dx, dy) (e.g. off the map lattice: real walls do not sit on cell edges)."""
        off = np.array([dx, dy], dtype=float)
        image = None
        if self.image is not None:
            mask, res, (mx, my) = self.image
            image = (mask, res, (mx + dx, my + dy))
        return LabWorld(
            segments=self.segments + np.tile(off, 2),
            solids=tuple(p + off for p in self.solids),
            name=self.name,
            route=None if self.route is None else self.route + off,
            image=image,
            places=MappingProxyType({k: v + off for k, v in self.places.items()}),
        )

    def occupancy(self, resolution: float, origin: tuple[float, float], shape: tuple[int, int]) -> BoolArray:
        """The true occupancy on a grid (rows = y, cols = x; cell (0, 0) has its lower-left corner at origin).

        A cell is occupied if its closed square intersects solid material: a segment passes through or along it
        (sampled every resolution / 8; a segment lying on a cell boundary touches the cells on both sides) or its
        centre lies inside a solid polygon / occupied image pixel.
        """
        ny, nx = shape
        out = np.zeros((ny, nx), dtype=bool)
        ox, oy = origin
        S = self.segments
        if S.size:
            lengths = np.hypot(S[:, 2] - S[:, 0], S[:, 3] - S[:, 1])
            n = np.maximum(1, np.ceil(lengths / (resolution / 8.0)).astype(np.int64)) + 1
            seg = np.repeat(np.arange(S.shape[0]), n)
            start = np.cumsum(n) - n
            t = (np.arange(int(n.sum())) - np.repeat(start, n)) / np.repeat(n - 1, n)
            x = S[seg, 0] + t * (S[seg, 2] - S[seg, 0])
            y = S[seg, 1] + t * (S[seg, 3] - S[seg, 1])
            fx, fy = (x - ox) / resolution, (y - oy) / resolution
            # closed cells: a point on a cell boundary (a wall on the lattice) touches both neighbours
            for ix in (np.floor(fx - 1e-6), np.floor(fx + 1e-6)):
                for iy in (np.floor(fy - 1e-6), np.floor(fy + 1e-6)):
                    jx, jy = ix.astype(np.int64), iy.astype(np.int64)
                    ok = (jx >= 0) & (jx < nx) & (jy >= 0) & (jy < ny)
                    out[jy[ok], jx[ok]] = True
        cx = ox + (np.arange(nx) + 0.5) * resolution
        cy = oy + (np.arange(ny) + 0.5) * resolution
        for poly in self.solids:
            x0, y0 = poly.min(axis=0)
            x1, y1 = poly.max(axis=0)
            cols = np.flatnonzero((cx >= x0) & (cx <= x1))
            rows = np.flatnonzero((cy >= y0) & (cy <= y1))
            if cols.size == 0 or rows.size == 0:
                continue
            X, Y = np.meshgrid(cx[cols], cy[rows])
            inside = points_in_polygon(np.column_stack([X.ravel(), Y.ravel()]), poly).reshape(X.shape)
            out[np.ix_(rows, cols)] |= inside
        if self.image is not None:
            mask, res, (mx, my) = self.image
            X, Y = np.meshgrid(cx, cy)
            j = np.floor((X - mx) / res).astype(np.int64)
            i = np.floor((Y - my) / res).astype(np.int64)
            ok = (i >= 0) & (i < mask.shape[0]) & (j >= 0) & (j < mask.shape[1])
            out[ok] |= mask[i[ok], j[ok]]
        return out


def as_world(world: LabWorld | ArrayLike) -> LabWorld:
    """A :class:`LabWorld` from a LabWorld or a bare (M, 4) segment array."""
    if isinstance(world, LabWorld):
        return world
    S = np.asarray(world, dtype=float)
    if S.ndim != 2 or S.shape[1] != 4:
        raise InputError(f"a world is a LabWorld or an (M, 4) segment array, got shape {S.shape}")
    return LabWorld(segments=S)


def points_in_polygon(points: ArrayLike, polygon: ArrayLike) -> BoolArray:
    """Even-odd test of (N, 2) points against a closed polygon (K, 2), vectorized over points."""
    P = np.asarray(points, dtype=float)
    V = np.asarray(polygon, dtype=float)
    x, y = P[:, 0:1], P[:, 1:2]
    x1, y1 = V[:, 0], V[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    crosses = (y1 > y) != (y2 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
    return np.asarray(np.sum(crosses & (x < xint), axis=1) % 2 == 1)


def _box(x0: float, y0: float, x1: float, y1: float) -> FloatArray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def world_from_solids(
    solids: Sequence[ArrayLike], name: str = "", route: ArrayLike | None = None, places: Mapping[str, Any] | None = None
) -> LabWorld:
    """A world whose segments are the outlines of solid polygons."""
    polys = tuple(np.asarray(s, dtype=float) for s in solids)
    segs = np.vstack([segments_from_polygon(p) for p in polys]) if polys else np.zeros((0, 4))
    rt = None if route is None else np.asarray(route, dtype=float)
    pl = {k: np.asarray(v, dtype=float) for k, v in (places or {}).items()}
    return LabWorld(segments=segs, solids=polys, name=name, route=rt, places=MappingProxyType(pl))


# The laboratory: 40 m x 25 m, 0.2 m walls. A corridor along x (clear y 11.0..13.5) with three labs to the south
# and four to the north, 1.2 m doors, benches, tables, shelves and cabinets. Each room has a loop (entered and
# left through its door) keeping >= 0.8 m from every obstacle.
_WALL = 0.2
_CORRIDOR_Y = 12.25
_LAB_DOORS = {  # room: (door x centre, side) ; side +1 = north of the corridor
    "N1": (4.6, 1),
    "S1": (6.6, -1),
    "N2": (15.0, 1),
    "S2": (20.4, -1),
    "N3": (25.0, 1),
    "S3": (33.4, -1),
    "N4": (35.0, 1),
}
_LAB_LOOPS = {  # waypoints inside each room, from its door back to its door
    "S1": [(6.6, 9.0), (6.6, 1.6), (12.5, 1.6), (12.5, 9.0), (6.6, 9.0)],
    "S2": [(20.4, 9.0), (15.0, 9.0), (15.0, 1.5), (26.0, 1.5), (26.0, 9.0), (20.4, 9.0)],
    "S3": [(33.4, 9.3), (28.5, 9.3), (28.5, 1.2), (36.5, 1.2), (36.5, 9.3), (33.4, 9.3)],
    "N1": [(4.6, 14.8), (1.1, 14.8), (1.1, 22.5), (9.0, 22.5), (9.0, 14.8), (4.6, 14.8)],
    "N2": [(15.0, 15.3), (11.3, 15.3), (11.3, 21.5), (18.7, 21.5), (18.7, 15.3), (15.0, 15.3)],
    "N3": [(25.0, 14.9), (29.0, 14.9), (29.0, 21.65), (21.0, 21.65), (21.0, 14.9), (25.0, 14.9)],
    "N4": [(35.0, 14.6), (33.8, 14.6), (33.8, 23.9), (36.8, 23.9), (36.8, 14.6), (35.0, 14.6)],
}
LAB_ROOMS = tuple(_LAB_DOORS)


def _lab_solids() -> list[FloatArray]:
    W, H, t = 40.0, 25.0, _WALL
    solids = [_box(0, 0, W, t), _box(0, H - t, W, H), _box(0, 0, t, H), _box(W - t, 0, W, H)]
    ys0, ys1 = 11.0 - t, 11.0  # south corridor wall
    yn0, yn1 = 13.5, 13.5 + t  # north corridor wall
    for y0, y1, side in ((ys0, ys1, -1), (yn0, yn1, 1)):
        doors = sorted(x for x, s in _LAB_DOORS.values() if s == side)
        x = t
        for xd in doors:
            solids.append(_box(x, y0, xd - 0.6, y1))
            x = xd + 0.6
        solids.append(_box(x, y0, W - t, y1))
    for xp in (13.9, 26.9):  # south partitions
        solids.append(_box(xp, t, xp + t, ys0))
    for xp in (9.9, 19.9, 29.9):  # north partitions
        solids.append(_box(xp, yn1, xp + t, H - t))
    furniture = [
        # S1: four benches in two rows, a cabinet on the west wall
        (2.0, 3.0, 5.0, 3.8), (8.0, 3.0, 11.0, 3.8), (2.0, 6.5, 5.0, 7.3), (8.0, 6.5, 11.0, 7.3),
        (t, 4.5, 0.8, 6.5),
        # S2: four benches and a pillar
        (16.0, 2.5, 19.0, 3.3), (22.0, 2.5, 25.0, 3.3), (16.0, 6.0, 19.0, 6.8), (22.0, 6.0, 25.0, 6.8),
        (20.2, 4.4, 20.6, 4.8),
        # S3: two long benches along y and a cabinet on the east wall
        (30.0, 2.0, 30.8, 8.0), (34.0, 2.0, 34.8, 8.0), (38.8, 1.0, W - t, 4.0),
        # N1: two long benches
        (2.0, 16.0, 8.0, 16.8), (2.0, 20.0, 8.0, 20.8),
        # N2: a central table and two cabinets on the north wall
        (12.5, 17.0, 17.5, 19.5), (10.1, 23.5, 13.0, H - t), (17.0, 23.5, 19.9, H - t),
        # N3: three benches
        (22.0, 16.0, 28.0, 16.8), (22.0, 19.5, 28.0, 20.3), (22.0, 23.0, 28.0, 23.8),
        # N4: storage shelves
        (32.0, 15.5, 32.6, 23.0), (35.0, 15.5, 35.6, 23.0), (38.0, 15.5, 38.6, 23.0),
        # corridor: a hose cabinet on the north wall, a bin on the south wall
        (12.0, 13.2, 12.6, 13.5), (30.0, 11.0, 30.4, 11.4),
    ]  # fmt: skip
    solids.extend(_box(*f) for f in furniture)
    return solids


def laboratory_route(rooms: Sequence[str] = LAB_ROOMS, return_to_start: bool = True) -> FloatArray:
    """Waypoints (K, 2): along the corridor from its west end, through each listed room's loop (in corridor
    order), to the east end, and back along the corridor to the start (a loop closure) if asked."""
    unknown = [r for r in rooms if r not in _LAB_DOORS]
    if unknown:
        raise InputError(f"unknown laboratory rooms {unknown}; rooms: {', '.join(LAB_ROOMS)}")
    start = (1.5, _CORRIDOR_Y)
    pts: list[tuple[float, float]] = [start]
    for room in sorted(rooms, key=lambda r: _LAB_DOORS[r][0]):
        xd, _ = _LAB_DOORS[room]
        pts.append((xd, _CORRIDOR_Y))
        pts.extend(_LAB_LOOPS[room])
        pts.append((xd, _CORRIDOR_Y))
    last_x = max((_LAB_DOORS[r][0] for r in rooms), default=start[0])
    end_x = 38.5 if set(rooms) == set(LAB_ROOMS) else last_x + 1.5
    pts.append((end_x, _CORRIDOR_Y))
    if return_to_start:
        pts.append(start)
    return np.array(pts, dtype=float)


def laboratory_world() -> LabWorld:
    """The built-in laboratory (40 m x 25 m): a corridor, seven labs with benches, tables, shelves, cabinets.

    In the spirit of the paper's experiment building (corridor and lab interiors, Figs 8-9). ``route`` visits
    every room and returns to the start along the corridor; :func:`laboratory_route` builds shorter ones.
    """
    places = {f"door_{r}": np.array([x, _CORRIDOR_Y]) for r, (x, _) in _LAB_DOORS.items()}
    places["start"] = np.array([1.5, _CORRIDOR_Y])
    return world_from_solids(_lab_solids(), "laboratory", laboratory_route(), places)


def long_corridor_world(length: float = 60.0, width: float = 2.0) -> LabWorld:
    """A long featureless corridor (degenerate for scan matching along x) closed at both ends, as a LabWorld."""
    t = _WALL
    solids = [_box(-t, -t, length + t, 0), _box(-t, width, length + t, width + t)]
    solids += [_box(-t, 0, 0, width), _box(length, 0, length + t, width)]
    route = np.array([[1.0, width / 2], [length - 1.0, width / 2]])
    return world_from_solids(solids, "corridor", route)


def image_segments(mask: BoolArray, resolution: float, origin: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Boundary segments (M, 4) of the occupied pixels of ``mask`` (rows = y up, row 0 at ``origin``'s y).

    Every edge between an occupied and a free pixel (or the image border) becomes part of a segment; collinear
    neighbouring edges are merged into one segment, so a straight wall is one segment per side.
    """
    m = np.asarray(mask, dtype=bool)
    ox, oy = origin
    out: list[FloatArray] = []
    # horizontal edges: between row i-1 and row i (i = 0..H), where the occupancy differs
    padded = np.pad(m, 1)
    horiz = padded[1:, 1:-1] != padded[:-1, 1:-1]  # (H+1, W)
    vert = padded[1:-1, 1:] != padded[1:-1, :-1]  # (H, W+1)

    def runs(row: BoolArray) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
        return np.flatnonzero(d == 1), np.flatnonzero(d == -1)

    for i in np.flatnonzero(horiz.any(axis=1)):
        s, e = runs(horiz[i])
        y = oy + i * resolution
        out.append(np.column_stack([ox + s * resolution, np.full(s.size, y), ox + e * resolution, np.full(s.size, y)]))
    for j in np.flatnonzero(vert.any(axis=0)):
        s, e = runs(vert[:, j])
        x = ox + j * resolution
        out.append(np.column_stack([np.full(s.size, x), oy + s * resolution, np.full(s.size, x), oy + e * resolution]))
    return np.vstack(out) if out else np.zeros((0, 4))


def world_from_image(
    path: str | Path,
    resolution: float | None = None,
    origin: tuple[float, float] | None = None,
    occupied_thresh: float | None = None,
    negate: bool | None = None,
) -> LabWorld:
    """A world from an occupancy image (PGM / PNG) or a ROS map_server YAML (which supplies the rest).

    A pixel is solid when its occupancy p = (255 - v) / 255 (v / 255 with ``negate``) exceeds
    ``occupied_thresh`` (map_server's rule; default 0.65, or the YAML's value). ``origin`` is the world position
    of the image's lower-left corner; ``resolution`` the pixel size (default 0.05 m, or the YAML's).
    """

    p = Path(path)
    if p.suffix.lower() in (".yaml", ".yml"):
        meta = read_map_yaml(p)
        img = read_image(meta.image_path)
        res = resolution if resolution is not None else meta.resolution
        org = origin if origin is not None else (meta.origin[0], meta.origin[1])
        thr = occupied_thresh if occupied_thresh is not None else meta.occupied_thresh
        neg = negate if negate is not None else meta.negate
    else:
        img = read_image(p)
        res = 0.05 if resolution is None else resolution
        org = (0.0, 0.0) if origin is None else origin
        thr = 0.65 if occupied_thresh is None else occupied_thresh
        neg = bool(negate)
    if res <= 0:
        raise InputError(f"resolution must be > 0, got {res}")
    gray = img.astype(float)
    if gray.ndim == 3:  # map_server averages the colour channels (alpha ignored)
        gray = gray[..., : min(3, gray.shape[2])].mean(axis=2)
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    occ = gray / scale if neg else (scale - gray) / scale
    mask = np.flipud(occ > thr)  # image row 0 is the top; grid row 0 the bottom
    segs = image_segments(mask, res, org)
    if segs.shape[0] == 0:
        raise InputError(f"{p}: no occupied pixels (threshold {thr})")
    return LabWorld(segments=segs, name=p.stem, image=(mask, float(res), (float(org[0]), float(org[1]))))


# --------------------------------------------------------------------------------------------------------
# Dynamic obstacles


@dataclass(frozen=True, eq=False)
class Person:
    """A person walking back and forth along a polyline at ``speed``, a disc of ``radius`` (as a 12-gon)."""

    path: FloatArray
    speed: float = 1.2
    radius: float = 0.25
    offset: float = 0.0  # metres along the path at t = 0

    def __post_init__(self) -> None:
        P = np.asarray(self.path, dtype=float)
        if P.ndim != 2 or P.shape[1] != 2 or P.shape[0] < 2:
            raise InputError(f"a person's path needs at least 2 points (K, 2), got shape {P.shape}")
        if self.speed < 0 or self.radius <= 0:
            raise InputError("a person needs speed >= 0 and radius > 0")
        object.__setattr__(self, "path", P)

    def position(self, t: float) -> FloatArray:
        seg = np.hypot(*np.diff(self.path, axis=0).T)
        total = float(seg.sum())
        if total == 0:
            return self.path[0].copy()
        s = (self.offset + self.speed * t) % (2 * total)
        s = 2 * total - s if s > total else s  # ping-pong
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, seg.size - 1))
        a = (s - cum[k]) / seg[k] if seg[k] > 0 else 0.0
        return self.path[k] + a * (self.path[k + 1] - self.path[k])

    def segments(self, t: float) -> FloatArray:
        c = self.position(t)
        ang = np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
        return segments_from_polygon(c + self.radius * np.column_stack([np.cos(ang), np.sin(ang)]))


def laboratory_people() -> list[Person]:
    """Two people walking the laboratory corridor in opposite directions, off the robot's centre line."""
    return [
        Person(np.array([[3.0, 11.55], [37.0, 11.55]]), speed=1.2),
        Person(np.array([[37.0, 12.95], [3.0, 12.95]]), speed=1.0, offset=10.0),
    ]


# --------------------------------------------------------------------------------------------------------
# Differential-drive robot, odometry, full runs


class DiffDriveConfig(Config):
    """The simulated robot: a differential drive following waypoints, its laser mount and message rates."""

    speed: float = cfield(0.5, "Cruise speed (the paper's robot drove at 0.5 m/s)", "m/s", gt=0)
    max_turn_rate: float = cfield(1.0, "Largest angular velocity", "rad/s", gt=0)
    heading_gain: float = cfield(2.0, "Angular velocity per rad of heading error", "1/s", gt=0)
    turn_in_place_angle: float = cfield(0.5, "Heading errors above this stop the robot to turn in place", "rad", gt=0)
    waypoint_tolerance: float = cfield(0.1, "A waypoint closer than this is reached", "m", gt=0)
    wheelbase: float = cfield(0.23, "Distance between the wheels (Kobuki base)", "m", gt=0)
    control_period: float = cfield(0.02, "Integration / control step", "s", gt=0)
    scan_rate: float = cfield(10.0, "Laser scans per second", "Hz", gt=0)
    odom_rate: float = cfield(50.0, "Odometry messages per second", "Hz", gt=0)
    laser_x: float = cfield(0.1, "Laser mount: x in base_link", "m")
    laser_y: float = cfield(0.0, "Laser mount: y in base_link", "m")
    laser_yaw: float = cfield(0.0, "Laser mount: yaw in base_link", "rad")
    max_duration: float = cfield(3600.0, "Stop after this much simulated time even if waypoints remain", "s", gt=0)

    def derived(self) -> dict[str, Any]:
        return {"steps_per_scan": self.steps_per(self.scan_rate), "steps_per_odom": self.steps_per(self.odom_rate)}

    def steps_per(self, rate: float) -> int:
        return max(1, round(1.0 / (rate * self.control_period)))


class OdometryErrorConfig(Config):
    """Wheel-odometry errors: systematic (wheel scale, wheelbase) and random (per wheel, grows with distance)."""

    left_scale_error: float = cfield(
        0.0003, "Left wheel distance scale error (measured = (1 + e) true)", "-", gt=-1, lt=1
    )
    right_scale_error: float = cfield(-0.0003, "Right wheel distance scale error", "-", gt=-1, lt=1)
    wheelbase_error: float = cfield(0.005, "Relative error of the wheelbase used to integrate odometry", "-", gt=-1)
    wheel_noise: float = cfield(
        0.001, "Random wheel-distance error: standard deviation per square root of distance", "m/sqrt(m)", ge=0
    )

    @classmethod
    def perfect(cls) -> OdometryErrorConfig:
        return cls(left_scale_error=0.0, right_scale_error=0.0, wheelbase_error=0.0, wheel_noise=0.0)


def _arc(pose: FloatArray, v: float, w: float, dt: float) -> FloatArray:
    """Exact unicycle integration over dt at constant (v, w)."""
    x, y, th = pose
    half = w * dt / 2
    chord = v * dt * (math.sin(half) / half if abs(half) > 1e-12 else 1.0)  # stable for w -> 0
    return np.array([x + chord * math.cos(th + half), y + chord * math.sin(th + half), th + w * dt])


def drive(
    waypoints: ArrayLike, robot: DiffDriveConfig, start_pose: ArrayLike | None = None
) -> tuple[FloatArray, FloatArray]:
    """Ground-truth motion through the waypoints: (poses (N+1, 3) at every control step, controls (N, 2) v, w).

    Pure pursuit of the current waypoint: w = k * heading error (clipped), v = cruise speed scaled by
    cos(heading error), zero when the error exceeds ``turn_in_place_angle``. Starts at the first waypoint facing
    the second unless ``start_pose`` is given.
    """
    W = np.asarray(waypoints, dtype=float)
    if W.ndim != 2 or W.shape[1] != 2 or W.shape[0] < 2:
        raise InputError(f"need at least 2 waypoints as (K, 2), got shape {W.shape}")
    if start_pose is None:
        d = W[1] - W[0]
        pose = np.array([W[0, 0], W[0, 1], math.atan2(d[1], d[0])])
        target = 1
    else:
        pose = np.asarray(start_pose, dtype=float).copy()
        target = 0
    dt = robot.control_period
    poses = [pose]
    controls: list[tuple[float, float]] = []
    max_steps = int(robot.max_duration / dt)
    for _ in range(max_steps):
        while target < W.shape[0] and math.hypot(*(W[target] - pose[:2])) < robot.waypoint_tolerance:
            target += 1
        if target >= W.shape[0]:
            break
        d = W[target] - pose[:2]
        err = math.atan2(d[1], d[0]) - pose[2]
        err = (err + math.pi) % (2 * math.pi) - math.pi
        w = max(-robot.max_turn_rate, min(robot.max_turn_rate, robot.heading_gain * err))
        v = 0.0 if abs(err) > robot.turn_in_place_angle else robot.speed * math.cos(err)
        v = min(v, math.hypot(*d) / dt)  # do not overshoot the last waypoint
        pose = _arc(pose, v, w, dt)
        pose[2] = (pose[2] + math.pi) % (2 * math.pi) - math.pi
        poses.append(pose)
        controls.append((v, w))
    return np.array(poses), np.array(controls, dtype=float).reshape(-1, 2)


def wheel_odometry(
    controls: ArrayLike,
    robot: DiffDriveConfig,
    errors: OdometryErrorConfig,
    start_pose: ArrayLike,
    rng: np.random.Generator | None = None,
) -> FloatArray:
    """Integrated wheel odometry (N+1, 3) from the true controls, with the configured errors.

    True wheel travels dl, dr = (v -/+ w b / 2) dt are measured as (1 + e) d + N(0, k^2 |d|); odometry
    integrates them with the erroneous wheelbase b (1 + e_b): ds = (dl + dr) / 2, dtheta = (dr - dl) / b', along
    the exact arc (so error-free odometry reproduces the ground truth). The random part's variance grows linearly
    with the distance each wheel rolls, so it does not depend on the control period.
    """
    U = np.asarray(controls, dtype=float).reshape(-1, 2)
    dt, b = robot.control_period, robot.wheelbase
    dl = (U[:, 0] - U[:, 1] * b / 2) * dt
    dr = (U[:, 0] + U[:, 1] * b / 2) * dt
    ml = dl * (1 + errors.left_scale_error)
    mr = dr * (1 + errors.right_scale_error)
    if errors.wheel_noise > 0:
        if rng is None:
            raise InputError("wheel_odometry needs a numpy Generator when wheel_noise > 0")
        ml = ml + errors.wheel_noise * np.sqrt(np.abs(dl)) * rng.standard_normal(dl.shape[0])
        mr = mr + errors.wheel_noise * np.sqrt(np.abs(dr)) * rng.standard_normal(dr.shape[0])
    ds = (ml + mr) / 2
    dth = (mr - ml) / (b * (1 + errors.wheelbase_error))
    p0 = np.asarray(start_pose, dtype=float)
    th = p0[2] + np.concatenate([[0.0], np.cumsum(dth)])
    mid = th[:-1] + dth / 2
    chord = ds * np.sinc(dth / (2 * np.pi))  # exact arc: chord 2 (ds / dth) sin(dth / 2) along the mid heading
    x = p0[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(mid))])
    y = p0[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(mid))])
    return np.column_stack([x, y, (th + np.pi) % (2 * np.pi) - np.pi])


def simulate_run(
    world: LabWorld | ArrayLike,
    waypoints: ArrayLike | None,
    laser: LaserModel,
    rng: np.random.Generator,
    *,
    robot: DiffDriveConfig | None = None,
    odometry_error: OdometryErrorConfig | None = None,
    people: Sequence[Person] = (),
    start_stamp: float = 0.0,
) -> Laser2DLog:
    """Drive the robot through ``waypoints`` (default: the world's route) and scan along the way.

    Returns a :class:`~icpslam.datasets.laserscan.Laser2DLog`: one :class:`LaserScan` per scan period with the
    odometry pose T_odom_base and the ground-truth T_world_base at its stamp (the odom frame coincides with the
    world frame at the start), the laser mount T_base_laser, ranges with +inf for no-returns; the odometry
    stream at ``odom_rate`` and the ground truth at the same stamps. Scans are instantaneous (no motion
    distortion). People are added to the world at each scan's time (they are not in the true occupancy).
    """
    w = as_world(world)
    rb = robot or DiffDriveConfig()
    oe = odometry_error or OdometryErrorConfig()
    route = waypoints if waypoints is not None else w.route
    if route is None:
        raise InputError("simulate_run needs waypoints (the world has no route)")
    truth, controls = drive(route, rb, None)
    odom = wheel_odometry(controls, rb, oe, truth[0], rng)
    dt = rb.control_period
    mount = np.array([rb.laser_x, rb.laser_y, rb.laser_yaw])
    k_scan, k_odom = rb.steps_per(rb.scan_rate), rb.steps_per(rb.odom_rate)
    steps = np.arange(truth.shape[0])
    stamps = np.asarray(start_stamp + steps * dt, dtype=np.float64)
    report = ReadReport(f"sim:{w.name or 'world'}", "sim")
    scans: list[LaserScan] = []
    for k in steps[::k_scan]:
        t = float(stamps[k])
        sensor = se2.compose_poses(truth[k], mount)
        segs = w.segments if not people else np.vstack([w.segments, *[p.segments(t - start_stamp) for p in people]])
        sim = simulate_scan(segs, sensor, laser, rng)
        ranges = np.where(np.isfinite(sim.ranges), sim.ranges, np.inf)
        valid, _, counts = classify_ranges(ranges, laser.range_min, laser.range_max)
        for key, val in counts.items():
            report.beams[key] += val
        scans.append(
            LaserScan(
                stamp=t,
                angle_min=laser.angle_min,
                angle_increment=laser.angle_increment,
                ranges=ranges,
                valid=valid,
                range_min=laser.range_min,
                range_max=laser.range_max,
                odom_pose=odom[k],
                T_base_laser=mount,
                true_pose=truth[k],
                seq=len(scans),
            )
        )
    report.counts["scans"] = len(scans)
    idx = steps[::k_odom]
    odometry = PoseSeries(stamps[idx], odom[idx], "odom", "base_link")
    ground_truth = PoseSeries(stamps[idx], truth[idx], "map", "base_link")
    params = {
        "world": w.name or "world",
        "laser": repr(laser.model_dump()),
        "duration_s": f"{float(stamps[-1] - stamps[0]):.3f}",
        "path_length_m": f"{float(np.hypot(*np.diff(truth[:, :2], axis=0).T).sum()):.3f}",
    }
    return Laser2DLog(scans, report, odometry, ground_truth, params)


def export_carmen(log: Laser2DLog, path: str | Path, **kwargs: Any) -> Path:
    """Write a simulated run as a CARMEN log (ground truth as TRUEPOS lines); see ``write_carmen``."""

    return write_carmen(path, log, **kwargs)


def export_rosbag(log: Laser2DLog, path: str | Path, **kwargs: Any) -> Path:
    """Write a simulated run as a ROS 2 bag (/scan, /odom, /tf, /tf_static, /ground_truth); see ``write_rosbag``."""

    return write_rosbag(path, log, **kwargs)
