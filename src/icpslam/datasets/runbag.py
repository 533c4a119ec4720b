"""A finished run as a ROS 2 bag (mcap storage, through ``rosbags``): replay it in RViz (``ros2 bag play``) or open
its ``.mcap`` in Foxglove (``--bag-out``).

Every message is stamped at the input's stamps (the bag's record time is the header stamp):

| topic | type | content |
|---|---|---|
| ``/scan`` | ``sensor_msgs/LaserScan`` | the input scans (2D), in the laser frame |
| ``/points`` | ``sensor_msgs/PointCloud2`` | the input clouds (3D), in the LiDAR frame |
| ``/tf`` | ``tf2_msgs/TFMessage`` | per scan: map -> odom -> base_link (with odometry), else map -> sensor |
| ``/tf_static`` | ``tf2_msgs/TFMessage`` | base_link -> laser (2D), latched |
| ``/map`` | ``nav_msgs/OccupancyGrid`` | the final grid, at the last stamp, latched |
| ``/map_points`` | ``sensor_msgs/PointCloud2`` | the final point map (3D), at the last stamp, latched |
| ``/path`` | ``nav_msgs/Path`` | the final trajectory, at the last stamp |
| ``/loop_closures`` | ``visualization_msgs/MarkerArray`` | accepted loop closures (LINE_LIST), keyframes (spheres) |
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.laserscan import LaserScan
from icpslam.datasets.lidar import LidarScan
from icpslam.datasets.rosbag import cloud_record
from icpslam.datasets.rosbag2d import LASERSCAN, TFMESSAGE, BagMessages, latched_qos, stamp_ns
from icpslam.errors import InputError
from icpslam.geometry import se2, se3

FloatArray = NDArray[np.float64]

OCCUPANCY = "nav_msgs/msg/OccupancyGrid"
PATH = "nav_msgs/msg/Path"
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
MARKERS = "visualization_msgs/msg/MarkerArray"
LATCHED = ("/tf_static", "/map", "/map_points")


@dataclass(frozen=True, eq=False)
class GridData:
    """An occupancy grid's cells for the bag: classes (rows = y, 100 / 0 / -1), origin (x, y), resolution."""

    classes: NDArray[np.int8]
    origin: tuple[float, float]
    resolution: float


@dataclass(frozen=True, eq=False)
class RunTrack:
    """The estimate of a run: stamps, poses T_map_base ((N, 3) planar or (N, 4, 4)) and odometry T_odom_base."""

    stamps: FloatArray
    poses: FloatArray
    odometry: FloatArray | None = None
    """(N, 3) planar odometry (2D runs); None: map -> base directly."""


