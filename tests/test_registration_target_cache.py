"""Normals only where pairs need them, and a target reused across registrations: results equal a fresh model's."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.registration import RegistrationConfig, TargetCache, register
from icpslam.registration.correspondences import TargetModel
from icpslam.spatial import estimate_covariances


def _scene(rng: np.random.Generator, n: int = 4000) -> np.ndarray:
    # A floor, two walls and a slanted roof with noise: clear normals, all six axes constrained.
    u = rng.uniform(-10, 10, (n, 2))
    planes = [
        np.c_[u[:, 0], u[:, 1], np.zeros(n)],
        np.c_[np.full(n, 10.0), u[:, 0], np.abs(u[:, 1]) / 3],
        np.c_[u[:, 0], np.full(n, 10.0), np.abs(u[:, 1]) / 3],
        np.c_[u, u[:, 0] / 5 + 4],
    ]
    pts = np.stack(planes)[rng.integers(0, 4, n), np.arange(n)]
    return pts + rng.normal(0, 0.01, pts.shape)


@pytest.mark.parametrize("radius", [None, 0.8])
def test_covariances_of_some_rows_equal_those_rows_of_all(radius: float | None) -> None:
    rng = np.random.default_rng(1)
    pts = _scene(rng, 3000)
    full, n_full = estimate_covariances(pts, k=10, radius=radius)
    rows = rng.choice(len(pts), 400, replace=False)
    some, n_some = estimate_covariances(pts, k=10, radius=radius, rows=rows)
    np.testing.assert_array_equal(some, full[rows])
    np.testing.assert_array_equal(n_some, n_full[rows])
    assert estimate_covariances(pts, rows=np.empty(0, dtype=np.intp))[0].shape == (0, 3, 3)


def test_normals_at_equals_the_full_normals_and_keeps_errors() -> None:
    rng = np.random.default_rng(2)
    pts = _scene(rng, 3000)
    lazy, full = TargetModel(pts), TargetModel(pts)
    for _ in range(3):  # repeated, overlapping, with duplicates: each call adds only the new rows
        idx = rng.integers(0, len(pts), 500)
        np.testing.assert_array_equal(lazy.normals_at(idx), full.normals[idx])
    with pytest.raises(InputError, match="at least 3 points"):
        TargetModel(pts[:2]).normals_at(np.empty(0, dtype=np.intp))


def test_a_reused_target_gives_the_result_of_a_fresh_one() -> None:
    rng = np.random.default_rng(3)
    target = _scene(rng)
    cfg = RegistrationConfig(method="point_to_plane", max_correspondence_distance=1.0, pyramid_voxel_sizes=(1.0,))
    cache = TargetCache()
    models = []
    for _ in range(3):
        T_true = se3.exp(np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 0.02, 3)])
        source = (se3.inverse(T_true)[:3, :3] @ target[::3].T).T + se3.inverse(T_true)[:3, 3]
        fresh = register(source, target, config=cfg)
        cached = register(source, target, config=cfg, target_cache=cache)
        np.testing.assert_array_equal(cached.T_target_source, fresh.T_target_source)
        assert cached.iterations == fresh.iterations and cached.valid
        np.testing.assert_allclose(cached.T_target_source, T_true, atol=5e-3)
        models.append(cache._levels[None][1])
    assert models[0] is models[1] is models[2]  # the same tree and normals served all three
    # A target changed in place is seen as a new target (the cache keeps its own copy).
    target[:, 2] += 0.5
    T = register(target[::3] - [0, 0, 0.5], target, config=cfg, target_cache=cache)
    assert cache._levels[None][1] is not models[0]
    np.testing.assert_array_equal(
        T.T_target_source, register(target[::3] - [0, 0, 0.5], target, config=cfg).T_target_source
    )
    # Another neighbourhood size: a new model too.
    register(target[::3], target, config=cfg.replace(normal_neighbors=15), target_cache=cache)
    assert cache._levels[None][1].normal_neighbors == 15


def test_an_adopted_support_model_gives_the_results_of_fresh_ones() -> None:
    """A GICP source's support model (tree, the normals of its rows) equals a fresh tree's, and adopted by a cache it
    serves a later registration onto the same cloud as a fresh model would: same answers, one tree."""
    from icpslam.registration import SourceSupport
    from icpslam.registration.icp import METHODS

    rng = np.random.default_rng(4)
    cloud, target = _scene(rng), _scene(rng)
    rows = np.sort(rng.choice(len(cloud), 600, replace=False))
    gicp = RegistrationConfig(method="gicp", max_correspondence_distance=1.0)
    model = METHODS["gicp"](gicp).target_model(cloud)
    T0 = se3.exp(np.r_[rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3)])
    plain = register(cloud[rows], target, init=T0, config=gicp, source_support=SourceSupport(cloud, rows))
    kept = register(cloud[rows], target, init=T0, config=gicp, source_support=SourceSupport(cloud, rows, model))
    np.testing.assert_array_equal(kept.T_target_source, plain.T_target_source)
    np.testing.assert_array_equal(model.normals_at(rows), TargetModel(cloud, compiled=True).normals_at(rows))
    with pytest.raises(InputError, match="model must be a compiled model of its own points"):
        register(cloud[rows], target, config=gicp, source_support=SourceSupport(cloud, rows, TargetModel(target)))
    # The cloud as a target: the adopted model (its tree, the normals it holds) answers as a fresh one.
    p2p = RegistrationConfig(method="point_to_plane", max_correspondence_distance=1.0)
    source = target[::4]
    fresh = register(source, cloud, init=se3.inverse(T0), config=p2p)
    cache = TargetCache(copy_target=False)
    cache.adopt(model)
    adopted = register(source, cloud, init=se3.inverse(T0), config=p2p, target_cache=cache)
    assert cache._levels[None][1] is model
    np.testing.assert_array_equal(adopted.T_target_source, fresh.T_target_source)
    np.testing.assert_array_equal(adopted.covariance, fresh.covariance)
    # Offered for another cloud (or another neighbourhood size), the model is not used.
    for other, cfg in ((target, p2p), (cloud, p2p.replace(normal_neighbors=12))):
        cache = TargetCache(copy_target=False)
        cache.adopt(model)
        register(source, other, config=cfg, target_cache=cache)
        assert cache._levels[None][1] is not model


@pytest.mark.parametrize("distance", [0.3, 1.0, 3.0])
def test_a_judge_reusing_the_registrations_nearest_answers_gets_the_tree_answers(distance: float) -> None:
    """After a registration, the cache's model still holds its per-query answers (current_model does not drop
    them), and nearest_within answers from them what a tree query of any bound answers: the same points and
    distances, whether the bound is below or above the registration's correspondence distance (1 m), for the
    registration's own rows and for rows of the same count elsewhere."""
    rng = np.random.default_rng(5)
    target = _scene(rng)
    cfg = RegistrationConfig(method="point_to_plane", max_correspondence_distance=1.0)
    T_true = se3.exp(np.r_[rng.normal(0, 0.2, 3), rng.normal(0, 0.02, 3)])
    source = se3.transform_points(se3.inverse(T_true), target[::3]) + rng.normal(0, 0.05, (len(target[::3]), 3))
    cache = TargetCache()
    r = register(source, target, config=cfg, target_cache=cache)
    from icpslam.registration.icp import METHODS

    model = cache.current_model(target, cfg, METHODS[cfg.method](cfg))
    assert model is cache._levels[None][1] and model._nn_compiled is not None  # the answers are kept
    for queries in (se3.transform_points(r.T_target_source, source), rng.uniform(-12, 12, source.shape)):
        d, i = model.nearest_within(queries, distance)
        d_ref, i_ref = model.tree.query(queries, k=1, distance_upper_bound=distance)
        np.testing.assert_array_equal(i, i_ref)
        np.testing.assert_array_equal(d, d_ref)
    # Another target: bound afresh (a new model, no answers of the old one).
    other = target + [0.0, 0.0, 0.1]
    fresh = cache.current_model(other, cfg, METHODS[cfg.method](cfg))
    assert fresh is not model and fresh._nn_compiled is None
