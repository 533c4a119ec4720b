"""2D laser I/O: LaserScan, CARMEN reader/writer, relations, pose files; bad input; the real logs."""

from __future__ import annotations

import bz2
import functools
import math
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.carmen import CarmenReadOptions, flaser_geometry, iter_carmen_scans, read_carmen, write_carmen
from icpslam.datasets.laserscan import Laser2DLog, LaserScan, PoseSeries, classify_ranges, load_laser2d
from icpslam.datasets.poses2d import poses_for_scans, read_poses2d, write_poses2d
from icpslam.datasets.registry import reader_for
from icpslam.datasets.relations import read_relations
from icpslam.errors import ConfigError, DataFormatError, DataNotFoundError, InputError
from icpslam.geometry import se2
from icpslam.sim import laser2d as sim

# ------------------------------------------------------------------------------------------- LaserScan


def test_range_classes_follow_the_conventions() -> None:
    r = np.array([1.0, np.nan, -0.5, 0.01, 10.0, np.inf, 9.99, -np.inf])
    valid, no_return, counts = classify_ranges(r, 0.05, 10.0)
    assert valid.tolist() == [True, False, False, False, False, False, True, False]
    assert no_return.tolist() == [False, False, False, False, True, True, False, False]
    assert counts == {"valid": 2, "no_return": 2, "nan": 1, "negative": 2, "below_min": 1}


def test_laserscan_points_in_sensor_base_and_world_frames() -> None:
    scan = LaserScan.from_ranges(
        1.0,
        [2.0, np.inf, 3.0],
        angle_min=-math.pi / 2,
        angle_increment=math.pi / 2,
        range_min=0.1,
        range_max=8.0,
        odom_pose=[1.0, 2.0, math.pi / 2],
        T_base_laser=[0.5, 0.0, math.pi],
    )
    assert scan.count == 3 and scan.angle_max == pytest.approx(math.pi / 2)
    assert scan.valid.tolist() == [True, False, True] and scan.no_return.tolist() == [False, True, False]
    np.testing.assert_allclose(scan.points_sensor(), [[0.0, -2.0], [0.0, 3.0]], atol=1e-12)
    # laser turned by pi and 0.5 m ahead of the base: sensor (0, -2) -> base (0.5, 2)
    np.testing.assert_allclose(scan.points_base(), [[0.5, 2.0], [0.5, -3.0]], atol=1e-12)
    # base at (1, 2) facing +y: base (0.5, 2) -> world (1 - 2, 2 + 0.5)
    np.testing.assert_allclose(scan.points_world(), [[-1.0, 2.5], [4.0, 2.5]], atol=1e-12)
    np.testing.assert_allclose(scan.points_world([0.0, 0.0, 0.0]), scan.points_base(), atol=1e-12)
    np.testing.assert_allclose(scan.sensor_pose(), [1.0, 2.5, -math.pi / 2], atol=1e-12)


def test_laserscan_rejects_inconsistent_fields() -> None:
    with pytest.raises(InputError):
        LaserScan(0.0, 0.0, 0.1, np.ones(3), np.ones(2, bool), 0.0, 1.0)
    with pytest.raises(InputError):
        LaserScan(0.0, 0.0, 0.0, np.ones(3), np.ones(3, bool), 0.0, 1.0)
    with pytest.raises(InputError):
        LaserScan(0.0, 0.0, 0.1, np.ones(3), np.ones(3, bool), 2.0, 1.0)
    with pytest.raises(InputError):
        LaserScan(0.0, 0.0, 0.1, np.ones(3), np.ones(3, bool), 0.0, 1.0, odom_pose=[np.nan, 0, 0])
    scan = LaserScan(0.0, 0.0, 0.1, np.ones(3), np.ones(3, bool), 0.0, 2.0)
    with pytest.raises(InputError):
        scan.points_world()  # no odometry and no pose


