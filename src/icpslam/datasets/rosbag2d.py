"""ROS 1 (``.bag``) and ROS 2 (sqlite3 ``.db3`` / ``.mcap`` folder) bags of 2D laser data, via ``rosbags``.

No ROS install is needed. Read: ``sensor_msgs/LaserScan``, ``nav_msgs/Odometry`` and ``tf2_msgs/TFMessage`` on
``/tf`` and ``/tf_static``. Each scan is stamped with its *header* stamp (not the bag's record time), its
odometry pose T_odom_base is interpolated at that stamp (from the Odometry topic, or from the odom -> base
transforms on /tf), and its mounting pose T_base_laser comes from the transform tree (static transforms, chained
if need be). Scans that cannot get either are dropped and counted in the report, by reason. Topics are found by
message type and can be overridden.

:func:`write_rosbag` writes the same messages (``/scan``, ``/odom``, ``/tf``, ``/tf_static``, ground truth on
``/ground_truth``) as a ROS 2 bag (sqlite3 or mcap) or a ROS 1 bag, atomically: what a simulator produces, ready
for ``ros2 bag play`` and RViz.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections import defaultdict, deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.laserscan import (
    FloatArray,
    Laser2DLog,
    LaserScan,
    PoseSeries,
    ReadReport,
    classify_ranges,
)
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.geometry import se2

LASERSCAN = "sensor_msgs/msg/LaserScan"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
BAG_SUFFIXES = (".bag", ".db3", ".mcap")


class RosbagReadOptions(Config):
    """How to turn a bag into scans (every topic / frame found automatically unless given)."""

    scan_topic: str | None = cfield(None, "sensor_msgs/LaserScan topic; default /scan, else the busiest one")
    odom_topic: str | None = cfield(None, "nav_msgs/Odometry topic; default /odom, else the busiest non-truth one")
    truth_topic: str | None = cfield(
        None, "nav_msgs/Odometry ground-truth topic; default an Odometry topic whose name says truth / gt"
    )
    odom_source: Literal["auto", "topic", "tf", "none"] = cfield(
        "auto", "Odometry from the Odometry topic, from odom -> base on /tf, or none; auto = topic, else tf"
    )
    odom_frame: str = cfield("odom", "Odometry frame (parent of the base frame on /tf)")
    base_frame: str | None = cfield(None, "Robot frame; default the Odometry child_frame_id, else base_link")
    T_base_laser: tuple[float, float, float] | None = cfield(
        None, "Override the laser mounting pose (x, y, theta) instead of looking it up on /tf_static", "m, m, rad"
    )
    max_odometry_gap: float = cfield(0.5, "Largest odometry spacing to interpolate across", "s", gt=0)
    stamp_tolerance: float = cfield(
        1e-3, "A scan this close before the first / after the last odometry sample takes that sample", "s", ge=0
    )
    bad_ranges: Literal["mask", "error"] = cfield(
        "mask", "NaN / negative ranges: mask them (counted in the report) or raise DataFormatError"
    )


def _typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if TFMESSAGE not in store.types:  # the ROS 1 store of rosbags lacks tf2_msgs
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TFMESSAGE))
    return store


def _bag_paths(path: Path) -> list[Path]:
    if not path.exists():
        raise DataNotFoundError(f"{path}: no such bag")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise DataFormatError(path, None, "a ROS 2 bag folder needs metadata.yaml")
        return [path]
    if path.suffix == ".bag":
        return [path]
    if path.suffix in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file():
        return [path.parent]
    raise DataFormatError(path, None, "not a bag: expected a .bag file or a ROS 2 bag folder with metadata.yaml")


def _is_bag(path: Path) -> bool:
    return (path.is_dir() and (path / "metadata.yaml").is_file()) or path.suffix in BAG_SUFFIXES


def _stamp(header: Any) -> float:
    return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)


def quaternion_yaw(q: Any) -> float:
    """The heading (rad) of a ``geometry_msgs/Quaternion`` (any object with x, y, z, w), its rotation about z."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


