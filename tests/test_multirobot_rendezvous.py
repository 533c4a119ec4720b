"""Rendezvous (paper eqs 9-12): exact transform, Jacobian, covariance against Monte Carlo, pairing in time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.geometry import se2
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates
from icpslam.multirobot.rendezvous import (
    RendezvousMeasurement,
    line_of_sight,
    mutually_visible,
    one_way_alignment,
    pair_measurements,
    rendezvous_jacobian,
    rendezvous_transform,
    sighting_point,
    simulate_measurement,
)

PAPER_T = np.array([74.555, -76.090, 2.618])


def _scene(rng: np.random.Generator, T_A_B: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """World-frame poses of both robots and both start frames (A at a random pose, B = A (+) T_A_B)."""
    start_a = np.array([rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-np.pi, np.pi)])
    start_b = se2.compose_poses(start_a, T_A_B)
    wa = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-np.pi, np.pi)])
    wb = np.array([rng.uniform(-40, 40), rng.uniform(-40, 40), rng.uniform(-np.pi, np.pi)])
    return start_a, start_b, wa, wb


def _exact(wa: np.ndarray, wb: np.ndarray, sr: float = 0.1, sp: float = 0.01) -> RendezvousMeasurement:
    r1, p1, r2, p2 = line_of_sight(wa, wb)
    return RendezvousMeasurement(r1, p1, r2, p2, sr, sp, sr, sp)


def test_noise_free_rendezvous_gives_the_exact_transform() -> None:
    rng = np.random.default_rng(0)
    for T_true in [
        PAPER_T,
        *[np.array([rng.uniform(-80, 80), rng.uniform(-80, 80), rng.uniform(-3, 3)]) for _ in range(20)],
    ]:
        start_a, start_b, wa, wb = _scene(rng, T_true)
        pa, pb = se2.relative_pose(start_a, wa), se2.relative_pose(start_b, wb)
        est = rendezvous_transform(pa, pb, _exact(wa, wb))
        np.testing.assert_allclose(est.error(T_true), 0.0, atol=1e-9)
        # and the transform maps b's pose in B onto b's pose in A
        np.testing.assert_allclose(
            se2.from_xytheta(se2.relative_pose(start_a, wb)), est.T @ se2.from_xytheta(pb), atol=1e-9
        )


def test_combined_range_weights_by_variance() -> None:
    m = RendezvousMeasurement(10.0, 0.1, 10.6, -0.2, 0.1, 0.01, 0.2, 0.01)
    r, var, w = m.combined_range()
    assert w == pytest.approx(0.8)  # 0.2^2 / (0.1^2 + 0.2^2)
    assert r == pytest.approx(0.8 * 10.0 + 0.2 * 10.6)
    assert var == pytest.approx(1.0 / (1 / 0.01 + 1 / 0.04))
    r_eq, _, w_eq = RendezvousMeasurement(10.0, 0.1, 10.6, -0.2, 0.1, 0.01, 0.1, 0.01).combined_range()
    assert w_eq == 0.5 and r_eq == pytest.approx(10.3)


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(1)
    start_a, start_b, wa, wb = _scene(rng, PAPER_T)
    pa, pb = se2.relative_pose(start_a, wa), se2.relative_pose(start_b, wb)
    m = _exact(wa, wb, 0.1, 0.02)
    u = np.r_[pa, pb, m.r_ab, m.phi_ab, m.r_ba, m.phi_ba]

    def f(v: np.ndarray) -> np.ndarray:
        mm = RendezvousMeasurement(v[6], v[7], v[8], v[9], 0.1, 0.02, 0.1, 0.02)
        return rendezvous_transform(v[:3], v[3:6], mm).x

    J = rendezvous_jacobian(pa, pb, m)
    h = 1e-6
    Jn = np.column_stack([(f(u + h * e) - f(u - h * e)) / (2 * h) for e in np.eye(10)])
    np.testing.assert_allclose(J, Jn, atol=1e-6)


def test_covariance_matches_monte_carlo() -> None:
    rng = np.random.default_rng(2)
    start_a, start_b, wa, wb = _scene(rng, PAPER_T)
    pa, pb = se2.relative_pose(start_a, wa), se2.relative_pose(start_b, wb)
    Pa = np.diag([0.2, 0.1, 0.002])
    Pb = np.array([[0.15, 0.03, 0.0], [0.03, 0.25, 0.001], [0.0, 0.001, 0.003]])
    sr, sp = 0.1, math.radians(1.0)
    pred = rendezvous_transform(pa, pb, _exact(wa, wb, sr, sp), Pa, Pb)
    assert pred.cov is not None
    La, Lb = np.linalg.cholesky(Pa), np.linalg.cholesky(Pb)
    errs = []
    for _ in range(4000):
        m = simulate_measurement(wa, wb, sr, sp, rng)
        est = rendezvous_transform(pa + La @ rng.standard_normal(3), pb + Lb @ rng.standard_normal(3), m)
        errs.append(est.error(pred.x))
    mc = np.cov(np.array(errs).T)
    np.testing.assert_allclose(np.sqrt(np.diag(mc)), np.sqrt(np.diag(pred.cov)), rtol=0.1)


def test_bad_measurements_and_poses_raise_input_error() -> None:
    with pytest.raises(InputError, match="not finite"):
        RendezvousMeasurement(float("nan"), 0.0, 1.0, 0.0, 0.1, 0.01, 0.1, 0.01)
    with pytest.raises(InputError, match=">= 0"):
        RendezvousMeasurement(-1.0, 0.0, 1.0, 0.0, 0.1, 0.01, 0.1, 0.01)
    with pytest.raises(InputError, match="noise"):
        RendezvousMeasurement(1.0, 0.0, 1.0, 0.0, -0.1, 0.01, 0.1, 0.01)
    m = RendezvousMeasurement(1.0, 0.0, 1.0, 0.0, 0.1, 0.01, 0.1, 0.01)
    with pytest.raises(InputError, match="pose_a"):
        rendezvous_transform([0.0, np.inf, 0.0], [0.0, 0.0, 0.0], m)
    with pytest.raises(InputError, match="covariance of pose_b"):
        rendezvous_transform([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], m, None, np.eye(2))


def test_pairing_in_time_reports_measurements_without_partner() -> None:
    t_ab = [1.0, 2.0, 3.05, 10.0]
    t_ba = [0.9, 3.0, 3.1, 7.0]
    p = pair_measurements(t_ab, t_ba, 0.2)
    assert [(i, j) for i, j, _ in p.pairs] == [(0, 0), (2, 1)]  # each used once, closest first
    assert p.unpaired_ab == (1, 3)
    assert p.unpaired_ba == (2, 3)
    assert pair_measurements([], [1.0], 1.0).unpaired_ba == (0,)
    with pytest.raises(InputError, match="tolerance"):
        pair_measurements([1.0], [1.0], -1.0)
    with pytest.raises(InputError, match="finite"):
        pair_measurements([np.nan], [1.0], 1.0)


def test_mutual_visibility_needs_both_robots_in_each_others_field_of_view() -> None:
    a = np.array([0.0, 0.0, 0.0])
    facing = np.array([10.0, 0.0, np.pi])
    away = np.array([10.0, 0.0, 0.0])
    assert mutually_visible(a, facing, 30.0, np.pi)
    assert not mutually_visible(a, away, 30.0, np.pi)  # b sees a behind it
    assert not mutually_visible(a, facing, 5.0, np.pi)  # out of range
    assert mutually_visible(a, away, 30.0, 2 * np.pi)


def test_one_way_sightings_give_the_transform() -> None:
    rng = np.random.default_rng(3)
    T_true = np.array([3.0, -2.0, 0.7])
    start_a = np.array([1.0, 2.0, 0.3])
    start_b = se2.compose_poses(start_a, T_true)
    pts_a, pts_b = [], []
    for _ in range(6):  # a sees b at several places: b's position known in A (sighting) and in B (its pose)
        wa = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3)])
        wb = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-3, 3)])
        r, phi, _, _ = line_of_sight(wa, wb)
        pts_a.append(sighting_point(se2.relative_pose(start_a, wa), r, phi))
        pts_b.append(se2.relative_pose(start_b, wb)[:2])
    est = one_way_alignment(pts_a, pts_b)
    np.testing.assert_allclose(est.error(T_true), 0.0, atol=1e-9)
    covs = np.tile(np.eye(2) * 0.01, (6, 1, 1))
    est2 = one_way_alignment(pts_a, pts_b, covs, covs)
    np.testing.assert_allclose(est2.error(T_true), 0.0, atol=1e-9)
    assert est2.cov is not None and np.all(np.linalg.eigvalsh(est2.cov) > 0)
    with pytest.raises(DegenerateGeometryError, match="cannot fix the rotation"):
        one_way_alignment(pts_a[:1], pts_b[:1])


def test_fusion_is_information_weighted() -> None:
    a = AlignmentEstimate(np.array([1.0, 0.0, 0.1]), np.diag([1.0, 1.0, 0.01]))
    b = AlignmentEstimate(np.array([2.0, 1.0, 0.2]), np.diag([3.0, 1.0, 0.01]))
    f = fuse_estimates([a, b])
    np.testing.assert_allclose(f.x, [1.25, 0.5, 0.15])
    assert f.cov is not None
    np.testing.assert_allclose(np.diag(f.cov), [0.75, 0.5, 0.005])
    # angles are fused across the +-pi cut
    c = AlignmentEstimate(np.array([0.0, 0.0, np.pi - 0.1]), np.eye(3))
    d = AlignmentEstimate(np.array([0.0, 0.0, -np.pi + 0.1]), np.eye(3))
    assert abs(se2.wrap_angle(fuse_estimates([c, d]).x[2] - np.pi)) < 1e-12
    with pytest.raises(InputError):
        fuse_estimates([])
