"""3D LiDAR simulator: procedural outdoor worlds of analytic primitives, spinning-LiDAR presets, ground truth.

A **world** is a heightfield terrain plus oriented boxes (buildings, walls, parked cars, sheds), vertical
cylinders (poles, tree trunks) and axis-aligned ellipsoids (tree crowns, bushes), stored as arrays. Presets:
``urban`` (KITTI-like residential street grid), ``sparse`` (rolling open field / park with a few trees and poles:
MIM_SLAM's hard case) and ``campus`` (large buildings, lawns, tree groups).

A **trajectory** drives a figure eight (street grid or lemniscate) ``laps`` times with a lane offset between
laps, so places are revisited; the vehicle follows the terrain (roll and pitch from the terrain normal).

A **sensor** (:class:`SensorModel`, presets ``hdl64e``, ``vlp16``, ``os1-64``) fires every ring of one azimuth
column at once, column after column while it spins, so each column has its own time and its own sensor pose:
the raw points of a moving vehicle are distorted exactly as a real sweep (deskew with
:mod:`icpslam.spatial.deskew`).

Ray casting is vectorized: for each primitive within range, the rays whose (azimuth, elevation) grid cell can see
its bounding cylinder form a window; only those (ray, primitive) pairs are intersected in closed form. The terrain
z = h(x, y) is a sum of plane waves; its hit is the root of f(r) = o_z + r d_z - h(o_xy + r d_xy) found by
Newton's method from the tangent plane under the sensor.

Returns and effects: range noise (Gaussian, along the ray), random dropouts, a reflectivity-dependent maximum
range r_max(rho) = range_max sqrt(rho / rho_ref) (the 1/r^2 law of a Lambertian target; datasheet ranges are for
rho_ref = 0.8), no return at grazing incidence (|cos| below ``grazing_cos_min``), intensity = rho |cos| + noise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.lidar import LidarScan
from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se3

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]
WorldPreset = Literal["urban", "sparse", "campus"]
SensorName = Literal["hdl64e", "vlp16", "os1-64"]

# SemanticKITTI class ids, so simulated labels read like SemanticKITTI ``.label`` files.
LABEL_CAR = 10
LABEL_ROAD = 40
LABEL_SIDEWALK = 48
LABEL_BUILDING = 50
LABEL_FENCE = 51
LABEL_VEGETATION = 70
LABEL_TRUNK = 71
LABEL_TERRAIN = 72
LABEL_POLE = 80
GROUND_LABELS = (LABEL_ROAD, LABEL_SIDEWALK, LABEL_TERRAIN)
_GROUND_REFLECTIVITY = {LABEL_ROAD: 0.15, LABEL_SIDEWALK: 0.3, LABEL_TERRAIN: 0.4}
_GROUND_REFLECTIVITY_LUT = np.zeros(65536)
for _lab, _rho in _GROUND_REFLECTIVITY.items():
    _GROUND_REFLECTIVITY_LUT[_lab] = _rho


# ================================================================================================== sensor


class SensorModel(Config):
    """A spinning multi-beam LiDAR: ``rings`` beams fired together per azimuth column, ``columns`` per turn."""

    name: str = cfield("custom", "Sensor name")
    rings: int = cfield(64, "Number of beams (rings); ring 0 is the lowest", "beams", ge=1, le=512)
    elevation_min_deg: float = cfield(-24.8, "Elevation of the lowest beam", "deg", ge=-90, le=90)
    elevation_max_deg: float = cfield(2.0, "Elevation of the highest beam", "deg", ge=-90, le=90)
    elevation_split_deg: float | None = cfield(
        None, "Two beam blocks: the lower half of the rings spans min..split, the upper half split..max", "deg"
    )
    columns: int = cfield(2083, "Azimuth columns per revolution (360 deg / azimuth step)", "columns", ge=8)
    rate_hz: float = cfield(10.0, "Revolutions per second (one sweep = one frame)", "Hz", gt=0, le=100)
    range_min: float = cfield(0.9, "Returns closer than this are discarded", "m", ge=0)
    range_max: float = cfield(120.0, "Maximum range for a target of reflectivity reflectivity_ref", "m", gt=0)
    reflectivity_ref: float = cfield(0.8, "Reflectivity at which range_max is reached", "-", gt=0, le=1)
    range_noise_std: float = cfield(0.02, "Standard deviation of the Gaussian range noise", "m", ge=0)
    dropout_prob: float = cfield(0.005, "Probability that a return is lost at random", "-", ge=0, le=1)
    grazing_cos_min: float = cfield(
        0.02, "No return when the cosine of the incidence angle is below this", "-", ge=0, lt=1
    )
    intensity_noise_std: float = cfield(0.02, "Standard deviation of the intensity noise", "-", ge=0)
    mount_height: float = cfield(1.73, "Sensor height above the ground along the vehicle's z axis", "m", ge=0)
    clockwise: bool = cfield(True, "Spin direction seen from above (Velodyne and Ouster spin clockwise)")
    start_azimuth_deg: float = cfield(180.0, "Azimuth of the first column of a sweep (180 = behind)", "deg")
    stamp_at: Literal["start", "middle", "end"] = cfield(
        "start", "Which instant of the sweep the frame stamp (and its ground-truth pose) refers to"
    )

    def derived(self) -> dict[str, Any]:
        return {
            "rays_per_frame": self.rings * self.columns,
            "azimuth_step_deg": 360.0 / self.columns,
            "sweep_duration_s": 1.0 / self.rate_hz,
        }

    @property
    def period(self) -> float:
        return 1.0 / self.rate_hz

    def elevations(self) -> FloatArray:
        """(rings,) beam elevations in radians, ascending (ring 0 lowest)."""
        lo, hi = self.elevation_min_deg, self.elevation_max_deg
        if hi < lo:
            raise ConfigError(f"SensorModel {self.name}: elevation_max_deg {hi} < elevation_min_deg {lo}")
        if self.rings == 1:
            return np.deg2rad(np.array([lo]))
        if self.elevation_split_deg is None:
            return np.deg2rad(np.linspace(lo, hi, self.rings))
        k = self.rings // 2
        split = self.elevation_split_deg
        # Two blocks like the HDL-64E: a coarser lower block ending just below the split, a finer upper block.
        lower = np.linspace(lo, split, k, endpoint=False)
        upper = np.linspace(split, hi, self.rings - k)
        return np.deg2rad(np.concatenate([lower, upper]))

    def azimuths(self) -> FloatArray:
        """(columns,) azimuth of each column in the sensor frame (rad), in firing order."""
        step = 2.0 * np.pi / self.columns
        sign = -1.0 if self.clockwise else 1.0
        return np.deg2rad(self.start_azimuth_deg) + sign * step * np.arange(self.columns)

    def column_offsets(self) -> FloatArray:
        """(columns,) firing time of each column relative to the frame stamp (s)."""
        frac = np.arange(self.columns) / self.columns
        shift = {"start": 0.0, "middle": 0.5, "end": (self.columns - 1) / self.columns}[self.stamp_at]
        return (frac - shift) * self.period

    def directions(self) -> FloatArray:
        """(rings, columns, 3) unit ray directions in the sensor frame."""
        el = self.elevations()[:, None]
        az = self.azimuths()[None, :]
        return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], -1)


SENSOR_PRESETS: dict[str, SensorModel] = {
    # Velodyne HDL-64E (KITTI): +2.0 .. -24.8 deg in two blocks of 32 lasers (upper to about -8.3 deg). At
    # 10 Hz the azimuth step is about 0.17 deg (the datasheet's 0.09 deg holds at 5 Hz): 2083 columns make
    # 133k rays per sweep. KITTI's sensor sits 1.73 m above the road.
    "hdl64e": SensorModel(
        name="hdl64e",
        rings=64,
        elevation_min_deg=-24.8,
        elevation_max_deg=2.0,
        elevation_split_deg=-8.33,
        columns=2083,
        range_max=120.0,
        range_noise_std=0.02,
        mount_height=1.73,
    ),
    # Velodyne VLP-16: 16 beams, -15 .. +15 deg every 2 deg, 0.2 deg at 10 Hz, 100 m, +-3 cm.
    "vlp16": SensorModel(
        name="vlp16",
        rings=16,
        elevation_min_deg=-15.0,
        elevation_max_deg=15.0,
        columns=1800,
        range_max=100.0,
        range_noise_std=0.03,
        range_min=0.5,
        mount_height=1.2,
    ),
    # Ouster OS1-64: 64 beams over 45 deg (+-22.5), 1024 columns at 10 Hz, 120 m.
    "os1-64": SensorModel(
        name="os1-64",
        rings=64,
        elevation_min_deg=-22.5,
        elevation_max_deg=22.5,
        columns=1024,
        range_max=120.0,
        range_noise_std=0.03,
        range_min=0.5,
        mount_height=1.5,
    ),
}


def sensor_preset(name: str, **changes: Any) -> SensorModel:
    """A sensor preset by name (``hdl64e``, ``vlp16``, ``os1-64``), optionally with fields changed."""
    key = name.lower().replace("_", "-")
    key = {"hdl-64e": "hdl64e", "vlp-16": "vlp16", "os1": "os1-64", "os164": "os1-64"}.get(key, key)
    if key not in SENSOR_PRESETS:
        raise ConfigError(f"unknown sensor preset {name!r}; known: {sorted(SENSOR_PRESETS)}")
    base = SENSOR_PRESETS[key]
    return base.replace(**changes) if changes else base


# =================================================================================================== world


@dataclass(frozen=True)
class Terrain:
    """Heightfield z = base + sum_k a_k sin(kx_k x + ky_k y + phi_k): a smooth part and a roughness part."""

    amp: FloatArray
    kx: FloatArray
    ky: FloatArray
    phase: FloatArray
    n_smooth: int
    base: float = 0.0

    @staticmethod
    def random(
        rng: np.random.Generator,
        relief: float,
        wavelength: tuple[float, float],
        roughness: float,
        rough_wavelength: tuple[float, float] = (2.0, 6.0),
        n_smooth: int = 4,
        n_rough: int = 3,
    ) -> Terrain:
        """Random relief (total amplitude ``relief`` m) and roughness (total ``roughness`` m)."""

        def waves(n: int, total: float, lam: tuple[float, float]) -> tuple[FloatArray, ...]:
            if n == 0 or total <= 0:
                return (np.zeros(0),) * 4
            a = rng.uniform(0.5, 1.0, n)
            a *= total / a.sum()
            L = rng.uniform(lam[0], lam[1], n)
            th = rng.uniform(0, np.pi, n)
            k = 2 * np.pi / L
            return a, k * np.cos(th), k * np.sin(th), rng.uniform(0, 2 * np.pi, n)

        s = waves(n_smooth, relief, wavelength)
        r = waves(n_rough, roughness, rough_wavelength)
        return Terrain(
            amp=np.concatenate([s[0], r[0]]),
            kx=np.concatenate([s[1], r[1]]),
            ky=np.concatenate([s[2], r[2]]),
            phase=np.concatenate([s[3], r[3]]),
            n_smooth=int(s[0].size),
        )

    def _terms(self, smooth: bool) -> slice:
        return slice(0, self.n_smooth) if smooth else slice(0, self.amp.size)

    def height(self, x: FloatArray, y: FloatArray, smooth: bool = False) -> FloatArray:
        sl = self._terms(smooth)
        z = np.full(np.shape(x), self.base, dtype=float)
        for a, kx, ky, ph in zip(self.amp[sl], self.kx[sl], self.ky[sl], self.phase[sl], strict=True):
            z += a * np.sin(kx * x + ky * y + ph)
        return z

    def height_and_gradient(
        self, x: FloatArray, y: FloatArray, smooth: bool = False
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        sl = self._terms(smooth)
        z = np.full(np.shape(x), self.base, dtype=float)
        gx = np.zeros(np.shape(x))
        gy = np.zeros(np.shape(x))
        for a, kx, ky, ph in zip(self.amp[sl], self.kx[sl], self.ky[sl], self.phase[sl], strict=True):
            arg = kx * x + ky * y + ph
            z += a * np.sin(arg)
            c = a * np.cos(arg)
            gx += kx * c
            gy += ky * c
        return z, gx, gy

    def local(self, x0: float, y0: float) -> LocalTerrain:
        """The same heightfield in coordinates relative to (x0, y0), evaluated with float32 sines (fast)."""
        ph = np.mod(self.kx * x0 + self.ky * y0 + self.phase, 2 * np.pi)
        return LocalTerrain(self, x0, y0, ph)

    @property
    def max_slope(self) -> float:
        """An upper bound of |grad h|."""
        return float(np.sum(np.abs(self.amp) * np.hypot(self.kx, self.ky)))


@dataclass(frozen=True)
class LocalTerrain:
    """A :class:`Terrain` around (x0, y0): h(x0 + u, y0 + v) with the phases shifted, so the sine arguments stay
    small and float32 sines (tens of times faster than float64 ones in numpy) keep |error| below 1e-6 m within a
    few hundred metres."""

    terrain: Terrain
    x0: float
    y0: float
    phase: FloatArray

    def height_and_gradient(
        self, u: FloatArray, v: FloatArray, smooth: bool = False, gradient: bool = True
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        t = self.terrain
        n = t.n_smooth if smooth else t.amp.size
        z = np.full(np.shape(u), t.base, dtype=float)
        gx = np.zeros(np.shape(u)) if gradient else z
        gy = np.zeros(np.shape(u)) if gradient else z
        for k in range(n):
            arg = (t.kx[k] * u + t.ky[k] * v + self.phase[k]).astype(np.float32)
            z += t.amp[k] * np.sin(arg)
            if gradient:
                c = t.amp[k] * np.cos(arg)
                gx += t.kx[k] * c
                gy += t.ky[k] * c
        return z, gx, gy


@dataclass(frozen=True)
class Boxes:
    """Oriented boxes: centre (x, y, z of the box centre), half sizes, yaw about z."""

    center: FloatArray
    half: FloatArray
    yaw: FloatArray
    label: NDArray[np.uint16]
    reflectivity: FloatArray

    def __len__(self) -> int:
        return int(self.yaw.shape[0])


@dataclass(frozen=True)
class Cylinders:
    """Vertical cylinders with a flat top: axis (x, y), radius, bottom z0 and top z1."""

    xy: FloatArray
    radius: FloatArray
    z0: FloatArray
    z1: FloatArray
    label: NDArray[np.uint16]
    reflectivity: FloatArray

    def __len__(self) -> int:
        return int(self.radius.shape[0])


@dataclass(frozen=True)
class Ellipsoids:
    """Axis-aligned ellipsoids: centre, semi-axes; ``porosity`` = chance a ray passes through (foliage)."""

    center: FloatArray
    semi: FloatArray
    label: NDArray[np.uint16]
    reflectivity: FloatArray
    porosity: FloatArray

    def __len__(self) -> int:
        return int(self.center.shape[0])


class _PrimitiveLists:
    """Accumulates primitives while a world is built (plain lists, turned into arrays once)."""

    def __init__(self) -> None:
        self.box: list[FloatArray] = []  # rows: cx cy cz hx hy hz yaw label refl
        self.cyl: list[FloatArray] = []  # rows: x y r z0 z1 label refl
        self.ell: list[FloatArray] = []  # rows: cx cy cz sx sy sz label refl porosity

    def boxes(self) -> Boxes:
        A = np.vstack(self.box) if self.box else np.zeros((0, 9))
        return Boxes(A[:, 0:3].copy(), A[:, 3:6].copy(), A[:, 6].copy(), A[:, 7].astype(np.uint16), A[:, 8].copy())

    def cylinders(self) -> Cylinders:
        A = np.vstack(self.cyl) if self.cyl else np.zeros((0, 7))
        return Cylinders(
            A[:, 0:2].copy(), A[:, 2].copy(), A[:, 3].copy(), A[:, 4].copy(), A[:, 5].astype(np.uint16), A[:, 6].copy()
        )

    def ellipsoids(self) -> Ellipsoids:
        A = np.vstack(self.ell) if self.ell else np.zeros((0, 9))
        return Ellipsoids(A[:, 0:3].copy(), A[:, 3:6].copy(), A[:, 6].astype(np.uint16), A[:, 7].copy(), A[:, 8].copy())


@dataclass(frozen=True)
class LidarWorld:
    """A simulated outdoor world. Primitive ids: boxes first, then cylinders, then ellipsoids; ground is -1."""

    name: str
    terrain: Terrain
    boxes: Boxes
    cylinders: Cylinders
    ellipsoids: Ellipsoids
    bounds: tuple[float, float, float, float]  # xmin, xmax, ymin, ymax
    road_pitch: float | None = None  # street grid spacing (m) with a street through (0, 0); None = no streets
    road_half_width: float = 0.0
    sidewalk_width: float = 0.0

    @property
    def n_primitives(self) -> int:
        return len(self.boxes) + len(self.cylinders) + len(self.ellipsoids)

    def counts(self) -> dict[str, int]:
        return {"boxes": len(self.boxes), "cylinders": len(self.cylinders), "ellipsoids": len(self.ellipsoids)}

    @cached_property
    def _index(self) -> dict[str, tuple[cKDTree | None, float]]:
        """2D k-d trees over primitive centres with the largest horizontal radius of each type."""
        b, c, e = self.boxes, self.cylinders, self.ellipsoids
        out: dict[str, tuple[cKDTree | None, float]] = {}
        out["box"] = (
            (cKDTree(b.center[:, :2]), float(np.hypot(b.half[:, 0], b.half[:, 1]).max())) if len(b) else (None, 0.0)
        )
        out["cyl"] = (cKDTree(c.xy), float(c.radius.max())) if len(c) else (None, 0.0)
        out["ell"] = (cKDTree(e.center[:, :2]), float(e.semi[:, :2].max())) if len(e) else (None, 0.0)
        return out

    def near(self, kind: str, xy: FloatArray, radius: float) -> IntArray:
        """Indices of primitives of ``kind`` (box, cyl, ell) whose footprint may lie within ``radius`` of xy."""
        tree, rmax = self._index[kind]
        if tree is None:
            return np.zeros(0, dtype=np.intp)
        return np.asarray(tree.query_ball_point(xy, radius + rmax), dtype=np.intp)

    def ground_label(self, x: FloatArray, y: FloatArray) -> NDArray[np.uint16]:
        """Semantic class of the ground at (x, y): road, sidewalk or terrain."""
        out = np.full(np.shape(x), LABEL_TERRAIN, dtype=np.uint16)
        if self.road_pitch is None:
            return out
        b = self.road_pitch
        dx = np.abs(np.mod(x + b / 2, b) - b / 2)
        dy = np.abs(np.mod(y + b / 2, b) - b / 2)
        d = np.minimum(dx, dy)
        out[d <= self.road_half_width + self.sidewalk_width] = LABEL_SIDEWALK
        out[d <= self.road_half_width] = LABEL_ROAD
        return out

    def surface_distance(self, points: FloatArray, hit_id: NDArray[np.integer[Any]]) -> FloatArray:
        """Distance (m) from each world point to the surface of the primitive it is said to lie on (-1 = ground).

        Boxes and cylinders: exact distance to the surface; ellipsoids: (|q| - 1) * min semi-axis with q the point
        in unit-sphere coordinates (zero exactly on the surface); ground: vertical offset times cos(slope).
        """
        P = np.asarray(points, dtype=float)
        out = np.full(P.shape[0], np.nan)
        nb, nc = len(self.boxes), len(self.cylinders)
        g = hit_id < 0
        if np.any(g):
            z, gx, gy = self.terrain.height_and_gradient(P[g, 0], P[g, 1])
            out[g] = np.abs(P[g, 2] - z) / np.sqrt(1 + gx**2 + gy**2)
        m = (hit_id >= 0) & (hit_id < nb)
        if np.any(m):
            j = hit_id[m]
            q = P[m] - self.boxes.center[j]
            c, s = np.cos(self.boxes.yaw[j]), np.sin(self.boxes.yaw[j])
            lx, ly = c * q[:, 0] + s * q[:, 1], -s * q[:, 0] + c * q[:, 1]
            d = np.abs(np.column_stack([lx, ly, q[:, 2]])) - self.boxes.half[j]
            outside = np.linalg.norm(np.maximum(d, 0), axis=1)
            inside = np.minimum(d.max(axis=1), 0)
            out[m] = np.abs(outside + inside)
        m = (hit_id >= nb) & (hit_id < nb + nc)
        if np.any(m):
            j = hit_id[m] - nb
            cy = self.cylinders
            dr = np.hypot(P[m, 0] - cy.xy[j, 0], P[m, 1] - cy.xy[j, 1]) - cy.radius[j]
            zc = 0.5 * (cy.z0[j] + cy.z1[j])
            dz = np.abs(P[m, 2] - zc) - 0.5 * (cy.z1[j] - cy.z0[j])
            dd = np.column_stack([dr, dz])
            out[m] = np.abs(np.linalg.norm(np.maximum(dd, 0), axis=1) + np.minimum(dd.max(axis=1), 0))
        m = hit_id >= nb + nc
        if np.any(m):
            j = hit_id[m] - nb - nc
            e = self.ellipsoids
            q = (P[m] - e.center[j]) / e.semi[j]
            out[m] = np.abs(np.linalg.norm(q, axis=1) - 1.0) * e.semi[j].min(axis=1)
        return out

    def labels_of(self, hit_id: NDArray[np.integer[Any]], points: FloatArray) -> NDArray[np.uint16]:
        """Semantic class of each hit."""
        nb, nc = len(self.boxes), len(self.cylinders)
        lab = np.zeros(hit_id.shape[0], dtype=np.uint16)
        g = hit_id < 0
        lab[g] = self.ground_label(points[g, 0], points[g, 1])
        m = (hit_id >= 0) & (hit_id < nb)
        lab[m] = self.boxes.label[hit_id[m]]
        m = (hit_id >= nb) & (hit_id < nb + nc)
        lab[m] = self.cylinders.label[hit_id[m] - nb]
        m = hit_id >= nb + nc
        lab[m] = self.ellipsoids.label[hit_id[m] - nb - nc]
        return lab


# ============================================================================================== trajectory


def _fillet_closed(waypoints: FloatArray, radius: float, step: float) -> FloatArray:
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


def _grid_eight(W: float) -> FloatArray:
    """Figure eight on a street grid: two W x W squares sharing the intersection at the origin."""
    return np.array([[0, 0], [W, 0], [W, W], [0, W], [0, 0], [0, -W], [-W, -W], [-W, 0]], dtype=float)


def _lemniscate(a: float, step: float) -> FloatArray:
    """Lemniscate of Bernoulli with half-width ``a``, densely sampled (one lap)."""
    u = np.linspace(0, 2 * np.pi, 20000, endpoint=False)
    d = 1 + np.sin(u) ** 2
    P = np.column_stack([a * np.cos(u) / d, a * np.sin(u) * np.cos(u) / d])
    seg = np.linalg.norm(np.diff(np.vstack([P, P[:1]]), axis=0), axis=1)
    s = np.concatenate([[0], np.cumsum(seg)])
    targets = np.arange(0, s[-1], step)
    closed = np.vstack([P, P[:1]])
    return np.column_stack([np.interp(targets, s, closed[:, 0]), np.interp(targets, s, closed[:, 1])])


_LEMNISCATE_PERIMETER = 5.244115109  # perimeter of the lemniscate of Bernoulli with a = 1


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
) -> VehicleTrajectory:
    """Drive ``lap_path`` (dense, closed) ``laps`` times, alternate laps shifted sideways by ``lap_offset``, up to
    ``length`` metres, at ``speed`` slowed in curves to keep |lateral acceleration| <= ``lateral_accel``.

    The lap is smoothed by a periodic Gaussian of ``smoothing`` metres, so that its curvature (and the yaw rate)
    is continuous, as a steered vehicle's is: a circular fillet would make the yaw rate jump at its ends."""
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
    return VehicleTrajectory(s, xy, heading, t, terrain, mount_height, lap_len)


