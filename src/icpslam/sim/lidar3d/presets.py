"""The three worlds (``urban``, ``sparse``, ``campus``): :class:`WorldConfig` and :func:`make_scenario`, which
builds a world, its trajectory and the sensor that rides it, reproducibly from a seed."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpslam.config import Config, check_memory
from icpslam.config import field as cfield
from icpslam.sim.lidar3d.labels import (
    LABEL_BUILDING,
    LABEL_CAR,
    LABEL_FENCE,
    LABEL_POLE,
    LABEL_TRUNK,
    LABEL_VEGETATION,
)
from icpslam.sim.lidar3d.raycast import LidarSimulator
from icpslam.sim.lidar3d.sensor import SensorModel
from icpslam.sim.lidar3d.terrain import Terrain
from icpslam.sim.lidar3d.trajectory import (
    LEMNISCATE_PERIMETER,
    VehicleTrajectory,
    fillet_closed,
    grid_eight,
    lemniscate,
    make_trajectory,
)
from icpslam.sim.lidar3d.world import LidarWorld, PrimitiveLists

FloatArray = NDArray[np.float64]
WorldPreset = Literal["urban", "sparse", "campus"]


class WorldConfig(Config):
    """What to simulate: world preset, its size, the route and the vehicle's speed."""

    preset: WorldPreset = cfield("sparse", "LidarWorld: urban (street grid), sparse (open field), campus (mixed)")
    length: float = cfield(2000.0, "Length of the trajectory", "m", gt=10)
    laps: int = cfield(
        2, "Times the figure eight is driven (each lap revisits the previous one)", "laps", ge=1, le=1000
    )
    lap_offset: float = cfield(1.5, "Sideways shift of every second lap (a different lane)", "m", ge=0, le=5)
    speed: float | None = cfield(None, "Cruise speed (None = preset: urban 8, sparse 6, campus 5)", "m/s", gt=0)
    extent: float = cfield(2000.0, "Minimum width of the square world (it grows to hold the route)", "m", gt=0)
    block: float | None = cfield(None, "Street-grid pitch (None = preset: urban 80, campus 160)", "m", gt=10)
    sway_rate: float = cfield(
        0.0,
        "Peak yaw rate of a back-and-forth turn of the sensor about its vertical axis, on top of the route's heading "
        "(a handheld or pan-head sensor; 0: none)",
        "deg/s",
        ge=0,
    )
    sway_period: float = cfield(2.0, "Period of that turn", "s", gt=0)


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
    # The resource guard, before the route is sampled and the world built: about 1.5 bytes per m^2 of world (urban,
    # the densest) and 0.75 kB per m of route (tracemalloc peaks of make_scenario for 2-4 km worlds and 2-8 km
    # routes; 2x margin). The world's half width is at most that of the lemniscate (a lap / 5.24) plus the margin.
    side = 2 * max(config.extent / 2, lap_len / 5 + 3 * _CORNER_RADIUS + sensor.range_max + 30.0)
    check_memory(
        3.0 * side * side + 1500.0 * config.length,  # side * side: inf, not OverflowError, for 1e300
        f"a simulated world of {side:.0f} m x {side:.0f} m with a {config.length:.0f} m route",
        "--extent or --length far too large",
    )
    if preset in ("urban", "campus"):
        # Each 90-degree fillet shortens a lap by (2 - pi/2) r; an eight has six corners.
        W = (lap_len + 6 * (2 - np.pi / 2) * _CORNER_RADIUS) / 8.0
        W = max(W, 3 * _CORNER_RADIUS)
        nominal = config.block or _PRESET_BLOCK[preset]
        pitch = W / max(1, round(W / nominal))
        lap_path = fillet_closed(grid_eight(W), _CORNER_RADIUS, 0.25)
        half_span = W
    else:
        a = lap_len / LEMNISCATE_PERIMETER
        lap_path = lemniscate(a, 0.25)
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
        sway_rate=math.radians(config.sway_rate),
        sway_period=config.sway_period,
    )
    prims = PrimitiveLists()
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
    prims: PrimitiveLists, rng: np.random.Generator, x: FloatArray, y: FloatArray, terrain: Terrain, scale: float = 1.0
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
    prims: PrimitiveLists, rng: np.random.Generator, x: FloatArray, y: FloatArray, terrain: Terrain,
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
    prims: PrimitiveLists,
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
    prims: PrimitiveLists, rng: np.random.Generator, bounds: tuple[float, float, float, float], pitch: float,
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
    prims: PrimitiveLists, rng: np.random.Generator, bounds: tuple[float, float, float, float], pitch: float,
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
    prims: PrimitiveLists,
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
