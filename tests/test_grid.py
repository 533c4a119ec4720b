"""Log-odds occupancy grid: ray traversal, eq 14 updates, thresholds, growth, map files, IoU, ``icpslam map2d``."""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.laserscan import Laser2DLog, LaserScan
from icpslam.datasets.mapfiles import decode_pgm, decode_png, encode_pgm, encode_png, read_image
from icpslam.datasets.poses2d import write_poses2d
from icpslam.errors import ConfigError, DataFormatError, InputError
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig, logit, occupancy_iou
from icpslam.mapping.mapfiles import load_npz, load_ros_map, save_npz, save_ros_map
from icpslam.mapping.raytrace import bresenham_cells
from icpslam.sim import laser2d as sim

CFG = OccupancyGridConfig(resolution=0.1, grow_margin=1.0)
L_HIT, L_MISS = logit(CFG.p_hit), logit(CFG.p_miss)


def cell(grid: OccupancyGrid, x: float, y: float) -> float:
    (c, r) = grid.world_to_cell([[x, y]])[0]
    return float(grid.log_odds[r, c])


# --------------------------------------------------------------------------------------- traversal


def test_bresenham_cells_are_8_connected_lines_between_the_end_cells() -> None:
    rng = np.random.default_rng(0)
    x0, y0, x1, y1 = (rng.integers(-30, 30, 300) for _ in range(4))
    beam, x, y = bresenham_cells(x0, y0, x1, y1)
    for b in range(300):
        xs, ys = x[beam == b], y[beam == b]
        n = max(abs(x1[b] - x0[b]), abs(y1[b] - y0[b]))
        assert xs.size == n + 1
        assert (xs[0], ys[0], xs[-1], ys[-1]) == (x0[b], y0[b], x1[b], y1[b])
        steps = np.abs(np.diff(np.column_stack([xs, ys]), axis=0))
        assert steps.max(initial=0) <= 1 and (steps.max(axis=1, initial=0) == 1).all()
        # every cell within half a cell of the ideal line, in exact integers: |n (x_k - x0) - k dx| <= n / 2
        k = np.arange(n + 1)
        assert (2 * np.abs(n * (xs - x0[b]) - k * (x1[b] - x0[b])) <= n).all()
        assert (2 * np.abs(n * (ys - y0[b]) - k * (y1[b] - y0[b])) <= n).all()
    _, x, y = bresenham_cells(0, 0, 5, 2)
    assert list(zip(x.tolist(), y.tolist(), strict=True)) == [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2), (5, 2)]
    _, x, _ = bresenham_cells(0, 0, 3, 0, include_end=False)
    assert x.tolist() == [0, 1, 2]


# --------------------------------------------------------------------------------------- updates (eq 14)


def test_one_beam_clears_its_path_and_marks_its_end() -> None:
    g = OccupancyGrid(CFG)
    g.integrate_beams([0.05, 0.05], [[1.05, 0.05]], [True])
    assert [cell(g, 0.05 + 0.1 * k, 0.05) for k in range(10)] == pytest.approx([L_MISS] * 10)
    assert cell(g, 1.05, 0.05) == pytest.approx(L_HIT)
    assert cell(g, 1.15, 0.05) == 0.0 and cell(g, 0.05, 0.15) == 0.0  # untouched: the prior
    for _ in range(50):
        g.integrate_beams([0.05, 0.05], [[1.05, 0.05]], [True])
    assert cell(g, 1.05, 0.05) == pytest.approx(logit(CFG.p_max))  # clamped
    assert cell(g, 0.55, 0.05) == pytest.approx(logit(CFG.p_min))


def test_a_prior_other_than_one_half_is_subtracted() -> None:
    cfg = CFG.replace(p_prior=0.3)
    g = OccupancyGrid(cfg)
    g.integrate_beams([0.05, 0.05], [[0.55, 0.05]], [True])
    assert cell(g, 0.55, 0.05) == pytest.approx(logit(0.3) + L_HIT - logit(0.3))
    assert cell(g, 0.95, 0.05) == pytest.approx(logit(0.3))  # grown cells start at the prior


def test_each_cell_is_updated_once_per_scan() -> None:
    g = OccupancyGrid(CFG)
    fan = [[1.05, 0.05], [1.05, 0.15], [1.05, -0.05], [1.05, 0.25]]
    g.integrate_beams([0.05, 0.05], fan, [True] * 4)
    assert cell(g, 0.05, 0.05) == pytest.approx(L_MISS)  # four beams start here: one miss
    assert cell(g, 1.05, 0.15) == pytest.approx(L_HIT)


