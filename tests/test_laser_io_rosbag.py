"""ROS 1 / ROS 2 bags of 2D laser data: simulator -> bag -> reader round trips and bad bags."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.laserscan import Laser2DLog, PoseSeries, load_laser2d
from icpslam.datasets.registry import reader_for
from icpslam.datasets.rosbag2d import read_rosbag, write_rosbag
from icpslam.errors import DataFormatError, InputError
from icpslam.sim import laser2d as sim


def assert_same_scans(a: Laser2DLog, b: Laser2DLog) -> None:
    """Same scans through a bag: stamps to 1 us (sec + nsec), ranges through float32, poses to 1e-12."""
    assert len(a.scans) == len(b.scans) > 10
    for s, t in zip(a.scans, b.scans, strict=True):
        assert t.stamp == pytest.approx(s.stamp, abs=1e-6)
        assert s.count == t.count
        assert (t.range_min, t.range_max) == (float(np.float32(s.range_min)), float(np.float32(s.range_max)))
        assert t.angle_min == pytest.approx(s.angle_min, abs=1e-6)  # float32 in the message
        assert t.angle_increment == pytest.approx(s.angle_increment, rel=1e-6)
        np.testing.assert_array_equal(s.valid, t.valid)
        np.testing.assert_array_equal(s.no_return, t.no_return)
        np.testing.assert_array_equal(s.ranges[s.valid].astype(np.float32), t.ranges[t.valid])
        assert s.odom_pose is not None and t.odom_pose is not None
        np.testing.assert_allclose(t.odom_pose, s.odom_pose, rtol=0, atol=1e-12)
        assert s.true_pose is not None and t.true_pose is not None
        np.testing.assert_allclose(t.true_pose, s.true_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.T_base_laser, s.T_base_laser, rtol=0, atol=1e-12)


@functools.cache
def run() -> Laser2DLog:
    world = sim.laboratory_world()
    route = sim.laboratory_route(["S1"], return_to_start=False)
    laser = sim.laser_preset("rplidar_a1", dropout_prob=0.02)
    robot = sim.DiffDriveConfig(scan_rate=5.0, odom_rate=10.0, max_duration=30.0)
    return sim.simulate_run(world, route, laser, np.random.default_rng(3), robot=robot)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap", "ros1"])
def test_sim_to_bag_to_reader_gives_back_scans_poses_and_stamps(tmp_path: Path, storage: str) -> None:
    log = run()
    path = write_rosbag(tmp_path / ("sim.bag" if storage == "ros1" else "sim"), log, storage=storage)  # type: ignore[arg-type]
    assert reader_for(path, kind="laser2d").name == "rosbag2d"
    back = load_laser2d(path)
    assert not back.report.dropped
    assert back.report.counts["/scan"] == len(log.scans)
    assert_same_scans(log, back)
    assert back.odometry is not None and log.odometry is not None
    np.testing.assert_allclose(back.odometry.stamps, log.odometry.stamps, rtol=0, atol=1e-6)
    np.testing.assert_allclose(back.odometry.poses, log.odometry.poses, rtol=0, atol=1e-12)
    assert back.ground_truth is not None and len(back.ground_truth) == len(log.odometry)


def test_reader_uses_header_stamps_and_odometry_from_tf(tmp_path: Path) -> None:
    """Record times 0.25 s late and no /odom topic: stamps still from headers, odometry from /tf."""
    log = run()
    path = write_rosbag(tmp_path / "late", log, odom_topic=None, scan_topic="/base_scan", record_latency=0.25)
    back = read_rosbag(path)
    assert any("odometry from /tf odom -> base_link" in n for n in back.report.notes)
    assert back.report.counts["/base_scan"] == len(log.scans)  # topic found by type, not name
    assert_same_scans(log, back)


def test_scans_before_the_first_odometry_are_counted_not_fatal(tmp_path: Path) -> None:
    log = run()
    assert log.odometry is not None
    late = log.odometry.stamps > log.scans[2].stamp + 1e-3  # odometry starts after the third scan
    trimmed = dataclasses.replace(log, odometry=PoseSeries(log.odometry.stamps[late], log.odometry.poses[late]))
    # the scans keep their odometry poses but the bag's /odom and /tf start late
    back = read_rosbag(write_rosbag(tmp_path / "trim", trimmed))
    assert back.report.dropped == {"before_first_odometry": 3}
    assert len(back.scans) == len(log.scans) - 3
    assert "scans dropped (3): before_first_odometry 3" in back.report.summary()


def test_missing_transform_drops_every_scan_with_a_clear_message(tmp_path: Path) -> None:
    path = write_rosbag(tmp_path / "b", run())
    with pytest.raises(DataFormatError, match="no usable scans") as info:
        read_rosbag(path, base_frame="base_footprint", odom_source="none")
    assert "no_transform_base_footprint_to_laser" in str(info.value)
    back = read_rosbag(path, base_frame="base_footprint", odom_source="none", T_base_laser=(0.1, 0.0, 0.0))
    assert len(back.scans) == len(run().scans) and back.scans[0].odom_pose is None


def test_bag_without_the_expected_topics(tmp_path: Path) -> None:
    log = run()
    no_scans = dataclasses.replace(log, scans=log.scans[:1])
    path = write_rosbag(tmp_path / "only", no_scans, scan_topic="/scan")
    with pytest.raises(DataFormatError, match=r"no nav_msgs/msg/Odometry topic '/wheel_odom'"):
        read_rosbag(path, odom_topic="/wheel_odom")
    with pytest.raises(DataFormatError, match=r"no sensor_msgs/msg/LaserScan topic '/front'"):
        read_rosbag(path, scan_topic="/front")
    no_odom = write_rosbag(tmp_path / "noodom", dataclasses.replace(log, odometry=None), odom_topic=None)
    # scans carry odometry poses, so the writer still publishes /tf from them: remove them too
    bare = [dataclasses.replace(s, odom_pose=None) for s in log.scans]
    none = write_rosbag(tmp_path / "bare", dataclasses.replace(log, scans=bare, odometry=None), odom_topic=None)
    with pytest.raises(DataFormatError, match="no odometry"):
        read_rosbag(none)
    assert len(read_rosbag(no_odom).scans) == len(log.scans)
    with pytest.raises(DataFormatError, match=r"ROS 2 bag folder needs metadata\.yaml"):
        read_rosbag(tmp_path)


def test_nan_and_negative_ranges_in_a_bag(tmp_path: Path) -> None:
    log = run()
    bad = []
    for s in log.scans:
        r = s.ranges.copy()
        r[:3] = [np.nan, -1.0, np.inf]
        bad.append(dataclasses.replace(s, ranges=r, valid=s.valid & (np.arange(s.count) >= 3)))
    path = write_rosbag(tmp_path / "nan", dataclasses.replace(log, scans=bad))
    back = read_rosbag(path)
    assert back.report.beams["nan"] >= len(bad) and back.report.beams["negative"] >= len(bad)
    assert not any(s.valid[:3].any() for s in back.scans) and all(s.no_return[2] for s in back.scans)
    with pytest.raises(DataFormatError, match="NaN"):
        read_rosbag(path, bad_ranges="error")


def test_writer_refuses_to_overwrite_and_is_atomic(tmp_path: Path) -> None:
    path = write_rosbag(tmp_path / "x", run())
    with pytest.raises(InputError, match="exists"):
        write_rosbag(path, run())
    write_rosbag(path, run(), overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x"]


def test_truncated_bags_are_a_clear_error(tmp_path: Path) -> None:
    bag1 = write_rosbag(tmp_path / "a.bag", run(), storage="ros1")
    data = bag1.read_bytes()
    cut = tmp_path / "cut.bag"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(DataFormatError, match=r"cut\.bag"):
        read_rosbag(cut)
    bag2 = write_rosbag(tmp_path / "b", run(), storage="mcap")
    (mcap,) = bag2.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[:5000])
    with pytest.raises(DataFormatError):
        read_rosbag(bag2)
