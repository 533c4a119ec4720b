"""Landmark-world simulator after Tim Bailey's MATLAB SLAM simulator (``fastslam2_sim.m``, ``configfile.m``).

A vehicle with the bicycle model

    x += V dt cos(G + phi),  y += V dt sin(G + phi),  phi += V dt sin(G) / B

follows waypoints: each control step the steer angle G turns towards the current waypoint, by at most
``steer_rate * dt`` and up to +-``max_steer``; a waypoint within ``waypoint_tolerance`` is passed and the next one
taken, and after the last one the route starts again until ``n_loops`` loops are done (Bailey's
``compute_steering``). The filter gets the controls with noise N(0, sigma_speed^2), N(0, sigma_steer^2) added.
Every ``dt_observe`` (time accumulated as Bailey does: ``dtsum += dt; if dtsum >= DT_OBSERVE``, so with the float
0.025 s step an observation falls every 9th step, not every 8th) the vehicle measures range and bearing to every
landmark closer than ``max_range`` and within +-fov/2 of its heading (Bailey: the front half-plane), with noise
N(0, sigma_range^2), N(0, sigma_bearing^2). The result is a :class:`~icpslam.datasets.landmark_log.LandmarkLog`
carrying the true poses, controls and landmarks; landmark identities are always recorded and a filter decides
whether to use them (``FastSLAMConfig.association``).

:class:`SimConfig`'s defaults are Bailey's configfile.m; the presets that configure the simulator and the filter
together (``bailey``, ``paper``) are :func:`icpslam.fastslam.presets.preset`.

Several vehicles share one world (:func:`simulate_fleet`): each has its own route, start pose and random stream
(children of one ``numpy.random.Generator``), and all use the same control period, so step k of every vehicle is
at time k * dt_control. :func:`paper_scenario` builds the two-robot world of the paper's Fig. 2.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.data import data_path
from icpslam.datasets.bailey import read_landmark_world
from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import InputError
from icpslam.geometry.se2 import compose_poses, wrap_angle

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class SimConfig(Config):
    """Vehicle, controller and sensor of the simulator; defaults = Bailey's ``configfile.m``."""

    speed_mps: float = cfield(3.0, "vehicle speed V", "m/s", gt=0.0)
    max_steer_deg: float = cfield(30.0, "maximum steer angle (-max < G < max)", "deg", gt=0.0, lt=90.0)
    steer_rate_dps: float = cfield(20.0, "maximum rate of change of the steer angle", "deg/s", gt=0.0)
    wheelbase_m: float = cfield(4.0, "wheelbase B", "m", gt=0.0)
    dt_control_s: float = cfield(0.025, "control period dt", "s", gt=0.0)
    sigma_speed_mps: float = cfield(0.3, "control noise std on V", "m/s", ge=0.0)
    sigma_steer_deg: float = cfield(3.0, "control noise std on G", "deg", ge=0.0)
    waypoint_tolerance_m: float = cfield(1.0, "a waypoint closer than this is reached", "m", gt=0.0)
    n_loops: int = cfield(2, "passes along the waypoint route", ge=1)
    dt_observe_s: float = cfield(0.2, "observation period (Bailey: 8 x dt_control)", "s", gt=0.0)
    max_range_m: float = cfield(30.0, "maximum sensor range", "m", gt=0.0)
    fov_deg: float = cfield(180.0, "field of view, centred on the heading", "deg", gt=0.0, le=360.0)
    sigma_range_m: float = cfield(0.1, "observation noise std on range", "m", ge=0.0)
    sigma_bearing_deg: float = cfield(1.0, "observation noise std on bearing", "deg", ge=0.0)
    control_noise: bool = cfield(True, "add control noise to the controls given to the filter")
    sensor_noise: bool = cfield(True, "add observation noise")
    max_steps: int = cfield(2_000_000, "stop with an error if the route is not finished after this many steps", ge=1)

    def derived(self) -> dict[str, Any]:
        return {
            "control_rate_hz": 1.0 / self.dt_control_s,
            "observe_rate_hz": 1.0 / self.dt_observe_s,
            "min_turn_radius_m": self.wheelbase_m / math.tan(math.radians(self.max_steer_deg)),
        }

    @property
    def sigma_bearing_rad(self) -> float:
        return math.radians(self.sigma_bearing_deg)