# ============================================================================================ world presets


class WorldConfig(Config):
    """What to simulate: world preset, its size, the route and the vehicle's speed."""

    preset: WorldPreset = cfield("sparse", "LidarWorld: urban (street grid), sparse (open field), campus (mixed)")
    length: float = cfield(2000.0, "Length of the trajectory", "m", gt=10)
    laps: int = cfield(2, "Times the figure eight is driven (each lap revisits the previous one)", "laps", ge=1)
    lap_offset: float = cfield(1.5, "Sideways shift of every second lap (a different lane)", "m", ge=0, le=5)
    speed: float | None = cfield(None, "Cruise speed (None = preset: urban 8, sparse 6, campus 5)", "m/s", gt=0)
    extent: float = cfield(2000.0, "Minimum width of the square world (it grows to hold the route)", "m", gt=0)
    block: float | None = cfield(None, "Street-grid pitch (None = preset: urban 80, campus 160)", "m", gt=10)


_PRESET_SPEED = {"urban": 8.0, "sparse": 6.0, "campus": 5.0}
_PRESET_BLOCK = {"urban": 80.0, "campus": 160.0}
_CORNER_RADIUS = 9.0
_ROAD_HALF = 5.5
_SIDEWALK = 3.0


@dataclass(frozen=True)
class Scenario:
    """A world, a trajectory through it and the sensor that rides it."""

    world: LidarWorld
    trajectory: VehicleTrajectory
    sensor: SensorModel
    config: WorldConfig
    seed: int

    def simulator(self) -> LidarSimulator:
        return LidarSimulator(self.world, self.trajectory, self.sensor, np.random.default_rng([self.seed, 1]))


