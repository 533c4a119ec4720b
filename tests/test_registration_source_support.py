"""GICP's source covariances over the denser cloud a subsampled source was drawn from (``source_support``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.kitti import KittiSequence
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.registration import RegistrationConfig, SourceSupport, register
from icpslam.spatial import voxel_downsample, voxel_indices

T_TRUE = se3.from_rt(se3.rpy_to_matrix(0.01, -0.02, 0.03), [0.12, -0.08, 0.05])  # T_target_source


def _scene(rng: np.random.Generator) -> np.ndarray:
    """A dense room corner with a pillar: the floor, two walls, a cylinder (6 DOF constrained), 1 cm noise."""
    n = 6000
    floor = np.column_stack([rng.uniform(0, 8, n), rng.uniform(0, 8, n), np.zeros(n)])
    wall_x = np.column_stack([np.zeros(n), rng.uniform(0, 8, n), rng.uniform(0, 3, n)])
    wall_y = np.column_stack([rng.uniform(0, 8, n), np.zeros(n), rng.uniform(0, 3, n)])
    ang = rng.uniform(0, 2 * np.pi, n // 2)
    pillar = np.column_stack([4 + 0.4 * np.cos(ang), 4 + 0.4 * np.sin(ang), rng.uniform(0, 3, n // 2)])
    P = np.vstack([floor, wall_x, wall_y, pillar])
    return P + rng.normal(0.0, 0.01, P.shape)


@pytest.fixture(scope="module")
def clouds() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(target, dense source, rows of a sparse subset): the source a second noisy view of the same scene."""
    rng = np.random.default_rng(7)
    target = _scene(rng)
    dense = se3.transform_points(se3.inverse(T_TRUE), _scene(rng))
    rows = np.sort(rng.choice(dense.shape[0], size=dense.shape[0] // 40, replace=False))
    return target, dense, rows


def _cfg(backend: str = "numba") -> RegistrationConfig:
    return RegistrationConfig(
        method="gicp",
        max_correspondence_distance=0.5,
        max_iterations=60,
        backend=backend,
    )


def _error(T: np.ndarray) -> float:
    return float(np.linalg.norm((se3.inverse(T_TRUE) @ T)[:3, 3]))


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_support_of_the_source_itself_changes_nothing(clouds: tuple, backend: str) -> None:
    target, dense, rows = clouds
    src = dense[rows]
    plain = register(src, target, config=_cfg(backend))
    same = register(src, target, config=_cfg(backend), source_support=SourceSupport(src, np.arange(src.shape[0])))
    np.testing.assert_array_equal(plain.T_target_source, same.T_target_source)


@pytest.mark.data
@pytest.mark.parametrize("seq", ["01", "03", "05"])
def test_covariances_from_the_kept_cloud_help_a_sparse_source_on_kitti(shared_data: Path, seq: str) -> None:
    # MIM_SLAM's clouds: the scan kept at 0.5 m, one point per 1.5 m voxel of it registered. Among that subset a
    # point's 10 nearest neighbours lie metres apart (across kerbs, poles, corners); among the kept cloud they
    # describe the surface it lies on. Measured (mean translation error of the 9 consecutive pairs, m): 01 0.0485
    # -> 0.0449, 03 0.0317 -> 0.0280, 05 0.0139 -> 0.0112.
    ks = KittiSequence(shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq)
    assert ks.ground_truth is not None
    cfg = RegistrationConfig(method="gicp", max_correspondence_distance=1.0, kernel="geman_mcclure", kernel_scale=1 / 3)
    plain: list[float] = []
    supported: list[float] = []
    for k in range(len(ks) - 1):
        target = voxel_downsample(ks[k].points.astype(float), 0.5)
        cloud = voxel_downsample(ks[k + 1].points.astype(float), 0.5)
        rows, _ = voxel_indices(cloud, 1.5)
        T_true = se3.inverse(ks.ground_truth[k]) @ ks.ground_truth[k + 1]
        for out, support in ((plain, None), (supported, SourceSupport(cloud, rows))):
            T = register(cloud[rows], target, config=cfg, source_support=support).T_target_source
            out.append(float(np.linalg.norm((se3.inverse(T_true) @ T)[:3, 3])))
    assert np.mean(supported) < np.mean(plain)


def test_backends_agree_with_a_support(clouds: tuple) -> None:
    target, dense, rows = clouds
    support = SourceSupport(dense, rows)
    a = register(dense[rows], target, config=_cfg("numba"), source_support=support)
    b = register(dense[rows], target, config=_cfg("numpy"), source_support=support)
    np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-6)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda d, r: SourceSupport(d, r[:-1]), "source rows"),
        (lambda d, r: SourceSupport(d[:, :2], r), "source rows"),
        (lambda d, r: SourceSupport(d, r.astype(float)), "source rows"),
        (lambda d, r: SourceSupport(d, np.where(r == r[0], d.shape[0], r)), "must be the source points"),
        (lambda d, r: SourceSupport(d + 1e-3, r), "must be the source points"),
        (lambda d, r: SourceSupport(np.vstack([d, [[np.nan] * 3]]), r), "NaN"),
    ],
)
def test_a_support_that_does_not_hold_the_source_is_refused(clouds: tuple, make: object, match: str) -> None:
    target, dense, rows = clouds
    with pytest.raises(InputError, match=match):
        register(dense[rows], target, config=_cfg(), source_support=make(dense, rows))  # type: ignore[operator]