@dataclass(frozen=True)
class LandmarkWorld:
    """Point landmarks (L, 2) and a default waypoint route (W, 2), in metres."""

    landmarks: FloatArray
    waypoints: FloatArray
    name: str = "world"

    def __post_init__(self) -> None:
        for what, a in (("landmarks", self.landmarks), ("waypoints", self.waypoints)):
            if a.ndim != 2 or a.shape[1] != 2 or not np.all(np.isfinite(a)):
                raise InputError(f"{self.name}: {what} must be a finite (n, 2) array, got shape {a.shape}")

    @classmethod
    def from_file(cls, path: str | Path) -> LandmarkWorld:
        """Bailey's ``example_webmap.mat`` (variables lm 2xL, wp 2xW), or its ``_lm.csv`` / ``_wp.csv``."""

        lm, wp, name = read_landmark_world(path)
        return cls(lm, wp, name)

    @classmethod
    def random(
        cls,
        n_landmarks: int,
        bounds: tuple[float, float, float, float],
        rng: np.random.Generator,
        *,
        min_separation: float = 0.0,
        waypoints: ArrayLike | None = None,
        name: str = "random",
    ) -> LandmarkWorld:
        """``n_landmarks`` uniform in bounds (xmin, xmax, ymin, ymax), at least ``min_separation`` m apart."""
        xmin, xmax, ymin, ymax = bounds
        if n_landmarks < 0 or not (xmax > xmin and ymax > ymin):
            raise InputError(f"random world needs n_landmarks >= 0 and non-empty bounds, got {bounds}")
        pts: list[FloatArray] = []
        tries = 0
        while len(pts) < n_landmarks:
            tries += 1
            if tries > 1000 * max(n_landmarks, 1):
                raise InputError(f"cannot place {n_landmarks} landmarks {min_separation} m apart in {bounds}")
            p = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
            if min_separation > 0 and pts and np.min(np.hypot(*(np.array(pts) - p).T)) < min_separation:
                continue
            pts.append(p)
        lm = np.array(pts).reshape(-1, 2)
        wp = np.zeros((0, 2)) if waypoints is None else np.asarray(waypoints, dtype=float).reshape(-1, 2)
        return cls(lm, wp, name)


@dataclass(frozen=True)
class VehicleSpec:
    """One vehicle: its route, start pose (world frame) and, optionally, its own number of loops."""

    waypoints: FloatArray
    start_pose: FloatArray = field(default_factory=lambda: np.zeros(3))
    name: str = "vehicle"
    n_loops: int | None = None


def compute_steering(
    pose: Sequence[float],
    waypoints: FloatArray,
    iwp: int,
    tolerance: float,
    G: float,
    rate: float,
    max_steer: float,
    dt: float,
) -> tuple[float, int]:
    """Bailey's steering controller: new steer angle and waypoint index (-1 once the last one is reached)."""
    cx, cy = waypoints[iwp]
    if (cx - pose[0]) ** 2 + (cy - pose[1]) ** 2 < tolerance**2:
        iwp += 1
        if iwp >= waypoints.shape[0]:
            return G, -1
        cx, cy = waypoints[iwp]
    delta = math.atan2(cy - pose[1], cx - pose[0]) - pose[2] - G
    delta = (delta + math.pi) % (2.0 * math.pi) - math.pi
    max_delta = rate * dt
    if abs(delta) > max_delta:
        delta = math.copysign(max_delta, delta)
    G = G + delta
    if abs(G) > max_steer:
        G = math.copysign(max_steer, G)
    return G, iwp


