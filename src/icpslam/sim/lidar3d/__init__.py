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

Modules: :mod:`~icpslam.sim.lidar3d.sensor` (the sensor and its presets), :mod:`~icpslam.sim.lidar3d.terrain`,
:mod:`~icpslam.sim.lidar3d.world` (primitives, the world), :mod:`~icpslam.sim.lidar3d.trajectory`,
:mod:`~icpslam.sim.lidar3d.presets` (the three worlds, :func:`make_scenario`), :mod:`~icpslam.sim.lidar3d.raycast`
(:class:`LidarSimulator`), :mod:`~icpslam.sim.lidar3d.writer` (the KITTI layout, the ``icpslam sim lidar3d`` run),
:mod:`~icpslam.sim.lidar3d.plots` and :mod:`~icpslam.sim.lidar3d.labels` (SemanticKITTI classes),
:mod:`~icpslam.sim.lidar3d.stress` (the stress presets of the sparse world: 2 Hz, dropped sweeps, fast turns, a
forward cone). The names below
are the public surface.
"""

from icpslam.sim.lidar3d.labels import (
    GROUND_LABELS,
    LABEL_BUILDING,
    LABEL_CAR,
    LABEL_FENCE,
    LABEL_POLE,
    LABEL_ROAD,
    LABEL_SIDEWALK,
    LABEL_TERRAIN,
    LABEL_TRUNK,
    LABEL_VEGETATION,
)
from icpslam.sim.lidar3d.plots import plot_scan, plot_world
from icpslam.sim.lidar3d.presets import Scenario, WorldConfig, WorldPreset, make_scenario
from icpslam.sim.lidar3d.raycast import LidarSimulator, SimFrame
from icpslam.sim.lidar3d.sensor import SENSOR_PRESETS, SensorModel, SensorName, sensor_preset
from icpslam.sim.lidar3d.stress import STRESS_PRESETS, StressPreset, stress_scenario
from icpslam.sim.lidar3d.terrain import Terrain
from icpslam.sim.lidar3d.trajectory import VehicleTrajectory, make_trajectory
from icpslam.sim.lidar3d.world import LidarWorld
from icpslam.sim.lidar3d.writer import T_CAM0_LIDAR, revisit_stats, write_kitti_sequence

__all__ = [
    "GROUND_LABELS",
    "LABEL_BUILDING",
    "LABEL_CAR",
    "LABEL_FENCE",
    "LABEL_POLE",
    "LABEL_ROAD",
    "LABEL_SIDEWALK",
    "LABEL_TERRAIN",
    "LABEL_TRUNK",
    "LABEL_VEGETATION",
    "SENSOR_PRESETS",
    "STRESS_PRESETS",
    "T_CAM0_LIDAR",
    "LidarSimulator",
    "LidarWorld",
    "Scenario",
    "SensorModel",
    "SensorName",
    "SimFrame",
    "StressPreset",
    "Terrain",
    "VehicleTrajectory",
    "WorldConfig",
    "WorldPreset",
    "make_scenario",
    "make_trajectory",
    "plot_scan",
    "plot_world",
    "revisit_stats",
    "sensor_preset",
    "stress_scenario",
    "write_kitti_sequence",
]