@dataclass
class StaticTfTree:
    """Static transforms (parent -> child, as planar poses) for the base -> laser lookup."""

    edges: dict[tuple[str, str], FloatArray] = field(default_factory=dict)

    def add(self, parent: str, child: str, pose: FloatArray) -> None:
        self.edges[(parent.lstrip("/"), child.lstrip("/"))] = pose

    def lookup(self, target: str, source: str) -> FloatArray | None:
        """T_target_source by breadth-first search over the (undirected) static tree, None if not connected."""
        target, source = target.lstrip("/"), source.lstrip("/")
        if target == source:
            return np.zeros(3)
        adj: dict[str, list[tuple[str, FloatArray]]] = defaultdict(list)
        for (parent, child), pose in self.edges.items():
            adj[parent].append((child, pose))  # T_parent_child
            adj[child].append((parent, se2.to_xytheta(se2.inverse(se2.from_xytheta(pose)))))
        best: dict[str, FloatArray] = {target: np.zeros(3)}
        queue = deque([target])
        while queue:
            frame = queue.popleft()
            for nxt, pose in adj[frame]:
                if nxt not in best:
                    best[nxt] = se2.compose_poses(best[frame], pose)
                    if nxt == source:
                        return best[nxt]
                    queue.append(nxt)
        return None


@dataclass
class _BagIndex:
    scan_conn: Any
    odom: PoseSeries | None
    truth: PoseSeries | None
    tree: StaticTfTree
    base_frame: str


def _messages(reader: Any, connections: list[Any], path: Path) -> Iterator[tuple[Any, int, bytes]]:
    """The bag's messages on ``connections``; a corrupt or truncated bag becomes a DataFormatError."""
    it = iter(reader.messages(connections=connections))
    count = 0
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:  # rosbags / sqlite3 / mcap raise their own types for damaged files
            raise DataFormatError(path, None, f"bag unreadable after {count} messages: {exc}") from None
        count += 1
        yield item


def _pick(conns: list[Any], wanted: str | None, preferred: str, msgtype: str, path: Path, what: str) -> Any:
    if wanted is not None:
        for c in conns:
            if c.topic == wanted:
                return c
        raise DataFormatError(
            path, None, f"no {msgtype} topic {wanted!r} ({what}); {msgtype} topics: {[c.topic for c in conns]}"
        )
    for c in conns:
        if c.topic == preferred:
            return c
    return max(conns, key=lambda c: c.msgcount) if conns else None


