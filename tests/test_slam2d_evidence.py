"""Loop closures that cannot bend a map: negative evidence against a look-alike room, the back end's removal of
inconsistent loop edges, and the map self-check."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.consistency import (
    MapCheckConfig,
    beam_conflicts,
    evidence_from_scans,
    map_self_check,
)
from icpslam.mapping.grid import OccupancyGrid
from icpslam.posegraph.graph import EdgeKind, PoseGraph
from icpslam.posegraph.optimizer import GtsamOptimizer, OptimizerConfig, optimize_pruned
from icpslam.sim.laser2d import laser_preset, simulate_scan, world_from_solids
from icpslam.slam2d.loop_closure import LoopCloser, LoopClosure2DConfig

WALL = 0.2


def _box(x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def _room(x0: float, door_x: float) -> list[np.ndarray]:
    """A 6 m x 5 m room with its lower-left corner at (x0, 0): a bench, a cabinet and a pillar inside, a 1.2 m
    door in its south wall from x0 + door_x to x0 + door_x + 1.2."""
    t = WALL
    solids = [
        _box(x0 - t, 5.0, x0 + 6.0 + t, 5.0 + t),  # north wall
        _box(x0 - t, -t, x0, 5.0),  # west wall
        _box(x0 + 6.0, -t, x0 + 6.0 + t, 5.0),  # east wall
        _box(x0, -t, x0 + door_x, 0.0),  # south wall, west of the door
        _box(x0 + door_x + 1.2, -t, x0 + 6.0, 0.0),  # south wall, east of the door
        _box(x0 + 1.0, 3.6, x0 + 3.4, 4.2),  # bench
        _box(x0 + 4.6, 4.3, x0 + 5.6, 5.0),  # cabinet on the north wall
        _box(x0 + 4.0, 1.6, x0 + 4.4, 2.0),  # pillar
    ]
    return solids


def look_alike_world() -> object:
    """Two rooms with the same inside, 20 m apart: A's door at the west end of its south wall, B's at the east end.
    South of both, an open hall (A) and a narrow corridor (B) lead to them."""
    solids = _room(0.0, 0.6) + _room(20.0, 4.2)
    solids += [
        _box(-3.0, -4.2, 30.0, -4.0),  # south wall of the hall / corridor
        _box(-3.2, -4.2, -3.0, 5.2),  # west end of the hall
        _box(6.2, -2.6, 23.6, -2.4),  # the corridor's north wall between the rooms' south walls
        _box(26.2, -4.2, 26.4, 0.0),  # the corridor's east end
    ]
    return world_from_solids(solids, "look-alike rooms")


def _path(points: list[tuple[float, float]], step: float = 0.25) -> np.ndarray:
    """Poses (x, y, heading of travel) every ``step`` along the polyline."""
    out = []
    for (x0, y0), (x1, y1) in itertools.pairwise(points):
        n = max(int(np.ceil(np.hypot(x1 - x0, y1 - y0) / step)), 1)
        th = np.arctan2(y1 - y0, x1 - x0)
        out += [(x0 + (x1 - x0) * k / n, y0 + (y1 - y0) * k / n, th) for k in range(n)]
    return np.array(out)


def make_rooms() -> dict[str, object]:
    """Keyframes: a pass through room A (entering by its door), a long way round, then room B entered by its own
    door, with the estimate of the B pass off by exactly the rooms' offset (the drift that makes A a candidate)."""
    world = look_alike_world()
    laser = laser_preset("sick_lms200", range_max=8.0)
    rng = np.random.default_rng(5)
    # A: up through its door (x 0.6..1.8), round the room, back out.
    pass_a = _path([(1.2, -2.0), (1.2, 1.0), (1.2, 3.0), (5.0, 3.0), (5.0, 1.0), (1.2, 1.0), (1.2, -2.0)])
    # Along the hall and the corridor (the loop search skips this part: its keyframes are not near A).
    transit = _path([(1.2, -3.2), (10.0, -3.2), (24.8, -3.2)], step=0.5)
    # B: up through its door (x 24.2..25.4) to the north, then west: the rooms' insides look the same.
    pass_b = _path([(24.8, -3.2), (24.8, -1.0), (24.8, 1.0), (24.8, 3.0), (21.2, 3.0)])
    # A true revisit of A: back up through A's own door to its north-west.
    revisit = _path([(1.2, -2.0), (1.2, 1.0), (1.2, 3.0), (3.0, 3.0)])
    true_poses = np.vstack([pass_a, transit, pass_b, revisit])
    clouds = {}
    for k, p in enumerate(true_poses):
        s = simulate_scan(world.segments, p, laser, rng)
        clouds[k] = np.ascontiguousarray(s.points())
    na, nt, nb = len(pass_a), len(transit), len(pass_b)
    est = true_poses.copy()
    est[na + nt : na + nt + nb, 0] -= 20.0  # the B pass believed to be in A's place
    return {"true": true_poses, "est": est, "clouds": clouds, "a": (0, na), "b": (na + nt, na + nt + nb)}