def drive(
    waypoints: ArrayLike, config: SimConfig, start_pose: ArrayLike | None = None, n_loops: int | None = None
) -> tuple[FloatArray, FloatArray, IntArray]:
    """True run along a route: poses (K+1, 3), true controls (K, 2) = (V, G), observation step indices (S,)."""
    wp = np.asarray(waypoints, dtype=float).reshape(-1, 2)
    if wp.shape[0] == 0:
        raise InputError("the route has no waypoints")
    x0 = np.zeros(3) if start_pose is None else np.asarray(start_pose, dtype=float)
    if x0.shape != (3,) or not np.all(np.isfinite(x0)):
        raise InputError(f"start pose must be a finite (x, y, theta), got {x0}")
    V, B, dt = config.speed_mps, config.wheelbase_m, config.dt_control_s
    rate, gmax = math.radians(config.steer_rate_dps), math.radians(config.max_steer_deg)
    loops = config.n_loops if n_loops is None else int(n_loops)
    x, y, phi = float(x0[0]), float(x0[1]), float(x0[2])
    G, iwp, dtsum = 0.0, 0, 0.0
    poses = [(x, y, phi)]
    steer: list[float] = []
    obs: list[int] = []
    k = 0
    while iwp != -1:  # the loop of fastslam2_sim.m: steer, move, and observe every dt_observe
        G, iwp = compute_steering((x, y, phi), wp, iwp, config.waypoint_tolerance_m, G, rate, gmax, dt)
        if iwp == -1 and loops > 1:
            iwp, loops = 0, loops - 1
        x += V * dt * math.cos(G + phi)
        y += V * dt * math.sin(G + phi)
        phi = (phi + V * dt * math.sin(G) / B + math.pi) % (2.0 * math.pi) - math.pi
        poses.append((x, y, phi))
        steer.append(G)
        k += 1
        dtsum += dt
        if dtsum >= config.dt_observe_s:
            dtsum = 0.0
            obs.append(k)
        if k >= config.max_steps:
            raise InputError(
                f"the vehicle has not finished its route after {k} steps (waypoint {iwp} unreachable with "
                f"min turn radius {config.derived()['min_turn_radius_m']:.1f} m and tolerance "
                f"{config.waypoint_tolerance_m} m?)"
            )
    controls = np.column_stack([np.full(k, V), np.asarray(steer)])
    return np.asarray(poses), controls, np.asarray(obs, dtype=np.intp)


def range_bearing(poses: ArrayLike, points: ArrayLike) -> FloatArray:
    """True range and bearing (S, L, 2) of points (L, 2) from poses (S, 3)."""
    P = np.atleast_2d(np.asarray(poses, dtype=float))
    Q = np.atleast_2d(np.asarray(points, dtype=float))
    d = Q[None, :, :] - P[:, None, :2]
    r = np.hypot(d[..., 0], d[..., 1])
    b = wrap_angle(np.arctan2(d[..., 1], d[..., 0]) - P[:, None, 2])
    return np.stack([r, b], -1)


def visible(z_true: FloatArray, max_range: float, fov_rad: float) -> NDArray[np.bool_]:
    """Landmarks inside the range and field of view (front half-plane for fov = pi, as Bailey's)."""
    ok = z_true[..., 0] < max_range
    if fov_rad < 2.0 * math.pi:
        ok &= np.abs(z_true[..., 1]) < 0.5 * fov_rad
    return ok