def make_scenario(config: WorldConfig, sensor: SensorModel, seed: int = 0) -> Scenario:
    """Build the world and trajectory of ``config`` for ``sensor``, reproducibly from ``seed``."""
    rng = np.random.default_rng([seed, 0])
    preset = config.preset
    laps = config.laps
    lap_len = config.length / laps
    speed = config.speed or _PRESET_SPEED[preset]
    if preset in ("urban", "campus"):
        # Each 90-degree fillet shortens a lap by (2 - pi/2) r; an eight has six corners.
        W = (lap_len + 6 * (2 - np.pi / 2) * _CORNER_RADIUS) / 8.0
        W = max(W, 3 * _CORNER_RADIUS)
        nominal = config.block or _PRESET_BLOCK[preset]
        pitch = W / max(1, round(W / nominal))
        lap_path = _fillet_closed(_grid_eight(W), _CORNER_RADIUS, 0.25)
        half_span = W
    else:
        a = lap_len / _LEMNISCATE_PERIMETER
        lap_path = _lemniscate(a, 0.25)
        pitch = 0.0
        half_span = a
    margin = sensor.range_max + 30.0
    half = max(config.extent / 2, half_span + margin)
    bounds = (-half, half, -half, half)
    if preset == "urban":
        terrain = Terrain.random(rng, relief=1.5, wavelength=(400, 900), roughness=0.005)
    elif preset == "campus":
        terrain = Terrain.random(rng, relief=2.5, wavelength=(300, 700), roughness=0.015)
    else:
        terrain = Terrain.random(rng, relief=6.0, wavelength=(250, 600), roughness=0.03)
    traj = make_trajectory(
        lap_path,
        terrain,
        laps=laps,
        length=config.length,
        speed=speed,
        lap_offset=config.lap_offset,
        mount_height=sensor.mount_height,
    )
    prims = _PrimitiveLists()
    route_tree = cKDTree(lap_path)
    if preset == "urban":
        _build_urban(prims, rng, bounds, pitch, terrain)
        world = LidarWorld("urban", terrain, prims.boxes(), prims.cylinders(), prims.ellipsoids(), bounds, pitch,
                      _ROAD_HALF, _SIDEWALK)  # fmt: skip
    elif preset == "campus":
        _build_campus(prims, rng, bounds, pitch, terrain)
        world = LidarWorld("campus", terrain, prims.boxes(), prims.cylinders(), prims.ellipsoids(), bounds, pitch,
                      _ROAD_HALF, _SIDEWALK)  # fmt: skip
    else:
        _build_sparse(prims, rng, bounds, terrain, lap_path, route_tree, config.lap_offset)
        world = LidarWorld("sparse", terrain, prims.boxes(), prims.cylinders(), prims.ellipsoids(), bounds)
    return Scenario(world, traj, sensor, config, seed)


def _ground_z(terrain: Terrain, x: FloatArray, y: FloatArray, half_x: FloatArray, half_y: FloatArray) -> FloatArray:
    """Lowest terrain height under a footprint (sampled at centre and corners), so objects never float."""
    zs = [terrain.height(x, y)]
    for sx in (-1, 1):
        for sy in (-1, 1):
            zs.append(terrain.height(x + sx * half_x, y + sy * half_y))
    return np.min(zs, axis=0) - 0.05


def _add_trees(
    prims: _PrimitiveLists, rng: np.random.Generator, x: FloatArray, y: FloatArray, terrain: Terrain, scale: float = 1.0
) -> None:
    n = x.size
    if n == 0:
        return
    r_trunk = rng.uniform(0.12, 0.35, n) * scale
    crown_r = rng.uniform(1.5, 3.5, n) * scale
    crown_h = crown_r * rng.uniform(0.9, 1.6, n)
    trunk_h = rng.uniform(1.8, 4.0, n) * scale
    z0 = _ground_z(terrain, x, y, r_trunk, r_trunk)
    z1 = z0 + trunk_h + 0.4 * crown_h  # the trunk reaches into the crown
    prims.cyl.append(np.column_stack([x, y, r_trunk, z0, z1, np.full(n, LABEL_TRUNK), rng.uniform(0.3, 0.5, n)]))
    cz = z0 + trunk_h + crown_h
    prims.ell.append(
        np.column_stack(
            [
                x + rng.normal(0, 0.2, n),
                y + rng.normal(0, 0.2, n),
                cz,
                crown_r * rng.uniform(0.85, 1.15, n),
                crown_r * rng.uniform(0.85, 1.15, n),
                crown_h,
                np.full(n, LABEL_VEGETATION),
                rng.uniform(0.4, 0.7, n),
                rng.uniform(0.2, 0.45, n),
            ]
        )
    )


def _add_poles(
    prims: _PrimitiveLists, rng: np.random.Generator, x: FloatArray, y: FloatArray, terrain: Terrain,
    height: tuple[float, float] = (5.0, 9.0),
) -> None:  # fmt: skip
    n = x.size
    if n == 0:
        return
    r = rng.uniform(0.08, 0.18, n)
    z0 = _ground_z(terrain, x, y, r, r)
    z1 = z0 + rng.uniform(height[0], height[1], n)
    prims.cyl.append(np.column_stack([x, y, r, z0, z1, np.full(n, LABEL_POLE), rng.uniform(0.5, 0.8, n)]))


def _add_boxes(
    prims: _PrimitiveLists,
    rng: np.random.Generator,
    x: FloatArray,
    y: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    height: FloatArray,
    yaw: FloatArray,
    label: int,
    refl: tuple[float, float],
    terrain: Terrain,
) -> None:
    n = x.size
    if n == 0:
        return
    zb = _ground_z(terrain, x, y, hx + hy, hx + hy)
    hz = height / 2
    prims.box.append(
        np.column_stack([x, y, zb + hz, hx, hy, hz, yaw, np.full(n, label), rng.uniform(refl[0], refl[1], n)])
    )


