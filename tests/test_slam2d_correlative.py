"""Branch-and-bound correlative matching (slam2d/correlative.py): exact against brute force, windows, masks."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.sim.laser2d import laboratory_world, laser_preset, simulate_scan
from icpslam.slam2d.correlative import (
    CorrelativeConfig,
    correlative_match,
    likelihood_from_occupancy,
    likelihood_grid,
    score_poses,
)


def _scans(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w = laboratory_world()
    laser = laser_preset("sick_lms200")
    ref_pose = np.array([6.6, 5.0, 0.3])
    cur_pose = np.array([7.1, 5.4, 0.45])
    target = simulate_scan(w.segments, ref_pose, laser, rng).points()
    source = simulate_scan(w.segments, cur_pose, laser, rng).points()
    return target, source, se2.relative_pose(ref_pose, cur_pose)


def _brute_force(grid, src, center, window, angular, cfg):  # type: ignore[no-untyped-def]
    res = grid.resolution
    W = int(np.ceil(window / res))
    r_max = max(float(np.hypot(src[:, 0], src[:, 1]).max()), res)
    dth = max(float(np.arccos(1.0 - res**2 / (2.0 * r_max**2))), cfg.min_angular_step)
    n = int(np.ceil(angular / dth))
    X, Y = np.meshgrid(np.arange(-W, W + 1), np.arange(-W, W + 1))
    best, best_pose = -1.0, None
    for th in center[2] + dth * np.arange(-n, n + 1):
        P = np.column_stack([center[0] + X.ravel() * res, center[1] + Y.ravel() * res, np.full(X.size, th)])
        sc = score_poses(grid, src, P)
        k = int(np.argmax(sc))
        if sc[k] > best:
            best, best_pose = float(sc[k]), P[k]
    return best, best_pose


@pytest.mark.parametrize("levels", [1, 3, 5])
def test_branch_and_bound_finds_the_brute_force_optimum(rng: np.random.Generator, levels: int) -> None:
    target, source, truth = _scans(rng)
    cfg = CorrelativeConfig(resolution=0.1, sigma=0.1, levels=levels, max_points=40)
    grid = likelihood_grid(target, cfg.resolution, cfg.sigma, cfg.levels, margin=1.5)
    center = truth + np.array([0.35, -0.25, np.deg2rad(6.0)])
    res = correlative_match(grid, source, center, 0.6, np.deg2rad(9.0), cfg)
    # the brute force over the same lattice, on the same subsampled points
    src = source[np.hypot(source[:, 0], source[:, 1]) <= cfg.max_point_range]
    src = src[np.linspace(0, src.shape[0] - 1, cfg.max_points).round().astype(int)]
    best, _ = _brute_force(grid, src, center, 0.6, np.deg2rad(9.0), cfg)
    assert res.score == pytest.approx(best, abs=1e-6)
    assert not res.truncated
    # and the optimum is the true pose up to the lattice (one cell, one angular step)
    assert np.hypot(*(res.pose[:2] - truth[:2])) < 0.15
    assert abs(se2.wrap_angle(res.pose[2] - truth[2])) < np.deg2rad(1.5)


def test_large_offset_recovered_beyond_the_icp_basin(rng: np.random.Generator) -> None:
    target, source, truth = _scans(rng)
    cfg = CorrelativeConfig()
    grid = likelihood_grid(target, cfg.resolution, cfg.sigma, cfg.levels, margin=2.0)
    center = truth + np.array([2.5, -1.8, np.deg2rad(25.0)])
    res = correlative_match(grid, source, center, 4.0, np.deg2rad(35.0), cfg)
    assert np.hypot(*(res.pose[:2] - truth[:2])) < 0.15
    assert abs(se2.wrap_angle(res.pose[2] - truth[2])) < np.deg2rad(1.0)
    # a window that does not contain the truth cannot find it
    small = correlative_match(grid, source, center, 0.5, np.deg2rad(5.0), cfg)
    assert np.hypot(*(small.pose[:2] - truth[:2])) > 1.0


def test_min_score_and_allowed_mask(rng: np.random.Generator) -> None:
    target, source, truth = _scans(rng)
    cfg = CorrelativeConfig()
    occ = np.zeros((60, 60), dtype=bool)
    ij = np.floor((target - target.min(0) + 1.0) / 0.1).astype(int)
    ij = ij[(ij[:, 0] < 60) & (ij[:, 1] < 60)]
    occ[ij[:, 1], ij[:, 0]] = True
    origin = target.min(0) - 1.0
    grid = likelihood_from_occupancy(occ, origin, 0.1, 0.1, cfg.levels)
    # nothing scores above 1: the result is the centre with score 0
    none = correlative_match(grid, source, truth, 0.5, 0.1, cfg, min_score=1.0)
    assert none.score == 0.0 and np.allclose(none.pose, truth)
    # positions restricted to a mask that excludes the truth's cell: the best lies inside the mask
    allowed = np.ones_like(occ)
    cx, cy = np.floor((truth[:2] - origin) / 0.1).astype(int)
    allowed[cy - 3 : cy + 4, cx - 3 : cx + 4] = False
    res = correlative_match(grid, source, truth, 1.0, 0.1, cfg, allowed=(allowed, origin))
    px, py = np.floor((res.pose[:2] - origin) / 0.1).astype(int)
    assert allowed[py, px]


def test_bad_input() -> None:
    with pytest.raises(InputError):
        likelihood_grid(np.zeros((0, 2)), 0.1, 0.1, 3)
    with pytest.raises(InputError):
        likelihood_from_occupancy(np.zeros((5, 5), dtype=bool), np.zeros(2), 0.1, 0.1, 3)


def test_flatness_finds_the_corridor_direction(rng: np.random.Generator) -> None:
    """A scan between two long parallel walls keeps its score when shifted along them, not across them; the same
    scan seen with an end wall is not flat."""
    from icpslam.slam2d.loop_closure import flat_directions

    x = np.arange(-10.0, 10.0, 0.05)
    walls = np.vstack([np.column_stack([x, np.full(x.size, 1.0)]), np.column_stack([x, np.full(x.size, -1.0)])])
    grid = likelihood_grid(walls + rng.normal(0, 0.005, walls.shape), 0.1, 0.1, 3, margin=2.0)
    scan = walls[np.abs(walls[:, 0]) < 5.0][::2]
    pose = np.zeros(3)
    flatness, weak = flat_directions(grid, scan, pose, 0.5, 0.9)
    assert flatness > 0.95
    assert weak.shape == (1, 3)
    assert abs(weak[0, 0]) > 0.99 and weak[0, 2] == 0.0  # along x, the corridor
    y = np.arange(-1.0, 1.0, 0.05)
    short = walls[np.abs(walls[:, 0]) <= 2.0]
    room = np.vstack([short, np.column_stack([np.full(y.size, 2.0), y]), np.column_stack([np.full(y.size, -2.0), y])])
    grid2 = likelihood_grid(room, 0.1, 0.1, 3, margin=2.0)
    scan2 = room[::2]
    flatness2, weak2 = flat_directions(grid2, scan2, pose, 0.5, 0.9)
    assert flatness2 < 0.9 and weak2.shape == (0, 3)


def test_stamped_likelihood_equals_the_distance_transform(rng: np.random.Generator) -> None:
    """The likelihood field stamped around occupied cells is the distance-transform one, value for value."""
    from scipy import ndimage

    occ = rng.random((70, 90)) < 0.02
    res, sigma = 0.1, 0.1
    grid = likelihood_from_occupancy(occ, np.zeros(2), res, sigma, 3)
    d = ndimage.distance_transform_edt(~occ) * res
    L = np.exp(-0.5 * (np.minimum(d, 4 * sigma) / sigma) ** 2).astype(np.float32)
    L[d >= 4 * sigma] = 0.0
    pad = 1 << 2
    assert np.array_equal(grid.stack[0][pad : pad + 70, pad : pad + 90], L)
