"""2D laser simulator: presets, ray casting, sensor effects, worlds, the robot, odometry, people."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.mapfiles import encode_pgm
from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se2
from icpslam.outputs import write_bytes, write_text
from icpslam.sim import laser2d as sim


def test_presets_match_the_datasheets_and_can_be_overridden() -> None:
    h = sim.laser_preset("hokuyo_ust10lx")
    assert h.beams == 1081 and math.degrees(h.angle_increment) == pytest.approx(0.25)
    assert math.degrees(h.angles[-1] - h.angles[0]) == pytest.approx(270.0) and h.range_max == 10.0
    s = sim.laser_preset("sick_lms200")
    assert s.beams == 181 and math.degrees(s.angles[-1]) == pytest.approx(90.0) and s.range_max == 80.0
    assert sim.laser_preset("sick_lms200_0.5deg").beams == 361
    r = sim.laser_preset("RPLIDAR-A1", range_max=6.0)
    assert r.beams == 360 and math.degrees(r.angle_increment) == pytest.approx(1.0) and r.range_max == 6.0
    assert r.range_noise_frac > 0
    with pytest.raises(InputError, match="unknown laser preset"):
        sim.laser_preset("velodyne")
    with pytest.raises(ConfigError):
        sim.laser_preset("hokuyo_ust10lx", dropout_prob=1.5)


def test_plain_scans_draw_exactly_as_before() -> None:
    """The sensor effects are off by default: the noisy scan is the ray cast plus one normal draw per return."""
    laser = sim.LaserModel(range_noise_std=0.01, range_max=10.0)
    pose = [3.6, 2.8, 0.3]
    got = sim.simulate_scan(sim.room_world(), pose, laser, np.random.default_rng(5))
    ang = pose[2] + laser.angles
    truth = sim.cast_rays(sim.room_world(), pose[:2], np.column_stack([np.cos(ang), np.sin(ang)]), 10.0)
    expect = truth.copy()
    finite = np.isfinite(expect)
    expect[finite] += np.random.default_rng(5).normal(0.0, 0.01, int(finite.sum()))
    np.testing.assert_array_equal(got.ranges, expect)


def test_cast_rays_culling_and_chunking_do_not_change_results() -> None:
    rng = np.random.default_rng(0)
    segs = rng.uniform(-20, 20, (3000, 4))  # large enough to be culled and chunked
    dirs = np.column_stack([np.cos(np.linspace(0, 2 * np.pi, 700)), np.sin(np.linspace(0, 2 * np.pi, 700))])
    got = sim.cast_rays(segs, [1.0, 2.0], dirs, max_range=6.0)
    brute = sim._cast_chunk(segs, np.array([1.0, 2.0]), dirs)
    np.testing.assert_array_equal(got, np.where(brute <= 6.0, brute, np.inf))


def test_dropouts_are_max_range_readings() -> None:
    laser = sim.laser_preset("hokuyo_ust10lx", dropout_prob=0.1)
    rng = np.random.default_rng(1)
    scans = [sim.simulate_scan(sim.room_world(), [4.0, 3.0, 0.1 * k], laser, rng) for k in range(20)]
    dropped = np.mean([np.isposinf(s.ranges).mean() for s in scans])
    # the room is closed: every beam hits something within 10 m, so every inf is a dropout
    n = 20 * laser.beams
    assert abs(dropped - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    assert all(not s.valid[np.isposinf(s.ranges)].any() for s in scans)


def test_mixed_pixels_fall_between_the_two_surfaces() -> None:
    # a pole in front of a far wall: its edges are depth discontinuities
    world = np.vstack([[[5.0, -10.0, 5.0, 10.0]], sim.segments_from_polygon([[2, -0.2], [2.4, -0.2], [2.4, 0.2],
                                                                             [2, 0.2]])])  # fmt: skip
    clean = sim.laser_preset("sick_lms200_0.5deg", range_noise_std=0.0)
    base = sim.simulate_scan(world, [0, 0, 0], clean)
    mixed = sim.laser_preset("sick_lms200_0.5deg", range_noise_std=0.0, mixed_pixel_prob=1.0)
    got = sim.simulate_scan(world, [0, 0, 0], mixed, np.random.default_rng(2))
    changed = np.flatnonzero(got.ranges != base.ranges)
    assert changed.size == 2  # one beam at each side of the pole
    assert np.all((got.ranges[changed] > 1.99) & (got.ranges[changed] < 5.0))


def test_range_proportional_noise_grows_with_range() -> None:
    laser = sim.laser_preset("rplidar_a1")
    rng = np.random.default_rng(3)
    near = [sim.simulate_scan(np.array([[1.0, -5, 1.0, 5]]), [0, 0, 0], laser, rng).ranges[180] for _ in range(400)]
    far = [sim.simulate_scan(np.array([[8.0, -5, 8.0, 5]]), [0, 0, 0], laser, rng).ranges[180] for _ in range(400)]
    assert np.std(far) / np.std(near) == pytest.approx(8.0, rel=0.2)


def test_laboratory_world_size_route_and_clearance() -> None:
    lab = sim.laboratory_world()
    x0, y0, x1, y1 = lab.bounds
    assert (x1 - x0, y1 - y0) == (40.0, 25.0)
    assert lab.route is not None
    truth, controls = sim.drive(lab.route, sim.DiffDriveConfig())
    dist = np.array([sim._segment_distances(lab.segments, p[:2]).min() for p in truth[::25]])
    assert dist.min() > 0.5  # never closer than 0.5 m to a wall or a bench (1.2 m doors)
    inside = np.zeros(truth.shape[0], dtype=bool)
    for poly in lab.solids:
        inside |= sim.points_in_polygon(truth[:, :2], poly)
    assert not inside.any()
    assert np.hypot(*(truth[-1, :2] - lab.route[-1])) < 0.1  # back at the start
    cruise = controls[:, 0][controls[:, 0] > 0]
    assert np.isclose(cruise.max(), 0.5) and np.median(cruise) > 0.45  # the paper's 0.5 m/s
    assert np.abs(controls[:, 1]).max() <= 1.0


def test_world_occupancy_of_a_box() -> None:
    world = sim.world_from_solids([np.array([[0.12, 0.12], [0.38, 0.12], [0.38, 0.28], [0.12, 0.28]])])
    occ = world.occupancy(0.1, (0.0, 0.0), (4, 5))
    expect = np.zeros((4, 5), dtype=bool)
    expect[1:3, 1:4] = True  # rows y 0.1-0.3, columns x 0.1-0.4
    np.testing.assert_array_equal(occ, expect)
    on_lattice = sim.world_from_solids([np.array([[0.1, 0.1], [0.3, 0.1], [0.3, 0.3], [0.1, 0.3]])])
    # edges on cell boundaries touch the cells on both sides (closed cells)
    assert on_lattice.occupancy(0.1, (0.0, 0.0), (5, 5)).sum() == 16


def test_world_from_an_occupancy_image_and_map_yaml(tmp_path: Path) -> None:
    img = np.full((40, 60), 254, dtype=np.uint8)  # row 0 = top
    img[0, :] = img[-1, :] = 0
    img[:, 0] = img[:, -1] = 0
    img[10:20, 30:35] = 0  # a block
    write_bytes(tmp_path / "w.pgm", encode_pgm(img))
    world = sim.world_from_image(tmp_path / "w.pgm", resolution=0.1, origin=(-1.0, -2.0))
    assert world.segments.shape[0] == 12  # outer ring: 4 + 4 sides, block: 4 sides, merged runs
    # a beam from the middle going +x hits the block's west face at x = -1 + 3.0
    r = sim.cast_rays(world.segments, [0.5, -2.0 + 2.5], np.array([[1.0, 0.0]]))
    assert r[0] == pytest.approx(3.0 - 1.5)
    write_text(tmp_path / "w.yaml", "image: w.pgm\nresolution: 0.1\norigin: [-1.0, -2.0, 0.0]\nnegate: 0\n"
               "occupied_thresh: 0.65\nfree_thresh: 0.196\n")  # fmt: skip
    again = sim.world_from_image(tmp_path / "w.yaml")
    np.testing.assert_array_equal(again.segments, world.segments)
    occ = again.occupancy(0.1, (-1.0, -2.0), (40, 60))
    np.testing.assert_array_equal(occ[20:30, 30:35], True)  # image rows 10-19 counted from the top
    assert occ[10:19, 30:35].sum() == 0  # (row 19 touches the block's lower edge: closed cells)
    with pytest.raises(InputError, match="no occupied pixels"):
        write_bytes(tmp_path / "e.pgm", encode_pgm(np.full((5, 5), 254, np.uint8)))
        sim.world_from_image(tmp_path / "e.pgm")


def test_perfect_odometry_is_the_truth_and_errors_drift_as_configured() -> None:
    robot = sim.DiffDriveConfig()
    route = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0], [0.0, 0.0]])
    truth, controls = sim.drive(route, robot)
    perfect = sim.wheel_odometry(controls, robot, sim.OdometryErrorConfig.perfect(), truth[0])
    np.testing.assert_allclose(perfect[:, :2], truth[:, :2], atol=1e-9)
    np.testing.assert_allclose(se2.wrap_angle(perfect[:, 2] - truth[:, 2]), 0.0, atol=1e-9)
    right_long = sim.OdometryErrorConfig(left_scale_error=0.0, right_scale_error=0.01, wheelbase_error=0.0,
                                         wheel_noise=0.0)  # fmt: skip
    drift = sim.wheel_odometry(controls, robot, right_long, truth[0])
    # the right wheel over-reads: odometry turns left (+theta) by 0.01 * (distance of the right wheel) / b
    dl = (controls[:, 0] + controls[:, 1] * robot.wheelbase / 2) * robot.control_period
    expect = 0.01 * dl.sum() / robot.wheelbase
    assert se2.wrap_angle(drift[-1, 2] - truth[-1, 2]) == pytest.approx(expect, rel=1e-6)
    noisy = sim.OdometryErrorConfig.perfect().replace(wheel_noise=0.01)
    a = sim.wheel_odometry(controls, robot, noisy, truth[0], np.random.default_rng(1))
    b = sim.wheel_odometry(controls, robot, noisy, truth[0], np.random.default_rng(1))
    c = sim.wheel_odometry(controls, robot, noisy, truth[0], np.random.default_rng(2))
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    with pytest.raises(InputError):
        sim.wheel_odometry(controls, robot, noisy, truth[0])


def test_simulated_run_carries_frames_stamps_and_ground_truth() -> None:
    lab = sim.laboratory_world()
    robot = sim.DiffDriveConfig(scan_rate=5.0, max_duration=20.0, laser_x=0.2, laser_yaw=0.1)
    log = sim.simulate_run(lab, None, sim.laser_preset("hokuyo_ust10lx"), np.random.default_rng(0), robot=robot,
                           start_stamp=100.0)  # fmt: skip
    assert len(log.scans) == 101 and log.scans[0].stamp == 100.0
    assert np.diff(log.stamps) == pytest.approx(0.2)
    s = log.scans[40]
    np.testing.assert_array_equal(s.T_base_laser, [0.2, 0.0, 0.1])
    assert s.true_pose is not None and s.odom_pose is not None
    # the returns, put in the world with the true pose, lie on the world's segments
    pts = s.points_world(s.true_pose)
    d = np.array([sim._segment_distances(lab.segments, p).min() for p in pts])
    assert np.median(d) < 0.03 and np.quantile(d, 0.99) < 0.1  # 2 cm noise
    assert log.odometry is not None and log.ground_truth is not None
    assert len(log.odometry) == 20 * 50 + 1  # 50 Hz


def test_people_walk_through_the_scans() -> None:
    lab = sim.laboratory_world()
    people = sim.laboratory_people()
    p0, p1 = people[0].position(0.0), people[0].position(5.0)
    assert np.hypot(*(p1 - p0)) == pytest.approx(6.0)  # 1.2 m/s
    laser = sim.laser_preset("hokuyo_ust10lx", range_noise_std=0.0)
    robot = sim.DiffDriveConfig(scan_rate=2.0, max_duration=30.0)
    route = sim.laboratory_route(["S2"])
    empty = sim.simulate_run(lab, route, laser, np.random.default_rng(0), robot=robot)
    busy = sim.simulate_run(lab, route, laser, np.random.default_rng(0), robot=robot, people=people)
    shorter = [np.sum(b.ranges < a.ranges - 0.1) for a, b in zip(empty.scans, busy.scans, strict=True)]
    assert max(shorter) > 10  # someone stood in front of the laser
    assert min(shorter) == 0  # ... but not all the time
    with pytest.raises(InputError):
        sim.Person(np.array([[0.0, 0.0]]))