def _street_lines(bounds: tuple[float, float, float, float], pitch: float) -> tuple[FloatArray, FloatArray]:
    xs = np.arange(math.ceil(bounds[0] / pitch), math.floor(bounds[1] / pitch) + 1, dtype=float) * pitch
    ys = np.arange(math.ceil(bounds[2] / pitch), math.floor(bounds[3] / pitch) + 1, dtype=float) * pitch
    return xs, ys


def _along_streets(
    rng: np.random.Generator,
    bounds: tuple[float, float, float, float],
    pitch: float,
    offset: float,
    spacing: float,
    keep: float,
    clear: float,
) -> tuple[FloatArray, FloatArray]:
    """Points on both sides of every street at ``offset`` from its centreline, every ~``spacing`` m, each kept
    with probability ``keep``, none within ``clear`` m of a crossing street's side."""
    xs, ys = _street_lines(bounds, pitch)
    out_x, out_y = [], []
    for lines, horizontal in ((ys, True), (xs, False)):
        lo, hi = (bounds[0], bounds[1]) if horizontal else (bounds[2], bounds[3])
        u = np.arange(lo, hi, spacing)
        for c in lines:
            for side in (-1.0, 1.0):
                uu = u + rng.uniform(-0.3, 0.3, u.size) * spacing
                m = rng.random(u.size) < keep
                # distance to the nearest crossing street centreline
                dcross = np.abs(np.mod(uu + pitch / 2, pitch) - pitch / 2)
                m &= dcross > offset + clear
                vv = np.full(int(m.sum()), c + side * offset)
                if horizontal:
                    out_x.append(uu[m])
                    out_y.append(vv)
                else:
                    out_x.append(vv)
                    out_y.append(uu[m])
    if not out_x:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(out_x), np.concatenate(out_y)


def _build_urban(
    prims: _PrimitiveLists, rng: np.random.Generator, bounds: tuple[float, float, float, float], pitch: float,
    terrain: Terrain,
) -> None:  # fmt: skip
    """Residential blocks: rows of houses along every block edge, trees and poles on the sidewalks, parked cars."""
    xs, ys = _street_lines(bounds, pitch)
    inner = _ROAD_HALF + _SIDEWALK  # from a street centreline to the block's property line
    edge_len = pitch - 2 * inner
    if edge_len > 6:
        # Blocks: lower-left corners (xs[i], ys[j]); 12% are parks with trees only.
        gx_, gy_ = np.meshgrid(xs[:-1], ys[:-1], indexing="ij")
        bx, by = gx_.ravel(), gy_.ravel()
        park = rng.random(bx.size) < 0.12
        # Four edges per block, each a run of houses set back from the property line.
        K = math.ceil(edge_len / 8.0) + 1
        for e in range(4):
            nb = bx.size
            w = rng.uniform(8, 22, (nb, K))
            gap = rng.uniform(1, 7, (nb, K))
            end = np.cumsum(w + gap, axis=1) - gap
            ok = (end <= edge_len) & ~park[:, None]
            centre_u = end - w / 2
            depth = np.minimum(rng.uniform(8, 16, (nb, K)), edge_len / 2 - 1)
            setback = rng.uniform(1.5, 5.0, (nb, K))
            height = rng.uniform(5, 14, (nb, K)) * np.where(rng.random((nb, K)) < 0.15, 1.8, 1.0)
            u0 = inner + centre_u  # along the edge, from the block corner
            v0 = inner + setback + depth / 2  # into the block
            if e == 0:  # south edge, along +x
                cx, cy = bx[:, None] + u0, by[:, None] + v0
                hx, hy = w / 2, depth / 2
            elif e == 1:  # north edge
                cx, cy = bx[:, None] + u0, by[:, None] + pitch - v0
                hx, hy = w / 2, depth / 2
            elif e == 2:  # west edge, along +y
                cx, cy = bx[:, None] + v0, by[:, None] + u0
                hx, hy = depth / 2, w / 2
            else:  # east edge
                cx, cy = bx[:, None] + pitch - v0, by[:, None] + u0
                hx, hy = depth / 2, w / 2
            ok &= np.minimum(hx, hy) > 1.0
            _add_boxes(prims, rng, cx[ok], cy[ok], hx[ok], hy[ok], height[ok], np.zeros(int(ok.sum())),
                       LABEL_BUILDING, (0.25, 0.6), terrain)  # fmt: skip
        # Parks: a few trees inside.
        px, py = bx[park], by[park]
        if px.size and edge_len > 10:
            m = 6
            tx = px[:, None] + inner + rng.uniform(3, edge_len - 3, (px.size, m))
            ty = py[:, None] + inner + rng.uniform(3, edge_len - 3, (px.size, m))
            _add_trees(prims, rng, tx.ravel(), ty.ravel(), terrain)
        # Garden walls / fences along some property lines.
        fw = rng.random(bx.size) < 0.3
        if np.any(fw):
            n = int(fw.sum())
            L = rng.uniform(5, min(20, edge_len), n) / 2
            _add_boxes(prims, rng, bx[fw] + inner + L + rng.uniform(0, edge_len - 2 * L), by[fw] + inner + 0.2,
                       L, np.full(n, 0.15), rng.uniform(1.0, 2.0, n), np.zeros(n), LABEL_FENCE, (0.2, 0.4),
                       terrain)  # fmt: skip
    tx, ty = _along_streets(rng, bounds, pitch, _ROAD_HALF + 1.2, 12.0, 0.55, 3.0)
    _add_trees(prims, rng, tx, ty, terrain, scale=0.9)
    qx, qy = _along_streets(rng, bounds, pitch, _ROAD_HALF + 0.5, 30.0, 0.8, 1.0)
    _add_poles(prims, rng, qx, qy, terrain)
    # Parked cars at the kerb, oriented with the street.
    cx, cy = _along_streets(rng, bounds, pitch, _ROAD_HALF - 1.1, 7.0, 0.3, 6.0)
    if cx.size:
        horiz = np.isclose(np.mod(cy + _ROAD_HALF, pitch), 0, atol=2.5) | np.isclose(
            np.mod(cy - _ROAD_HALF, pitch), 0, atol=2.5
        )
        hx = np.where(horiz, 2.2, 0.9)
        hy = np.where(horiz, 0.9, 2.2)
        _add_boxes(prims, rng, cx, cy, hx, hy, rng.uniform(1.4, 1.7, cx.size), np.zeros(cx.size), LABEL_CAR,
                   (0.3, 0.9), terrain)  # fmt: skip


def _build_campus(
    prims: _PrimitiveLists, rng: np.random.Generator, bounds: tuple[float, float, float, float], pitch: float,
    terrain: Terrain,
) -> None:  # fmt: skip
    """Large buildings on lawns, groups of trees, poles along the roads, low walls and hedges."""
    xs, ys = _street_lines(bounds, pitch)
    inner = _ROAD_HALF + _SIDEWALK
    edge_len = pitch - 2 * inner
    if edge_len > 10:
        gx_, gy_ = np.meshgrid(xs[:-1], ys[:-1], indexing="ij")
        bx, by = gx_.ravel(), gy_.ravel()
        nb = bx.size
        for _ in range(3):
            present = rng.random(nb) < 0.7
            hx = np.minimum(rng.uniform(10, 35, nb), edge_len / 2 - 4)
            hy = np.minimum(rng.uniform(10, 35, nb), edge_len / 2 - 4)
            ok = present & (hx > 3) & (hy > 3)
            cx = bx + inner + hx + 3 + rng.random(nb) * np.maximum(edge_len - 2 * hx - 6, 0)
            cy = by + inner + hy + 3 + rng.random(nb) * np.maximum(edge_len - 2 * hy - 6, 0)
            _add_boxes(prims, rng, cx[ok], cy[ok], hx[ok], hy[ok], rng.uniform(8, 25, int(ok.sum())),
                       np.zeros(int(ok.sum())), LABEL_BUILDING, (0.3, 0.6), terrain)  # fmt: skip
        # tree groups on the lawns
        groups = 4
        gx = bx[:, None] + inner + rng.uniform(5, edge_len - 5, (nb, groups))
        gy = by[:, None] + inner + rng.uniform(5, edge_len - 5, (nb, groups))
        per = 4
        tx = (gx[..., None] + rng.normal(0, 6, (nb, groups, per))).ravel()
        ty = (gy[..., None] + rng.normal(0, 6, (nb, groups, per))).ravel()
        lo_x = np.repeat(bx, groups * per) + inner + 1
        lo_y = np.repeat(by, groups * per) + inner + 1
        ok = (tx > lo_x) & (tx < lo_x + edge_len - 2) & (ty > lo_y) & (ty < lo_y + edge_len - 2)
        _add_trees(prims, rng, tx[ok], ty[ok], terrain)
        # low walls along some block edges
        m = rng.random(nb) < 0.4
        n = int(m.sum())
        if n:
            L = rng.uniform(min(15.0, edge_len / 4), edge_len / 2, n) / 2
            _add_boxes(prims, rng, bx[m] + inner + L + 2, by[m] + inner + 0.4, L, np.full(n, 0.25),
                       rng.uniform(0.5, 1.2, n), np.zeros(n), LABEL_FENCE, (0.3, 0.5), terrain)  # fmt: skip
        # hedges: elongated low ellipsoids along the west edges
        m = rng.random(nb) < 0.4
        n = int(m.sum())
        if n:
            sy_ = rng.uniform(4, 10, n)
            prims.ell.append(
                np.column_stack(
                    [
                        bx[m] + inner + 1.0,
                        by[m] + inner + sy_ + rng.uniform(0, max(edge_len - 25, 1), n),
                        terrain.height(bx[m] + inner + 1.0, by[m] + inner + sy_) + 0.4,
                        np.full(n, 0.8),
                        sy_,
                        np.full(n, 0.9),
                        np.full(n, LABEL_VEGETATION),
                        rng.uniform(0.4, 0.6, n),
                        np.full(n, 0.1),
                    ]
                )
            )
    qx, qy = _along_streets(rng, bounds, pitch, _ROAD_HALF + 0.6, 35.0, 0.8, 1.0)
    _add_poles(prims, rng, qx, qy, terrain)
    tx, ty = _along_streets(rng, bounds, pitch, _ROAD_HALF + 1.5, 15.0, 0.35, 3.0)
    _add_trees(prims, rng, tx, ty, terrain)