@pytest.fixture(scope="module")
def rooms() -> dict[str, object]:
    return make_rooms()


def _verify(rooms: dict[str, object], current: int, config: LoopClosure2DConfig) -> tuple[int, object]:
    est = rooms["est"]
    clouds = rooms["clouds"]
    a0, a1 = rooms["a"]
    poses = {k: est[k] for k in range(current + 1)}
    # the candidate: the keyframe of pass A nearest to the current estimate
    d = np.hypot(est[a0:a1, 0] - est[current, 0], est[a0:a1, 1] - est[current, 1])
    j = int(a0 + np.argmin(d))
    positions = est[: current + 1, :2]
    cand = LoopCloser(config).verify(current, j, float(d.min()), 1.5, np.deg2rad(15.0), clouds, poses, positions)
    return j, cand


def test_look_alike_room_passes_the_old_gates_and_fails_negative_evidence(rooms: dict[str, object]) -> None:
    b0, b1 = rooms["b"]
    # pass B's keyframe 1 m inside room B: its scan sees B's inside only, which is A's; the keyframes before it
    # came through B's door and corridor, which are not A's
    current = int(np.flatnonzero(np.isclose(rooms["true"][b0:b1, 1], 1.0))[0]) + b0
    old = LoopClosure2DConfig(evidence=False)
    j, cand_old = _verify(rooms, current, old)
    # every old gate accepts it: the single scan fits A as well as B
    assert cand_old.accepted, cand_old.describe()
    true = rooms["true"]
    z_true = se2.relative_one(true[j], true[current])
    assert np.hypot(*(cand_old.measurement[:2] - z_true[:2])) > 15.0  # ... and it is 20 m wrong
    _, cand_new = _verify(rooms, current, LoopClosure2DConfig())
    assert not cand_new.accepted
    assert cand_new.gate == "negative evidence", cand_new.describe()
    cfg = LoopClosure2DConfig()
    assert cand_new.through > cfg.max_through or cand_new.in_free > cfg.max_in_free


def test_true_revisit_passes_negative_evidence(rooms: dict[str, object]) -> None:
    clouds = rooms["clouds"]
    current = len(clouds) - 1  # the true revisit of A, in A's north-west
    _, cand = _verify(rooms, current, LoopClosure2DConfig())
    assert cand.accepted, cand.describe()
    cfg = LoopClosure2DConfig()
    assert cand.through < cfg.max_through / 2 and cand.in_free < cfg.max_in_free / 2


def test_beam_conflicts_through_a_wall_and_into_free_space() -> None:
    # a wall along x = 2 seen from the origin: beams end on it, the cells before it are free
    ys = np.linspace(-1.0, 1.0, 41)
    wall = np.column_stack([np.full_like(ys, 2.0), ys])
    ev = evidence_from_scans(np.zeros((1, 2)), [wall], 0.05, 0.2)
    # a beam ending beyond the wall crosses it; one ending in front of it lies in its free space
    bc = beam_conflicts(ev, np.zeros(2), np.array([[3.0, 0.0], [1.0, 0.0], [2.0, 0.5]]), 0.2)
    assert bc.through.tolist() == [True, False, False]
    assert bc.in_free.tolist() == [False, True, False]
    assert bc.known.all()
    # outside the map nothing is known
    far = beam_conflicts(ev, np.array([50.0, 50.0]), np.array([[51.0, 50.0]]), 0.2)
    assert not far.known.any() and np.isnan(far.fractions()[0])
    with pytest.raises(InputError):
        evidence_from_scans(np.zeros((2, 2)), [wall], 0.05, 0.2)


def test_map_self_check_flags_a_corrupted_pose(rooms: dict[str, object]) -> None:
    from icpslam.datasets.laserscan import LaserScan

    true = rooms["true"]
    laser = laser_preset("sick_lms200", range_max=8.0)
    world = look_alike_world()
    rng = np.random.default_rng(9)
    a0, a1 = rooms["a"]
    scans = []
    for k in range(a0, a1):
        s = simulate_scan(world.segments, true[k], laser, rng)
        r = np.where(np.isfinite(s.ranges), s.ranges, laser.range_max + 1.0)
        scans.append(LaserScan(float(k), laser.angle_min, laser.angle_increment, r, s.valid, 0.1, laser.range_max))
    poses = true[a0:a1].copy()

    def check(P: np.ndarray) -> object:
        grid = OccupancyGrid()
        grid.integrate_all(scans, P)
        cfg = MapCheckConfig(min_beams=200, time_window=10.0, region_size=4.0)
        return map_self_check(grid, scans, P, cfg)

    clean = check(poses)
    assert clean.consistent, clean.summary()
    bad = poses.copy()
    bad[12:20] = se2.compose_poses(bad[12:20], np.array([0.0, 0.0, np.deg2rad(12.0)]))  # a turn gone wrong
    bad[12:20, :2] += np.array([0.6, -0.4])
    corrupted = check(bad)
    assert not corrupted.consistent
    assert corrupted.conflict > 2 * clean.conflict
    flagged = corrupted.flagged()
    assert any("time window" in line for line in corrupted.summary() if "contradicts itself" in line)
    # the flagged time window holds the corrupted scans (stamps 12..19)
    assert any(b.label.startswith("t = 10-20") for b in flagged)
    m = corrupted.metrics()
    assert m["map_check_consistent"] is False and m["map_check_flagged_windows"] >= 1