def test_hit_rules_majority_and_hit_wins() -> None:
    # one beam ends in cell (0.55, 0.05), two others pass through it
    ends = [[0.55, 0.05], [1.05, 0.05], [1.25, 0.05]]
    g = OccupancyGrid(CFG)
    g.integrate_beams([0.05, 0.05], ends, [True, True, True])
    assert cell(g, 0.55, 0.05) == pytest.approx(L_MISS)  # 1 end vs 2 passes: traversed
    h = OccupancyGrid(CFG.replace(scan_rule="hit_wins"))
    h.integrate_beams([0.05, 0.05], ends, [True, True, True])
    assert cell(h, 0.55, 0.05) == pytest.approx(L_HIT)
    tie = OccupancyGrid(CFG)
    tie.integrate_beams([0.05, 0.05], ends[:2], [True, True])
    assert cell(tie, 0.55, 0.05) == pytest.approx(L_HIT)  # 1 vs 1: a hit


def test_no_return_and_long_beams_mark_free_space_only() -> None:
    cfg = CFG.replace(max_range=2.0, miss_range=1.0)
    g = OccupancyGrid(cfg)
    scan = LaserScan.from_ranges(0.0, [np.inf, 3.0, 1.5, np.nan], angle_min=0.0, angle_increment=math.pi / 2,
                                 range_min=0.1, range_max=10.0)  # fmt: skip
    g.integrate(scan, [0.05, 0.05, 0.0])
    assert cell(g, 0.05 + 0.9, 0.05) == pytest.approx(L_MISS) and cell(g, 1.25, 0.05) == 0.0  # +x: no return, 1 m
    assert cell(g, 0.05, 0.05 + 1.95) == pytest.approx(L_MISS)  # +y: 3 m cut at 2 m, no hit
    assert cell(g, 0.05, 2.25) == 0.0
    assert cell(g, -1.45, 0.05) == pytest.approx(L_HIT)  # -x: a hit at 1.5 m
    assert g.stats.beams_hit == 1 and g.stats.beams_cut == 1 and g.stats.beams_free == 1
    assert g.stats.beams_ignored == 1  # the NaN


def test_grid_grows_on_a_fixed_lattice() -> None:
    g = OccupancyGrid(CFG)
    g.integrate_beams([0.05, 0.05], [[0.55, 0.05]], [True])
    before = cell(g, 0.55, 0.05)
    g.integrate_beams([30.05, -20.05], [[30.55, -20.05]], [True])
    assert g.origin[0] <= 0.0 and g.origin[1] <= -20.1
    assert cell(g, 0.55, 0.05) == before and cell(g, 30.55, -20.05) == pytest.approx(L_HIT)
    assert all(round(o / g.resolution, 9) == round(o / g.resolution) for o in g.origin)


def test_thresholds_are_the_papers() -> None:
    g = OccupancyGrid(CFG, log_odds=np.array([[logit(0.81), logit(0.79), logit(0.5), logit(0.21), logit(0.19)]]))
    assert g.classes().tolist() == [[100, -1, -1, -1, 0]]
    assert g.probability()[0, 0] == pytest.approx(0.81)
    with pytest.raises(ConfigError):
        OccupancyGridConfig.create(free_thresh=0.9)
    with pytest.raises(ConfigError):
        OccupancyGridConfig.create(p_hit=0.4)


def test_integrate_all_skips_scans_without_pose_and_checks_lengths() -> None:
    scan = LaserScan.from_ranges(0.0, [1.0], angle_min=0.0, angle_increment=0.1, range_min=0.0, range_max=5.0)
    g = OccupancyGrid(CFG)
    assert g.integrate_all([scan, scan], [[0, 0, 0], [np.nan, 0, 0]]) == 1
    with pytest.raises(InputError):
        g.integrate_all([scan], np.zeros((2, 3)))
    with pytest.raises(InputError):
        g.integrate_beams([0, 0], [[np.inf, 0.0]], [True])


# --------------------------------------------------------------------------------------- map files