def _build_sparse(
    prims: _PrimitiveLists,
    rng: np.random.Generator,
    bounds: tuple[float, float, float, float],
    terrain: Terrain,
    lap_path: FloatArray,
    route: cKDTree,
    lap_offset: float,
) -> None:
    """Open rolling field: scattered trees and bushes, a few trees along the track, a power line of poles, a few
    sheds; nothing on the track itself."""
    xmin, xmax, ymin, ymax = bounds
    area = (xmax - xmin) * (ymax - ymin)
    clear = 4.0 + lap_offset

    def scatter(density: float, min_clear: float) -> tuple[FloatArray, FloatArray]:
        n = rng.poisson(density * area)
        x = rng.uniform(xmin, xmax, n)
        y = rng.uniform(ymin, ymax, n)
        d, _ = route.query(np.column_stack([x, y]))
        ok = d > min_clear
        return x[ok], y[ok]

    # Trees: one per ~2500 m^2 on average, half of them in loose groves.
    tx, ty = scatter(1 / 4000, clear + 3.5)
    gx, gy = scatter(1 / 40000, clear + 15)
    k = 6
    gtx = (gx[:, None] + rng.normal(0, 8, (gx.size, k))).ravel()
    gty = (gy[:, None] + rng.normal(0, 8, (gy.size, k))).ravel()
    if gtx.size:
        d, _ = route.query(np.column_stack([gtx, gty]))
        gtx, gty = gtx[d > clear + 3.5], gty[d > clear + 3.5]
    # Sparse roadside trees: every ~25 m along the track, each side kept with probability 0.35.
    step = max(1, round(25.0 / 0.25))
    P = lap_path[::step]
    tang = np.roll(P, -1, axis=0) - np.roll(P, 1, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    nrm = np.column_stack([-tang[:, 1], tang[:, 0]])
    side_x: list[FloatArray] = []
    side_y: list[FloatArray] = []
    for side in (-1.0, 1.0):
        off = np.asarray(side * (clear + rng.uniform(3.5, 9.0, P.shape[0])), dtype=float)
        q = P + off[:, None] * nrm + rng.normal(0, 2.0, P.shape)
        keep = rng.random(P.shape[0]) < 0.35
        d, _ = route.query(q)
        keep &= d > clear + 3.0
        side_x.append(q[keep, 0])
        side_y.append(q[keep, 1])
    _add_trees(prims, rng, np.concatenate([tx, gtx, *side_x]), np.concatenate([ty, gty, *side_y]), terrain)
    # Bushes: small low ellipsoids.
    bx, by = scatter(1 / 4000, clear + 1.5)
    n = bx.size
    if n:
        s = rng.uniform(0.5, 1.4, n)
        prims.ell.append(
            np.column_stack(
                [bx, by, terrain.height(bx, by) + 0.3 * s, s * rng.uniform(0.8, 1.3, n), s * rng.uniform(0.8, 1.3, n),
                 s * rng.uniform(0.5, 0.9, n), np.full(n, LABEL_VEGETATION), rng.uniform(0.4, 0.6, n),
                 np.full(n, 0.15)]
            )
        )  # fmt: skip
    # Power lines: straight rows of poles every ~50 m.
    for _ in range(max(1, round(area / 1.5e6))):
        p0 = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
        th = rng.uniform(0, np.pi)
        L = 2 * max(xmax - xmin, ymax - ymin)
        u = np.arange(-L / 2, L / 2, 50.0)
        px, py = p0[0] + u * np.cos(th), p0[1] + u * np.sin(th)
        inside = (px > xmin) & (px < xmax) & (py > ymin) & (py < ymax)
        px, py = px[inside], py[inside]
        if px.size:
            d, _ = route.query(np.column_stack([px, py]))
            _add_poles(prims, rng, px[d > clear], py[d > clear], terrain, height=(8.0, 11.0))
    # Isolated posts (signs, markers) near the track.
    sx, sy = scatter(1 / 20000, clear + 1.0)
    _add_poles(prims, rng, sx, sy, terrain, height=(1.5, 3.0))
    # A few sheds.
    hx_, hy_ = scatter(1 / 80000, clear + 10)
    n = hx_.size
    _add_boxes(prims, rng, hx_, hy_, rng.uniform(2, 5, n), rng.uniform(2, 4, n), rng.uniform(2.5, 4.5, n),
               rng.uniform(0, np.pi, n), LABEL_BUILDING, (0.3, 0.6), terrain)  # fmt: skip


# ============================================================================================== ray casting


def _window_pairs(
    ring_lo: IntArray, ring_hi: IntArray, col_lo: IntArray, n_col: IntArray, columns: int
) -> tuple[IntArray, IntArray]:
    """(primitive, ray) pairs for rectangular ray windows [ring_lo, ring_hi) x [col_lo, col_lo + n_col) mod columns."""
    n_ring = np.maximum(ring_hi - ring_lo, 0)
    counts = n_ring * n_col
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    obj = np.repeat(np.arange(counts.size), counts)
    start = np.cumsum(counts) - counts
    k = np.arange(total) - start[obj]
    nc = n_col[obj]
    ring = ring_lo[obj] + k // nc
    col = np.mod(col_lo[obj] + k % nc, columns)
    return obj, ring * columns + col


@dataclass(frozen=True)
class _SweepGeometry:
    """Everything ray casting needs about one sweep: per-column poses and world-frame rays."""

    origins: FloatArray  # (columns, 3)
    dirs: FloatArray  # (rings * columns, 3) world frame
    T_stamp: FloatArray  # (4, 4)
    margin_t: float  # max sensor displacement from the stamp pose during the sweep (m)
    margin_a: float  # tilt + max rotation from the stamp pose during the sweep (rad)


@dataclass(frozen=True)
class SimFrame:
    """One simulated sweep with its ground truth.

    ``scan.points`` are the raw (distorted) points, each in the sensor frame at its own firing time, with
    ``scan.times`` relative to ``scan.stamp`` and ``scan.T_world_lidar`` the true pose at the stamp.
    ``points_undistorted`` are the same measurements expressed in the sensor frame at the stamp (what a perfect
    deskew produces), ``points_world`` the noise-free hit points in the world, ``hit_id`` the primitive hit.
    """

    scan: LidarScan
    points_undistorted: FloatArray
    points_world: FloatArray
    hit_id: NDArray[np.int32]
    ranges_true: FloatArray
    timing_ms: dict[str, float] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)


