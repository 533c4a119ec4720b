"""A simulated world: the terrain plus analytic primitives stored as arrays (oriented boxes, vertical cylinders,
axis-aligned ellipsoids), spatial indices over them, the ground's semantic class and distances to surfaces."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpslam.sim.lidar3d.labels import LABEL_ROAD, LABEL_SIDEWALK, LABEL_TERRAIN
from icpslam.sim.lidar3d.terrain import Terrain

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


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


class PrimitiveLists:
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
