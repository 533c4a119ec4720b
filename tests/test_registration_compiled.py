"""The compiled PLICP iteration gives the registrations of the NumPy one (same steps, same stopping rules)."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, register
from icpslam.registration import plicp_compiled as pc
from icpslam.registration.correspondences import TargetModel
from icpslam.sim.laser2d import corridor_world, laser_preset, room_world, simulate_scan


def _pairs(
    world: np.ndarray, n: int, seed: int, box: tuple[float, float, float, float] = (2.0, 1.5, 6.0, 4.5)
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Scan pairs (current, reference, initial guess) from poses in ``box`` (x0, y0, x1, y1) of ``world``."""
    rng = np.random.default_rng(seed)
    laser = laser_preset("sick_lms200", range_max=10.0)
    out = []
    for _ in range(n):
        ref_pose = np.array([rng.uniform(box[0], box[2]), rng.uniform(box[1], box[3]), rng.uniform(-np.pi, np.pi)])
        cur_pose = se2.compose_one(ref_pose, np.r_[rng.normal(0, 0.15, 2), rng.normal(0, 0.05)])
        ref = simulate_scan(world, ref_pose, laser, rng).points()
        cur = simulate_scan(world, cur_pose, laser, rng).points()
        T_true = se2.from_xytheta(se2.relative_one(ref_pose, cur_pose))
        init = T_true @ se2.from_xytheta(np.r_[rng.normal(0, 0.08, 2), rng.normal(0, 0.04)])
        out.append((cur, ref, init))
    return out


@pytest.mark.parametrize(
    ("kernel", "world"),
    [("none", "room"), ("cauchy", "room"), ("huber", "room"), ("tukey", "room"), ("cauchy", "corridor")],
)
def test_compiled_matches_numpy(kernel: str, world: str) -> None:
    segments = room_world() if world == "room" else corridor_world(40.0, 2.0)
    box = (2.0, 1.5, 6.0, 4.5) if world == "room" else (10.0, 0.7, 30.0, 1.3)
    cfg = RegistrationConfig(
        method="point_to_line",
        ordered_target=True,
        max_correspondence_distance=0.3,
        kernel=kernel,  # type: ignore[arg-type]
        kernel_scale=0.05,
        max_iterations=40,
    )
    assert pc.supported(cfg, 2) and not pc.supported(cfg.replace(compiled=False), 2)
    for cur, ref, init in _pairs(segments, 25, 7, box):
        a = register(cur, ref, init=init, config=cfg)
        b = register(cur, ref, init=init, config=cfg.replace(compiled=False))
        assert a.status == b.status and a.iterations == b.iterations and a.message == b.message
        np.testing.assert_allclose(a.T_target_source, b.T_target_source, atol=1e-10)
        assert a.n_correspondences == b.n_correspondences
        assert a.fitness == b.fitness
        assert a.inlier_rmse == pytest.approx(b.inlier_rmse, rel=1e-9, abs=1e-15, nan_ok=True)
        assert a.degenerate_axes == b.degenerate_axes
        assert (a.covariance is None) == (b.covariance is None)  # None: the registration failed
        if a.covariance is not None and b.covariance is not None:
            np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-7, atol=1e-18, equal_nan=True)
            np.testing.assert_allclose(a.hessian_eigenvalues, b.hessian_eigenvalues, atol=1e-9)


def test_compiled_too_few_pairs_and_unsupported_configs() -> None:
    cur, ref, init = _pairs(room_world(), 1, seed=3)[0]
    cfg = RegistrationConfig(method="point_to_line", ordered_target=True, max_correspondence_distance=0.3)
    far = init @ se2.from_xytheta(np.array([30.0, 0.0, 0.0]))
    a = register(cur, ref, init=far, config=cfg)
    b = register(cur, ref, init=far, config=cfg.replace(compiled=False))
    assert a.status == b.status and a.message == b.message and not a.valid
    # configurations the compiled loop does not cover run the NumPy path
    for other in (
        cfg.replace(ordered_target=False),
        cfg.replace(trim_fraction=0.9),
        cfg.replace(reject_duplicates=True),
        cfg.replace(pyramid_voxel_sizes=(0.2,)),
        cfg.replace(method="point_to_point"),
    ):
        assert not pc.supported(other, 2)
    assert not pc.supported(cfg, 3)


def test_knn_normals_match_the_tree() -> None:
    rng = np.random.default_rng(1)
    P = simulate_scan(room_world(), np.array([3.0, 2.5, 0.3]), laser_preset("sick_lms200"), rng).points()
    rows = np.arange(P.shape[0])
    a = pc.knn_normals(np.ascontiguousarray(P), rows.astype(np.int64), 10)
    b = TargetModel(P).normals_at(rows)
    np.testing.assert_allclose(np.abs(np.sum(a * b, axis=1)), 1.0, atol=1e-9)