class LidarSimulator:
    """Casts a sensor's sweeps through a world along a trajectory. ``frame(k)`` is reproducible on its own."""

    def __init__(
        self, world: LidarWorld, trajectory: VehicleTrajectory, sensor: SensorModel, rng: np.random.Generator
    ) -> None:
        self.world = world
        self.trajectory = trajectory
        self.sensor = sensor
        self._seed = int(rng.integers(0, 2**63 - 1))
        D = sensor.directions()  # (rings, columns, 3)
        self._dirs_s = D.reshape(-1, 3)
        self._dirs_cols = np.ascontiguousarray(D.transpose(1, 2, 0))  # (columns, 3, rings)
        self._col = np.tile(np.arange(sensor.columns), sensor.rings)  # column of each ray (ring-major order)
        self._ring = np.repeat(np.arange(sensor.rings), sensor.columns)
        self._elev = sensor.elevations()
        self._az = sensor.azimuths()
        self._offsets = sensor.column_offsets()
        self._shift = -float(self._offsets[0])  # stamp - sweep start

    @property
    def n_frames(self) -> int:
        """Whole sweeps that fit in the trajectory's duration."""
        return max(0, math.floor((self.trajectory.duration - self.sensor.period) * self.sensor.rate_hz) + 1)

    def stamp(self, k: int) -> float:
        return k * self.sensor.period + self._shift

    def ground_truth(self, frames: range | None = None) -> FloatArray:
        ks = np.arange(self.n_frames) if frames is None else np.asarray(list(frames))
        return self.trajectory.poses_at(np.asarray(ks * self.sensor.period + self._shift, dtype=float))

    def _geometry(self, stamp: float) -> _SweepGeometry:
        T_cols = self.trajectory.poses_at(stamp + self._offsets)
        T_s = self.trajectory.poses_at(np.array([stamp]))[0]
        R = T_cols[:, :3, :3]
        # (columns, 3, 3) @ (columns, 3, rings): batched small matrix products, then back to ring-major rays.
        dirs = np.matmul(R, self._dirs_cols).transpose(2, 0, 1).reshape(-1, 3)
        origins = T_cols[:, :3, 3]
        margin_t = float(np.linalg.norm(origins - T_s[:3, 3], axis=1).max())
        rel = np.einsum("ji,cjk->cik", T_s[:3, :3], R)
        rot = float(se3.rotation_angle(rel).max())
        tilt = float(np.arccos(np.clip(T_s[2, 2], -1, 1)))
        return _SweepGeometry(origins, dirs, T_s, margin_t, tilt + rot + 1e-3)

    def _windows(
        self, geo: _SweepGeometry, cxy: FloatArray, r_xy: FloatArray, zb: FloatArray, zt: FloatArray
    ) -> tuple[IntArray, IntArray, IntArray, IntArray]:
        """Ray windows (ring range, column range) that can see each bounding cylinder (centre, radius, z range)."""
        s = self.sensor
        o = geo.T_stamp[:3, 3]
        fwd = geo.T_stamp[:3, 0]
        yaw = math.atan2(fwd[1], fwd[0])
        R_eff = r_xy + geo.margin_t
        rel = cxy - o[:2]
        d_xy = np.hypot(rel[:, 0], rel[:, 1])
        az_c = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
        inside = d_xy <= R_eff + 0.05
        half_az = np.where(inside, np.pi, np.arcsin(np.clip(R_eff / np.maximum(d_xy, 1e-9), 0, 1)))
        d_min = np.maximum(d_xy - R_eff, 0.05)
        d_max = d_xy + R_eff
        lo_z = zb - o[2] - geo.margin_t
        hi_z = zt - o[2] + geo.margin_t
        el_hi = np.arctan2(hi_z, np.where(hi_z > 0, d_min, d_max))
        el_lo = np.arctan2(lo_z, np.where(lo_z < 0, d_min, d_max))
        ma = geo.margin_a
        el_abs = max(abs(float(self._elev[0])), abs(float(self._elev[-1])))
        half_az = np.minimum(half_az + ma / math.cos(min(el_abs + ma, 1.5)), np.pi)
        ring_lo = np.searchsorted(self._elev, el_lo - ma, side="left")
        ring_hi = np.searchsorted(self._elev, el_hi + ma, side="right")
        cols = s.columns
        step = 2 * np.pi / cols
        az0 = math.radians(s.start_azimuth_deg)
        if s.clockwise:  # column c looks at az0 - c * step
            c_start = np.floor((az0 - (az_c + half_az)) / step).astype(np.intp)
        else:
            c_start = np.floor((az_c - half_az - az0) / step).astype(np.intp)
        n_col = np.minimum(np.ceil(2 * half_az / step).astype(np.intp) + 2, cols)
        full = half_az >= np.pi - 1e-9
        c_start = np.where(full, 0, np.mod(c_start, cols))
        n_col = np.where(full, cols, n_col)
        return ring_lo.astype(np.intp), ring_hi.astype(np.intp), c_start, n_col

    def _cast_objects(
        self, geo: _SweepGeometry, rng: np.random.Generator, best: FloatArray, best_id: NDArray[np.int32],
        best_cos: FloatArray, counts: dict[str, int],
    ) -> None:  # fmt: skip
        """Intersect the rays with every primitive in range, keeping the nearest hit per ray (in place).

        Each (ray, primitive) pair is solved in closed form on component arrays: slabs in the box frame for
        boxes, the quadratic of the circle plus the top cap for cylinders, the unit-sphere quadratic in scaled
        coordinates for ellipsoids.
        """
        w = self.world
        cols = self.sensor.columns
        o = geo.T_stamp[:3, 3]
        reach = self.sensor.range_max + geo.margin_t
        nb, nc = len(w.boxes), len(w.cylinders)
        pairs_total = 0
        eps = 1e-6
        OX, OY, OZ = geo.origins[:, 0].copy(), geo.origins[:, 1].copy(), geo.origins[:, 2].copy()
        DX, DY, DZ = geo.dirs[:, 0].copy(), geo.dirs[:, 1].copy(), geo.dirs[:, 2].copy()
        col_of = self._col

        def rays_of(ray: IntArray) -> tuple[FloatArray, ...]:
            c = col_of[ray]
            return OX[c], OY[c], OZ[c], DX[ray], DY[ray], DZ[ray]

        def commit(obj_ids: IntArray, ray: IntArray, t: FloatArray, cosv: FloatArray) -> None:
            # Keep pairs nearer than the running best, reduce per ray, then record the winners.
            near = t < best[ray]
            ray, t, cosv, obj_ids = ray[near], t[near], cosv[near], obj_ids[near]
            np.minimum.at(best, ray, t)
            win = t == best[ray]
            best_id[ray[win]] = obj_ids[win]
            best_cos[ray[win]] = cosv[win]

        # ---- boxes
        idx = w.near("box", o[:2], reach)
        if idx.size:
            b = w.boxes
            c, h = b.center[idx], b.half[idx]
            rl, rh, c0, ncol = self._windows(
                geo, c[:, :2], np.hypot(h[:, 0], h[:, 1]), c[:, 2] - h[:, 2], c[:, 2] + h[:, 2]
            )
            obj, ray = _window_pairs(rl, rh, c0, ncol, cols)
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                cyaw, syaw = np.cos(b.yaw[idx])[obj], np.sin(b.yaw[idx])[obj]
                px, py, pz = ox - c[obj, 0], oy - c[obj, 1], oz - c[obj, 2]
                lx, ly = cyaw * px + syaw * py, -syaw * px + cyaw * py
                ux, uy = cyaw * dx + syaw * dy, -syaw * dx + cyaw * dy
                tn, tf = [], []
                with np.errstate(divide="ignore", invalid="ignore"):
                    for lo, u, hh in ((lx, ux, h[obj, 0]), (ly, uy, h[obj, 1]), (pz, dz, h[obj, 2])):
                        t1 = (-hh - lo) / u
                        t2 = (hh - lo) / u
                        tn.append(np.fmin(t1, t2))  # fmin/fmax ignore the NaN of 0/0 (ray in a slab plane)
                        tf.append(np.fmax(t1, t2))
                t_in = np.fmax(np.fmax(tn[0], tn[1]), tn[2])
                t_out = np.fmin(np.fmin(tf[0], tf[1]), tf[2])
                ok = (t_in <= t_out) & (t_in > eps)
                t = np.where(ok, t_in, np.inf)
                # incidence: the direction component along the entry face's normal
                cosv = np.where(t_in == tn[0], np.abs(ux), np.where(t_in == tn[1], np.abs(uy), np.abs(dz)))
                commit(idx[obj], ray, t, cosv)
        # ---- cylinders
        idx = w.near("cyl", o[:2], reach)
        if idx.size:
            cyl = w.cylinders
            rl, rh, c0, ncol = self._windows(geo, cyl.xy[idx], cyl.radius[idx], cyl.z0[idx], cyl.z1[idx])
            obj, ray = _window_pairs(rl, rh, c0, ncol, cols)
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                px = ox - cyl.xy[idx, 0][obj]
                py = oy - cyl.xy[idx, 1][obj]
                r = cyl.radius[idx][obj]
                z0, z1 = cyl.z0[idx][obj], cyl.z1[idx][obj]
                a = dx * dx + dy * dy
                bq = px * dx + py * dy
                cq = px * px + py * py - r * r
                disc = bq * bq - a * cq
                with np.errstate(invalid="ignore", divide="ignore"):
                    ts = (-bq - np.sqrt(disc)) / a
                    tc = (z1 - oz) / dz
                z = oz + ts * dz
                side = (disc > 0) & (a > 1e-12) & (ts > eps) & (z >= z0) & (z <= z1)
                t_side = np.where(side, ts, np.inf)
                qx = px + tc * dx
                qy = py + tc * dy
                cap = (dz < 0) & (tc > eps) & (qx * qx + qy * qy <= r * r)
                t_cap = np.where(cap, tc, np.inf)
                t = np.minimum(t_side, t_cap)
                with np.errstate(invalid="ignore"):
                    cos_side = np.abs((px + ts * dx) * dx + (py + ts * dy) * dy) / r
                cosv = np.where(t_cap < t_side, np.abs(dz), cos_side)
                commit(idx[obj] + nb, ray, t, cosv)
        # ---- ellipsoids
        idx = w.near("ell", o[:2], reach)
        if idx.size:
            e = w.ellipsoids
            c, sm = e.center[idx], e.semi[idx]
            rl, rh, c0, ncol = self._windows(
                geo, c[:, :2], sm[:, :2].max(axis=1), c[:, 2] - sm[:, 2], c[:, 2] + sm[:, 2]
            )
            obj, ray = _window_pairs(rl, rh, c0, ncol, cols)
            pairs_total += obj.size
            if obj.size:
                ox, oy, oz, dx, dy, dz = rays_of(ray)
                sx, sy, sz = sm[obj, 0], sm[obj, 1], sm[obj, 2]
                qx, qy, qz = (ox - c[obj, 0]) / sx, (oy - c[obj, 1]) / sy, (oz - c[obj, 2]) / sz
                vx, vy, vz = dx / sx, dy / sy, dz / sz
                a = vx * vx + vy * vy + vz * vz
                bq = qx * vx + qy * vy + qz * vz
                cq = qx * qx + qy * qy + qz * qz - 1.0
                disc = bq * bq - a * cq
                with np.errstate(invalid="ignore"):
                    t = (-bq - np.sqrt(disc)) / a
                ok = (disc > 0) & (t > eps) & (rng.random(t.size) >= e.porosity[idx][obj])
                t = np.where(ok, t, np.inf)
                tq = np.where(ok, t, 0.0)
                # normal: gradient of |q|^2 in world units, (q / s) at the hit
                nx, ny, nz = (qx + tq * vx) / sx, (qy + tq * vy) / sy, (qz + tq * vz) / sz
                nn = np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
                cosv = np.abs(nx * dx + ny * dy + nz * dz) / nn
                commit(idx[obj] + nb + nc, ray, t, cosv)
        counts["pairs_tested"] = int(pairs_total)

    def _cast_ground(
        self, geo: _SweepGeometry, best: FloatArray, best_id: NDArray[np.int32], best_cos: FloatArray,
        counts: dict[str, int],
    ) -> None:  # fmt: skip
        """Terrain hits, the first root of f(r) = o_z + r d_z - h(o_xy + r d_xy), in two stages.

        1. Newton's method on the smooth relief only, from the tangent plane under each column.
        2. The roughness moves the root by at most A / |f'| (A = total roughness amplitude): sample f over that
           bracket, keep the first sign change and refine it by regula falsi (Illinois variant).
        Rays whose smooth f' is not negative (looking up the local slope) or without a sign change get no
        ground hit; they are counted in ``ground_not_converged``.
        """
        o_s = geo.T_stamp[:3, 3]
        terr = self.world.terrain.local(float(o_s[0]), float(o_s[1]))
        O = geo.origins - np.array([o_s[0], o_s[1], 0.0])  # horizontal coordinates relative to the sensor
        h0, gx0, gy0 = terr.height_and_gradient(O[:, 0], O[:, 1], smooth=True)
        col = self._col
        D = geo.dirs
        denom = gx0[col] * D[:, 0] + gy0[col] * D[:, 1] - D[:, 2]
        cand = np.flatnonzero(denom > 1e-4)
        r = (O[col[cand], 2] - h0[col[cand]]) / denom[cand]
        reach = self.sensor.range_max * 1.05
        keep = (r > 0) & (r < reach * 1.5)
        cand, r = cand[keep], r[keep]
        oc = O[col[cand]]
        dc = D[cand]
        n0 = cand.size

        def f_of(
            rr: FloatArray, o: FloatArray, d: FloatArray, smooth: bool, grad: bool = True
        ) -> tuple[FloatArray, FloatArray]:
            x = o[:, 0] + rr * d[:, 0]
            y = o[:, 1] + rr * d[:, 1]
            z, gx, gy = terr.height_and_gradient(x, y, smooth=smooth, gradient=grad)
            fv = o[:, 2] + rr * d[:, 2] - z
            return fv, (d[:, 2] - gx * d[:, 0] - gy * d[:, 1]) if grad else fv

        # Stage 1: Newton on the smooth relief, iterating only on the rays not yet converged.
        ok = np.ones(n0, dtype=bool)
        fp = np.full(n0, -1.0)
        active = np.arange(n0)
        for _ in range(10):
            fv, fpa = f_of(r[active], oc[active], dc[active], smooth=True)
            fp[active] = fpa
            bad = fpa >= -1e-4
            ok[active[bad]] = False
            step = np.where(bad, 0.0, fv / np.where(bad, -1.0, fpa))
            r[active] -= np.clip(step, -30.0, 30.0)
            active = active[(np.abs(step) > 1e-5) & ~bad]
            if active.size == 0:
                break
        ok &= (r > 0) & (r < reach)
        cand, r, oc, dc, fp = cand[ok], r[ok], oc[ok], dc[ok], fp[ok]
        t_all = self.world.terrain
        rough = float(np.abs(t_all.amp[t_all.n_smooth :]).sum())
        if rough > 0:
            # Stage 2: bracket of the rough root, first sign change, regula falsi (Illinois).
            half = 1.5 * rough / np.abs(fp) + 1e-3
            lo = np.maximum(r - half, 1e-3)
            hi = r + half
            m = 7
            grid = lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, m)[None, :]
            fg = np.empty_like(grid)
            for k in range(m):
                fg[:, k] = f_of(grid[:, k], oc, dc, smooth=False, grad=False)[0]
            below = fg < 0
            first = np.argmax(below, axis=1)
            found = below.any(axis=1) & (first > 0)
            idx = np.flatnonzero(found)
            a = grid[idx, first[idx] - 1]
            b = grid[idx, first[idx]]
            fa = fg[idx, first[idx] - 1]
            fb = fg[idx, first[idx]]
            cand, oc, dc = cand[idx], oc[idx], dc[idx]
            side = np.zeros(idx.size, dtype=np.int8)
            c = a.copy()
            active = np.arange(idx.size)
            for _ in range(16):
                aa, bb, fa_, fb_ = a[active], b[active], fa[active], fb[active]
                cc = (aa * fb_ - bb * fa_) / (fb_ - fa_)
                fc = f_of(cc, oc[active], dc[active], smooth=False, grad=False)[0]
                above = fc > 0  # root in [c, b]
                sd = side[active]
                a[active] = np.where(above, cc, aa)
                fa[active] = np.where(above, fc, fa_)
                b[active] = np.where(above, bb, cc)
                fb[active] = np.where(above, fb_, fc)
                # Illinois: halve the stale end's value when the same end moves twice in a row.
                fb[active] = np.where(above & (sd == 1), fb[active] * 0.5, fb[active])
                fa[active] = np.where(~above & (sd == -1), fa[active] * 0.5, fa[active])
                side[active] = np.where(above, 1, -1)
                c[active] = cc
                active = active[np.abs(fc) >= 1e-7]
                if active.size == 0:
                    break
            r = c
        fv, _ = f_of(r, oc, dc, smooth=False, grad=False)
        good = (np.abs(fv) < 1e-5) & (r > 0) & (r < reach)
        counts["ground_not_converged"] = int(n0 - np.count_nonzero(good))
        cand, r, oc, dc = cand[good], r[good], oc[good], dc[good]
        x = oc[:, 0] + r * dc[:, 0]
        y = oc[:, 1] + r * dc[:, 1]
        _, gx, gy = terr.height_and_gradient(x, y)
        nrm = np.column_stack([-gx, -gy, np.ones_like(gx)])
        nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
        cosv = np.abs(nrm[:, 0] * dc[:, 0] + nrm[:, 1] * dc[:, 1] + nrm[:, 2] * dc[:, 2])
        better = r < best[cand]
        c_idx = cand[better]
        best[c_idx] = r[better]
        best_id[c_idx] = -1
        best_cos[c_idx] = cosv[better]

    def frame(self, k: int) -> SimFrame:
        """Simulate sweep ``k`` (0-based); the same k always gives the same frame."""
        if not 0 <= k < max(self.n_frames, 1):
            raise InputError(f"frame {k} outside 0..{self.n_frames - 1}")
        rng = np.random.default_rng([self._seed, k])
        s = self.sensor
        timing: dict[str, float] = {}
        counts: dict[str, int] = {}
        t0 = time.perf_counter()
        stamp = self.stamp(k)
        geo = self._geometry(stamp)
        n_rays = s.rings * s.columns
        best = np.full(n_rays, np.inf)
        best_id = np.full(n_rays, -2, dtype=np.int32)
        best_cos = np.zeros(n_rays)
        t1 = time.perf_counter()
        self._cast_objects(geo, rng, best, best_id, best_cos, counts)
        t2 = time.perf_counter()
        self._cast_ground(geo, best, best_id, best_cos, counts)
        t3 = time.perf_counter()
        # ---- sensor effects
        col, ring = self._col, self._ring
        hit = np.isfinite(best)
        ids = np.flatnonzero(hit)
        r_true = best[ids]
        hid = best_id[ids]
        cosv = best_cos[ids]
        cid = col[ids]
        O = np.take(geo.origins, cid, axis=0)
        Dw = np.take(geo.dirs, ids, axis=0)
        P_world = O + r_true[:, None] * Dw
        labels = self.world.labels_of(hid, P_world)
        refl = np.empty(ids.size)
        nb, nc = len(self.world.boxes), len(self.world.cylinders)
        g = hid < 0
        refl[g] = _GROUND_REFLECTIVITY_LUT[labels[g]]
        m = (hid >= 0) & (hid < nb)
        refl[m] = self.world.boxes.reflectivity[hid[m]]
        m = (hid >= nb) & (hid < nb + nc)
        refl[m] = self.world.cylinders.reflectivity[hid[m] - nb]
        m = hid >= nb + nc
        refl[m] = self.world.ellipsoids.reflectivity[hid[m] - nb - nc]
        r_max = s.range_max * np.sqrt(np.minimum(refl / s.reflectivity_ref, 1.0))
        valid = (r_true >= s.range_min) & (r_true <= r_max) & (cosv >= s.grazing_cos_min)
        counts["rays"] = n_rays
        counts["hits"] = int(ids.size)
        counts["out_of_range_or_grazing"] = int(ids.size - np.count_nonzero(valid))
        drop = rng.random(ids.size) < s.dropout_prob
        counts["dropouts"] = int(np.count_nonzero(valid & drop))
        valid &= ~drop
        ids, hid, labels, cid = ids[valid], hid[valid], labels[valid], cid[valid]
        r_true, cosv, refl, P_world = r_true[valid], cosv[valid], refl[valid], P_world[valid]
        O, Dw = O[valid], Dw[valid]
        r_meas = r_true + rng.normal(0.0, s.range_noise_std, r_true.size) if s.range_noise_std > 0 else r_true
        pts = r_meas[:, None] * np.take(self._dirs_s, ids, axis=0)
        P_meas_world = O + r_meas[:, None] * Dw
        T_inv = se3.inverse(geo.T_stamp)
        undist = P_meas_world @ T_inv[:3, :3].T + T_inv[:3, 3]
        intensity = np.clip(refl * cosv + rng.normal(0, s.intensity_noise_std, refl.size), 0.0, 1.0)
        instance = np.where(hid >= 0, (hid + 1) % 65536, 0).astype(np.uint32)
        lab32 = labels.astype(np.uint32) | (instance << np.uint32(16))
        t4 = time.perf_counter()
        timing.update(
            geometry_ms=(t1 - t0) * 1e3,
            objects_ms=(t2 - t1) * 1e3,
            ground_ms=(t3 - t2) * 1e3,
            effects_ms=(t4 - t3) * 1e3,
            total_ms=(t4 - t0) * 1e3,
        )
        counts["points"] = int(ids.size)
        scan = LidarScan(
            points=pts,
            stamp=stamp,
            index=k,
            times=self._offsets[cid],
            intensity=intensity,
            ring=ring[ids].astype(np.int16),
            labels=lab32,
            T_world_lidar=geo.T_stamp.copy(),
            source=f"sim:{self.world.name}:{s.name}",
        )
        return SimFrame(scan, undist, P_world, hid.astype(np.int32), r_true, timing, counts)

    def frames(self, frames: range | None = None) -> Iterator[SimFrame]:
        for k in frames if frames is not None else range(self.n_frames):
            yield self.frame(k)