def test_pose_series_interpolates_and_reports_why_not() -> None:
    s = PoseSeries(np.array([0.0, 1.0, 3.0]), np.array([[0, 0, 3.0], [1, 0, -3.0], [1, 2, 0.0]]))
    poses, status = s.interpolate([0.5, -1.0, 4.0, 1.0, 2.0], max_gap=1.5)
    assert status.tolist() == [0, -1, 1, 0, 2]
    # heading along the shortest arc across +-pi: 3.0 -> -3.0 passes through pi
    np.testing.assert_allclose(poses[0], [0.5, 0.0, se2.wrap_angle(3.0 + (2 * np.pi - 6.0) / 2)], atol=1e-12)
    assert np.array_equal(poses[3], s.poses[1])  # a sample at the very stamp, bit for bit
    assert np.all(np.isnan(poses[[1, 2, 4]]))


# ------------------------------------------------------------------------------------------- CARMEN

FLASER_LOG = """# a hand-made CARMEN log
PARAM robot_frontlaser_offset 0.25 nohost 0
ODOM 0.0 0.0 0.0 0.0 0.0 0.0 100.0 nohost 0.0
FLASER 4 1.0 2.0 nan 81.9 0.25 0.0 0.0 0.0 0.0 0.0 100.0 nohost 0.01
SYNC tag 100.1 nohost 0.1
NMEA-GGA 1 2 3 100.1 nohost 0.1
ODOM 1.0 0.0 0.1 0.5 0.0 0.0 101.0 nohost 1.0
TRUEPOS 10.0 20.0 0.5 1.0 0.0 0.1 101.0 nohost 1.0
FLASER 4 1.5 inf -1.0 0.02 1.25 0.0 0.1 1.0 0.0 0.1 101.0 nohost 1.01
RLASER 4 1.0 1.0 1.0 1.0 0.0 0.0 3.14 0.0 0.0 0.0 101.0 nohost 1.01
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_carmen_reader_parses_flaser_odom_truepos_and_counts_the_rest(tmp_path: Path) -> None:
    log = read_carmen(write(tmp_path / "a.clf", FLASER_LOG), range_min=0.05)
    assert len(log.scans) == 2
    r = log.report
    assert r.counts["FLASER"] == 2 and r.counts["ODOM"] == 2 and r.counts["TRUEPOS"] == 1
    assert r.unknown == {"SYNC": 1, "NMEA-GGA": 1}
    assert r.ignored["RLASER"] == 1  # the rear laser is not the chosen one
    assert "unknown line types skipped (2)" in r.summary()
    a, b = log.scans
    assert a.stamp == 100.0 and b.stamp == 101.0
    # 4 beams (even): fov 180 deg, step 45 deg, first beam at -90 deg
    assert a.angle_min == pytest.approx(-math.pi / 2) and a.angle_increment == pytest.approx(math.pi / 4)
    np.testing.assert_array_equal(a.T_base_laser, [0.25, 0.0, 0.0])
    assert a.range_max == 80.0
    assert a.valid.tolist() == [True, True, False, False] and a.no_return.tolist() == [False, False, False, True]
    assert b.valid.tolist() == [True, False, False, False] and b.no_return.tolist() == [False, True, False, False]
    assert r.beams["nan"] == 1 and r.beams["negative"] == 1 and r.beams["below_min"] == 1
    np.testing.assert_array_equal(b.odom_pose, [1.0, 0.0, 0.1])
    np.testing.assert_array_equal(b.true_pose, [10.0, 20.0, 0.5])
    assert a.true_pose is None  # before the first TRUEPOS line
    assert log.odometry is not None and len(log.odometry) == 2
    assert log.logged_poses is not None and log.logged_poses[1].tolist() == [1.25, 0.0, 0.1]


def test_carmen_options_override_fov_range_and_laser(tmp_path: Path) -> None:
    path = write(tmp_path / "a.log", FLASER_LOG)
    log = read_carmen(path, fov_deg=90.0, range_max=2.0)
    assert log.scans[0].angle_increment == pytest.approx(math.radians(22.5))
    assert log.scans[0].no_return.tolist() == [False, True, False, True]
    rear = read_carmen(path, laser="rear")
    assert len(rear.scans) == 1 and rear.report.ignored["FLASER"] == 2
    assert rear.scans[0].T_base_laser[2] == pytest.approx(-math.pi)  # facing backwards (wrapped)
    with pytest.raises(ConfigError):
        read_carmen(path, laser="left")
    with pytest.raises(ConfigError):
        read_carmen(path, no_such_option=1)


def test_flaser_beam_count_convention() -> None:
    a0, inc = flaser_geometry(180)
    assert (math.degrees(a0), math.degrees(inc)) == pytest.approx((-90.0, 1.0))
    assert math.degrees(flaser_geometry(361)[1]) == pytest.approx(0.5)
    assert math.degrees(flaser_geometry(360)[1]) == pytest.approx(0.5)
    assert math.degrees(flaser_geometry(181)[1]) == pytest.approx(1.0)


def test_carmen_robotlaser_and_rawlaser_lines(tmp_path: Path) -> None:
    text = (
        "ODOM 0.0 0.0 0.0 0 0 0 9.0 h 0\n"
        "RAWLASER1 0 -1.0 2.0 1.0 5.0 0.01 0 3 1.0 2.0 3.0 0 9.5 h 0\n"
        "ODOM 1.0 0.0 0.0 0 0 0 10.0 h 0\n"
        "ROBOTLASER1 0 -1.5 3.0 1.5 20.0 0.01 0 3 1.0 25.0 2.0 3 7 8 9 "
        "2.0 1.0 0.5 2.0 0.0 0.0 0.1 0.2 0.3 0.4 0.5 10.0 h 0\n"
        "RAWLASER1 0 -1.0 2.0 1.0 5.0 0.01 0 3 1.0 2.0 3.0 0 20.0 h 0\n"
    )
    front = read_carmen(write(tmp_path / "b.clf", text), laser="front")
    (s,) = front.scans
    assert s.angle_min == -1.5 and s.angle_increment == 1.5 and s.range_max == 20.0
    assert s.no_return.tolist() == [False, True, False]
    np.testing.assert_array_equal(s.intensities, [7.0, 8.0, 9.0])
    np.testing.assert_allclose(s.T_base_laser, [0.0, 1.0, 0.5], atol=1e-12)  # robot^-1 * laser pose
    raw = read_carmen(tmp_path / "b.clf", laser="raw1")
    # the first RAWLASER1 is between two ODOM lines: interpolated; the second is after the last ODOM: dropped
    assert len(raw.scans) == 1 and raw.report.dropped == {"after_last_odometry": 1}
    np.testing.assert_allclose(raw.scans[0].odom_pose, [0.5, 0.0, 0.0])
    assert raw.report.ignored["ROBOTLASER1"] == 1


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ("FLASER 180 1.0 2.0 3.0 0 0 0 0 0 0 1.0 h 0", "expected at least 189 fields"),
        ("FLASER x 1.0", "expected an integer number of readings"),
        ("FLASER 2 1.0 abc 0 0 0 0 0 0 1.0 h 0", "expected numbers for ranges, found 'abc'"),
        ("ODOM 1 2 3", "expected at least 8 fields"),
        ("FLASER 0 0 0 0 0 0 0 1.0 h 0", "number of readings must be >= 1"),
        ("TRUEPOS 1 2 3 4 5 6 bad h 0", "expected numbers for ipc_timestamp"),
        ("ROBOTLASER1 0 -1 2 1 5 0 0 3 1 2", "3 ranges and the number of remissions"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path: Path, line: str, expected: str) -> None:
    path = write(tmp_path / "bad.clf", "# header\nODOM 0 0 0 0 0 0 1.0 h 0\n" + line + "\n")
    with pytest.raises(DataFormatError) as info:
        read_carmen(path)
    assert info.value.line == 3 and info.value.path == str(path)
    assert expected in str(info.value)


def test_bad_ranges_can_be_made_an_error(tmp_path: Path) -> None:
    path = write(tmp_path / "a.clf", FLASER_LOG)
    with pytest.raises(DataFormatError, match=r"a\.clf:4: FLASER: 1 NaN and 0 negative"):
        read_carmen(path, bad_ranges="error")


def test_truncated_bz2_is_a_clear_error(tmp_path: Path) -> None:
    lines = "".join(f"ODOM {i} 0 0 0 0 0 {i}.0 h 0\n" for i in range(80000))  # > one 900 kB bz2 block
    data = bz2.compress(lines.encode())
    path = tmp_path / "cut.clf.bz2"
    path.write_bytes(data[: len(data) * 3 // 4])
    with pytest.raises(DataFormatError, match="truncated or corrupt") as info:
        read_carmen(path)
    assert info.value.line is not None and info.value.line > 1


def test_missing_file_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError):
        read_carmen(tmp_path / "nope.clf")
    with pytest.raises(DataFormatError, match="no reader"):
        load_laser2d(write(tmp_path / "x.unknown", "hi"))


def test_streaming_iterator_matches_reader(tmp_path: Path) -> None:
    path = write(tmp_path / "a.clf", FLASER_LOG)
    streamed = [s for s, _ in iter_carmen_scans(path, CarmenReadOptions())]
    assert [s.stamp for s in streamed] == [s.stamp for s in read_carmen(path).scans]


# ------------------------------------------------------------------------------------------- sim -> CARMEN -> reader


@functools.cache
def short_run(preset: str, scan_rate: float = 4.0) -> Laser2DLog:
    world = sim.laboratory_world()
    route = sim.laboratory_route(["N1"], return_to_start=False)
    laser = sim.laser_preset(preset, dropout_prob=0.02)
    robot = sim.DiffDriveConfig(scan_rate=scan_rate, max_duration=40.0)
    return sim.simulate_run(world, route, laser, np.random.default_rng(7), robot=robot)


def assert_same_scans(a: Laser2DLog, b: Laser2DLog, ranges_exact: bool = True) -> None:
    assert len(a.scans) == len(b.scans) > 10
    for s, t in zip(a.scans, b.scans, strict=True):
        assert s.stamp == pytest.approx(t.stamp, abs=1e-6)
        assert s.count == t.count
        assert s.angle_min == pytest.approx(t.angle_min, abs=1e-12)
        assert s.angle_increment == pytest.approx(t.angle_increment, abs=1e-12)
        assert s.range_max == t.range_max and s.range_min == t.range_min
        np.testing.assert_array_equal(s.valid, t.valid)
        np.testing.assert_array_equal(s.no_return, t.no_return)
        if ranges_exact:
            np.testing.assert_array_equal(s.ranges[s.valid], t.ranges[t.valid])
        else:  # through float32 (ROS LaserScan)
            np.testing.assert_array_equal(s.ranges[s.valid].astype(np.float32), t.ranges[t.valid])
        assert s.odom_pose is not None and t.odom_pose is not None
        np.testing.assert_allclose(t.odom_pose, s.odom_pose, rtol=0, atol=1e-12)
        assert s.true_pose is not None and t.true_pose is not None
        np.testing.assert_allclose(t.true_pose, s.true_pose, rtol=0, atol=1e-12)
        np.testing.assert_allclose(t.T_base_laser, s.T_base_laser, rtol=0, atol=1e-12)


@pytest.mark.parametrize(("preset", "kind", "suffix"), [("hokuyo_ust10lx", "ROBOTLASER1", ".clf"),
                                                        ("sick_lms200", "FLASER", ".clf.bz2")])  # fmt: skip
def test_sim_to_carmen_to_reader_gives_back_scans_poses_and_stamps(
    tmp_path: Path, preset: str, kind: str, suffix: str
) -> None:
    run = short_run(preset)
    path = sim.export_carmen(run, tmp_path / f"sim{suffix}")
    back = load_laser2d(path)
    assert back.report.counts[kind] == len(run.scans)
    assert back.report.counts["TRUEPOS"] == len(run.scans)
    assert not back.report.unknown
    assert_same_scans(run, back)
    assert run.odometry is not None and back.odometry is not None
    np.testing.assert_array_equal(back.odometry.stamps, run.odometry.stamps)
    np.testing.assert_array_equal(back.odometry.poses, run.odometry.poses)


def test_carmen_writer_is_atomic_and_refuses_scans_without_odometry(tmp_path: Path) -> None:
    run = short_run("sick_lms200")
    bare = Laser2DLog([LaserScan(0.0, 0.0, 0.1, np.ones(3), np.ones(3, bool), 0.0, 5.0)], run.report)
    target = tmp_path / "out.clf"
    with pytest.raises(InputError, match="no odometry pose"):
        write_carmen(target, bare)
    assert not target.exists() and not list(tmp_path.iterdir())


# ------------------------------------------------------------------------------------------- relations, poses


def test_relations_reader_and_matching(tmp_path: Path) -> None:
    path = write(tmp_path / "x.relations", "# c\n1.5 2.5 0.1 0.2 0 0 0 0.3\n\n2.5 3.5 1 2 0 0 0 -0.1\n")
    rel = read_relations(path)
    assert len(rel) == 2 and rel.delta.tolist() == [[0.1, 0.2, 0.3], [1.0, 2.0, -0.1]]
    i1, i2 = rel.match([3.5, 1.5, 2.5000001])
    assert i1.tolist() == [1, 2] and i2.tolist() == [2, 0]
    assert reader_for(path, kind="relations").name == "relations"
    with pytest.raises(DataFormatError, match=":2: expected 8 numbers"):
        read_relations(write(tmp_path / "bad.relations", "1 2 3 4 5 6 7 8\n1 2 3\n"))


def test_pose_files_by_stamp_and_by_index(tmp_path: Path) -> None:
    stamps = np.array([0.0, 1.0, 2.0])
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.5], [2.0, 1.0, 1.0]])
    path = write_poses2d(tmp_path / "p.txt", stamps, poses)
    back = read_poses2d(path)
    assert back.stamps is not None and np.array_equal(back.stamps, stamps) and np.array_equal(back.poses, poses)
    got = poses_for_scans(back, [1.0, 0.5, 5.0])
    assert np.array_equal(got[0], poses[1])
    np.testing.assert_allclose(got[1], [0.5, 0.0, 0.25])
    assert np.isnan(got[2]).all()
    idx = read_poses2d(write(tmp_path / "q.txt", "0 0 0\n1,1,1\n"))
    assert idx.stamps is None and poses_for_scans(idx, [5.0, 6.0]).shape == (2, 3)
    with pytest.raises(InputError):
        poses_for_scans(idx, [1.0])
    with pytest.raises(DataFormatError, match=":2: expected 3 columns"):
        read_poses2d(write(tmp_path / "r.txt", "0 0 0\n1 1\n"))


# ------------------------------------------------------------------------------------------- the real logs


@functools.cache
def _real(name: str, **options: float) -> Laser2DLog:
    from icpslam.data import data_path

    return read_carmen(data_path("laser2d", name, f"{name}.clf.bz2"), **options)


@pytest.mark.data
def test_intel_log_counts(shared_data: Path) -> None:
    log = _real("intel")
    assert len(log.scans) == 13631 and {s.count for s in log.scans} == {180}
    assert log.report.counts["ODOM"] == 26915 and log.report.counts["FLASER"] == 13631
    assert not log.report.unknown and not log.report.dropped
    assert log.scans[0].angle_min == pytest.approx(-math.pi / 2)
    assert log.scans[0].angle_increment == pytest.approx(math.radians(1.0))
    assert log.report.beams["no_return"] > 0  # 81.83 m readings
    stamps = log.stamps
    assert int(np.sum(np.diff(stamps) < 0)) == 631  # file order kept, backwards stamps and all
    assert stamps[-1] - stamps[0] == pytest.approx(2691, abs=1.0)
    rel = read_relations(shared_data / "laser2d" / "intel" / "intel.relations")
    i1, i2 = rel.match(stamps)
    assert len(rel) == 2984 and (i1 >= 0).all() and (i2 >= 0).all()


@pytest.mark.data
def test_aces_log_counts(shared_data: Path) -> None:
    log = _real("aces", range_max=50.0)
    assert len(log.scans) == 7374 and {s.count for s in log.scans} == {180}
    assert log.report.beams["no_return"] == 11139  # the 50.00 m readings
    rel = read_relations(shared_data / "laser2d" / "aces" / "aces.relations")
    i1, i2 = rel.match(log.stamps)
    assert len(rel) == 1279 and (i1 >= 0).all() and (i2 >= 0).all()


@pytest.mark.data
def test_laserazos_log_masks_nan(shared_data: Path) -> None:
    log = read_carmen(shared_data / "laser2d" / "laserazos" / "laserazosSM3.log.bz2")
    assert len(log.scans) == 778 and {s.count for s in log.scans} == {361}
    assert log.report.beams["nan"] == 19234
    assert log.scans[0].angle_max == pytest.approx(math.pi / 2)
    assert any("timestamps are 0" in n for n in log.report.notes)