def simulate(
    world: LandmarkWorld,
    config: SimConfig,
    rng: np.random.Generator,
    vehicle: VehicleSpec | None = None,
) -> LandmarkLog:
    """One vehicle's run in ``world`` (default: the world's own route from the origin, Bailey's set-up)."""
    spec = vehicle or VehicleSpec(world.waypoints, name=world.name)
    true_poses, true_u, obs_steps = drive(spec.waypoints, config, spec.start_pose, spec.n_loops)
    K = true_u.shape[0]
    sd = np.array([config.sigma_speed_mps, math.radians(config.sigma_steer_deg)])
    noise = rng.standard_normal((K, 2)) * sd
    controls = true_u + noise if config.control_noise else true_u.copy()
    L = world.landmarks.shape[0]
    z_all = range_bearing(true_poses[obs_steps], world.landmarks) if L else np.zeros((obs_steps.size, 0, 2))
    vis = visible(z_all, config.max_range_m, math.radians(config.fov_deg))
    z = z_all[vis]
    ids = np.nonzero(vis)[1].astype(np.intp)  # row-major: scans in time order, landmarks by id
    if config.sensor_noise:
        z = z + rng.standard_normal(z.shape) * np.array([config.sigma_range_m, config.sigma_bearing_rad])
        z[:, 0] = np.abs(z[:, 0])
        z[:, 1] = wrap_angle(z[:, 1])
    offsets = np.concatenate([[0], np.cumsum(vis.sum(axis=1))]).astype(np.intp)
    return LandmarkLog(
        t=np.arange(K + 1) * config.dt_control_s,
        controls=controls,
        scan_step=obs_steps,
        scan_offsets=offsets,
        z=z,
        ids=ids,
        n_landmarks=L,
        start_pose=np.asarray(spec.start_pose, dtype=float),
        true_poses=true_poses,
        true_landmarks=world.landmarks.copy(),
        true_controls=true_u,
        name=spec.name,
    )


def simulate_fleet(
    world: LandmarkWorld, vehicles: Sequence[VehicleSpec], config: SimConfig, rng: np.random.Generator
) -> list[LandmarkLog]:
    """Several vehicles in one world, each with its own route, start pose and independent random stream."""
    streams = rng.spawn(len(vehicles))
    return [simulate(world, config, s, v) for v, s in zip(vehicles, streams, strict=True)]


def bailey_world() -> LandmarkWorld:
    """Bailey's ``example_webmap`` (35 landmarks, 17 waypoints) from the shared data folder."""

    return LandmarkWorld.from_file(data_path("multirobot", "bailey_webmap", "example_webmap.mat"))


# The paper's ground-truth alignment (section IV): the pose of robot 2's start frame in robot 1's start frame.
PAPER_T_1_2 = (74.555, -76.090, 2.618)
PAPER_BOUNDS = (-50.0, 50.0, -40.0, 40.0)  # the extent of the paper's Fig. 2


def paper_scenario(
    rng: np.random.Generator, n_landmarks: int = 60, min_separation: float = 5.0
) -> tuple[LandmarkWorld, list[VehicleSpec]]:
    """Two robots in a random landmark world laid out like the paper's Fig. 2.

    Landmarks are uniform over the figure's extent (x in [-50, 50] m, y in [-40, 40] m). The two routes (ours:
    the paper does not publish its landmarks or routes) cross the whole world in opposite senses so the local
    maps overlap, and the start poses are placed so that robot 2's start frame seen from robot 1's is exactly the
    paper's true alignment [74.555 m, -76.090 m, 2.618 rad] (:data:`PAPER_T_1_2`).
    """
    world = LandmarkWorld.random(n_landmarks, PAPER_BOUNDS, rng, min_separation=min_separation, name="paper")
    start1 = np.array([-40.0, 37.0, 0.0])
    start2 = compose_poses(start1, np.array(PAPER_T_1_2))
    route1 = np.array(
        [[-10, 34], [20, 30], [38, 15], [35, -10], [10, -18], [-20, -10], [-38, 5], [-30, 22], [0, 12], [25, 5]],
        dtype=float,
    )
    route2 = np.array(
        [[10, -26], [-20, -32], [-40, -20], [-42, 5], [-25, 24], [5, 22], [30, 10], [40, -15], [15, -5], [-12, 0]],
        dtype=float,
    )
    return LandmarkWorld(world.landmarks, route1, "paper"), [
        VehicleSpec(route1, start1, "robot1"),
        VehicleSpec(route2, start2, "robot2"),
    ]