# ==================================================================================================== output

# LiDAR -> cam0 axes as in KITTI (x right, y down, z forward in the camera), with KITTI-like offsets.
T_CAM0_LIDAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])


def revisit_stats(positions: FloatArray, stamps: FloatArray, radius: float = 5.0, min_gap: float = 30.0) -> int:
    """Frames that come within ``radius`` m of a frame at least ``min_gap`` s older (loop-closure chances)."""
    if positions.shape[0] < 2:
        return 0
    tree = cKDTree(positions[:, :2])
    pairs = tree.query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return 0
    dt = np.abs(stamps[pairs[:, 1]] - stamps[pairs[:, 0]])
    late = np.maximum(pairs[:, 0], pairs[:, 1])[dt >= min_gap]
    return int(np.unique(late).size)


def write_kitti_sequence(
    out: str | Path,
    sim: LidarSimulator,
    frames: range | None = None,
    sequence: str = "00",
    log: Any = None,
) -> dict[str, Any]:
    """Simulate ``frames`` and write them in the KITTI odometry layout under ``out/sequences/<sequence>/``.

    Files: ``velodyne/%06d.bin`` (float32 x y z intensity), ``calib.txt`` (Tr = T_cam0_lidar), ``times.txt``,
    ``poses.txt`` (cam0 frame like KITTI's ground truth, also as ``out/poses/<sequence>.txt``), and icpslam's
    sidecars ``velodyne_times/%06d.bin`` (float32 s from the stamp), ``velodyne_rings/%06d.bin`` (uint16) and
    ``labels/%06d.label`` (SemanticKITTI layout), plus ``poses_lidar_tum.txt`` (T_world_lidar with stamps, in the
    LiDAR frame of frame 0). Returns per-frame statistics. Each file is written atomically.
    """
    from icpslam.datasets.kitti import LABELS_DIR, RINGS_DIR, TIMES_DIR, write_calib, write_velodyne_bin
    from icpslam.datasets.trajectory import write_kitti_trajectory, write_tum_trajectory
    from icpslam.outputs import atomic_open, write_text

    root = Path(out)
    seq_dir = root / "sequences" / sequence
    ks = list(frames if frames is not None else range(sim.n_frames))
    if not ks:
        raise InputError("no frames to write (trajectory shorter than one sweep?)")
    stamps: list[float] = []
    poses: list[FloatArray] = []
    ms: list[float] = []
    npts: list[int] = []
    for k in ks:
        fr = sim.frame(k)
        sc = fr.scan
        name = f"{len(stamps):06d}"
        write_velodyne_bin(seq_dir / "velodyne" / f"{name}.bin", sc.points, sc.intensity)
        assert sc.times is not None and sc.ring is not None and sc.labels is not None
        for sub, arr, suffix in (
            (TIMES_DIR, sc.times.astype(np.float32), ".bin"),
            (RINGS_DIR, sc.ring.astype(np.uint16), ".bin"),
            (LABELS_DIR, sc.labels.astype(np.uint32), ".label"),
        ):
            with atomic_open(seq_dir / sub / f"{name}{suffix}", "wb") as fh:
                fh.write(arr.tobytes())
        stamps.append(sc.stamp)
        assert sc.T_world_lidar is not None
        poses.append(sc.T_world_lidar)
        ms.append(fr.timing_ms["total_ms"])
        npts.append(len(sc))
        if log is not None:
            log(f"frame {name}: {len(sc)} points, {fr.timing_ms['total_ms']:.0f} ms")
    T_w = np.asarray(poses)
    T_0k = se3.inverse(T_w[0]) @ T_w  # world = LiDAR frame of frame 0, like KITTI
    Tr = T_CAM0_LIDAR
    P_cam = Tr @ T_0k @ se3.inverse(Tr)
    write_calib(seq_dir / "calib.txt", Tr, P=np.array([[700.0, 0, 610, 0], [0, 700.0, 185, 0], [0, 0, 1, 0]]))
    st = np.asarray(stamps)
    write_text(seq_dir / "times.txt", "".join(f"{t:.6e}\n" for t in st))
    write_kitti_trajectory(seq_dir / "poses.txt", P_cam)
    write_kitti_trajectory(root / "poses" / f"{sequence}.txt", P_cam)
    write_tum_trajectory(seq_dir / "poses_lidar_tum.txt", T_0k, st)
    steps = np.linalg.norm(np.diff(T_w[:, :3, 3], axis=0), axis=1) if len(ks) > 1 else np.zeros(0)
    return {
        "frames": len(ks),
        "points_per_frame_mean": float(np.mean(npts)),
        "sim_ms_per_frame_median": float(np.median(ms)),
        "path_length_m": float(steps.sum()),
        "revisit_frames": revisit_stats(T_w[:, :3, 3], st),
        "T_world_lidar0": T_w[0].tolist(),
    }


