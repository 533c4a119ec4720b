"""The compiled PLICP loop (registration.compiled.plicp_loop, ordered 2D targets) gives the registrations of the
loop in Python over the same compiled kernels (to rounding), and those of the NumPy reference backend."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, icp, register
from icpslam.registration.icp import METHODS, TargetCache, _loop_compiled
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


def _stepwise(cur: np.ndarray, ref: np.ndarray, init: np.ndarray, cfg: RegistrationConfig) -> icp.Registration:
    """The same registration with the loop in Python (icp._iterate) over the compiled kernels."""
    return icp._register(METHODS[cfg.method](cfg), cur, ref, init, TargetCache(copy_target=False))


@pytest.mark.parametrize(
    ("kernel", "world"),
    [("none", "room"), ("cauchy", "room"), ("huber", "room"), ("tukey", "room"), ("cauchy", "corridor")],
)
def test_compiled_loop_matches_the_python_loop_and_numpy(kernel: str, world: str) -> None:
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
    numpy = cfg.replace(backend="numpy")
    assert _loop_compiled(cfg, 2) and not _loop_compiled(numpy, 2)
    for cur, ref, init in _pairs(segments, 25, 7, box):
        a = register(cur, ref, init=init, config=cfg)
        s = _stepwise(cur, ref, init, cfg)
        assert (a.status, a.iterations, a.message, a.n_correspondences) == (s.status, s.iterations, s.message,
                                                                            s.n_correspondences)  # fmt: skip
        # the same kernels; the scan is transformed in scalars instead of one matmul (rounding only)
        np.testing.assert_allclose(a.T_target_source, s.T_target_source, rtol=0, atol=1e-12)
        b = register(cur, ref, init=init, config=numpy)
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


def test_compiled_loop_too_few_pairs_and_unsupported_configs() -> None:
    cur, ref, init = _pairs(room_world(), 1, seed=3)[0]
    cfg = RegistrationConfig(method="point_to_line", ordered_target=True, max_correspondence_distance=0.3)
    far = init @ se2.from_xytheta(np.array([30.0, 0.0, 0.0]))
    a = register(cur, ref, init=far, config=cfg)
    b = register(cur, ref, init=far, config=cfg.replace(backend="numpy"))
    assert a.status == b.status and a.message == b.message and not a.valid
    # configurations the compiled loop does not cover run icp._iterate
    for other in (
        cfg.replace(ordered_target=False),
        cfg.replace(trim_fraction=0.9),
        cfg.replace(reject_duplicates=True),
        cfg.replace(pyramid_voxel_sizes=(0.2,)),
        cfg.replace(method="point_to_point"),
    ):
        assert not _loop_compiled(other, 2)
    assert not _loop_compiled(cfg, 3)