def _index(reader: Any, path: Path, opts: RosbagReadOptions, report: ReadReport) -> _BagIndex:
    """Pass 1: choose topics; read odometry, ground truth and the transform tree."""
    by_type: dict[str, list[Any]] = defaultdict(list)
    for c in reader.connections:
        by_type[c.msgtype].append(c)
    topics = sorted({f"{c.topic} [{c.msgtype}]" for c in reader.connections})
    scans = by_type.get(LASERSCAN, [])
    if not scans:
        raise DataFormatError(path, None, f"no sensor_msgs/LaserScan topic; topics in bag: {topics or 'none'}")
    scan_conn = _pick(scans, opts.scan_topic, "/scan", LASERSCAN, path, "scan_topic")
    for c in scans:
        if c.topic != scan_conn.topic:
            report.ignored[c.topic] += c.msgcount
    odoms = by_type.get(ODOMETRY, [])

    def is_truth(topic: str) -> bool:
        name = topic.lower()
        parts = name.strip("/").split("/")
        return "truth" in name or any(q == "gt" or q.endswith("_gt") or q.startswith("gt_") for q in parts)

    truth_conn = None
    if opts.truth_topic is not None:
        truth_conn = _pick(odoms, opts.truth_topic, "", ODOMETRY, path, "truth_topic")
    else:
        cands = [c for c in odoms if is_truth(c.topic)]
        truth_conn = max(cands, key=lambda c: c.msgcount) if cands else None
    odom_conn = None
    if opts.odom_source in ("auto", "topic"):
        rest = [c for c in odoms if truth_conn is None or c.topic != truth_conn.topic]
        if opts.odom_topic is not None:
            odom_conn = _pick(odoms, opts.odom_topic, "/odom", ODOMETRY, path, "odom_topic")
        elif rest:
            odom_conn = _pick(rest, None, "/odom", ODOMETRY, path, "odom_topic")
        if odom_conn is None and opts.odom_source == "topic":
            raise DataFormatError(path, None, f"no nav_msgs/Odometry topic; topics in bag: {topics}")
    tf_conns = [c for c in by_type.get(TFMESSAGE, []) if c.topic in ("/tf", "/tf_static", "tf", "tf_static")]

    wanted = [c for c in (odom_conn, truth_conn) if c is not None] + tf_conns
    series: dict[str, tuple[list[float], list[FloatArray], str, str]] = {}
    dyn: dict[tuple[str, str], tuple[list[float], list[FloatArray]]] = defaultdict(lambda: ([], []))
    tree = StaticTfTree()
    for conn, _, raw in _messages(reader, wanted, path):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:  # rosbags raises several error types for corrupt payloads
            what = f"cannot decode a {conn.msgtype} message on {conn.topic}: {exc}"
            raise DataFormatError(path, None, what) from None
        report.counts[conn.topic] += 1
        if conn.msgtype == ODOMETRY:
            t = _stamp(msg.header)
            p = msg.pose.pose
            entry = series.setdefault(conn.topic, ([], [], msg.header.frame_id, msg.child_frame_id))
            entry[0].append(t)
            entry[1].append(np.array([p.position.x, p.position.y, quaternion_yaw(p.orientation)]))
        else:
            static = conn.topic.endswith("tf_static")
            for tr in msg.transforms:
                q = tr.transform.rotation
                pose = np.array([tr.transform.translation.x, tr.transform.translation.y, quaternion_yaw(q)])
                parent, child = tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/")
                if static:
                    tree.add(parent, child, pose)
                else:
                    ts, ps = dyn[(parent, child)]
                    ts.append(_stamp(tr.header))
                    ps.append(pose)

    def to_series(topic: str | None) -> PoseSeries | None:
        if topic is None or topic not in series:
            return None
        t, p, frame, child = series[topic]
        return PoseSeries(np.array(t), np.array(p).reshape(-1, 3), frame, child).sorted()

    odom = to_series(odom_conn.topic if odom_conn is not None else None)
    truth = to_series(truth_conn.topic if truth_conn is not None else None)
    base = opts.base_frame or (odom.child_frame_id.lstrip("/") if odom is not None and odom.child_frame_id else None)
    if odom is None and opts.odom_source in ("auto", "tf"):
        cands = [(par, ch) for (par, ch) in dyn if par == opts.odom_frame and (base is None or ch == base)]
        if cands:
            par, ch = max(cands, key=lambda k: len(dyn[k][0]))
            ts, ps = dyn[(par, ch)]
            odom = PoseSeries(np.array(ts), np.array(ps).reshape(-1, 3), par, ch).sorted()
            base = base or ch
            report.notes.append(f"odometry from /tf {par} -> {ch} ({len(ts)} transforms)")
        elif opts.odom_source == "tf":
            raise DataFormatError(path, None, f"no {opts.odom_frame} -> {base or '<base>'} transform on /tf")
    if odom is None and opts.odom_source != "none":
        raise DataFormatError(
            path,
            None,
            f"no odometry: no nav_msgs/Odometry topic and no {opts.odom_frame} -> base transform on /tf "
            f"(topics in bag: {topics}); pass odom_source='none' to read the scans without odometry",
        )
    # moving edges other than odometry (e.g. a spinning mount) are not supported: treat the last value as static
    for (par, ch), (_, ps) in dyn.items():
        if odom is not None and (par, ch) == (odom.frame_id.lstrip("/"), odom.child_frame_id.lstrip("/")):
            continue
        if (par, ch) not in tree.edges and par != opts.odom_frame:
            tree.add(par, ch, ps[-1])
    return _BagIndex(scan_conn, odom, truth, tree, base or "base_link")


def _options(options: RosbagReadOptions | None, overrides: dict[str, Any]) -> RosbagReadOptions:
    base = options if options is not None else RosbagReadOptions()
    return base.replace(**overrides) if overrides else base


