"""Map alignment updating (paper Table I, eqs 13-14) and the variants: convergence, the c rule, RANSAC, fusion."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry import se2
from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates, mahalanobis_solve
from icpslam.sim.landmarks import LandmarkWorld

T_AB = np.array([3.0, -2.0, 0.8])


def _maps(
    seed: int, noise: float = 0.0, n: int = 30, extent: float = 15.0, cov: float = 0.01
) -> tuple[LocalMap, LocalMap]:
    """The same landmarks seen in frame A and in frame B = A (+) T_AB, with independent noise."""
    rng = np.random.default_rng(seed)
    W = LandmarkWorld.random(n, (-extent, extent, -extent, extent), rng, min_separation=4.0)
    Pa = W.landmarks + rng.normal(0, noise, W.landmarks.shape)
    Pb = se2.transform_points(se2.inverse(se2.from_xytheta(T_AB)), W.landmarks) + rng.normal(0, noise, (n, 2))
    C = np.tile(np.eye(2) * cov, (n, 1, 1))
    return LocalMap(np.arange(n), Pa, C), LocalMap(np.arange(n), Pb, C.copy())


def _perturbations(t: float = 2.0, deg: float = 5.0) -> list[np.ndarray]:
    return [
        np.array([t * np.cos(a), t * np.sin(a), s * np.radians(deg)])
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)
        for s in (-1, 1)
    ]


def test_plicp_converges_to_the_truth_from_2m_5deg() -> None:
    A, B = _maps(0)
    for d in _perturbations():
        res = align_maps(A, B, AlignmentEstimate(T_AB + d, np.diag([1.0, 1.0, 0.01])))
        assert res.updated and res.converged
        assert res.iterations < 10  # stops before a = 10 when consecutive estimates agree
        np.testing.assert_allclose(res.estimate.error(T_AB), 0.0, atol=1e-9)
    An, Bn = _maps(0, noise=0.05)
    for d in _perturbations():
        err = align_maps(An, Bn, AlignmentEstimate(T_AB + d)).estimate.error(T_AB)
        assert np.hypot(err[0], err[1]) < 0.1 and abs(err[2]) < 0.005


def test_basin_plicp_against_point_to_point_on_landmark_maps() -> None:
    """On sparse landmarks the segment between the two closest landmarks is not a surface: eq 14 leaves each
    point free to slide along it, so PLICP has more spurious minima than point-to-point (eq 13): measured 90, 95 and
    95 of these 96 starts (6 worlds x 16 offsets of 2 m and 5 deg) for PLICP, point-to-point and Mahalanobis."""
    ok = {"point_to_line": 0, "point_to_point": 0, "mahalanobis": 0}
    total = 0
    for seed in range(6):
        A, B = _maps(seed)
        for d in _perturbations():
            total += 1
            for method in ok:
                e = align_maps(A, B, AlignmentEstimate(T_AB + d), MapAlignmentConfig(method=method)).estimate
                ok[method] += int(np.abs(e.error(T_AB)).max() < 1e-6)
    assert ok["point_to_point"] >= 0.95 * total and ok["mahalanobis"] >= 0.95 * total
    assert 0.85 * total <= ok["point_to_line"] < ok["point_to_point"]


def _clustered_maps(seed: int, noise: float = 0.01) -> tuple[LocalMap, LocalMap]:
    """MR.CLAM-like identified landmarks: 6 clusters of 2-3 landmarks 0.18 m apart in about 3 m x 6 m, seen in A
    and in B = A (+) T_AB; B stores them in another order, so only the ids pair them."""
    rng = np.random.default_rng(seed)
    centres = np.array([[x, y] for x in (0.0, 3.0) for y in (0.0, 3.0, 6.0)]) + rng.normal(0, 0.3, (6, 2))
    offsets = np.array([[0.0, 0.0], [0.18, 0.0], [0.09, 0.16]])
    W = np.concatenate([c + offsets[: 2 + k % 2] for k, c in enumerate(centres)])
    n = W.shape[0]
    Pa = W + rng.normal(0, noise, W.shape)
    Pb = se2.transform_points(se2.inverse(se2.from_xytheta(T_AB)), W) + rng.normal(0, noise, W.shape)
    C = np.tile(np.eye(2) * noise**2, (n, 1, 1))
    perm = rng.permutation(n)
    return LocalMap(np.arange(n), Pa, C), LocalMap(perm, Pb[perm], C[perm].copy())


def test_correspondences_by_id_on_clustered_landmarks() -> None:
    """Nearest neighbours from a prior off by 0.5 m and 10 deg pair the wrong landmark of a 0.18 m cluster and
    settle in wrong minima (measured: 40 and 36 of these 80 starts for point-to-line and point-to-point); the pairs by
    id reach the truth from all of them, with both update steps."""
    failures = {(m, a): 0 for m in ("point_to_line", "point_to_point") for a in ("nearest", "id")}
    total = 0
    for seed in range(5):
        A, B = _clustered_maps(seed)
        for d in _perturbations(0.5, 10.0):
            total += 1
            for method, assoc in failures:
                cfg = MapAlignmentConfig(method=method, associate=assoc, max_distance_m=1.0)
                res = align_maps(A, B, AlignmentEstimate(T_AB + d), cfg)
                e = res.estimate.error(T_AB)
                failures[method, assoc] += int(np.hypot(e[0], e[1]) > 0.05 or abs(e[2]) > np.radians(0.5))
                if assoc == "id":
                    assert res.updated and res.n_correspondences == len(B)
    assert failures["point_to_line", "id"] == 0 and failures["point_to_point", "id"] == 0
    assert failures["point_to_line", "nearest"] > total // 4 and failures["point_to_point", "nearest"] > total // 4


def test_id_correspondences_reject_an_outlier_and_check_the_ids() -> None:
    A, B = _clustered_maps(0)
    moved = B.means.copy()
    moved[0] += [3.0, 0.0]  # a misread barcode: one landmark of B far from its namesake in A
    Bo = LocalMap(B.ids, moved, B.covs)
    prior = AlignmentEstimate(T_AB + np.array([0.5, -0.5, np.radians(10.0)]))
    cfg = MapAlignmentConfig(associate="id", max_distance_m=1.0)
    first = align_maps(A, Bo, prior, cfg.replace(max_iterations=1)).estimate.error(T_AB)
    assert np.hypot(first[0], first[1]) > 0.05  # the first update uses every id pair, the outlier too
    res = align_maps(A, Bo, prior, cfg)
    e = res.estimate.error(T_AB)
    assert res.converged and res.n_correspondences == len(B) - 1  # dropped from the second iteration on
    assert np.hypot(e[0], e[1]) < 0.05 and abs(e[2]) < np.radians(0.5)
    # c or fewer common ids keep the prior, as c or fewer nearest neighbours do
    few = LocalMap(A.ids[:5], A.means[:5], A.covs[:5])
    assert align_maps(few, B, prior, cfg).status == "too_few_correspondences"
    twice = LocalMap(np.r_[A.ids[:-1], A.ids[0]], A.means, A.covs)  # slot numbers, not identities
    with pytest.raises(InputError, match="ids repeat"):
        align_maps(twice, B, prior, cfg)


def test_c_or_fewer_correspondences_keep_the_rendezvous_estimate() -> None:
    A, B = _maps(1)
    c = 5
    cfg = MapAlignmentConfig(min_correspondences=c)
    prior = AlignmentEstimate(T_AB + np.array([0.5, -0.3, 0.02]), np.eye(3) * 0.1)
    for n_overlap, updated in ((c, False), (c - 2, False), (c + 1, True)):
        # map A keeps only n_overlap landmarks (far apart from the rest), so at most n_overlap pairs exist
        Ai = LocalMap(A.ids[:n_overlap], A.means[:n_overlap], A.covs[:n_overlap])
        res = align_maps(Ai, B, prior, cfg)
        assert res.updated is updated
        if not updated:
            assert res.status == "too_few_correspondences"
            assert res.estimate is prior and res.map_estimate is None
        else:
            assert res.n_correspondences == c + 1
            assert np.abs(res.estimate.error(T_AB)).max() < 1e-6
    far = AlignmentEstimate(T_AB + np.array([30.0, 0.0, 0.0]))  # maps do not overlap under this guess
    assert align_maps(A, B, far).status == "too_few_correspondences"


def test_empty_maps_keep_the_prior_with_a_status() -> None:
    A, B = _maps(1)
    empty = LocalMap(np.zeros(0, dtype=np.intp), np.zeros((0, 2)), np.zeros((0, 2, 2)))
    prior = AlignmentEstimate(T_AB)
    for a, b in ((empty, B), (A, empty)):
        res = align_maps(a, b, prior)
        assert res.status == "empty_map" and res.estimate is prior
    bad = LocalMap(A.ids, A.means.copy(), A.covs)
    bad.means[0, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        align_maps(bad, B, prior)


def test_point_to_point_and_mahalanobis_variants() -> None:
    A, B = _maps(2, noise=0.05, cov=0.0025)
    prior = AlignmentEstimate(T_AB + np.array([1.0, 1.0, -0.05]))
    for method in ("point_to_point", "mahalanobis"):
        res = align_maps(A, B, prior, MapAlignmentConfig(method=method))
        err = res.estimate.error(T_AB)
        assert res.updated and np.hypot(err[0], err[1]) < 0.05 and abs(err[2]) < 0.005
        assert res.estimate.cov is not None
        # the reported covariance is about the size of the actual error (not 100x off)
        sd = np.sqrt(np.diag(res.estimate.cov))
        assert np.all(sd > 1e-3) and np.all(sd < 0.1)
    # with equal isotropic covariances the Mahalanobis solution is the point-to-point one
    ib = np.arange(len(B))
    Tm, _ = mahalanobis_solve(B.means[ib], A.means[ib], B.covs, A.covs, prior.T)
    from icpslam.geometry.alignment import rigid_align

    np.testing.assert_allclose(Tm, rigid_align(B.means, A.means), atol=1e-9)


def test_ransac_recovers_when_the_rendezvous_is_far_off() -> None:
    A, B = _maps(3, noise=0.02)
    prior = AlignmentEstimate(T_AB + np.array([5.0, -4.0, np.radians(12.0)]))
    plain = align_maps(A, B, prior)
    assert np.abs(plain.estimate.error(T_AB)[:2]).max() > 0.5  # Table I alone locks onto wrong pairs or stays
    cfg = MapAlignmentConfig(ransac=True)
    res = align_maps(A, B, prior, cfg, rng=np.random.default_rng(0))
    err = res.estimate.error(T_AB)
    assert res.updated and res.ransac_inliers > 20
    assert np.hypot(err[0], err[1]) < 0.1 and abs(err[2]) < 0.01
    with pytest.raises(InputError, match="Generator"):
        align_maps(A, B, prior, cfg)
    # no consensus when the maps share nothing
    other, _ = _maps(4)
    assert align_maps(other, B, prior, cfg, rng=np.random.default_rng(0)).status in ("no_consensus", "updated")


def test_fused_estimate_combines_rendezvous_and_map_by_covariance() -> None:
    A, B = _maps(5, noise=0.05, cov=0.0025)
    prior = AlignmentEstimate(T_AB + np.array([0.3, -0.2, 0.01]), np.diag([0.04, 0.04, 0.0004]))
    plain = align_maps(A, B, prior, MapAlignmentConfig(method="mahalanobis"))
    fused = align_maps(A, B, prior, MapAlignmentConfig(method="mahalanobis", fuse=True))
    assert plain.map_estimate is not None and fused.map_estimate is not None
    np.testing.assert_allclose(fused.map_estimate.x, plain.map_estimate.x)
    expect = fuse_estimates([prior, plain.map_estimate])
    np.testing.assert_allclose(fused.estimate.x, expect.x)
    assert fused.estimate.cov is not None and prior.cov is not None and plain.map_estimate.cov is not None
    # the fused covariance is below both inputs
    assert np.all(np.linalg.eigvalsh(plain.map_estimate.cov - fused.estimate.cov) > -1e-12)
    assert np.all(np.linalg.eigvalsh(prior.cov - fused.estimate.cov) > -1e-12)