class _Builder(BagMessages):
    """The message builders of the ROS 2 typestore, 3D poses and the run's own message types added."""

    def __init__(self) -> None:
        super().__init__(ros1=False)

    def pose(self, T: FloatArray) -> Any:
        M = np.asarray(T, dtype=float)
        if M.shape != (4, 4):
            M = se2.to_se3(M)[0]
        w, x, y, z = se3.matrix_to_quat(M[:3, :3])
        Ty = self.T
        return Ty["geometry_msgs/msg/Pose"](
            position=Ty["geometry_msgs/msg/Point"](x=float(M[0, 3]), y=float(M[1, 3]), z=float(M[2, 3])),
            orientation=Ty["geometry_msgs/msg/Quaternion"](x=float(x), y=float(y), z=float(z), w=float(w)),
        )

    def transforms(self, t: float, items: Sequence[tuple[str, str, FloatArray]]) -> Any:
        Ty = self.T
        out = []
        for parent, child, T in items:
            p = self.pose(T)
            tr = Ty["geometry_msgs/msg/Transform"](translation=self.vec(p.position.x, p.position.y, p.position.z),
                                                   rotation=p.orientation)  # fmt: skip
            out.append(Ty["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child,
                                                                transform=tr))  # fmt: skip
        return Ty[TFMESSAGE](transforms=out)

    def grid(self, g: GridData, t: float, frame: str) -> Any:
        Ty = self.T
        ny, nx = g.classes.shape
        info = Ty["nav_msgs/msg/MapMetaData"](
            map_load_time=self.header(t, frame).stamp, resolution=float(g.resolution), width=int(nx), height=int(ny),
            origin=self.pose(np.array([g.origin[0], g.origin[1], 0.0])),
        )  # fmt: skip
        return Ty[OCCUPANCY](header=self.header(t, frame), info=info, data=g.classes.astype(np.int8).ravel())

    def cloud(self, points: FloatArray, t: float, frame: str, intensity: FloatArray | None = None) -> Any:
        rec, fields = cloud_record(LidarScan(np.asarray(points, dtype=float).reshape(-1, 3), t, intensity=intensity),
                                   None)  # fmt: skip
        Ty = self.T
        return Ty[POINTCLOUD2](
            header=self.header(t, frame), height=1, width=int(rec.shape[0]),
            fields=[Ty["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
            is_bigendian=False, point_step=int(rec.dtype.itemsize), row_step=int(rec.dtype.itemsize * rec.shape[0]),
            data=np.frombuffer(rec.tobytes(), dtype=np.uint8), is_dense=True,
        )  # fmt: skip

    def path(self, track: RunTrack, frame: str) -> Any:
        Ty = self.T
        poses = [Ty["geometry_msgs/msg/PoseStamped"](header=self.header(float(t), frame), pose=self.pose(P))
                 for t, P in zip(track.stamps, track.poses, strict=True)]  # fmt: skip
        return Ty[PATH](header=self.header(float(track.stamps[-1]), frame), poses=poses)

    def markers(self, loops: FloatArray, keyframes: FloatArray, t: float, frame: str) -> Any:
        Ty = self.T
        M = Ty["visualization_msgs/msg/Marker"]

        def pt(p: FloatArray) -> Any:
            return Ty["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2]))

        def marker(ns: str, kind: int, points: FloatArray, scale: float, rgb: tuple[float, float, float]) -> Any:
            return M(
                header=self.header(t, frame), ns=ns, id=0, type=kind, action=M.ADD,
                pose=self.pose(np.eye(4)), scale=self.vec(scale, scale, scale),
                color=Ty["std_msgs/msg/ColorRGBA"](r=rgb[0], g=rgb[1], b=rgb[2], a=1.0),
                lifetime=Ty["builtin_interfaces/msg/Duration"](sec=0, nanosec=0), frame_locked=False,
                points=[pt(p) for p in points], colors=[], texture_resource="",
                texture=Ty["sensor_msgs/msg/CompressedImage"](header=self.header(t, frame), format="",
                                                              data=np.zeros(0, np.uint8)),
                uv_coordinates=[], text="", mesh_resource="",
                mesh_file=Ty["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False,
            )  # fmt: skip

        items = [marker("keyframes", M.SPHERE_LIST, keyframes, 0.15, (1.0, 0.63, 0.0))]
        if loops.shape[0]:
            items.append(marker("loop_closures", M.LINE_LIST, loops.reshape(-1, 3), 0.05, (0.17, 0.63, 0.17)))
        return Ty[MARKERS](markers=items)


def write_run_bag(
    path: str | Path,
    track: RunTrack,
    *,
    scans: Sequence[LaserScan] = (),
    clouds: Sequence[LidarScan] = (),
    grid: GridData | None = None,
    map_points: FloatArray | None = None,
    loops: FloatArray | None = None,
    keyframes: FloatArray | None = None,
    map_frame: str = "map",
    odom_frame: str = "odom",
    base_frame: str = "base_link",
    sensor_frame: str = "laser",
    overwrite: bool = False,
) -> Path:
    """Write the run (see the module docstring) as a ROS 2 bag folder ``path`` with mcap storage, atomically (built
    beside ``path`` and renamed into place). ``scans`` / ``clouds`` are the inputs at the track's stamps."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    p = Path(path)
    if p.exists() and not overwrite:
        raise InputError(f"--bag-out {p}: exists (pass --overwrite to replace it)")
    n = len(track.stamps)
    if n == 0:
        raise InputError("--bag-out: the run has no pose to write")
    B = _Builder()
    events: list[tuple[int, int, str, str, Any]] = []  # (ns, order, topic, type, message)

    def add(t: float, topic: str, msgtype: str, msg: Any) -> None:
        events.append((stamp_ns(t), len(events), topic, msgtype, msg))

    for s in scans:
        add(s.stamp, "/scan", LASERSCAN, B.scan(s, sensor_frame))
    for c in clouds:
        add(c.stamp, "/points", POINTCLOUD2, B.cloud(c.points, c.stamp, sensor_frame, c.intensity))
    for i in range(n):
        t = float(track.stamps[i])
        P = track.poses[i]
        if track.odometry is not None:
            T_map_odom = se2.compose_one(P, se2.to_xytheta(se2.inverse(se2.from_xytheta(track.odometry[i]))))
            items = [(map_frame, odom_frame, T_map_odom), (odom_frame, base_frame, track.odometry[i])]
        else:
            items = [(map_frame, base_frame if scans else sensor_frame, P)]
        add(t, "/tf", TFMESSAGE, B.transforms(t, items))
    t0, t1 = float(track.stamps[0]), float(track.stamps[-1])
    if scans:
        add(t0, "/tf_static", TFMESSAGE, B.transforms(t0, [(base_frame, sensor_frame, scans[0].T_base_laser)]))
    if grid is not None:
        add(t1, "/map", OCCUPANCY, B.grid(grid, t1, map_frame))
    if map_points is not None and map_points.shape[0]:
        add(t1, "/map_points", POINTCLOUD2, B.cloud(map_points, t1, map_frame))
    add(t1, "/path", PATH, B.path(track, map_frame))
    kf = np.zeros((0, 3)) if keyframes is None else keyframes
    add(t1, "/loop_closures", MARKERS, B.markers(np.zeros((0, 2, 3)) if loops is None else loops, kf, t1, map_frame))
    events.sort(key=lambda e: (e[0], e[1]))

    p.parent.mkdir(parents=True, exist_ok=True)
    tmp_parent = Path(tempfile.mkdtemp(prefix=f".{p.name}.", dir=p.parent))
    tmp = tmp_parent / p.name
    try:
        with Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conns: dict[str, Any] = {}
            for _, _, topic, msgtype, _ in events:
                if topic not in conns:
                    qos = [latched_qos()] if topic in LATCHED else ()
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=B.ts, offered_qos_profiles=qos)
            for ns, _, topic, msgtype, msg in events:
                writer.write(conns[topic], ns, B.serialize(msg, msgtype))
        if p.exists():
            shutil.rmtree(p) if p.is_dir() else p.unlink()
        os.replace(tmp, p)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return p
