"""Covariance against a Monte Carlo spread, and degeneracy in a corridor."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.experiments.uncertainty import (
    POSE_CUR,
    POSE_REF,
    DegeneracyRow,
    covariance_monte_carlo,
    degeneracy_table,
    sick_like,
)
from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, Status, register
from icpslam.sim.laser2d import corridor_world, room_world, simulate_scan

# A SICK LMS200-like scanner: 181 beams at 1 deg, 1 cm range noise.
SICK = sick_like(1.0, 0.01)


def test_censi_covariance_matches_monte_carlo() -> None:
    """Censi's closed form (range noise model) within 30 % of the Monte Carlo std on every axis."""
    check = covariance_monte_carlo(SICK, trials=150, rng=np.random.default_rng(2024))
    assert check.valid_fraction == 1.0
    assert np.all(np.abs(np.asarray(check.ratio) - 1.0) < 0.3), f"predicted/MC std ratio {check.ratio}"


def test_covariance_is_symmetric_positive_definite() -> None:
    rng = np.random.default_rng(3)
    ref = simulate_scan(room_world(), POSE_REF, SICK, rng).points()
    cur = simulate_scan(room_world(), POSE_CUR, SICK, rng).points()
    for cov in ("censi", "hessian"):
        cfg = RegistrationConfig(method="point_to_line", ordered_target=True, covariance=cov)  # type: ignore[arg-type]
        C = register(cur, ref, config=cfg).covariance
        assert C is not None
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


@pytest.fixture(scope="module")
def degeneracy_rows() -> dict[tuple[str, str], DegeneracyRow]:
    return {(r.scene, r.method): r for r in degeneracy_table(np.random.default_rng(11))}


@pytest.mark.parametrize("method", ["point_to_point", "point_to_line", "point_to_plane", "gicp"])
def test_corridor_is_degenerate_along_its_axis(
    method: str, degeneracy_rows: dict[tuple[str, str], DegeneracyRow]
) -> None:
    row = degeneracy_rows[("corridor", method)]
    assert row.status == Status.DEGENERATE.value
    assert row.degenerate_axes == ("x",)
    assert row.relative_eigenvalues[0] < 0.05


def test_degenerate_direction_and_covariance() -> None:
    rng = np.random.default_rng(11)
    ref = simulate_scan(corridor_world(), [50.0, 1.0, 0.0], SICK, rng).points()
    cur = simulate_scan(corridor_world(), [50.3, 1.05, 0.02], SICK, rng).points()
    for method in ("point_to_plane", "gicp"):
        cfg = RegistrationConfig(ordered_target=True, max_correspondence_distance=0.5, max_iterations=100)
        res = register(cur, ref, method=method, config=cfg)  # type: ignore[arg-type]
        assert not res.valid and res.degenerate_directions is not None
        assert abs(res.degenerate_directions[0][0]) > 0.99  # the weak direction is the corridor's axis
        # Costs built on PCA normals see the slide: the covariance is far larger along x than across.
        # (Point-to-point's Hessian has 2N translation information in every direction, and PLICP's two-point
        # segment normals are noisy at this beam spacing: for them the degeneracy flag is the signal.)
        assert res.covariance is not None and res.covariance[0, 0] > 100 * res.covariance[1, 1]


@pytest.mark.parametrize("method", ["point_to_point", "point_to_line", "point_to_plane", "gicp"])
def test_room_is_not_degenerate(method: str, degeneracy_rows: dict[tuple[str, str], DegeneracyRow]) -> None:
    row = degeneracy_rows[("room", method)]
    assert row.status == Status.CONVERGED.value and row.degenerate_axes == ()
    assert min(row.relative_eigenvalues) > 0.1
    assert abs(row.error_along_x_m) < 0.01
