"""ROS 1 (``.bag``) and ROS 2 (folder with ``metadata.yaml``, sqlite3 or mcap) bags of ``sensor_msgs/PointCloud2``,
through ``rosbags``; and a writer of such bags (for tests, and to replay simulated data in ROS tools).

Decoding: the fields (name, offset, datatype, count) of each message become a numpy structured dtype with the
message's ``point_step`` as item size and its endianness; rows padded beyond ``width * point_step`` (``row_step``)
are handled. Stamps are the header stamps (``stamp="bag"`` uses the recording time instead, and a zero header
stamp falls back to it). Per-point time is searched under ``t`` (Ouster, uint32 ns from the scan start),
``time`` (Velodyne, float32 s relative to the stamp), ``timestamp`` (Hesai: float64 absolute s; some drivers:
absolute ns), ``offset_time`` (Livox, uint32 ns from the stamp); see
:func:`icpslam.datasets.lidar.point_times_seconds` for the unit rules. A cloud without one gets
``times=None`` and a :class:`~icpslam.datasets.lidar.NoPointTimeWarning` (once per topic): it cannot be deskewed.
Organized clouds (height > 1) are flattened in row order; their NaN "no return" points are dropped and counted.
"""

from __future__ import annotations

import shutil
import tempfile
import warnings
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.lidar import (
    FrameRange,
    LidarScan,
    NanPolicy,
    NoPointTimeWarning,
    ScanSequence,
    TimeUnit,
    scan_from_fields,
)
from icpslam.datasets.registry import register_reader
from icpslam.datasets.trajectory import read_trajectory
from icpslam.errors import DataFormatError, DataNotFoundError, InputError

FloatArray = NDArray[np.float64]
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
# sensor_msgs/PointField datatype codes -> numpy type characters
_PF_TYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_PF_CODES = {np.dtype(v).str[1:]: k for k, v in _PF_TYPES.items()}


def is_ros2_bag(path: Path) -> bool:
    p = Path(path)
    return p.is_dir() and (p / "metadata.yaml").is_file()


def _is_bag(path: Path) -> bool:
    p = Path(path)
    return (p.is_file() and p.suffix.lower() in (".bag", ".mcap", ".db3")) or is_ros2_bag(p)


def pointcloud2_fields(msg: Any, source: str) -> dict[str, NDArray[Any]]:
    """Named per-point arrays of a deserialized PointCloud2 message (rows flattened)."""
    order = ">" if msg.is_bigendian else "<"
    names, formats, offsets = [], [], []
    for f in msg.fields:
        code = _PF_TYPES.get(int(f.datatype))
        if code is None:
            raise DataFormatError(source, None, f"PointField {f.name!r} has unknown datatype {f.datatype}")
        if f.name in names or not f.name:
            continue
        names.append(f.name)
        base = np.dtype(order + code) if code[1:] != "1" else np.dtype(code)
        formats.append((base, (int(f.count),)) if int(f.count) > 1 else base)
        offsets.append(int(f.offset))
    step = int(msg.point_step)
    width, height, row_step = int(msg.width), int(msg.height), int(msg.row_step)
    try:
        dt = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": step})
    except ValueError as exc:
        raise DataFormatError(source, None, f"inconsistent PointCloud2 fields / point_step {step}: {exc}") from None
    raw = msg.data  # a NumPy array from rosbags, bytes from rospy
    data = np.frombuffer(raw, dtype=np.uint8) if isinstance(raw, (bytes, bytearray)) else np.asarray(raw, np.uint8)
    data = data.reshape(-1)
    n = width * height
    if row_step < width * step:
        raise DataFormatError(source, None, f"row_step {row_step} < width {width} x point_step {step}")
    if data.size < height * row_step - (row_step - width * step):
        raise DataFormatError(
            source, None, f"data holds {data.size} bytes, {height} rows of {row_step} bytes are declared"
        )
    if row_step == width * step:
        arr = np.frombuffer(data.tobytes(), dtype=dt, count=n)
    else:
        need = height * row_step
        padded = np.zeros(need, dtype=np.uint8)
        padded[: min(need, data.size)] = data[:need]
        rows = padded.reshape(height, row_step)[:, : width * step]
        arr = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dt, count=n)
    return {name: np.asarray(arr[name]) for name in names}


def _stamp_of(msg: Any) -> float:
    st = msg.header.stamp
    return float(st.sec) + float(st.nanosec) * 1e-9