def _open_reader(p: Path) -> Any:
    from rosbags.highlevel import AnyReader

    paths = _bag_paths(p)
    try:
        reader = AnyReader(paths, default_typestore=_typestore(paths[0].suffix == ".bag"))
        reader.open()
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        raise DataFormatError(p, None, f"cannot open bag: {exc}") from None
    return reader


def scan_from_message(
    msg: Any,
    stamp: float,
    mount: FloatArray,
    odom_pose: FloatArray | None,
    true_pose: FloatArray | None,
    seq: int,
    frame: str,
    bad_ranges: Literal["mask", "error"] = "mask",
    what: str = "LaserScan",
    source: str | Path = "<message>",
) -> tuple[LaserScan, dict[str, int]] | None:
    """A ``sensor_msgs/LaserScan`` message (from a bag or a live ROS subscription: the same fields) as a
    :class:`LaserScan` stamped ``stamp`` with its beam counts per class (:func:`classify_ranges`), or None when it
    has no beam. Bad range limits or angles are a
    DataFormatError naming ``source`` and ``what``; NaN / negative ranges are masked (or an error with
    ``bad_ranges="error"``)."""
    ranges = np.asarray(msg.ranges, dtype=np.float64)
    n = ranges.shape[0]
    if n == 0:
        return None
    if not (np.isfinite(msg.range_max) and msg.range_max > msg.range_min >= 0.0):
        raise DataFormatError(source, None, f"{what}: bad range limits [{msg.range_min}, {msg.range_max}]")
    if not np.isfinite(msg.angle_min) or (n > 1 and not (np.isfinite(msg.angle_increment) and msg.angle_increment)):
        raise DataFormatError(source, None, f"{what}: bad angle_min / angle_increment")
    valid, _, counts = classify_ranges(ranges, float(msg.range_min), float(msg.range_max))
    if bad_ranges == "error" and (counts["nan"] or counts["negative"]):
        detail = f"{counts['nan']} NaN and {counts['negative']} negative ranges (bad_ranges='mask' masks them)"
        raise DataFormatError(source, None, f"{what}: {detail}")
    inten = np.asarray(msg.intensities, dtype=np.float64)
    scan = LaserScan(
        stamp=stamp,
        angle_min=float(msg.angle_min),
        angle_increment=float(msg.angle_increment) if n > 1 else 1.0,
        ranges=ranges,
        valid=valid,
        range_min=float(msg.range_min),
        range_max=float(msg.range_max),
        odom_pose=odom_pose,
        T_base_laser=mount,
        intensities=inten if inten.shape == ranges.shape else None,
        true_pose=true_pose,
        seq=seq,
        frame_id=frame,
    )
    return scan, counts


def _scans(reader: Any, idx: _BagIndex, p: Path, opts: RosbagReadOptions, rep: ReadReport) -> Iterator[LaserScan]:
    """Pass 2: the scans, one message at a time, with odometry interpolated at each header stamp."""
    mounts: dict[str, FloatArray | None] = {}
    reasons = {-1: "before_first_odometry", 1: "after_last_odometry", 2: "odometry_gap"}
    zero_stamps = 0
    for seq, (conn, _, raw) in enumerate(_messages(reader, [idx.scan_conn], p)):
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise DataFormatError(p, None, f"cannot decode LaserScan message {seq} on {conn.topic}: {exc}") from None
        rep.counts[conn.topic] += 1
        stamp = _stamp(msg.header)  # the header stamp, never the record time
        if stamp == 0.0:
            zero_stamps += 1
        frame = msg.header.frame_id.lstrip("/") or "laser"
        if opts.T_base_laser is not None:
            mount: FloatArray | None = np.asarray(opts.T_base_laser, dtype=float)
        else:
            if frame not in mounts:
                mounts[frame] = idx.tree.lookup(idx.base_frame, frame)
            mount = mounts[frame]
        if mount is None:
            rep.dropped[f"no_transform_{idx.base_frame}_to_{frame}"] += 1
            continue
        odom_pose = None
        if idx.odom is not None:
            poses, status = idx.odom.interpolate([stamp], opts.max_odometry_gap, opts.stamp_tolerance)
            if status[0] != 0:
                rep.dropped[reasons[int(status[0])]] += 1
                continue
            odom_pose = poses[0]
        true_pose = None
        if idx.truth is not None:
            tp, st = idx.truth.interpolate([stamp], opts.max_odometry_gap, opts.stamp_tolerance)
            true_pose = tp[0] if st[0] == 0 else None
        made = scan_from_message(
            msg, stamp, mount, odom_pose, true_pose, seq, frame, opts.bad_ranges, f"LaserScan {seq} on {conn.topic}", p
        )
        if made is None:
            rep.dropped["empty_scan"] += 1
            continue
        for key, val in made[1].items():
            rep.beams[key] += val
        yield made[0]
    if zero_stamps:
        rep.notes.append(f"{zero_stamps} scans have a zero header stamp (kept as 0: header stamps, not bag time)")


