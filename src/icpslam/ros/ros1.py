"""The ROS 1 nodes (rospy): subscriptions, publications, parameters and services around a core of
:mod:`icpslam.ros.core`.

Debian ships ROS 1 for its own Python 3.11 (``/usr/lib/python3/dist-packages``); :func:`import_rospy` appends that
folder to ``sys.path`` when ``rospy`` is not importable otherwise (a virtual environment does not see Debian's
packages), so the node runs from the project's venv. ``make ros`` installs the Debian packages.

One worker thread (the caller's) runs the pipeline; the subscriber threads only convert and queue. Between scans the
worker serves the requests of the services (``~save_map``, ``~finish``), which therefore never race the pipeline.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.datasets.rosbag2d import StaticTfTree
from icpslam.errors import IcpSlamError
from icpslam.mapping.mapfiles import load_ros_map, save_ros_map
from icpslam.ros import messages as m
from icpslam.ros.core import (
    Latency,
    Localize2DCore,
    PendingScan,
    PoseOutput,
    RosNodeConfig,
    ScanSync,
    Slam2DCore,
    Slam3DCore,
)
from icpslam.ros.params import config_params, configs_from_params
from icpslam.slam2d.localization import MapModel
from icpslam.slam2d.observe import grid_picture
from icpslam.viz.observer import GridPicture

FloatArray = NDArray[np.float64]
NodeKind = Literal["slam2d", "localize2d", "slam3d"]
DEBIAN_ROS_PYTHONPATH = "/usr/lib/python3/dist-packages"


class RosUnavailableError(IcpSlamError):
    """ROS 1 (rospy and the message packages) cannot be imported."""


class NotReadyError(Exception):
    """A scan cannot be built yet (its laser's mounting transform has not arrived)."""


def import_rospy() -> ModuleType:
    """``rospy``, from the environment or else from Debian's Python packages (``ICPSLAM_ROS_PYTHONPATH`` overrides
    the folder); a clear error when neither has it."""
    try:
        import rospy
    except ImportError:
        folder = os.environ.get("ICPSLAM_ROS_PYTHONPATH", DEBIAN_ROS_PYTHONPATH)
        if folder not in sys.path:
            sys.path.append(folder)  # appended: the venv's own packages keep precedence
        try:
            import rospy
        except ImportError as exc:
            raise RosUnavailableError(
                f"ROS 1 is not installed ({exc}): `make ros` installs Debian's ros-core, python3-rospy and the "
                "message packages (see docs/ros.md)"
            ) from None
    return rospy


@dataclass
class _Request:
    """A service call handed to the worker: ``run`` executes there, the caller waits for ``result``."""

    run: Callable[[], tuple[bool, str]]
    done: threading.Event
    result: tuple[bool, str] = (False, "not run")


class Ros1Node:
    """One node: ``icpslam ros slam2d | localize2d | slam3d`` (see docs/ros.md for topics, frames, parameters)."""

    def __init__(self, kind: NodeKind, bases: dict[str, Config], argv: Sequence[str] = (),
                 map_yaml: str | Path | None = None) -> None:  # fmt: skip
        self.rospy = rospy = import_rospy()
        self.T = m.ros1_types()
        from std_srvs.srv import Trigger, TriggerResponse

        self._trigger_response = TriggerResponse
        self.kind = kind
        rospy.init_node(f"icpslam_{kind}", argv=["icpslam", *argv], disable_signals=False)
        cfgs = configs_from_params(bases, rospy.get_param("~", {}))
        for name, doc in config_params(cfgs).items():
            rospy.set_param(f"~{name}", doc)  # every field visible with its value (rosparam list / get)
        self.configs = cfgs
        self.cfg: RosNodeConfig = cfgs["node"]
        self.sync = ScanSync(self.cfg)
        self.tree = StaticTfTree()
        self.latency = Latency()
        self.processed = 0
        self.lock = threading.Condition()
        self.requests: list[_Request] = []
        self.finished = False
        self.track: list[tuple[float, FloatArray]] = []
        self._initial: FloatArray | None = None
        self._last_map = -np.inf
        self._last_path = -np.inf
        self._map_keyframes = -1
        self._frame: str | None = None
        T = self.T
        latched = {"queue_size": 1, "latch": True}
        self.pub_map = rospy.Publisher("map", T.OccupancyGrid, **latched)
        self.pub_meta = rospy.Publisher("map_metadata", T.MapMetaData, **latched)
        self.pub_tf = rospy.Publisher("/tf", T.TFMessage, queue_size=100)
        self.pub_path = rospy.Publisher("path", T.Path, queue_size=10, latch=True)
        self.pub_pose = rospy.Publisher("pose", T.PoseWithCovarianceStamped, queue_size=100)
        self.pub_status = rospy.Publisher("~status", T.String, queue_size=10, latch=True)
        self.core: Slam2DCore | Localize2DCore | Slam3DCore
        if kind == "slam2d":
            self.core = Slam2DCore(cfgs["slam2d"], has_odometry=self.cfg.odom_source != "none")
        elif kind == "localize2d":
            if map_yaml is None:
                raise IcpSlamError("icpslam ros localize2d needs --map (a map_server YAML)")
            self.core = Localize2DCore(MapModel.load(map_yaml), cfgs["localization"])
            ros_map = load_ros_map(map_yaml)
            self._loaded = GridPicture(ros_map.classes, ros_map.origin[:2], ros_map.resolution)
        else:
            self.core = Slam3DCore(cfgs["mim"])
        if kind == "slam3d":
            rospy.Subscriber(self.cfg.cloud_topic, T.PointCloud2, self._on_cloud, queue_size=None)
        else:
            rospy.Subscriber(self.cfg.scan_topic, T.LaserScan, self._on_scan, queue_size=None)
            if self.cfg.odom_source == "topic":
                rospy.Subscriber(self.cfg.odom_topic, T.Odometry, self._on_odom, queue_size=None)
            rospy.Subscriber("/tf", T.TFMessage, self._on_tf, queue_size=None)
            rospy.Subscriber("/tf_static", T.TFMessage, self._on_tf_static, queue_size=None)
        if kind == "localize2d":
            rospy.Subscriber("initialpose", T.PoseWithCovarianceStamped, self._on_initialpose, queue_size=10)
            self._publish_grid(self._loaded, time.time())
        rospy.Service("~save_map", Trigger, lambda _req: self._call(self._save_map))
        rospy.Service("~finish", Trigger, lambda _req: self._call(self._finish))

    # ------------------------------------------------------------------------------------------ callbacks
    def _on_scan(self, msg: Any) -> None:
        received = time.perf_counter()
        frame = msg.header.frame_id.lstrip("/") or "laser"

        def make(odom: FloatArray | None) -> Any:
            mount = self.tree.lookup(self.cfg.base_frame, frame)
            if mount is None:
                raise NotReadyError(f"no transform {self.cfg.base_frame} -> {frame} on /tf_static")
            return m.laser_scan(msg, mount, odom, int(msg.header.seq))

        with self.lock:
            self.sync.add_scan(PendingScan(m.stamp_seconds(msg.header.stamp), int(msg.header.seq), received, make))
            self.lock.notify()

    def _on_cloud(self, msg: Any) -> None:
        received = time.perf_counter()
        with self.lock:
            idx = self.sync.received
            self.sync.add_scan(
                PendingScan(
                    m.stamp_seconds(msg.header.stamp),
                    int(msg.header.seq),
                    received,
                    lambda _odom: m.lidar_scan(msg, idx),
                )
            )
            self.lock.notify()

    def _on_odom(self, msg: Any) -> None:
        stamp, pose = m.odometry(msg)
        with self.lock:
            self.sync.add_odometry(stamp, pose)
            self.lock.notify()

    def _on_tf(self, msg: Any) -> None:
        if self.cfg.odom_source != "tf":
            return
        with self.lock:
            for parent, child, stamp, pose in m.transforms(msg):
                if parent == self.cfg.odom_frame and child == self.cfg.base_frame:
                    self.sync.add_odometry(stamp, pose)
            self.lock.notify()

    def _on_tf_static(self, msg: Any) -> None:
        with self.lock:
            for parent, child, _, pose in m.transforms(msg):
                self.tree.add(parent, child, pose)
            self.lock.notify()

    def _on_initialpose(self, msg: Any) -> None:
        with self.lock:
            self._initial = m.initial_pose(msg)
            self.lock.notify()

    def _call(self, run: Callable[[], tuple[bool, str]]) -> Any:
        req = _Request(run, threading.Event())
        with self.lock:
            self.requests.append(req)
            self.lock.notify()
        req.done.wait()
        return self._trigger_response(success=req.result[0], message=req.result[1])

    # ------------------------------------------------------------------------------------------ the worker
    def spin(self) -> None:
        """Run until ROS shuts down: process the scans as they become ready, serve requests, publish."""
        rospy = self.rospy
        last_status = 0.0
        while not rospy.is_shutdown():
            with self.lock:
                self.lock.wait(timeout=0.05)
                ready = self._ready()
                requests, self.requests = self.requests, []
                initial, self._initial = self._initial, None
            if initial is not None and isinstance(self.core, Localize2DCore):
                self.core.set_initial(initial)
            for pending, item in ready:
                self._process(pending, item)
            for req in requests:
                try:
                    req.result = req.run()
                except Exception as exc:  # a failed request answers with its error, the node keeps running
                    req.result = (False, f"{type(exc).__name__}: {exc}")
                req.done.set()
            now = time.perf_counter()
            if now - last_status >= 1.0:
                self._publish_status()
                last_status = now
        self._publish_status()

    def _ready(self, flush: bool = False) -> list[tuple[PendingScan, Any]]:
        """The scans ready to process (called with the lock held); one whose transform is missing waits."""
        out: list[tuple[PendingScan, Any]] = []
        while True:
            try:
                out.extend(self.sync.ready(flush=flush))
                return out
            except NotReadyError:
                head = self.sync.queue[0]
                if not flush and self.sync.waited(head, time.perf_counter()) < self.cfg.odom_wait:
                    return out
                self.sync.queue.popleft()
                self.sync.drops.counts["no_laser_transform"] += 1

    def _process(self, pending: PendingScan, item: Any) -> None:
        if self.finished or item is None:
            if item is None:
                self.sync.drops.counts["empty_scan"] += 1
            return
        started = time.perf_counter()
        if isinstance(self.core, Slam3DCore):
            fr = self.core.process(item)
            computed = time.perf_counter()
            self._frame = self._frame or str(item.meta.get("frame_id", "lidar"))
            if fr.skipped is None:
                self._publish_pose3(fr.stamp, fr.T_world_lidar)
        else:
            out = self.core.process(item)
            computed = time.perf_counter()
            self._publish_pose2(out)
        self.processed += 1
        self._maybe_publish_map()
        self.latency.add(pending.received, started, computed, time.perf_counter())

    # ------------------------------------------------------------------------------------------ publishing
    def _publish_pose2(self, out: PoseOutput) -> None:
        cfg, T = self.cfg, self.T
        if not np.all(np.isfinite(out.T_map_base)):
            return
        self.pub_pose.publish(m.pose_with_covariance(T, out.T_map_base, out.covariance, out.stamp, cfg.map_frame))
        if out.T_map_odom is not None:
            self.pub_tf.publish(m.tf_message(T, [(cfg.map_frame, cfg.odom_frame, out.stamp, out.T_map_odom)]))
        self.track.append((out.stamp, out.T_map_base))
        self._maybe_publish_path()

    def _publish_pose3(self, stamp: float, T_map_lidar: FloatArray) -> None:
        cfg, T = self.cfg, self.T
        child = cfg.base_frame or self._frame or "lidar"
        self.pub_tf.publish(m.tf_message(T, [(cfg.map_frame, child, stamp, T_map_lidar)]))
        self.pub_pose.publish(m.pose_with_covariance(T, T_map_lidar, None, stamp, cfg.map_frame))
        self.track.append((stamp, T_map_lidar))
        self._maybe_publish_path()

    def _maybe_publish_path(self) -> None:
        now = time.perf_counter()
        if now - self._last_path >= self.cfg.path_period:
            self._publish_path()
            self._last_path = now

    def _publish_path(self) -> None:
        if isinstance(self.core, Slam2DCore) and self.core.slam.kf_scans:
            # the keyframes where the graph has them now, then the newest pose
            poses = np.vstack([self.core.keyframe_poses(), self.track[-1][1][None]])
            stamps = np.append(self.core.keyframe_stamps(), self.track[-1][0])
        else:
            stamps = np.array([t for t, _ in self.track])
            poses = np.array([p for _, p in self.track])
        self.pub_path.publish(m.path_msg(self.T, poses, stamps, self.cfg.map_frame))

    def _publish_grid(self, grid: GridPicture, t: float) -> None:
        self.pub_map.publish(m.occupancy_grid(self.T, grid, t, self.cfg.map_frame))
        self.pub_meta.publish(m.map_metadata(self.T, grid, t))

    def _maybe_publish_map(self, force: bool = False) -> None:
        period = self.cfg.map_period
        now = time.perf_counter()
        if not force and (period <= 0 or now - self._last_map < period):
            return
        t = self.track[-1][0] if self.track else time.time()
        if isinstance(self.core, Slam2DCore):
            k = len(self.core.slam.kf_scans)
            if k and (force or k != self._map_keyframes):
                self._publish_grid(grid_picture(self.core.live_grid()), t)
                self._map_keyframes = k
        elif isinstance(self.core, Slam3DCore) and self.core.keyframe_clouds:
            pts = np.vstack(self.core.keyframe_clouds)
            self._pub_points().publish(m.point_cloud(self.T, pts, t, self.cfg.map_frame))
        self._last_map = now

    def _pub_points(self) -> Any:
        if not hasattr(self, "_points_pub"):
            self._points_pub = self.rospy.Publisher("map_points", self.T.PointCloud2, queue_size=1, latch=True)
        return self._points_pub

    def status(self) -> dict[str, Any]:
        with self.lock:
            drops = dict(self.sync.drops.counts)
            waiting = len(self.sync.queue)
            waiting_max = self.sync.waiting_max
            received = self.sync.received
            errors = self.sync.errors[-3:]
        return {
            "node": self.kind,
            "received": received,
            "processed": self.processed,
            "waiting": waiting,
            "waiting_max": waiting_max,
            "dropped": sum(drops.values()),
            "drops": drops,
            "finished": self.finished,
            "errors": errors,
            **self.latency.summary(),
        }

    def _publish_status(self) -> None:
        self.pub_status.publish(self.T.String(data=json.dumps(self.status(), sort_keys=True)))

    # ------------------------------------------------------------------------------------------ services
    def _save_map(self) -> tuple[bool, str]:
        """~save_map: the current map as ``<save_map_prefix>.yaml`` + ``.pgm`` (the final map after ~finish)."""
        prefix = str(self.rospy.get_param("~node/save_map_prefix", self.cfg.save_map_prefix))
        if isinstance(self.core, Slam2DCore):
            if not self.core.slam.kf_scans:
                return False, "no scan processed yet: no map to save"
            grid = self.core.finish()[1] if self.finished else self.core.live_grid()
        elif isinstance(self.core, Localize2DCore):
            return False, "localize2d: the map is the one loaded from --map"
        else:
            return False, "slam3d has no occupancy grid (its map is ~map_points)"
        yaml_path, image = save_ros_map(grid, Path(prefix).with_suffix(".yaml"))
        return True, f"{yaml_path} {image}"

    def _finish(self) -> tuple[bool, str]:
        """~finish: process every waiting scan, run the final optimization, publish the final map, path and
        map -> odom (SLAM); reply with the status. The waiting scans first get up to ``odom_wait`` for their
        odometry or transform: a caller that asks right after the last message was sent can be ahead of the
        subscriber threads still delivering it (this runs on the worker thread, so scans stay in order)."""
        deadline = time.perf_counter() + self.cfg.odom_wait
        while True:
            with self.lock:
                if not self.sync.queue or time.perf_counter() >= deadline:
                    ready = self._ready(flush=True)
                    break
                ready = self._ready()
                if self.sync.queue and not ready:
                    self.lock.wait(timeout=0.05)
            for pending, item in ready:
                self._process(pending, item)
        for pending, item in ready:
            self._process(pending, item)
        if isinstance(self.core, Slam2DCore) and self.core.scans and not self.finished:
            result, grid = self.core.finish()
            cfg = self.cfg
            t = float(result.stamps[-1])
            self._publish_grid(grid_picture(grid), t)
            self.pub_path.publish(m.path_msg(self.T, result.poses, result.stamps, cfg.map_frame))
            mo = result.map_odom()
            if mo is not None:
                self.pub_tf.publish(m.tf_message(self.T, [(cfg.map_frame, cfg.odom_frame, t, mo[-1])]))
        elif isinstance(self.core, Slam3DCore) and self.core.frames and not self.finished:
            res = self.core.finish()
            self.pub_path.publish(m.path_msg(self.T, res.poses, res.stamps, self.cfg.map_frame))
            pts = res.global_map()
            if pts.shape[0]:
                self._pub_points().publish(m.point_cloud(self.T, pts, float(res.stamps[-1]), self.cfg.map_frame))
        self.finished = True
        self._publish_status()
        return True, json.dumps(self.status(), sort_keys=True)


def run_node(kind: NodeKind, bases: dict[str, Config], argv: Sequence[str] = (),
             map_yaml: str | Path | None = None) -> dict[str, Any]:  # fmt: skip
    """Start the node and spin until shutdown (Ctrl-C, ``rosnode kill``); returns its last status."""
    node = Ros1Node(kind, bases, argv, map_yaml)
    node.spin()
    return node.status()