class BagSequence(ScanSequence):
    """The PointCloud2 messages of one topic of a ROS 1 / ROS 2 bag, as :class:`LidarScan` frames.

    ``topic`` may be omitted when the bag has one PointCloud2 topic. ``poses`` is an optional KITTI/TUM file with
    one pose per message of the topic (all of them, before ``start``/``count``/``stride``). Iterating streams the
    bag once; indexing reads one message. Use as a context manager (or call :meth:`close`) to release the file.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        topic: str | None = None,
        start: int = 0,
        count: int | None = None,
        stride: int = 1,
        stamp: Literal["header", "bag"] = "header",
        time_field: str | None = None,
        time_unit: TimeUnit = "auto",
        nan_policy: NanPolicy = "drop",
        poses: str | Path | None = None,
    ) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        if not self.path.exists():
            raise DataNotFoundError(f"{self.path}: no such bag")
        self.source = str(self.path)
        self.name = self.path.stem
        self._stamp_mode = stamp
        self._opts: dict[str, Any] = {"time_field": time_field, "time_unit": time_unit, "nan_policy": nan_policy}
        try:
            self._reader: Any = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except Exception as exc:  # rosbags raises its own reader errors for corrupt / unknown files
            raise DataFormatError(self.path, None, f"cannot open bag: {exc}") from None
        conns = [c for c in self._reader.connections if c.msgtype == POINTCLOUD2]
        all_topics = sorted({f"{c.topic} ({c.msgtype})" for c in self._reader.connections})
        if not conns:
            self.close()
            raise DataFormatError(
                self.path, None, f"no sensor_msgs/PointCloud2 topic; topics: {', '.join(all_topics) or 'none'}"
            )
        topics = sorted({c.topic for c in conns})
        if topic is None:
            if len(topics) > 1:
                self.close()
                raise InputError(f"{self.path}: several PointCloud2 topics {topics}: choose one with topic=")
            topic = topics[0]
        if topic not in topics:
            self.close()
            raise DataFormatError(self.path, None, f"no PointCloud2 topic {topic!r}; PointCloud2 topics: {topics}")
        self.topic = topic
        self._conns = [c for c in conns if c.topic == topic]
        bag_times = [t for _, t, _ in self._reader.messages(connections=self._conns)]
        sel = FrameRange(start, count, stride).select(len(bag_times))
        self._ids = sel
        self._bag_ns = np.asarray(bag_times, dtype=np.int64)[sel] if len(bag_times) else np.zeros(0, np.int64)
        self._stamps: FloatArray | None = None
        self._gt: FloatArray | None = None
        self.missing_time_messages = 0
        if poses is not None:
            traj = read_trajectory(poses)
            if len(traj) != len(bag_times):
                raise DataFormatError(poses, None, f"{len(traj)} poses for {len(bag_times)} messages on {topic}")
            self._gt = traj.poses[sel]

    def close(self) -> None:
        reader = getattr(self, "_reader", None)
        if reader is not None:
            reader.close()
            self._reader = None

    def __enter__(self) -> BagSequence:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return int(self._ids.size)

    @property
    def frame_ids(self) -> NDArray[np.intp]:
        return self._ids

    @property
    def ground_truth(self) -> FloatArray | None:
        return self._gt

    @property
    def stamps(self) -> FloatArray:
        """Header stamps (reads every selected message once on first use; bag times with ``stamp="bag"``)."""
        if self._stamps is None:
            if self._stamp_mode == "bag":
                self._stamps = self._bag_ns.astype(np.float64) * 1e-9
            else:
                self._stamps = np.asarray([s.stamp for s in self], dtype=float)
        return self._stamps

    def _decode(self, k: int, bag_ns: int, raw: bytes, conn: Any) -> LidarScan:
        assert self._reader is not None
        src = f"{self.path}:{self.topic}"
        try:
            msg: Any = self._reader.deserialize(raw, conn.msgtype)
        except Exception as exc:
            raise DataFormatError(self.path, None, f"message {int(self._ids[k])} on {self.topic}: {exc}") from None
        stamp = _stamp_of(msg)
        if self._stamp_mode == "bag" or stamp == 0.0:
            stamp = bag_ns * 1e-9
        fields = pointcloud2_fields(msg, f"{src} message {int(self._ids[k])}")
        scan = scan_from_fields(
            fields,
            source=src,
            stamp=stamp,
            index=int(self._ids[k]),
            T_world_lidar=None if self._gt is None else self._gt[k],
            meta={"frame_id": str(msg.header.frame_id), "bag_time_ns": int(bag_ns)},
            **self._opts,
        )
        if scan.times is None:
            self.missing_time_messages += 1
        return scan

    def __iter__(self) -> Iterator[LidarScan]:
        if self._reader is None:
            raise InputError(f"{self.path}: bag is closed")
        wanted = {int(i): k for k, i in enumerate(self._ids)}
        for pos, (conn, t, raw) in enumerate(self._reader.messages(connections=self._conns)):
            k = wanted.get(pos)
            if k is not None:
                yield self._decode(k, t, raw, conn)

    def _load(self, i: int) -> LidarScan:
        if self._reader is None:
            raise InputError(f"{self.path}: bag is closed")
        t = int(self._bag_ns[i])
        # Several messages can share a bag time: count position among them.
        same_before = int(np.count_nonzero(self._bag_ns[:i] == t))
        for m, (conn, tt, raw) in enumerate(self._reader.messages(connections=self._conns, start=t, stop=t + 1)):
            if m == same_before:
                return self._decode(i, tt, raw, conn)
        raise DataFormatError(self.path, None, f"message {int(self._ids[i])} on {self.topic} vanished")


@register_reader(
    "rosbag",
    kind="lidar3d",
    suffixes=(".bag", ".mcap", ".db3"),
    matches=is_ros2_bag,
    description="ROS 1 / ROS 2 bag with sensor_msgs/PointCloud2 (rosbags)",
)
def read_bag(path: str | Path, **options: Any) -> BagSequence:
    """Open the PointCloud2 topic of a bag (see :class:`BagSequence` for the options)."""
    p = Path(path)
    if p.is_dir() and not is_ros2_bag(p):
        raise DataFormatError(p, None, "folder without metadata.yaml: not a ROS 2 bag")
    return BagSequence(p, **options)


# ------------------------------------------------------------------------------------------------- writer

BagTimeField = Literal["t", "time", "timestamp", "offset_time"]


def cloud_record(scan: LidarScan, time_field: BagTimeField | None) -> tuple[NDArray[Any], list[tuple[str, int, int]]]:
    """The scan as PointCloud2 data: a structured array (x y z float32, intensity, ring, per-point time) and the
    ``(name, offset, datatype)`` of each PointField."""
    n = len(scan)
    cols: list[tuple[str, str, NDArray[Any]]] = [
        ("x", "<f4", scan.points[:, 0]),
        ("y", "<f4", scan.points[:, 1]),
        ("z", "<f4", scan.points[:, 2]),
    ]
    if scan.intensity is not None:
        cols.append(("intensity", "<f4", scan.intensity))
    if scan.ring is not None:
        cols.append(("ring", "<u2", scan.ring))
    if time_field is not None:
        if scan.times is None:
            raise InputError(f"{scan.source}: no per-point times to write as {time_field!r}")
        t = scan.times
        if time_field == "time":
            cols.append(("time", "<f4", t))
        elif time_field in ("t", "offset_time"):
            if t.size and t.min() < 0:
                raise InputError(f"{time_field!r} is unsigned ns from the stamp: times must be >= 0")
            cols.append((time_field, "<u4", np.round(t * 1e9)))
        elif time_field == "timestamp":
            cols.append(("timestamp", "<f8", scan.stamp + t))
        else:
            raise InputError(f"unknown time field {time_field!r}")
    dt = np.dtype([(name, code) for name, code, _ in cols])
    rec = np.zeros(n, dtype=dt)
    for name, _, vals in cols:
        rec[name] = vals
    fields = [(name, dt.fields[name][1], _PF_CODES[np.dtype(code).str[1:]]) for name, code, _ in cols]  # type: ignore[index]
    return rec, fields


def write_pointcloud2_bag(
    path: str | Path,
    scans: Iterable[LidarScan],
    *,
    topic: str = "/points",
    frame_id: str = "lidar",
    version: Literal[1, 2] = 2,
    time_field: BagTimeField | None = "t",
) -> Path:
    """Write scans as PointCloud2 messages (x y z float32, intensity, ring, per-point time) to a ROS 1 ``.bag``
    file or a ROS 2 bag folder (sqlite3). The bag is written beside ``path`` and renamed into place."""
    from rosbags.typesys import Stores, get_typestore

    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    tmp = tmpdir / ("bag.bag" if version == 1 else "bag")
    try:
        if version == 1:
            from rosbags.rosbag1 import Writer as Writer1

            writer: Any = Writer1(tmp)
        else:
            from rosbags.rosbag2 import Writer as Writer2

            writer = Writer2(tmp, version=9)
        with writer:
            conn = writer.add_connection(topic, POINTCLOUD2, typestore=store)
            for seq, scan in enumerate(scans):
                rec, fields = cloud_record(scan, time_field)
                sec = int(np.floor(scan.stamp))
                nsec = round((scan.stamp - sec) * 1e9)
                if nsec >= 1_000_000_000:
                    sec, nsec = sec + 1, nsec - 1_000_000_000
                stamp_msg = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec)
                if version == 1:
                    header = T["std_msgs/msg/Header"](seq=seq, stamp=stamp_msg, frame_id=frame_id)
                else:
                    header = T["std_msgs/msg/Header"](stamp=stamp_msg, frame_id=frame_id)
                pf = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=c, count=1) for n, o, c in fields]
                msg = T[POINTCLOUD2](
                    header=header,
                    height=1,
                    width=len(scan),
                    fields=pf,
                    is_bigendian=False,
                    point_step=rec.dtype.itemsize,
                    row_step=rec.dtype.itemsize * len(scan),
                    data=np.frombuffer(rec.tobytes(), dtype=np.uint8),
                    is_dense=bool(np.all(np.isfinite(scan.points))),
                )
                raw = store.serialize_ros1(msg, POINTCLOUD2) if version == 1 else store.serialize_cdr(msg, POINTCLOUD2)
                writer.write(conn, sec * 1_000_000_000 + nsec, raw)
        if target.is_dir():
            shutil.rmtree(target)
        elif target.exists():
            target.unlink()
        tmp.replace(target)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)
    return target


def bag_has_point_times(seq: BagSequence) -> bool:
    """True when the first message of the topic carries usable per-point times."""
    if len(seq) == 0:
        return False
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", NoPointTimeWarning)
        return seq[0].times is not None
