"""Occupancy-grid mapping: the log-odds grid (paper eqs 12-15), vectorized ray traversal, ROS map files.

from icpslam.mapping import OccupancyGrid, OccupancyGridConfig
grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05))
grid.integrate_all(log.scans, poses)          # poses: (N, 3) T_world_base
save_ros_map(grid, "out/map.yaml")            # map_server PGM + YAML
"""

from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig, build_grid, occupancy_iou
from icpslam.mapping.mapfiles import load_npz, load_ros_map, save_npz, save_png, save_ros_map

__all__ = [
    "OccupancyGrid",
    "OccupancyGridConfig",
    "build_grid",
    "load_npz",
    "load_ros_map",
    "occupancy_iou",
    "save_npz",
    "save_png",
    "save_ros_map",
]