def iter_rosbag_scans(
    path: str | Path, options: RosbagReadOptions | None = None, report: ReadReport | None = None, **overrides: Any
) -> Iterator[LaserScan]:
    """Stream the scans of a bag (two passes: odometry and transforms first, then the scans one by one)."""
    p = Path(path)
    opts = _options(options, overrides)
    rep = report if report is not None else ReadReport(str(p), "rosbag")
    reader = _open_reader(p)
    try:
        idx = _index(reader, p, opts, rep)
        yield from _scans(reader, idx, p, opts, rep)
    finally:
        reader.close()


@register_reader(
    "rosbag2d",
    kind="laser2d",
    suffixes=BAG_SUFFIXES,
    matches=_is_bag,
    description="ROS 1 .bag / ROS 2 bag folder (sqlite3, mcap): LaserScan, Odometry, /tf, /tf_static",
)
def read_rosbag(path: str | Path, options: RosbagReadOptions | None = None, **overrides: Any) -> Laser2DLog:
    """Read the scans, odometry and ground truth of a ROS 1 or ROS 2 bag into a :class:`Laser2DLog`.

    Raises :class:`DataFormatError` when the bag lacks a LaserScan topic or odometry, or no scan survives
    (the message then lists the drop reasons).
    """
    p = Path(path)
    opts = _options(options, overrides)
    report = ReadReport(str(p), "rosbag")
    reader = _open_reader(p)
    try:
        idx = _index(reader, p, opts, report)
        scans = list(_scans(reader, idx, p, opts, report))
    finally:
        reader.close()
    report.counts["scans"] = len(scans)
    if not scans:
        raise DataFormatError(p, None, "no usable scans:\n" + report.summary())
    return Laser2DLog(scans, report, idx.odom, idx.truth)


# --------------------------------------------------------------------------------------------------------
# Writer


def split_stamp(t: float) -> tuple[int, int]:
    """Seconds -> (sec, nanosec), the nanoseconds rounded and carried into the seconds."""
    sec = math.floor(t)
    nsec = round((t - sec) * 1e9)
    if nsec >= 1_000_000_000:
        sec, nsec = sec + 1, nsec - 1_000_000_000
    return int(sec), int(nsec)


def stamp_ns(t: float) -> int:
    """Seconds -> integer nanoseconds (a bag's record time)."""
    sec, nsec = split_stamp(t)
    return sec * 1_000_000_000 + nsec


