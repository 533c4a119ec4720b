"""Map merging (covariance fusion, unmatched landmarks added) and N robots' frames from a pose graph."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry import se2
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.multirobot.merge import MergeConfig, MergedMap, PairwiseEstimate, fleet_frames, merge_fleet, merge_maps
from icpslam.sim.landmarks import LandmarkWorld


def test_two_maps_matched_landmarks_fused_by_covariance_unmatched_added() -> None:
    T = AlignmentEstimate(np.array([2.0, 1.0, 0.5]))
    world = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 6.0], [9.0, 9.0]])
    in_b = se2.transform_points(se2.inverse(T.T), world)
    A = MergedMap(world[:3] + [0.1, 0.0], np.array([np.eye(2) * 0.01] * 3), (((1, 0),), ((1, 1),), ((1, 2),)))
    Cb = np.array([np.eye(2) * 0.03] * 3)
    B = LocalMap(np.array([1, 2, 3]), in_b[1:] - se2.rot2(0.5).T @ [0.1, 0.0], Cb)  # landmarks 1, 2, 3
    cfg = MergeConfig(propagate_transform_cov=False, cov_floor_m2=0.0)
    M = merge_maps(A, B, T, robot_b=2, config=cfg)
    assert len(M) == 4 and M.n_fused() == 2
    assert M.sources[1] == ((1, 1), (2, 1)) and M.sources[3] == ((2, 3),)
    # information-weighted mean: weights 1/0.01 and 1/0.03 -> 0.75 / 0.25; the B copy sits 0.1 m the other way
    np.testing.assert_allclose(M.means[1], world[1] + [0.75 * 0.1 - 0.25 * 0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(M.covs[1], np.eye(2) * 0.0075, atol=1e-12)
    np.testing.assert_allclose(M.means[0], A.means[0])  # landmark 0 only in A
    np.testing.assert_allclose(M.means[3], world[3] - [0.1, 0.0], atol=1e-12)  # added, moved into A


def test_transform_covariance_widens_the_moved_landmarks() -> None:
    T = AlignmentEstimate(np.array([0.0, 0.0, 0.0]), np.diag([0.0, 0.0, 0.01]))
    B = LocalMap(np.array([0]), np.array([[10.0, 0.0]]), np.array([np.eye(2) * 1e-4]))
    M = merge_maps(MergedMap(np.zeros((0, 2)), np.zeros((0, 2, 2)), ()), B, T, robot_b=2)
    # a rotation std of 0.1 rad at 10 m moves the landmark by 1 m (std) along y
    assert M.covs[0][1, 1] == pytest.approx(1.0 + 1e-4)
    assert M.covs[0][0, 0] == pytest.approx(1e-4)


def test_three_robot_merge_is_consistent() -> None:
    rng = np.random.default_rng(7)
    world = LandmarkWorld.random(40, (-30, 30, -30, 30), rng, min_separation=4.0).landmarks
    starts = {1: np.array([-5.0, 2.0, 0.1]), 2: np.array([10.0, -4.0, 2.0]), 3: np.array([0.0, 12.0, -1.2])}
    maps = {}
    for r, s in starts.items():
        keep = np.sort(rng.choice(40, 30, replace=False))  # each robot saw 30 of the 40 landmarks
        P = se2.transform_points(se2.inverse(se2.from_xytheta(s)), world[keep]) + rng.normal(0, 0.02, (30, 2))
        maps[r] = LocalMap(keep.astype(np.intp), P, np.tile(np.eye(2) * 4e-4, (30, 1, 1)))
    cov = np.diag([0.04, 0.04, 0.0004])
    pairwise = []
    truth = {}
    for i, j in ((1, 2), (2, 3), (1, 3)):
        truth[(i, j)] = se2.relative_pose(starts[i], starts[j])
        noisy = truth[(i, j)] + rng.multivariate_normal(np.zeros(3), cov)
        pairwise.append(PairwiseEstimate(i, j, AlignmentEstimate(noisy, cov)))
    ff = fleet_frames([1, 2, 3], pairwise)
    assert ff.reference == 1 and ff.unconnected == ()
    np.testing.assert_allclose(ff.frames[1].x, 0.0, atol=1e-6)
    # the frames close the loop 1 -> 2 -> 3 -> 1 exactly (the pairwise estimates alone do not)
    loop = ff.relative(1, 2).T @ ff.relative(2, 3).T @ ff.relative(3, 1).T
    np.testing.assert_allclose(loop, np.eye(3), atol=1e-9)
    raw = pairwise[0].estimate.T @ pairwise[1].estimate.T @ se2.inverse(pairwise[2].estimate.T)
    assert np.abs(se2.to_xytheta(raw)).max() > 1e-3
    # optimised pairwise errors are no worse overall than the raw ones (three measurements of two unknowns)
    raw_err = sum(np.linalg.norm(p.estimate.error(truth[(p.i, p.j)])[:2]) for p in pairwise)
    opt_err = sum(np.linalg.norm(ff.relative(i, j).error(truth[(i, j)])[:2]) for i, j in truth)
    assert opt_err <= raw_err + 1e-9
    assert all(f.cov is not None for f in ff.frames.values())
    merged = merge_fleet(maps, ff)
    seen = set(np.concatenate([m.ids for m in maps.values()]).tolist())
    assert len(merged) == len(seen)  # each physical landmark once
    assert all(len({i for _, i in src}) == 1 for src in merged.sources)  # never two different landmarks fused
    true_in_1 = se2.transform_points(se2.inverse(se2.from_xytheta(starts[1])), world)
    err = [np.linalg.norm(merged.means[k] - true_in_1[src[0][1]]) for k, src in enumerate(merged.sources)]
    assert np.sqrt(np.mean(np.square(err))) < 0.5


def test_unconnected_robots_are_reported_and_bad_input_raises() -> None:
    est = AlignmentEstimate(np.array([1.0, 0.0, 0.0]), np.eye(3) * 0.01)
    ff = fleet_frames([1, 2, 3], [PairwiseEstimate(1, 2, est)])
    assert ff.unconnected == (3,) and set(ff.frames) == {1, 2}
    np.testing.assert_allclose(ff.frames[2].x, [1.0, 0.0, 0.0], atol=1e-6)
    alone = fleet_frames([4, 5], [])
    assert set(alone.frames) == {4} and alone.unconnected == (5,)
    with pytest.raises(InputError, match="duplicate"):
        fleet_frames([1, 1], [])
    with pytest.raises(InputError, match="unknown or identical"):
        fleet_frames([1, 2], [PairwiseEstimate(1, 9, est)])
    with pytest.raises(InputError, match="reference"):
        fleet_frames([1, 2], [], reference=7)
    bad = LocalMap(np.array([0]), np.array([[np.nan, 0.0]]), np.array([np.eye(2)]))
    with pytest.raises(InputError, match="NaN"):
        merge_maps(MergedMap(np.zeros((0, 2)), np.zeros((0, 2, 2)), ()), bad, est, robot_b=2)


def test_association_by_id_merges_the_same_landmark_however_far_and_never_two_ids() -> None:
    # B's copy of landmark 1 sits 3 m off (beyond every gate: a map error), and B's landmark 7 sits 0.1 m from A's
    # landmark 2 (two physical landmarks close together): by position the first is a duplicate and the second a
    # wrong merge; by id both are right
    A = MergedMap(np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 6.0]]), np.tile(np.eye(2) * 0.01, (3, 1, 1)),
                  (((1, 0),), ((1, 1),), ((1, 2),)))  # fmt: skip
    B = LocalMap(np.array([1, 7]), np.array([[8.0, 0.0], [0.1, 6.0]]), np.tile(np.eye(2) * 0.01, (2, 1, 1)))
    T = AlignmentEstimate(np.zeros(3))
    by_pos = merge_maps(A, B, T, robot_b=2, config=MergeConfig(max_distance_m=5.0))
    assert len(by_pos) == 4 and by_pos.sources[2] == ((1, 2), (2, 7))
    by_id = merge_maps(A, B, T, robot_b=2, config=MergeConfig(associate="id"))
    assert len(by_id) == 4 and by_id.sources[1] == ((1, 1), (2, 1)) and by_id.sources[3] == ((2, 7),)
    np.testing.assert_allclose(by_id.means[1], [6.5, 0.0])  # equal covariances: the midpoint
    np.testing.assert_allclose(by_id.means[2], A.means[2])
