"""The calibrated joint covariance of (rendezvous, map alignment) from particles, and the correlated fusion."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry import se2
from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
from icpslam.multirobot.calibration import (
    ParticleSample,
    cross_validated_fusion,
    fuse_correlated,
    joint_covariance,
    procrustes,
)
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates
from icpslam.multirobot.rendezvous import rendezvous_transform, simulate_measurement
from icpslam.sim.landmarks import LandmarkWorld

T_AB = np.array([12.0, -5.0, 2.2])
DRIFT_STD = np.array([0.3, 0.3, 0.02])  # each robot's common drift of pose and map (m, m, rad)
WITHIN = 1e-4  # what each particle is still unsure of (m^2, rad^2)
SIGMA_R, SIGMA_PHI = 0.1, np.radians(1.0)


def _drifted(rng: np.random.Generator, pose: np.ndarray, lm: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """n draws of (pose, landmarks) moved by a common SE(2) drift, plus independent within-noise."""
    D = se2.from_xytheta(rng.normal(0.0, DRIFT_STD, (n, 3)))
    P = np.einsum("nij,lj->nli", D[:, :2, :2], lm) + D[:, None, :2, 2]
    poses = np.stack([se2.to_xytheta(d @ se2.from_xytheta(pose)) for d in D])
    P = P + rng.normal(0.0, np.sqrt(WITHIN), P.shape)
    poses = poses + rng.normal(0.0, np.sqrt(WITHIN), poses.shape)
    return poses, P


def _sample(poses: np.ndarray, lm: np.ndarray) -> ParticleSample:
    n, L = lm.shape[:2]
    return ParticleSample(
        np.full(n, 1.0 / n), poses, np.eye(3) * WITHIN, np.arange(L), lm, np.ones((n, L), dtype=bool),
        np.tile(np.eye(2) * WITHIN, (L, 1, 1)),
    )  # fmt: skip


def test_joint_covariance_from_particles_matches_monte_carlo() -> None:
    rng = np.random.default_rng(3)
    world = LandmarkWorld.random(25, (-15.0, 15.0, -15.0, 15.0), rng, min_separation=3.0).landmarks
    lm_b = se2.transform_points(se2.inverse(se2.from_xytheta(T_AB)), world)
    pa_true = np.array([4.0, 2.0, 0.3])  # a in A (= world), b in B; 6 m apart
    pb_world = np.array([9.0, 5.0, -2.0])
    pb_true = se2.to_xytheta(se2.inverse(se2.from_xytheta(T_AB)) @ se2.from_xytheta(pb_world))
    # Monte Carlo: M independent realisations of both robots' drifted estimates and of the measurement
    M = 3000
    pa, A = _drifted(rng, pa_true, world, M)
    pb, B = _drifted(rng, pb_true, lm_b, M)
    er, em = np.empty((M, 3)), procrustes(B, A) - T_AB
    for k in range(M):
        meas = simulate_measurement(pa_true, pb_world, SIGMA_R, SIGMA_PHI, rng)
        er[k] = rendezvous_transform(pa[k], pb[k], meas).error(T_AB)
    em[:, 2] = se2.wrap_angle(em[:, 2])
    E = np.hstack([er, em])
    empirical = np.cov(E.T)
    # prediction from one realisation's particle sets (the posterior: the same drift law around the estimate)
    pa_p, A_p = _drifted(rng, pa[0], A[0], 4000)
    pb_p, B_p = _drifted(rng, pb[0], B[0], 4000)
    map_a = LocalMap(np.arange(25), A_p.mean(axis=0), np.tile(np.eye(2) * WITHIN, (25, 1, 1)))
    map_b = LocalMap(np.arange(25), B_p.mean(axis=0), np.tile(np.eye(2) * WITHIN, (25, 1, 1)))
    meas = simulate_measurement(pa_true, pb_world, SIGMA_R, SIGMA_PHI, rng)
    prior = rendezvous_transform(pa[0], pb[0], meas)
    res = align_maps(map_a, map_b, prior, MapAlignmentConfig(method="point_to_point"))
    assert res.updated and res.matched is not None and res.matched[0].size == 25
    C = joint_covariance(prior, meas, pa[0], pb[0], map_a, map_b, res, _sample(pa_p, A_p), _sample(pb_p, B_p))
    sd_pred, sd_mc = np.sqrt(np.diag(C)), np.sqrt(np.diag(empirical))
    np.testing.assert_allclose(sd_pred, sd_mc, rtol=0.1)
    corr = lambda S: S / np.outer(np.sqrt(np.diag(S)), np.sqrt(np.diag(S)))  # noqa: E731
    np.testing.assert_allclose(corr(C)[:3, 3:], corr(empirical)[:3, 3:], atol=0.08)
    # the two estimates are strongly correlated through the common drift (here theta: > 0.5)
    assert corr(empirical)[2, 5] > 0.5
    # what the independent-landmark covariance of the alignment claims instead: far too small
    ind = res.map_estimate.cov if res.map_estimate is not None else None
    assert ind is not None and np.all(np.sqrt(np.diag(ind)) < 0.3 * sd_mc[3:])


def test_correlated_fusion_reduces_to_information_weighting_when_independent() -> None:
    rng = np.random.default_rng(0)
    Cr = np.diag([0.5, 0.3, 0.01])
    Cm = np.diag([0.2, 0.4, 0.002]) + 0.01
    xr, xm = rng.normal(size=3) * 0.1, rng.normal(size=3) * 0.1
    C = np.zeros((6, 6))
    C[:3, :3], C[3:, 3:] = Cr, Cm
    f = fuse_correlated(xr, xm, C)
    g = fuse_estimates([AlignmentEstimate(xr, Cr), AlignmentEstimate(xm, Cm)])
    assert g.cov is not None and f.cov is not None
    np.testing.assert_allclose(f.x, g.x, atol=1e-12)
    np.testing.assert_allclose(f.cov, g.cov, atol=1e-12)
    # fully shared error: the second estimate adds nothing, the first is kept
    same = np.block([[Cr, Cr], [Cr, Cr + np.diag([0.1, 0.1, 0.001])]])
    np.testing.assert_allclose(fuse_correlated(xr, xm, same).x, xr, atol=1e-9)


def test_cross_validated_fusion_gains_only_what_independent_errors_allow() -> None:
    rng = np.random.default_rng(1)
    n = 4000
    er, em = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    fused = cross_validated_fusion(er, em)
    # two independent estimates of equal variance: the mean, error std 1/sqrt(2)
    np.testing.assert_allclose(fused.std(axis=0), np.full(3, np.sqrt(0.5)), rtol=0.05)
    common = rng.normal(size=(n, 3))
    shared = cross_validated_fusion(common + 0.1 * er, common + 0.1 * em)
    assert np.all(np.abs(shared).mean(axis=0) > 0.95 * np.abs(common).mean(axis=0))  # the common part stays
    with pytest.raises(InputError, match="must both be"):
        cross_validated_fusion(er, em[:, :2])