def random_grid(seed: int = 0) -> OccupancyGrid:
    rng = np.random.default_rng(seed)
    L = rng.choice([logit(0.9), logit(0.1), 0.0, logit(0.8), logit(0.2), logit(0.75)], size=(37, 53))
    return OccupancyGrid(OccupancyGridConfig(resolution=0.05), offset=(-123, 45), log_odds=L)


@pytest.mark.parametrize("mode", ["trinary", "scale"])
def test_ros_map_round_trip_is_exact(tmp_path: Path, mode: str) -> None:
    g = random_grid()
    yp, ip = save_ros_map(g, tmp_path / "m.yaml", mode=mode)  # type: ignore[arg-type]
    back = load_ros_map(yp)
    np.testing.assert_array_equal(back.classes, g.classes())
    assert back.resolution == g.resolution and back.origin == (g.origin[0], g.origin[1], 0.0)
    assert back.meta.occupied_thresh == 0.8 and back.meta.free_thresh == 0.2 and not back.meta.negate
    assert ip.name == "m.pgm" and ip.read_bytes()[:2] == b"P5"
    if mode == "scale":
        known = g.classes() != -1
        assert np.abs(back.probability - g.probability())[~known].max() <= 0.5 / 255 + 1e-12


def test_unknown_grey_follows_the_thresholds(tmp_path: Path) -> None:
    unknown = OccupancyGrid(OccupancyGridConfig(), log_odds=np.zeros((2, 2)))
    save_ros_map(unknown, tmp_path / "a.yaml")
    assert set(decode_pgm((tmp_path / "a.pgm").read_bytes()).ravel()) == {128}  # 205 would read as free at 0.2
    ros = OccupancyGrid(OccupancyGridConfig(occupied_thresh=0.65, free_thresh=0.196), log_odds=np.zeros((2, 2)))
    save_ros_map(ros, tmp_path / "b.yaml")
    assert set(decode_pgm((tmp_path / "b.pgm").read_bytes()).ravel()) == {205}  # map_saver's value


def test_pgm_reader_handles_comments_ascii_and_truncation(tmp_path: Path) -> None:
    img = np.arange(12, dtype=np.uint8).reshape(3, 4)
    data = encode_pgm(img, comment="CREATOR: test\nsecond line")
    np.testing.assert_array_equal(decode_pgm(data), img)
    ascii_pgm = b"P2\n# c\n4 3\n255\n" + " ".join(str(v) for v in img.ravel()).encode()
    np.testing.assert_array_equal(decode_pgm(ascii_pgm), img)
    with pytest.raises(DataFormatError, match="truncated"):
        decode_pgm(data[:-3], "x.pgm")
    with pytest.raises(DataFormatError, match="not a PGM"):
        decode_pgm(b"P6 1 1 255\n\x00\x00\x00")
    wide = np.array([[0, 65535], [1000, 7]], dtype=np.uint16)
    np.testing.assert_array_equal(decode_pgm(encode_pgm(wide)), wide)


def test_png_codec_round_trip_and_filters() -> None:
    rng = np.random.default_rng(1)
    grey = rng.integers(0, 256, (17, 23), dtype=np.uint8)
    rgb = rng.integers(0, 256, (9, 11, 3), dtype=np.uint8)
    np.testing.assert_array_equal(decode_png(encode_png(grey)), grey)
    np.testing.assert_array_equal(decode_png(encode_png(rgb)), rgb)
    pil = pytest.importorskip("PIL.Image")
    import io

    buf = io.BytesIO()
    smooth = (np.add.outer(np.arange(40), np.arange(50)) % 256).astype(np.uint8)
    pil.fromarray(smooth).save(buf, format="PNG", optimize=True)  # Pillow picks Sub/Up/Avg/Paeth filters
    np.testing.assert_array_equal(decode_png(buf.getvalue()), smooth)


def test_npz_keeps_the_raw_log_odds(tmp_path: Path) -> None:
    g = random_grid(3)
    back = load_npz(save_npz(g, tmp_path / "g.npz"))
    assert np.array_equal(back.log_odds, g.log_odds) and back.offset == g.offset
    assert back.config == g.config
    (tmp_path / "bad.npz").write_bytes(b"nope")
    with pytest.raises(DataFormatError):
        load_npz(tmp_path / "bad.npz")


# --------------------------------------------------------------------------------------- the laboratory