class BagMessages:
    """Message builders for one typestore (ROS 1 headers carry a seq field)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.ts = _typestore(ros1)
        self.T = self.ts.types

    def header(self, t: float, frame: str) -> Any:
        sec, nsec = split_stamp(t)
        stamp = self.T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
        H = self.T["std_msgs/msg/Header"]
        return H(seq=0, stamp=stamp, frame_id=frame) if self.ros1 else H(stamp=stamp, frame_id=frame)

    def quat(self, yaw: float) -> Any:
        return self.T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))

    def vec(self, x: float, y: float, z: float = 0.0) -> Any:
        return self.T["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def odometry(self, t: float, frame: str, child: str, pose: FloatArray, vel: tuple[float, float]) -> Any:
        T = self.T
        p = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=float(pose[0]), y=float(pose[1]), z=0.0),
            orientation=self.quat(float(pose[2])),
        )
        tw = T["geometry_msgs/msg/Twist"](linear=self.vec(vel[0], 0.0), angular=self.vec(0.0, 0.0, vel[1]))
        return T["nav_msgs/msg/Odometry"](
            header=self.header(t, frame),
            child_frame_id=child,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=p, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=tw, covariance=np.zeros(36)),
        )

    def tf(self, t: float, parent: str, child: str, pose: FloatArray) -> Any:
        T = self.T
        tr = T["geometry_msgs/msg/Transform"](
            translation=self.vec(float(pose[0]), float(pose[1])), rotation=self.quat(float(pose[2]))
        )
        ts = T["geometry_msgs/msg/TransformStamped"](header=self.header(t, parent), child_frame_id=child, transform=tr)
        return T["tf2_msgs/msg/TFMessage"](transforms=[ts])

    def scan(self, s: LaserScan, frame: str) -> Any:
        inten = s.intensities if s.intensities is not None else np.zeros(0)
        return self.T[LASERSCAN](
            header=self.header(s.stamp, frame),
            angle_min=float(s.angle_min),
            angle_max=float(s.angle_max),
            angle_increment=float(s.angle_increment),
            time_increment=0.0,
            scan_time=0.0,
            range_min=float(s.range_min),
            range_max=float(s.range_max),
            ranges=s.ranges.astype(np.float32),
            intensities=np.asarray(inten, dtype=np.float32),
        )

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        data = self.ts.serialize_ros1(msg, msgtype) if self.ros1 else self.ts.serialize_cdr(msg, msgtype)
        return bytes(data)


def latched_qos() -> Any:
    """The QoS of a latched topic (/tf_static, /map): transient local, so a late subscriber gets the last message."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    return Qos(
        QosHistory.KEEP_LAST,
        1,
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL,
        QosTime(0, 0),
        QosTime(0, 0),
        QosLiveliness.AUTOMATIC,
        QosTime(0, 0),
        False,
    )


def _velocities(series: PoseSeries) -> tuple[FloatArray, FloatArray]:
    t, p = series.stamps, series.poses
    if len(t) < 2:
        return np.zeros(len(t)), np.zeros(len(t))
    dt = np.diff(t)
    safe = np.where(dt > 0, dt, 1.0)
    v = np.where(dt > 0, np.hypot(np.diff(p[:, 0]), np.diff(p[:, 1])) / safe, 0.0)
    w = np.where(dt > 0, se2.wrap_angle(np.diff(p[:, 2])) / safe, 0.0)
    return np.concatenate([[0.0], v]), np.concatenate([[0.0], w])


