"""Covariance against a Monte Carlo spread, and degeneracy in a corridor."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, Status, register
from icpslam.sim.laser2d import LaserModel, corridor_world, room_world, simulate_scan

# A SICK LMS200-like scanner: 181 beams at 1 deg, 1 cm range noise.
SICK = LaserModel(angle_increment=np.deg2rad(1.0), beams=181, range_max=10.0, range_noise_std=0.01)
POSE_REF = np.array([3.5, 3.0, 0.2])
POSE_CUR = np.array([3.7, 2.9, 0.25])


def test_censi_covariance_matches_monte_carlo() -> None:
    """Censi's closed form (range noise model) within 30 % of the Monte Carlo std on every axis."""
    rng = np.random.default_rng(2024)
    T_true = se2.inverse(se2.from_xytheta(POSE_REF)) @ se2.from_xytheta(POSE_CUR)
    cfg = RegistrationConfig(
        method="point_to_line",
        ordered_target=True,
        max_correspondence_distance=0.3,
        covariance="censi",
        noise_model="range",
        measurement_noise_std=SICK.range_noise_std,
    )
    errors, covs = [], []
    for _ in range(150):
        ref = simulate_scan(room_world(), POSE_REF, SICK, rng).points()
        cur = simulate_scan(room_world(), POSE_CUR, SICK, rng).points()
        init = T_true @ se2.from_xytheta(rng.normal(0, [0.02, 0.02, 0.01]))
        res = register(cur, ref, init=init, config=cfg)
        assert res.valid, res.message
        errors.append(se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source))
        covs.append(res.covariance)
    mc_std = np.asarray(errors).std(axis=0)
    predicted = np.sqrt(np.diag(np.mean(covs, axis=0)))
    ratio = predicted / mc_std
    assert np.all(np.abs(ratio - 1.0) < 0.3), f"predicted/MC std ratio {ratio}"
    C = covs[0]
    np.testing.assert_allclose(C, C.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(C) > 0)


def test_censi_noise_estimate_close_to_true_sigma() -> None:
    """With measurement_noise_std=None, sigma is estimated from the residuals: close to the given-sigma result."""
    rng = np.random.default_rng(5)
    ref = simulate_scan(room_world(), POSE_REF, SICK, rng).points()
    cur = simulate_scan(room_world(), POSE_CUR, SICK, rng).points()
    init = se2.inverse(se2.from_xytheta(POSE_REF)) @ se2.from_xytheta(POSE_CUR)
    cfg = RegistrationConfig(
        method="point_to_line",
        ordered_target=True,
        max_correspondence_distance=0.3,
        covariance="censi",
        noise_model="range",
    )
    known = register(cur, ref, init=init, config=cfg.replace(measurement_noise_std=0.01))
    estimated = register(cur, ref, init=init, config=cfg)
    assert known.covariance is not None and estimated.covariance is not None
    ratio = np.sqrt(np.diag(estimated.covariance) / np.diag(known.covariance))
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio


@pytest.mark.parametrize("method", ["point_to_point", "point_to_line", "point_to_plane", "gicp"])
def test_corridor_is_degenerate_along_its_axis(method: str) -> None:
    rng = np.random.default_rng(11)
    ref = simulate_scan(corridor_world(), [50.0, 1.0, 0.0], SICK, rng).points()
    cur = simulate_scan(corridor_world(), [50.3, 1.05, 0.02], SICK, rng).points()
    cfg = RegistrationConfig(ordered_target=True, max_correspondence_distance=0.5, max_iterations=100)
    res = register(cur, ref, method=method, config=cfg)  # type: ignore[arg-type]
    assert res.status is Status.DEGENERATE and not res.valid
    assert res.degenerate_axes == ("x",)
    assert res.degenerate_directions is not None
    assert abs(res.degenerate_directions[0][0]) > 0.99  # the weak direction is the corridor's axis
    assert res.covariance is not None
    if method in ("point_to_plane", "gicp"):
        # Costs built on PCA normals see the slide: the covariance is far larger along x than across.
        # (Point-to-point's Hessian has 2N translation information in every direction, and PLICP's two-point
        # segment normals are noisy at this beam spacing: for them the degeneracy flag is the signal.)
        assert res.covariance[0, 0] > 100 * res.covariance[1, 1]


@pytest.mark.parametrize("method", ["point_to_point", "point_to_line", "point_to_plane", "gicp"])
def test_room_is_not_degenerate(method: str) -> None:
    rng = np.random.default_rng(12)
    ref = simulate_scan(room_world(), POSE_REF, SICK, rng).points()
    cur = simulate_scan(room_world(), POSE_CUR, SICK, rng).points()
    cfg = RegistrationConfig(ordered_target=True, max_correspondence_distance=0.5, max_iterations=100)
    res = register(cur, ref, method=method, config=cfg)  # type: ignore[arg-type]
    assert res.valid and res.degenerate_axes == ()
    T_true = se2.inverse(se2.from_xytheta(POSE_REF)) @ se2.from_xytheta(POSE_CUR)
    err = se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source)
    assert np.all(np.abs(err) < [0.01, 0.01, np.deg2rad(0.3)]), err
