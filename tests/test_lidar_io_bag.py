"""PointCloud2 bags (ROS 1 and ROS 2) through rosbags: round trips, time fields, bad bags."""

from __future__ import annotations

import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from icpslam.datasets.lidar import LidarScan, NoPointTimeWarning, open_lidar
from icpslam.datasets.rosbag import BagSequence, bag_has_point_times, pointcloud2_fields, write_pointcloud2_bag
from icpslam.errors import DataFormatError, InputError

STAMP0 = 1_700_000_000.25


def _scans(rng: np.random.Generator, n_scans: int = 3, n: int = 400) -> list[LidarScan]:
    out = []
    for k in range(n_scans):
        out.append(
            LidarScan(
                points=rng.normal(size=(n, 3)) * 15,
                stamp=STAMP0 + 0.1 * k,
                index=k,
                times=np.sort(rng.uniform(0, 0.1, n)),
                intensity=rng.uniform(0, 1, n),
                ring=rng.integers(0, 32, n).astype(np.int16),
            )
        )
    return out


def _bag_path(tmp_path: Path, version: int, name: str) -> Path:
    return tmp_path / (f"{name}.bag" if version == 1 else name)


@pytest.mark.parametrize("version", [1, 2])
@pytest.mark.parametrize("time_field", ["t", "time", "timestamp", "offset_time"])
def test_bag_round_trip_with_each_time_convention(
    tmp_path: Path, rng: np.random.Generator, version: int, time_field: str
) -> None:
    scans = _scans(rng)
    path = write_pointcloud2_bag(
        _bag_path(tmp_path, version, "b"), scans, topic="/velodyne_points", version=version,  # type: ignore[arg-type]
        time_field=time_field,  # type: ignore[arg-type]
    )  # fmt: skip
    with open_lidar(path) as bag:  # type: ignore[attr-defined]
        assert isinstance(bag, BagSequence) and bag.topic == "/velodyne_points"
        assert len(bag) == 3
        np.testing.assert_allclose(bag.stamps, [s.stamp for s in scans], atol=1e-6)
        for got, want in zip(bag, scans, strict=True):
            np.testing.assert_allclose(got.points, want.points, atol=1e-4)
            assert got.times is not None and want.times is not None
            np.testing.assert_allclose(got.times, want.times, atol=2e-6)  # float32 s / uint32 ns / float64 abs
            assert got.intensity is not None and got.ring is not None
            np.testing.assert_array_equal(got.ring, want.ring)
            assert got.meta["frame_id"] == "lidar"
        mid = bag[1]  # random access
        np.testing.assert_allclose(mid.points, scans[1].points, atol=1e-4)
        assert bag_has_point_times(bag)


@pytest.mark.parametrize("version", [1, 2])
def test_bag_without_point_times_says_so(tmp_path: Path, rng: np.random.Generator, version: int) -> None:
    path = write_pointcloud2_bag(_bag_path(tmp_path, version, "nt"), _scans(rng, 2), version=version,  # type: ignore[arg-type]
                                 time_field=None)  # fmt: skip
    with BagSequence(path) as bag:
        with pytest.warns(NoPointTimeWarning, match=r"no per-point time field.*cannot be deskewed"):
            scan = bag[0]
        assert scan.times is None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoPointTimeWarning)
            assert not bag_has_point_times(bag)
            list(bag)
        assert bag.missing_time_messages == 4  # every decode counts: bag[0] twice, then both messages


def test_bag_without_pointcloud2(tmp_path: Path) -> None:
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    path = tmp_path / "strings"
    with Writer(path, version=9) as w:
        conn = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        msg = store.types["std_msgs/msg/String"](data="hello")
        w.write(conn, 1, store.serialize_cdr(msg, "std_msgs/msg/String"))
    with pytest.raises(DataFormatError, match=r"strings.*no sensor_msgs/PointCloud2 topic.*/chatter"):
        open_lidar(path)
    (tmp_path / "junk.bag").write_bytes(b"definitely not a rosbag")
    with pytest.raises(DataFormatError, match=r"junk.bag"):
        BagSequence(tmp_path / "junk.bag")