@functools.cache
def lab_run(dx: float, dy: float) -> tuple[sim.LabWorld, Laser2DLog]:
    world = sim.laboratory_world().translated(dx, dy)
    robot = sim.DiffDriveConfig(scan_rate=1.0)  # a scan every 0.5 m of the whole route (about 320 m)
    return world, sim.simulate_run(world, None, sim.laser_preset("hokuyo_ust10lx"), np.random.default_rng(11),
                                   robot=robot)  # fmt: skip


@pytest.mark.parametrize(("dx", "dy"), [(0.0, 0.0), (0.0137, 0.0291)])
def test_grid_from_ground_truth_matches_the_laboratory(dx: float, dy: float) -> None:
    """IoU of occupied cells >= 0.9 at 5 cm, over the cells the map knows (occupied or free).

    (0, 0) puts every wall on a cell boundary (the laboratory's coordinates are multiples of 5 cm); the
    shifted world has its walls inside cells, as a real building would relative to the map lattice.
    """
    world, log = lab_run(dx, dy)
    grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05))
    grid.integrate_all(log.scans, log.true_poses())
    truth = world.occupancy(grid.resolution, grid.origin, grid.shape)
    iou = occupancy_iou(grid.occupied(), truth, grid.known())
    assert iou >= 0.9
    # and the map saw the building: most of the walls' and benches' surfaces are in it
    assert (grid.occupied() & truth).sum() > 15000


def test_odometry_drift_makes_a_worse_map() -> None:
    world, log = lab_run(0.0137, 0.0291)
    grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05))
    grid.integrate_all(log.scans, log.odom_poses())
    truth = world.occupancy(grid.resolution, grid.origin, grid.shape)
    assert occupancy_iou(grid.occupied(), truth, grid.known()) < 0.5


# --------------------------------------------------------------------------------------- icpslam map2d