def plot_world(scenario: Scenario, path: str | Path, frame: SimFrame | None = None) -> Path:
    """Top view of the world (terrain height, primitives) and the trajectory; optionally one frame's points."""
    from matplotlib.collections import EllipseCollection, PatchCollection
    from matplotlib.patches import Polygon

    from icpslam.viz.figures import pyplot, save_figure

    plt = pyplot()

    w = scenario.world
    xy = scenario.trajectory.xy
    pad = 60.0
    xmin, xmax = max(w.bounds[0], xy[:, 0].min() - pad - 60), min(w.bounds[1], xy[:, 0].max() + pad + 60)
    ymin, ymax = max(w.bounds[2], xy[:, 1].min() - pad - 60), min(w.bounds[3], xy[:, 1].max() + pad + 60)
    fig, ax = plt.subplots(figsize=(8, 8 * (ymax - ymin) / (xmax - xmin) + 0.6), dpi=110)
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, 300), np.linspace(ymin, ymax, 300))
    hz = w.terrain.height(gx, gy, smooth=True)
    im = ax.imshow(hz, extent=(xmin, xmax, ymin, ymax), origin="lower", cmap="YlGn", alpha=0.55)
    fig.colorbar(im, ax=ax, fraction=0.035, label="terrain height (m)")
    if w.road_pitch:
        lab = w.ground_label(gx, gy)
        ax.contourf(gx, gy, (lab == LABEL_ROAD).astype(float), levels=[0.5, 1.5], colors=["0.75"], alpha=0.8)
    b = w.boxes
    inb = (b.center[:, 0] > xmin) & (b.center[:, 0] < xmax) & (b.center[:, 1] > ymin) & (b.center[:, 1] < ymax)
    polys = []
    for j in np.flatnonzero(inb):
        c, s = math.cos(b.yaw[j]), math.sin(b.yaw[j])
        Rm = np.array([[c, -s], [s, c]])
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * b.half[j, :2]
        polys.append(Polygon(corners @ Rm.T + b.center[j, :2]))
    colors = [
        "tab:brown" if lab == LABEL_BUILDING else "tab:blue" if lab == LABEL_CAR else "0.3" for lab in b.label[inb]
    ]
    ax.add_collection(PatchCollection(polys, facecolors=colors, edgecolors="k", linewidths=0.3))
    e = w.ellipsoids
    ine = (e.center[:, 0] > xmin) & (e.center[:, 0] < xmax) & (e.center[:, 1] > ymin) & (e.center[:, 1] < ymax)
    ax.add_collection(
        EllipseCollection(
            2 * e.semi[ine, 0],
            2 * e.semi[ine, 1],
            np.zeros(int(ine.sum())),
            units="xy",
            offsets=e.center[ine, :2],
            offset_transform=ax.transData,
            facecolors="forestgreen",
            alpha=0.6,
        )
    )
    cyl = w.cylinders
    poles = cyl.label == LABEL_POLE
    inc = (cyl.xy[:, 0] > xmin) & (cyl.xy[:, 0] < xmax) & (cyl.xy[:, 1] > ymin) & (cyl.xy[:, 1] < ymax)
    ax.plot(cyl.xy[inc & poles, 0], cyl.xy[inc & poles, 1], "k.", ms=2.5, label="poles")
    ax.plot(xy[:, 0], xy[:, 1], "r-", lw=0.8, label="trajectory")
    ax.plot(xy[0, 0], xy[0, 1], "ro", ms=5)
    if frame is not None:
        P = frame.points_world[:: max(1, len(frame.points_world) // 20000)]
        ax.plot(P[:, 0], P[:, 1], ",", color="tab:purple", alpha=0.5)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    cnt = w.counts()
    ax.set_title(
        f"{w.name}: {cnt['boxes']} boxes, {cnt['cylinders']} cylinders, {cnt['ellipsoids']} ellipsoids; "
        f"{scenario.trajectory.length:.0f} m",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


_LABEL_COLORS = {
    LABEL_CAR: "tab:blue",
    LABEL_ROAD: "0.55",
    LABEL_SIDEWALK: "0.75",
    LABEL_BUILDING: "tab:brown",
    LABEL_FENCE: "tab:orange",
    LABEL_VEGETATION: "forestgreen",
    LABEL_TRUNK: "saddlebrown",
    LABEL_TERRAIN: "yellowgreen",
    LABEL_POLE: "k",
}
_LABEL_NAMES = {
    LABEL_CAR: "car",
    LABEL_ROAD: "road",
    LABEL_SIDEWALK: "sidewalk",
    LABEL_BUILDING: "building",
    LABEL_FENCE: "fence/wall",
    LABEL_VEGETATION: "vegetation",
    LABEL_TRUNK: "trunk",
    LABEL_TERRAIN: "terrain",
    LABEL_POLE: "pole",
}


def plot_scan(frame: SimFrame, path: str | Path, radius: float = 60.0) -> Path:
    """Bird's-eye and side views of one simulated sweep (raw points, sensor frame), coloured by class."""
    from icpslam.viz.figures import pyplot, save_figure

    plt = pyplot()

    P = frame.scan.points
    assert frame.scan.labels is not None
    lab = (frame.scan.labels & 0xFFFF).astype(int)
    near = np.hypot(P[:, 0], P[:, 1]) < radius
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 10.5), dpi=110, gridspec_kw={"height_ratios": [3, 1]})
    for code, colour in _LABEL_COLORS.items():
        m = near & (lab == code)
        if not np.any(m):
            continue
        a1.scatter(P[m, 0], P[m, 1], s=0.15, c=colour, label=_LABEL_NAMES[code], linewidths=0)
        side = m & (np.abs(P[:, 1]) < 8)
        a2.scatter(P[side, 0], P[side, 2], s=0.3, c=colour, linewidths=0)
    a1.set_aspect("equal")
    a1.set_xlim(-radius, radius)
    a1.set_ylim(-radius, radius)
    a1.set_xlabel("x (m, forward)")
    a1.set_ylabel("y (m, left)")
    a1.legend(loc="upper right", fontsize=7, markerscale=20)
    a1.set_title(f"{frame.scan.source}: frame {frame.scan.index}, {len(frame.scan)} points (raw sweep)", fontsize=9)
    a2.set_xlim(-radius, radius)
    a2.set_ylim(-4, 16)
    a2.set_xlabel("x (m)")
    a2.set_ylabel("z (m)")
    a2.set_title("side view, |y| < 8 m (z stretched x2)", fontsize=9)
    a2.set_aspect(2.0)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


def simulate_kitti(
    out: str | Path,
    config: WorldConfig,
    sensor: SensorModel,
    seed: int = 0,
    frames: int | None = None,
    stride: int = 1,
    sequence: str = "00",
    plot: bool = True,
) -> dict[str, Any]:
    """The ``icpslam sim lidar3d`` run: build the scenario, write the KITTI-layout sequence and the run files
    (config.yaml, metrics.json, log.txt, world.png and scan.png of the first frame) into ``out``; returns the
    metrics."""
    from icpslam.outputs import RunDir

    if stride < 1:
        raise InputError(f"stride must be >= 1, got {stride}")
    run = RunDir(out)
    t0 = time.perf_counter()
    sc = make_scenario(config, sensor, seed)
    sim = sc.simulator()
    t_world = time.perf_counter() - t0
    ks = range(0, sim.n_frames, stride)
    if frames is not None:
        ks = ks[:frames]
    run.log(
        f"world {sc.world.name}: {sc.world.counts()} in {t_world:.2f} s; trajectory {sc.trajectory.length:.1f} m, "
        f"{sc.trajectory.duration:.1f} s; {len(ks)} frames of {sim.n_frames}"
    )
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)

    t1 = time.perf_counter()
    stats = write_kitti_sequence(run.path, sim, ks, sequence, log=log)
    wall = time.perf_counter() - t1
    for k, line in enumerate(lines):
        if k % 100 == 0 or k == len(lines) - 1:
            run.log(line)
    if plot and len(ks):
        first = sim.frame(ks[0])
        plot_world(sc, run.file("world.png"), first)
        plot_scan(first, run.file("scan.png"))
    metrics = {
        "frames": stats["frames"],
        "points_per_frame_mean": stats["points_per_frame_mean"],
        "sim_ms_per_frame_median": stats["sim_ms_per_frame_median"],
        "wall_s_per_frame_mean": wall / max(stats["frames"], 1),
        "path_length_m": stats["path_length_m"],
        "duration_s": float(len(ks) * stride * sensor.period),
        "revisit_frames": stats["revisit_frames"],
        "world_width_m": float(sc.world.bounds[1] - sc.world.bounds[0]),
        "world_boxes": len(sc.world.boxes),
        "world_cylinders": len(sc.world.cylinders),
        "world_ellipsoids": len(sc.world.ellipsoids),
        "seed": seed,
    }
    run.save_config(
        config,
        sensor,
        extra={
            "seed": seed,
            "stride": stride,
            "sequence": sequence,
            "T_world_lidar0": stats["T_world_lidar0"],
            "layout": f"sequences/{sequence}/ (velodyne, velodyne_times, velodyne_rings, labels, calib.txt, "
            "times.txt, poses.txt, poses_lidar_tum.txt)",
        },
    )
    run.save_metrics(metrics)
    run.save_log()
    return metrics