def test_bag_topic_choice_and_frame_range(tmp_path: Path, rng: np.random.Generator) -> None:
    path = write_pointcloud2_bag(tmp_path / "r.bag", _scans(rng, 5, 50), version=1)
    with BagSequence(path, start=1, count=2, stride=2) as bag:
        assert list(bag.frame_ids) == [1, 3]
        np.testing.assert_allclose(bag.stamps, [STAMP0 + 0.1, STAMP0 + 0.3], atol=1e-6)
        assert bag[1].index == 3
    with pytest.raises(DataFormatError, match=r"no PointCloud2 topic '/other'"):
        BagSequence(path, topic="/other")


def _organized_msg(big_endian: bool = False) -> SimpleNamespace:
    """A 2 x 3 organized cloud with 8 bytes of padding per row and NaN "no return" points."""
    order = ">" if big_endian else "<"
    dt = np.dtype({"names": ["x", "y", "z", "t"], "formats": [order + "f4"] * 3 + [order + "u4"],
                   "offsets": [0, 4, 8, 16], "itemsize": 20})  # fmt: skip
    rec = np.zeros(6, dtype=dt)
    rec["x"] = [1, 2, np.nan, 4, 5, 6]
    rec["y"] = [0, 0, np.nan, 1, 1, 1]
    rec["z"] = [0.5] * 6
    rec["t"] = [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000, 50_000_000]
    rows = rec.tobytes()
    data = rows[:60] + b"\x00" * 8 + rows[60:] + b"\x00" * 8
    fields = [SimpleNamespace(name=n, offset=o, datatype=c, count=1) for n, o, c in
              (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("t", 16, 6))]  # fmt: skip
    return SimpleNamespace(
        fields=fields, point_step=20, row_step=68, width=3, height=2, is_bigendian=big_endian,
        data=np.frombuffer(data, dtype=np.uint8),
    )  # fmt: skip


@pytest.mark.parametrize("big_endian", [False, True])
def test_pointcloud2_decoding_padding_endianness_nan(big_endian: bool) -> None:
    from icpslam.datasets.lidar import scan_from_fields

    f = pointcloud2_fields(_organized_msg(big_endian), "test")
    np.testing.assert_allclose(f["x"], [1, 2, np.nan, 4, 5, 6])
    np.testing.assert_array_equal(f["t"], [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000, 50_000_000])
    scan = scan_from_fields(f, source="test", stamp=STAMP0)
    assert scan.skipped_nonfinite == 1 and len(scan) == 5
    assert scan.times is not None
    np.testing.assert_allclose(scan.times, [0, 0.01, 0.03, 0.04, 0.05], atol=1e-12)
    with pytest.raises(DataFormatError, match=r"test.*1 of 6 points are NaN"):
        scan_from_fields(f, source="test", stamp=STAMP0, nan_policy="raise")


def test_pointcloud2_truncated_data() -> None:
    msg = _organized_msg()
    msg.data = msg.data[:70]
    with pytest.raises(DataFormatError, match=r"bag.bag:/points message 4.*2 rows of 68 bytes"):
        pointcloud2_fields(msg, "bag.bag:/points message 4")


def test_bag_writer_rejects_unsigned_negative_times(tmp_path: Path, rng: np.random.Generator) -> None:
    s = _scans(rng, 1)[0]
    assert s.times is not None
    bad = LidarScan(points=s.points, stamp=s.stamp, times=s.times - 0.05)
    with pytest.raises(InputError, match=r"unsigned"):
        write_pointcloud2_bag(tmp_path / "neg.bag", [bad], version=1, time_field="t")
    assert not (tmp_path / "neg.bag").exists()
    ok = write_pointcloud2_bag(tmp_path / "neg.bag", [bad], version=1, time_field="time")
    with BagSequence(ok) as bag:
        got = bag[0].times
        assert got is not None
        np.testing.assert_allclose(got, bad.times, atol=1e-7)  # type: ignore[arg-type]