def test_back_end_removes_an_inconsistent_loop_edge() -> None:
    # a square path of 40 nodes, odometry exact, three correct loop edges and one 2 m off
    n = 40
    side = 10
    poses = []
    for k in range(n):
        s, i = divmod(k, side)
        corner = [(0, 0), (10, 0), (10, 10), (0, 10)][s]
        heading = s * np.pi / 2
        poses.append([corner[0] + i * np.cos(heading), corner[1] + i * np.sin(heading), heading])
    P = np.array(poses)
    g = PoseGraph(2)
    rng = np.random.default_rng(2)
    for k in range(n):
        g.add_node(k, P[k] + np.r_[rng.normal(0, 0.05, 2), rng.normal(0, 0.01)])
    info = np.diag([1e4, 1e4, 1e5])
    for k in range(n - 1):
        g.add_edge(k, k + 1, se2.relative_one(P[k], P[k + 1]), info)
    for i, j in ((0, 39), (1, 38), (9, 30)):
        g.add_edge(i, j, se2.relative_one(P[i], P[j]), np.diag([400.0, 400.0, 4000.0]), kind=EdgeKind.LOOP)
    wrong = se2.compose_one(se2.relative_one(P[5], P[25]), np.array([2.0, 0.0, 0.0]))
    g.add_edge(5, 25, wrong, np.diag([400.0, 400.0, 4000.0]), kind=EdgeKind.LOOP)
    g.add_prior(0, P[0], np.eye(3) * 1e6)
    opt = GtsamOptimizer(OptimizerConfig(robust="dcs", init="file"))
    pr = optimize_pruned(opt, g, 16.27, rounds=3)
    assert [(e.i, e.j) for e in pr.removed] == [(5, 25)]
    assert pr.removed_chi2[0] > 16.27 and pr.rounds == 1
    assert sum(e.kind is EdgeKind.LOOP for e in pr.graph.edges) == 3
    err = np.hypot(*(np.array([pr.graph.pose(k)[:2] for k in range(n)]) - P[:, :2]).T)
    assert err.max() < 0.02
    # nothing to remove: the same graph without the wrong edge keeps all its edges
    clean = g.copy()
    clean.replace_edges(e for e in g.edges if (e.i, e.j) != (5, 25))
    assert optimize_pruned(opt, clean, 16.27).removed == ()


def test_compiled_ray_kernels_match_bresenham() -> None:
    from icpslam.mapping.raytrace import bresenham_cells, count_passes, first_marked

    rng = np.random.default_rng(4)
    c0 = rng.integers(-5, 45, (300, 2))
    c1 = rng.integers(-5, 45, (300, 2))
    nx, ny = 40, 30
    beam, x, y = bresenham_cells(c0[:, 0], c0[:, 1], c1[:, 0], c1[:, 1], include_end=False)
    ok = (x >= 0) & (x < nx) & (y >= 0) & (y < ny)
    expect = np.bincount(y[ok] * nx + x[ok], minlength=nx * ny)
    assert np.array_equal(count_passes(c0, c1, nx, ny), expect)
    a = rng.random((ny, nx)) < 0.02
    b = rng.random((ny, nx)) < 0.3
    beam, x, y = bresenham_cells(c0[:, 0], c0[:, 1], c1[:, 0], c1[:, 1], include_end=True)
    ok = (x >= 0) & (x < nx) & (y >= 0) & (y < ny)
    beam, x, y = beam[ok], x[ok], y[ok]
    hit_a = np.bincount(beam[a[y, x]], minlength=300) > 0
    hit_ab = np.bincount(beam[a[y, x] | b[y, x]], minlength=300) > 0
    got_a, got_ab = first_marked(c0, c1, a, b)
    assert np.array_equal(got_a, hit_a) and np.array_equal(got_ab, hit_ab)


def test_deep_free_space_keeps_the_margin_from_obstacles() -> None:
    from scipy import ndimage

    from icpslam.mapping.consistency import evidence_map

    rng = np.random.default_rng(8)
    occ = rng.random((50, 60)) < 0.01
    free = rng.random((50, 60)) < 0.7
    ev = evidence_map(occ, free, np.zeros(2), 0.05, 0.2)
    expect = free & ~occ & (ndimage.distance_transform_edt(~occ) * 0.05 > 0.2)
    assert np.array_equal(ev.free, expect)