def test_map2d_command_writes_the_map_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    world = sim.laboratory_world()
    robot = sim.DiffDriveConfig(scan_rate=2.0, max_duration=60.0)
    log = sim.simulate_run(world, sim.laboratory_route(["N1"]), sim.laser_preset("sick_lms200"),
                           np.random.default_rng(0), robot=robot)  # fmt: skip
    clf = sim.export_carmen(log, tmp_path / "lab.clf")
    assert log.ground_truth is not None
    poses = write_poses2d(tmp_path / "gt.txt", log.stamps, log.true_poses())
    out = tmp_path / "run"
    assert main(["map2d", str(clf), "--poses", str(poses), "--out", str(out), "--quiet"]) == 0
    for name in ("map.pgm", "map.yaml", "map.png", "map.npz", "config.yaml", "metrics.json", "log.txt"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["scans_integrated"] == len(log.scans) and metrics["scans_without_pose"] == 0
    assert metrics["read_count_FLASER"] == len(log.scans)
    ros = load_ros_map(out / "map.yaml")
    np.testing.assert_array_equal(ros.classes, load_npz(out / "map.npz").classes())
    assert read_image(out / "map.png").shape[:2] == ros.classes.shape
    assert "scans_integrated" in capsys.readouterr().out
    # the same map from the log's own TRUEPOS lines
    out2 = tmp_path / "run2"
    assert main(["map2d", str(clf), "--poses", "truth", "--out", str(out2), "--quiet"]) == 0
    np.testing.assert_array_equal(load_ros_map(out2 / "map.yaml").classes, ros.classes)
    # a bad pose source is a one-line error, not a traceback, and leaves no run folder behind
    out3 = tmp_path / "run3"
    assert main(["map2d", str(clf), "--poses", "nowhere.txt", "--out", str(out3), "--quiet"]) == 1
    assert "not one of odom, truth, logged" in capsys.readouterr().err
    assert not out3.exists()
    # an existing run folder is not written into again unless --overwrite, which replaces it whole
    assert main(["map2d", str(clf), "--poses", "truth", "--out", str(out2), "--quiet"]) == 1
    assert "not empty (pass --overwrite" in capsys.readouterr().err
    (out2 / "stale.txt").write_text("from an earlier run")
    assert main(["map2d", str(clf), "--poses", "odom", "--out", str(out2), "--quiet", "--overwrite"]) == 0
    assert not (out2 / "stale.txt").exists() and (out2 / "map.yaml").is_file()


def test_sim_command_writes_carmen_bag_and_ground_truth(tmp_path: Path) -> None:
    out = tmp_path / "sim"
    args = ["sim", "laser2d", "--out", str(out), "--rooms", "S1", "--scan-rate", "1", "--laser", "rplidar_a1"]
    assert main(args) == 0
    for name in ("sim.clf", "sim_bag/metadata.yaml", "ground_truth_tum.txt", "odometry_tum.txt", "metrics.json"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["beams_per_scan"] == 360 and metrics["scans"] > 50


def test_people_walking_by_leave_no_trace_in_the_map() -> None:
    """Log-odds clamping lets cells a person crossed become free again once the laser sees through them."""
    from scipy import ndimage

    off = np.array([0.0137, 0.0291])
    world = sim.laboratory_world().translated(*off)
    people = [sim.Person(p.path + off, p.speed, p.radius, p.offset) for p in sim.laboratory_people()]
    route = sim.laboratory_route(["N1", "S1"]) + off
    laser = sim.laser_preset("hokuyo_ust10lx")
    log = sim.simulate_run(world, route, laser, np.random.default_rng(5), robot=sim.DiffDriveConfig(scan_rate=2.0),
                           people=people)  # fmt: skip
    static = [sim.simulate_scan(world.segments, s.sensor_pose(s.true_pose), laser.replace(range_noise_std=0.0))
              for s in log.scans]  # fmt: skip
    seen = sum(int(np.sum(s.ranges < st.ranges - 0.2)) for s, st in zip(log.scans, static, strict=True))
    assert seen > 100  # the people were in the scans
    grid = OccupancyGrid(OccupancyGridConfig(resolution=0.05))
    grid.integrate_all(log.scans, log.true_poses())
    truth = world.occupancy(grid.resolution, grid.origin, grid.shape)
    far = ndimage.distance_transform_edt(~truth) > 2
    assert int((grid.occupied() & far).sum()) == 0
    assert occupancy_iou(grid.occupied(), truth, grid.known()) >= 0.9


def test_map2d_writes_the_point_map_as_pcd_and_ply_with_intensity(tmp_path: Path) -> None:
    """A bag whose scans carry intensities: map2d's map_points.pcd / .ply have x y z intensity (the mean per cell);
    the CARMEN log of the same run (no intensities) gives x y z only."""
    from dataclasses import replace as dc_replace

    from icpslam.cli.main import main
    from icpslam.datasets.carmen import write_carmen
    from icpslam.datasets.laserscan import Laser2DLog
    from icpslam.datasets.pointcloud import read_pcd, read_ply
    from icpslam.datasets.rosbag2d import write_rosbag

    log = sim.simulate_run(sim.laboratory_world(), sim.laboratory_route(["N1"], return_to_start=False),
                           sim.laser_preset("sick_lms200"), np.random.default_rng(5),
                           robot=sim.DiffDriveConfig(scan_rate=2.0))  # fmt: skip
    scans = [dc_replace(s, intensities=np.where(np.isfinite(s.ranges), 100.0 + 10 * s.ranges, 0.0)) for s in log.scans]
    bag = write_rosbag(tmp_path / "lab_bag", Laser2DLog(scans, log.report, log.odometry, log.ground_truth))
    assert main(["map2d", str(bag), "--poses", "truth", "-o", str(tmp_path / "bag"), "-q"]) == 0
    pcd, ply = read_pcd(tmp_path / "bag" / "map_points.pcd"), read_ply(tmp_path / "bag" / "map_points.ply")
    assert set(pcd) == set(ply) == {"x", "y", "z", "intensity"}
    assert len(pcd["x"]) == len(ply["x"]) > 1000
    assert np.allclose(pcd["x"], ply["x"]) and np.allclose(pcd["intensity"], ply["intensity"])
    # intensity = 100 + 10 r: every point's mean lies within the laser's range of values
    assert pcd["intensity"].min() >= 100.0 and pcd["intensity"].max() <= 100.0 + 10 * log.scans[0].range_max
    # one point per cell: no two points closer than a cell
    cells = np.floor(np.column_stack([pcd["x"], pcd["y"]]) / 0.05).astype(int)
    assert len(np.unique(cells, axis=0)) == len(cells)
    clf = write_carmen(tmp_path / "lab.clf", log)
    assert main(["map2d", str(clf), "--poses", "truth", "-o", str(tmp_path / "clf"), "-q"]) == 0
    assert set(read_pcd(tmp_path / "clf" / "map_points.pcd")) == {"x", "y", "z"}
