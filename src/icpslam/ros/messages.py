"""ROS 1 messages <-> icpslam's types: the one place where a message's fields are read or written.

Inputs: ``sensor_msgs/LaserScan`` -> :class:`~icpslam.datasets.laserscan.LaserScan` (through the bag reader's own
conversion, :func:`~icpslam.datasets.rosbag2d.scan_from_message`, so a live scan and a bag's scan are the same
object), ``sensor_msgs/PointCloud2`` -> :class:`~icpslam.datasets.lidar.LidarScan` (the bag reader's
:func:`~icpslam.datasets.rosbag.pointcloud2_fields`), ``nav_msgs/Odometry`` / ``tf2_msgs/TFMessage`` -> stamped
planar poses, ``geometry_msgs/PoseWithCovarianceStamped`` (``/initialpose`` from RViz) -> (x, y, theta).
Outputs: ``nav_msgs/OccupancyGrid`` + ``MapMetaData``, ``tf2_msgs/TFMessage``, ``nav_msgs/Path``,
``geometry_msgs/PoseWithCovarianceStamped``, ``sensor_msgs/PointCloud2``.

The builders take the message classes from :class:`Ros1Types` (rospy's generated classes); a ROS 2 adapter would
supply its own classes and stamps (``sec``/``nanosec`` instead of ``secs``/``nsecs``) and reuse the rest.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import SimpleNamespace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.laserscan import LaserScan
from icpslam.datasets.lidar import LidarScan, scan_from_fields
from icpslam.datasets.rosbag import cloud_record, pointcloud2_fields
from icpslam.datasets.rosbag2d import quaternion_yaw, scan_from_message, split_stamp
from icpslam.geometry import se3
from icpslam.viz.observer import GridPicture

FloatArray = NDArray[np.float64]


def ros1_types() -> SimpleNamespace:
    """The ROS 1 message classes the nodes use (rospy's generated Python classes), by message name."""
    import importlib

    import rospy

    names = {
        "geometry_msgs": ("Point", "Pose", "PoseStamped", "PoseWithCovariance", "PoseWithCovarianceStamped",
                          "Quaternion", "Transform", "TransformStamped", "Vector3"),
        "nav_msgs": ("MapMetaData", "OccupancyGrid", "Odometry", "Path"),
        "sensor_msgs": ("LaserScan", "PointCloud2", "PointField"),
        "std_msgs": ("Header", "String"),
        "tf2_msgs": ("TFMessage",),
        "visualization_msgs": ("Marker", "MarkerArray"),
    }  # fmt: skip
    classes = {n: getattr(importlib.import_module(f"{pkg}.msg"), n) for pkg, ns in names.items() for n in ns}
    return SimpleNamespace(**classes, Time=rospy.Time)


# ------------------------------------------------------------------------------------------------ stamps


def stamp_seconds(stamp: Any) -> float:
    """A ROS 1 time (``secs``, ``nsecs``) in seconds, computed as the bag reader computes a header stamp."""
    return float(stamp.secs) + 1e-9 * float(stamp.nsecs)


def ros_time(T: SimpleNamespace, t: float) -> Any:
    """Seconds -> a ROS 1 time (nanoseconds rounded, carried into the seconds)."""
    sec, nsec = split_stamp(t)
    return T.Time(sec, nsec)


def header(T: SimpleNamespace, t: float, frame: str) -> Any:
    return T.Header(stamp=ros_time(T, t), frame_id=frame)


# ------------------------------------------------------------------------------------------------ inputs


def laser_scan(
    msg: Any, mount: FloatArray, odom_pose: FloatArray | None, seq: int, true_pose: FloatArray | None = None
) -> LaserScan | None:
    """A LaserScan message with the laser's mounting pose T_base_laser and the odometry T_odom_base at its stamp
    (None when the message has no beam)."""
    frame = msg.header.frame_id.lstrip("/") or "laser"
    made = scan_from_message(
        msg, stamp_seconds(msg.header.stamp), mount, odom_pose, true_pose, seq, frame, "mask", f"LaserScan {seq}",
        "ros",
    )  # fmt: skip
    return None if made is None else made[0]


def planar_pose(pose: Any) -> FloatArray:
    """A ``geometry_msgs/Pose`` (or ``Transform``) as (x, y, theta)."""
    p = getattr(pose, "position", None) or pose.translation
    q = getattr(pose, "orientation", None) or pose.rotation
    return np.array([float(p.x), float(p.y), quaternion_yaw(q)])


def odometry(msg: Any) -> tuple[float, FloatArray]:
    """A ``nav_msgs/Odometry`` message as (stamp, T_odom_base)."""
    return stamp_seconds(msg.header.stamp), planar_pose(msg.pose.pose)


def transforms(msg: Any) -> list[tuple[str, str, float, FloatArray]]:
    """A ``tf2_msgs/TFMessage`` as (parent, child, stamp, planar T_parent_child) per transform."""
    return [
        (
            t.header.frame_id.lstrip("/"),
            t.child_frame_id.lstrip("/"),
            stamp_seconds(t.header.stamp),
            planar_pose(t.transform),
        )
        for t in msg.transforms
    ]


def initial_pose(msg: Any) -> FloatArray:
    """RViz's "2D Pose Estimate" (``geometry_msgs/PoseWithCovarianceStamped`` on ``/initialpose``) as (x, y, theta)
    in its frame."""
    return planar_pose(msg.pose.pose)


def lidar_scan(msg: Any, index: int) -> LidarScan:
    """A PointCloud2 message as a LiDAR sweep (x y z, intensity, ring, per-point time when present)."""
    source = f"ros:{msg.header.frame_id}"
    fields = pointcloud2_fields(msg, f"{source} message {index}")
    return scan_from_fields(
        fields, source=source, stamp=stamp_seconds(msg.header.stamp), index=index, warn_no_time=False,
        meta={"frame_id": str(msg.header.frame_id)},
    )  # fmt: skip


# ------------------------------------------------------------------------------------------------ outputs


def quaternion(T: SimpleNamespace, yaw: float) -> Any:
    return T.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def pose_msg(T: SimpleNamespace, pose: FloatArray) -> Any:
    """(x, y, theta) or a (4, 4) matrix -> ``geometry_msgs/Pose``."""
    M = np.asarray(pose, dtype=float)
    if M.shape == (4, 4):
        w, x, y, z = se3.matrix_to_quat(M[:3, :3])
        return T.Pose(position=T.Point(*map(float, M[:3, 3])), orientation=T.Quaternion(x=x, y=y, z=z, w=w))
    return T.Pose(position=T.Point(float(M[0]), float(M[1]), 0.0), orientation=quaternion(T, float(M[2])))


def tf_message(T: SimpleNamespace, items: Sequence[tuple[str, str, float, FloatArray]]) -> Any:
    """(parent, child, stamp, T_parent_child as (x, y, theta) or 4x4) per transform -> ``tf2_msgs/TFMessage``."""
    out = []
    for parent, child, t, pose in items:
        p = pose_msg(T, pose)
        tr = T.Transform(translation=T.Vector3(p.position.x, p.position.y, p.position.z), rotation=p.orientation)
        out.append(T.TransformStamped(header=header(T, t, parent), child_frame_id=child, transform=tr))
    return T.TFMessage(transforms=out)


def covariance6(cov3: FloatArray | None) -> list[float]:
    """A planar (x, y, theta) covariance as the row-major 6x6 of ``PoseWithCovariance`` (x, y, z, roll, pitch,
    yaw); all zeros when unknown (``cov3`` None)."""
    C = np.zeros((6, 6))
    if cov3 is not None:
        idx = np.array([0, 1, 5])
        C[np.ix_(idx, idx)] = np.asarray(cov3, dtype=float)
    return [float(v) for v in C.ravel()]


def pose_with_covariance(T: SimpleNamespace, pose: FloatArray, cov3: FloatArray | None, t: float, frame: str) -> Any:
    return T.PoseWithCovarianceStamped(
        header=header(T, t, frame), pose=T.PoseWithCovariance(pose=pose_msg(T, pose), covariance=covariance6(cov3))
    )


def path_msg(T: SimpleNamespace, poses: FloatArray, stamps: FloatArray, frame: str) -> Any:
    """(N, 3) or (N, 4, 4) poses at ``stamps`` -> ``nav_msgs/Path``."""
    items = [
        T.PoseStamped(header=header(T, float(t), frame), pose=pose_msg(T, p))
        for p, t in zip(poses, stamps, strict=True)
    ]
    end = float(stamps[-1]) if len(stamps) else 0.0
    return T.Path(header=header(T, end, frame), poses=items)


def map_metadata(T: SimpleNamespace, grid: GridPicture, t: float) -> Any:
    ox, oy = grid.origin
    ny, nx = grid.classes.shape
    return T.MapMetaData(
        map_load_time=ros_time(T, t),
        resolution=float(grid.resolution),
        width=int(nx),
        height=int(ny),
        origin=pose_msg(T, np.array([float(ox), float(oy), 0.0])),
    )


def occupancy_grid(T: SimpleNamespace, grid: GridPicture, t: float, frame: str) -> Any:
    """A grid as ``nav_msgs/OccupancyGrid``: row-major from cell (0, 0) at the origin, 100 / 0 / -1."""
    meta = map_metadata(T, grid, t)
    data = grid.classes.astype(np.int8).ravel().tolist()
    return T.OccupancyGrid(header=header(T, t, frame), info=meta, data=data)


def grid_classes(msg: Any) -> tuple[NDArray[np.int8], tuple[float, float, float], float]:
    """An ``OccupancyGrid`` message back as (classes (rows = y), origin (x, y, yaw), resolution)."""
    info = msg.info
    classes = np.asarray(msg.data, dtype=np.int8).reshape(int(info.height), int(info.width))
    o = planar_pose(info.origin)
    return classes, (float(o[0]), float(o[1]), float(o[2])), float(info.resolution)


def point_cloud(T: SimpleNamespace, points: FloatArray, t: float, frame: str) -> Any:
    """(N, 3) points -> ``sensor_msgs/PointCloud2`` (x y z float32)."""
    scan = LidarScan(np.asarray(points, dtype=float).reshape(-1, 3), t)
    rec, fields = cloud_record(scan, None)
    return T.PointCloud2(
        header=header(T, t, frame),
        height=1,
        width=int(rec.shape[0]),
        fields=[T.PointField(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=False,
        point_step=int(rec.dtype.itemsize),
        row_step=int(rec.dtype.itemsize * rec.shape[0]),
        data=rec.tobytes(),
        is_dense=True,
    )
