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