def write_rosbag(
    path: str | Path,
    log: Laser2DLog,
    *,
    storage: Literal["sqlite3", "mcap", "ros1"] = "sqlite3",
    scan_topic: str = "/scan",
    odom_topic: str | None = "/odom",
    truth_topic: str | None = "/ground_truth",
    laser_frame: str = "laser",
    base_frame: str = "base_link",
    odom_frame: str = "odom",
    map_frame: str = "map",
    record_latency: float = 0.0,
    overwrite: bool = False,
) -> Path:
    """Write ``log`` as a bag: a ROS 2 folder (``storage`` sqlite3 / mcap) or a ROS 1 ``.bag`` file (ros1).

    Topics: ``/scan`` (LaserScan in ``laser_frame``), ``/odom`` (Odometry odom -> base_link, from
    ``log.odometry`` or else the scans' odometry poses), ``/tf`` (the same odom -> base_link transforms),
    ``/tf_static`` (base_link -> laser, once, transient-local QoS) and ground truth on ``truth_topic``
    (Odometry map -> base_link, from ``log.ground_truth`` or the scans' true poses). ``odom_topic`` / ``truth_topic``
    None leave those topics out (odometry then only on /tf). Record times are the header stamps plus
    ``record_latency`` (s; a transport delay, which readers must ignore). The bag is written beside ``path`` and
    renamed into place, so a failed write leaves nothing behind.
    """
    p = Path(path)
    if not log.scans:
        raise InputError("write_rosbag: the log has no scans")
    mount = log.scans[0].T_base_laser
    if not all(np.allclose(s.T_base_laser, mount, rtol=0, atol=1e-12) for s in log.scans):
        raise InputError("write_rosbag: all scans must share one laser mounting pose (one /tf_static entry)")
    if p.exists() and not overwrite:
        raise InputError(f"{p} exists (pass overwrite=True to replace it)")
    odom = log.odometry
    if odom is None or not len(odom):
        with_odom = [s for s in log.scans if s.odom_pose is not None]
        odom = (
            PoseSeries(np.array([s.stamp for s in with_odom]), np.array([s.odom_pose for s in with_odom]))
            if with_odom
            else None
        )
    truth = log.ground_truth
    if truth is None or not len(truth):
        with_true = [s for s in log.scans if s.true_pose is not None]
        truth = (
            PoseSeries(np.array([s.stamp for s in with_true]), np.array([s.true_pose for s in with_true]))
            if with_true
            else None
        )
    ros1 = storage == "ros1"
    M = BagMessages(ros1)
    events: list[tuple[int, int, str, Any]] = []  # (ns, order, topic, message)
    k = 0

    def add(t: float, topic: str, msg: Any) -> None:
        nonlocal k
        events.append((stamp_ns(t + record_latency), k, topic, msg))
        k += 1

    if odom is not None:
        v, w = _velocities(odom)
        for i in range(len(odom)):
            t = float(odom.stamps[i])
            if odom_topic:
                add(t, odom_topic, M.odometry(t, odom_frame, base_frame, odom.poses[i], (float(v[i]), float(w[i]))))
            add(t, "/tf", M.tf(t, odom_frame, base_frame, odom.poses[i]))
    if truth is not None and truth_topic:
        v, w = _velocities(truth)
        for i in range(len(truth)):
            t = float(truth.stamps[i])
            add(t, truth_topic, M.odometry(t, map_frame, base_frame, truth.poses[i], (float(v[i]), float(w[i]))))
    for s in log.scans:
        add(s.stamp, scan_topic, M.scan(s, laser_frame))
    t0 = min(e[0] for e in events) * 1e-9
    static = M.tf(t0, base_frame, laser_frame, mount)
    events.sort(key=lambda e: (e[0], e[1]))

    types = {scan_topic: LASERSCAN, "/tf": TFMESSAGE, "/tf_static": TFMESSAGE}
    if odom_topic:
        types[odom_topic] = ODOMETRY
    if truth_topic:
        types[truth_topic] = ODOMETRY
    used = {e[2] for e in events} | {"/tf_static"}

    p.parent.mkdir(parents=True, exist_ok=True)
    tmp_parent = Path(tempfile.mkdtemp(prefix=f".{p.name}.", dir=p.parent))
    tmp = tmp_parent / p.name
    try:
        if ros1:
            from rosbags.rosbag1 import Writer as Writer1

            with Writer1(tmp) as writer1:
                conns = {
                    topic: writer1.add_connection(
                        topic, types[topic], typestore=M.ts, latching=1 if topic == "/tf_static" else None
                    )
                    for topic in types
                    if topic in used
                }
                writer1.write(conns["/tf_static"], stamp_ns(t0), M.serialize(static, TFMESSAGE))
                for ns, _, topic, msg in events:
                    writer1.write(conns[topic], ns, M.serialize(msg, types[topic]))
        else:
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Writer2

            latched = latched_qos()
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            with Writer2(tmp, version=9, storage_plugin=plugin) as writer2:
                conns = {
                    topic: writer2.add_connection(
                        topic,
                        types[topic],
                        typestore=M.ts,
                        offered_qos_profiles=[latched] if topic == "/tf_static" else (),
                    )
                    for topic in types
                    if topic in used
                }
                writer2.write(conns["/tf_static"], stamp_ns(t0), M.serialize(static, TFMESSAGE))
                for ns, _, topic, msg in events:
                    writer2.write(conns[topic], ns, M.serialize(msg, types[topic]))
        if p.exists():
            old = tmp_parent / (p.name + ".old")
            os.replace(p, old)
        os.replace(tmp, p)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return p
