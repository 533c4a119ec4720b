"""FastSLAM 1.0 / 2.0: models, weights, resampling, the weighted map (eqs 5-8), accuracy and consistency."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from icpslam.errors import ConfigError, InputError
from icpslam.fastslam import (
    BicycleModel,
    FastSLAM,
    FastSLAMConfig,
    ParticleSet,
    UnicycleModel,
    run_fastslam,
    systematic_resample,
    weighted_map,
    weighted_pose,
)
from icpslam.fastslam.evaluate import (
    map_errors,
    map_errors_unknown,
    nees_band,
    path_errors,
    pose_nees,
    to_local,
    to_world,
)
from icpslam.fastslam.models import (
    inverse_observation,
    observation_jacobians,
    observe,
    propagate,
    propagate_covariance,
)
from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.geometry.se2 import wrap_angle
from icpslam.sim.landmarks import LandmarkWorld, SimConfig, simulate


@pytest.fixture
def webmap(shared_data: Path) -> LandmarkWorld:
    return LandmarkWorld.from_file(shared_data / "multirobot" / "bailey_webmap" / "example_webmap.mat")


def _run(log, fs_cfg, sim_cfg, seed):  # type: ignore[no-untyped-def]
    return run_fastslam(
        log,
        fs_cfg,
        bicycle_model(sim_cfg),
        sim_cfg.sigma_range_m,
        sim_cfg.sigma_bearing_rad,
        np.random.default_rng(seed),
    )


# ----------------------------------------------------------------------------------------------- models
@pytest.mark.parametrize("model", [BicycleModel(), UnicycleModel(0.1, 0.2)])
def test_block_prediction_equals_stepwise_ekf(model, rng: np.random.Generator) -> None:  # type: ignore[no-untyped-def]
    N, K = 5, 9
    x0 = rng.normal(size=(N, 3))
    A = rng.normal(size=(N, 3, 3))
    P0 = A @ A.transpose(0, 2, 1) * 0.01
    u = np.column_stack([rng.uniform(1, 3, K), rng.uniform(-0.5, 0.5, K)])
    dt = rng.uniform(0.01, 0.1, K)
    path = propagate(model, x0, u, dt)
    P_block = propagate_covariance(model, x0, P0, u, dt)
    x, P = x0.copy(), P0.copy()
    for k in range(K):
        s, off, dphi = model.step_terms(u[k], dt[k])
        a = x[:, 2] + off
        F = np.tile(np.eye(3), (N, 1, 1))
        F[:, 0, 2], F[:, 1, 2] = -s * np.sin(a), s * np.cos(a)
        Gu = model.control_jacobian(np.tile(u[k], (N, 1)), np.full(N, dt[k]), a)
        sd = model.control_std(np.tile(u[k], (N, 1)), np.full(N, dt[k]))
        P = F @ P @ F.transpose(0, 2, 1) + (Gu * sd[:, None, :] ** 2) @ Gu.transpose(0, 2, 1)
        x = np.column_stack([x[:, 0] + s * np.cos(a), x[:, 1] + s * np.sin(a), x[:, 2] + dphi])
        np.testing.assert_allclose(path[:, k, :2], x[:, :2], atol=1e-12)
    np.testing.assert_allclose(wrap_angle(path[:, -1, 2] - x[:, 2]), 0, atol=1e-12)
    np.testing.assert_allclose(P_block, P, atol=1e-14)


@pytest.mark.parametrize("model", [BicycleModel(), UnicycleModel()])
def test_control_jacobian_finite_differences(model) -> None:  # type: ignore[no-untyped-def]
    u, dt, phi = np.array([2.0, 0.3]), 0.1, 0.7

    def f(uu: np.ndarray) -> np.ndarray:
        s, off, dphi = model.step_terms(uu, dt)
        return np.array([s * np.cos(phi + off), s * np.sin(phi + off), dphi])

    J = np.column_stack([(f(u + h) - f(u - h)) / 2e-6 for h in np.eye(2) * 1e-6])
    _, off, _ = model.step_terms(u, dt)
    np.testing.assert_allclose(model.control_jacobian(u, np.float64(dt), phi + off), J, atol=1e-7)


def test_observation_jacobians_and_inverse_model(rng: np.random.Generator) -> None:
    x = np.array([1.0, -2.0, 0.4])
    m = np.array([7.0, 3.0])
    zhat, Hv, Hf = observation_jacobians(x, m)
    np.testing.assert_allclose(zhat, observe(x, m))
    for H, f, p in ((Hv, lambda d: observe(x + d, m), x), (Hf, lambda d: observe(x, m + d), m)):
        num = np.column_stack([(f(h) - f(-h)) / 2e-6 for h in np.eye(p.size) * 1e-6])
        np.testing.assert_allclose(H, num, atol=1e-7)
    back, _ = inverse_observation(x, zhat)
    np.testing.assert_allclose(back, m, atol=1e-12)
    z = np.array([5.0, 0.3])
    num = np.column_stack(
        [(inverse_observation(x, z + h)[0] - inverse_observation(x, z - h)[0]) / 2e-6 for h in np.eye(2) * 1e-6]
    )
    np.testing.assert_allclose(inverse_observation(x, z)[1], num, atol=1e-7)


# ----------------------------------------------------------------------------------------------- update math
def _random_fastslam2(rng: np.random.Generator, n: int, m: int) -> tuple[FastSLAM, np.ndarray, np.ndarray]:
    """A FastSLAM 2.0 filter (no sampling, one linearisation) with n random particle poses and pose covariances,
    and random means (n, m, 2) and covariances (n, m, 2, 2) of m landmarks about 10 m away."""
    cfg = FastSLAMConfig(n_particles=n, sample_pose=False, proposal_iterations=1)
    fs = FastSLAM(cfg, BicycleModel(), 0.1, 0.02, rng=rng, n_landmarks=3)
    fs.particles.poses = rng.normal(size=(n, 3))
    A = rng.normal(size=(n, 3, 3))
    fs.particles.pose_cov = A @ A.transpose(0, 2, 1) * 0.05
    mu = rng.normal(size=(n, m, 2)) * 3 + 10
    B = rng.normal(size=(n, m, 2, 2))
    return fs, mu, B @ np.swapaxes(B, -1, -2) * 0.1


def test_fastslam2_weight_is_the_marginal_likelihood_and_proposal_is_the_information_form(
    rng: np.random.Generator,
) -> None:
    fs, mu, Pc = _random_fastslam2(rng, 4, 2)
    P = fs.particles
    z = np.array([[12.0, 0.3], [14.0, 0.5]])
    xs, dlogw = fs._sample_pose(z[None], mu, Pc, None)
    for n in range(4):
        zhat, Hv, Hf = observation_jacobians(P.poses[n][None], mu[n])
        H = np.vstack(Hv)
        S = np.zeros((4, 4))
        for j in range(2):
            S[2 * j : 2 * j + 2, 2 * j : 2 * j + 2] = Hf[j] @ Pc[n, j] @ Hf[j].T + fs.R
        v = z - zhat
        v[:, 1] = wrap_angle(v[:, 1])
        L = H @ P.pose_cov[n] @ H.T + S
        assert dlogw[n] == pytest.approx(multivariate_normal(np.zeros(4), L).logpdf(v.ravel()), rel=1e-9)
        Sig = np.linalg.inv(np.linalg.inv(P.pose_cov[n]) + H.T @ np.linalg.inv(S) @ H)
        np.testing.assert_allclose(xs[n], P.poses[n] + Sig @ H.T @ np.linalg.inv(S) @ v.ravel(), atol=1e-10)


def test_batch_proposal_and_weight_equal_the_sequential_update_over_the_observations(
    rng: np.random.Generator,
) -> None:
    """Bailey's sample_proposal.m refines the proposal one observation at a time (Sigma_i = (Sigma_{i-1}^-1 +
    Hv_i^T S_i^-1 Hv_i)^-1); the weight of FastSLAM 2.0 is then the product of each observation's marginal
    likelihood with the proposal covariance refined by the ones before it, N(v_i; 0, Hv_i Sigma_{i-1} Hv_i^T + S_i).
    Linearised at one point this is exactly our batch information form and its closed-form marginal."""
    fs, mu, Pc = _random_fastslam2(rng, 5, 3)
    P = fs.particles
    z = np.array([[12.0, 0.3], [14.0, 0.5], [9.0, -0.2]])
    xs, dlogw = fs._sample_pose(z[None], mu, Pc, None)
    for n in range(5):
        zhat, Hv, Hf = observation_jacobians(P.poses[n][None], mu[n])
        x, Sig, logw = P.poses[n].copy(), P.pose_cov[n].copy(), 0.0
        for i in range(3):
            S = Hf[i] @ Pc[n, i] @ Hf[i].T + fs.R
            v = z[i] - (zhat[i] + Hv[i] @ (x - P.poses[n]))  # the innovation at the current proposal mean
            v[1] = wrap_angle(v[1])
            logw += multivariate_normal(np.zeros(2), Hv[i] @ Sig @ Hv[i].T + S).logpdf(v)
            Sig_new = np.linalg.inv(np.linalg.inv(Sig) + Hv[i].T @ np.linalg.inv(S) @ Hv[i])
            x = x + Sig_new @ Hv[i].T @ np.linalg.inv(S) @ v
            Sig = Sig_new
        assert dlogw[n] == pytest.approx(logw, rel=1e-9)
        np.testing.assert_allclose(xs[n], x, atol=1e-9)


def test_sequential_proposal_relinearises_at_each_observation(rng: np.random.Generator) -> None:
    """proposal="sequential" (Bailey's sample_proposal.m) refines the proposal one observation at a time with the
    Jacobians and innovation at the mean left by the ones before it; its marginal weight is the product of the
    predictive likelihoods N(v_i; 0, Hv_i Sigma_{i-1} Hv_i^T + S_i) there. With a wide pose covariance this differs
    from the joint proposal linearised at the prediction."""
    fs, mu, Pc = _random_fastslam2(rng, 5, 3)
    P = fs.particles
    z = np.array([[12.0, 0.3], [14.0, 0.5], [9.0, -0.2]])
    joint = fs._sample_pose(z[None], mu, Pc, None)
    fs.config = fs.config.replace(proposal="sequential")
    xs, dlogw = fs._sample_pose(z[None], mu, Pc, None)
    for n in range(5):
        x, Sig, logw = P.poses[n].copy(), P.pose_cov[n].copy(), 0.0
        for i in range(3):
            zhat, Hv, Hf = observation_jacobians(x[None], mu[n, i][None])
            S = Hf[0] @ Pc[n, i] @ Hf[0].T + fs.R
            v = z[i] - zhat[0]
            v[1] = wrap_angle(v[1])
            logw += multivariate_normal(np.zeros(2), Hv[0] @ Sig @ Hv[0].T + S).logpdf(v)
            Sig = np.linalg.inv(np.linalg.inv(Sig) + Hv[0].T @ np.linalg.inv(S) @ Hv[0])
            x = x + Sig @ Hv[0].T @ np.linalg.inv(S) @ v
            x[2] = wrap_angle(x[2])
        assert dlogw[n] == pytest.approx(logw, rel=1e-9)
        np.testing.assert_allclose(xs[n], x, atol=1e-9)
    assert np.abs(xs - joint[0]).max() > 1e-3 and np.abs(dlogw - joint[1]).max() > 1e-3


def test_sampled_weight_is_bailey_form_and_equals_the_marginal_when_the_model_is_nearly_linear(
    rng: np.random.Generator,
) -> None:
    """weight_form="sampled" is Bailey's p(z|x_s) p(x_s|x_prev) / q(x_s) at the drawn pose x_s; for a linear model
    it is the marginal likelihood whatever the draw. With observations consistent with the particles and a small
    pose covariance (range-bearing nearly linear over it) the two forms agree; with a wide one they differ."""
    n = 6
    fs, _, Pc = _random_fastslam2(rng, n, 2)
    mu = np.broadcast_to(np.array([[9.0, 4.0], [11.0, -3.0]]), (n, 2, 2)).copy()
    fs.particles.poses = np.array([0.5, -0.2, 0.1]) + rng.normal(size=(n, 3)) * 0.05
    zhat, _, _ = observation_jacobians(np.array([[0.5, -0.2, 0.1]]), mu[0])
    z = zhat + rng.normal(size=(2, 2)) * [0.1, 0.02]
    base = fs.particles.pose_cov.copy()
    for scale, close in ((1e-6, True), (100.0, False)):
        fs.particles.pose_cov = base * scale
        w: dict[str, np.ndarray] = {}
        xs: dict[str, np.ndarray] = {}
        for form in ("marginal", "sampled"):
            fs.config = fs.config.model_copy(update={"sample_pose": True, "weight_form": form})
            fs.rng = np.random.default_rng(3)
            xs[form], w[form] = fs._sample_pose(z[None], mu, Pc, None)
        np.testing.assert_array_equal(xs["marginal"], xs["sampled"])  # the weight form does not change the draw
        gap = np.abs(w["sampled"] - w["marginal"]).max()
        assert (gap < 0.01) if close else (gap > 0.05), (scale, gap)


def test_fastslam1_weight_is_product_of_landmark_likelihoods(rng: np.random.Generator) -> None:
    cfg = FastSLAMConfig(variant="fastslam1", n_particles=3)
    fs = FastSLAM(cfg, BicycleModel(), 0.2, 0.05, rng=rng, n_landmarks=2)
    fs.particles.poses = rng.normal(size=(3, 3))
    mu = rng.normal(size=(3, 2, 2)) + 8
    Pc = np.tile(np.eye(2) * 0.3, (3, 2, 1, 1))
    z = np.array([[9.0, 0.2], [11.0, 0.9]])
    xs, dlogw = fs._sample_pose(z[None], mu, Pc, None)
    np.testing.assert_array_equal(xs, fs.particles.poses)
    for n in range(3):
        zhat, _, Hf = observation_jacobians(fs.particles.poses[n][None], mu[n])
        want = 0.0
        for j in range(2):
            v = z[j] - zhat[j]
            v[1] = wrap_angle(v[1])
            want += multivariate_normal(np.zeros(2), Hf[j] @ Pc[n, j] @ Hf[j].T + fs.R).logpdf(v)
        assert dlogw[n] == pytest.approx(want, rel=1e-9)


def test_nees_is_positive_for_round_off_covariances_of_a_collapsed_particle_set(rng: np.random.Generator) -> None:
    """All the weight on one particle makes eq 8 a spread of order 1e-18 whose smallest eigenvalue can be negative
    round-off; NEES must then be very large and positive (the plain solve gave -8e20 on Bailey seed 1)."""
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    bad = Q @ np.diag([-5.0e-21, 2.5e-18, 2.3e-4]) @ Q.T  # the eigenvalues measured at t = 227.9 s
    ok = Q @ np.diag([0.01, 0.04, 0.002]) @ Q.T
    e = np.array([[0.5, -0.3, 0.01]])
    covs = np.stack([bad, ok, np.zeros((3, 3))])
    ne = pose_nees(np.zeros((3, 3)), covs, np.repeat(e, 3, axis=0))
    assert ne[0] > 1e9
    assert ne[1] == pytest.approx(float(e[0] @ np.linalg.solve(ok, e[0])), rel=1e-9)
    assert ne[2] > 1e300
    with pytest.raises(InputError, match="NaN"):
        pose_nees(np.zeros((1, 3)), np.full((1, 3, 3), np.nan), e)


def test_weighted_pose_and_map_are_mixture_moments() -> None:
    P = ParticleSet.create(3, 2)
    P.poses = np.array([[0.0, 0.0, 3.1], [1.0, 2.0, -3.1], [2.0, -1.0, 3.0]])
    P.pose_cov = np.tile(np.eye(3) * 0.01, (3, 1, 1))
    P.log_w = np.log(np.array([0.5, 0.3, 0.2]))
    P.lm_mean[:, 0] = [[1.0, 1.0], [2.0, 1.0], [1.0, 3.0]]
    P.lm_cov[:, 0] = np.eye(2) * 0.1
    P.lm_exists[:, 0] = True
    w = np.array([0.5, 0.3, 0.2])
    mean, cov = weighted_pose(P)
    np.testing.assert_allclose(mean[:2], w @ P.poses[:, :2])
    th = math.atan2(w @ np.sin(P.poses[:, 2]), w @ np.cos(P.poses[:, 2]))
    assert mean[2] == pytest.approx(th)  # circular mean across the +-pi seam
    d = P.poses - mean
    d[:, 2] = wrap_angle(d[:, 2])
    np.testing.assert_allclose(cov, 0.01 * np.eye(3) + (d * w[:, None]).T @ d, atol=1e-12)
    lm = weighted_map(P, known=True)
    np.testing.assert_array_equal(lm.ids, [0])
    mu = w @ P.lm_mean[:, 0]
    np.testing.assert_allclose(lm.means[0], mu)
    dd = P.lm_mean[:, 0] - mu
    np.testing.assert_allclose(lm.covs[0], 0.1 * np.eye(2) + (dd * w[:, None]).T @ dd, atol=1e-12)
    _, plain = weighted_pose(P, include_spread=False)
    np.testing.assert_allclose(plain, 0.01 * np.eye(3))


# ----------------------------------------------------------------------------------------------- resampling
def test_resampling_copies_landmark_storage(rng: np.random.Generator) -> None:
    P = ParticleSet.create(4, 3)
    P.lm_mean[:] = rng.normal(size=P.lm_mean.shape)
    Q = P.take(np.array([0, 0, 1, 1]))
    assert not np.shares_memory(Q.lm_mean, P.lm_mean) and not np.shares_memory(Q.lm_cov, P.lm_cov)
    before = Q.lm_mean[1].copy()
    Q.lm_mean[0, 0] += 10.0
    np.testing.assert_array_equal(Q.lm_mean[1], before)
    np.testing.assert_array_equal(P.lm_mean[0], before)
    # Through the filter: force a resampling and update one particle's landmarks only.
    cfg = FastSLAMConfig(n_particles=8, resample_fraction=1.0)
    fs = FastSLAM(cfg, BicycleModel(), 0.1, 0.02, rng=rng, n_landmarks=2)
    fs.predict([[3.0, 0.0]] * 9, 0.025)
    fs.update([[10.0, 0.2]], [0])
    fs.predict([[3.0, 0.0]] * 9, 0.025)
    old = fs.particles
    info = fs.update([[9.3, 0.21]], [0])
    assert info.resampled and fs.particles is not old
    new = fs.particles
    assert not np.shares_memory(new.lm_mean, old.lm_mean)
    snapshot = new.lm_mean.copy()
    new.lm_mean[0, 0] = -99.0
    np.testing.assert_array_equal(new.lm_mean[1:], snapshot[1:])


def test_systematic_resampling_is_low_variance(rng: np.random.Generator) -> None:
    w = rng.random(50)
    w /= w.sum()
    for _ in range(20):
        counts = np.bincount(systematic_resample(w, rng), minlength=50)
        assert np.all(np.abs(counts - 50 * w) < 1.0 + 1e-9)  # each count is floor or ceil of N w


# ----------------------------------------------------------------------------------------------- whole runs
@pytest.mark.parametrize("variant", ["fastslam1", "fastslam2"])
def test_noise_free_map_equals_truth(webmap: LandmarkWorld, variant: str) -> None:
    sim_cfg, fs_cfg = preset(
        "bailey",
        {"control_noise": False, "sensor_noise": False},
        {"variant": variant, "sample_pose": False, "n_particles": 5},
    )
    log = simulate(webmap, sim_cfg, np.random.default_rng(0)).truncated(6000)
    res = _run(log, fs_cfg, sim_cfg, 1)
    assert log.true_poses is not None and log.true_landmarks is not None
    np.testing.assert_allclose(res.path[:, :2], log.true_poses[:, :2], atol=1e-9)
    seen = log.landmarks_seen()
    np.testing.assert_array_equal(res.final.map.ids, seen)
    np.testing.assert_allclose(res.final.map.means, log.true_landmarks[seen], atol=1e-9)


def test_bounded_errors_with_noise_at_fixed_seed(webmap: LandmarkWorld) -> None:
    """Full two-loop bailey run, FastSLAM 2.0, 100 particles, fixed seeds.

    Bounds from the noise levels: a landmark seen from 15 m has ~0.1 m range and 15 m x 1 deg = 0.26 m
    cross-range noise per look, and the relative placement of landmarks is limited by the heading random walk
    between sightings (sigma_G = 3 deg per 25 ms step at 3 m/s and B = 4 m -> ~1e-3 rad per step, ~0.05 rad per
    landmark-free minute, i.e. ~1.5 m at 30 m range). The absolute errors add the unobservable global drift of
    the whole map. Measured over seeds 1-9 (sim seed s, filter seed s+1): aligned map RMSE 0.6-3.5 m, map RMSE
    1.4-6.8 m, pose RMSE 1.1-6.7 m, dead reckoning on the same controls 6.6-15.4 m. The bounds are those worst
    cases with margin (the data README's Octave reference: 3.1-3.9 m map RMSE, 0.7-1.7 m aligned, on 3 seeds).
    """
    sim_cfg, fs_cfg = preset("bailey")
    log = simulate(webmap, sim_cfg, np.random.default_rng(1))
    res = _run(log, fs_cfg, sim_cfg, 2)
    assert log.true_poses is not None and log.true_landmarks is not None
    pe, _ = path_errors(to_world(log.start_pose, res.path), log.true_poses)
    me = map_errors(res.final.map, log.start_pose, log.true_landmarks)
    dr = propagate(bicycle_model(sim_cfg), np.zeros((1, 3)), log.controls, log.dt)[0]
    dre, _ = path_errors(dr, log.true_poses[1:])
    assert me.n == 30
    assert np.sqrt(np.mean(pe**2)) < 10.0
    assert me.rmse_m < 10.0
    assert me.aligned_rmse_m < 5.0
    assert np.sqrt(np.mean(pe**2)) < 0.75 * np.sqrt(np.mean(dre**2))


def test_nees_of_weighted_pose_is_consistent_over_monte_carlo_runs(webmap: LandmarkWorld) -> None:
    """Average NEES over 8 runs within the 95 % band at >= 90 % of the scans of the first 20 s (300 particles).

    FastSLAM is known to become over-confident over long runs (Bailey, Nieto & Nebot, ICRA 2006): particle
    depletion by resampling lets the spread of the particles, which is all eq 8 has once each particle's pose is
    drawn, shrink below the true error. With 100 particles over the full bailey run the median NEES is in the
    tens-thousands (docs/fastslam.md); consistency holds on the early part with enough particles, tested here."""
    sim_cfg, fs_cfg = preset("bailey", None, {"n_particles": 300})
    R = 8
    runs = []
    for r in range(R):
        log = simulate(webmap, sim_cfg, np.random.default_rng(1000 + r)).truncated(800)
        res = _run(log, fs_cfg, sim_cfg, r)
        assert log.true_poses is not None
        runs.append(
            pose_nees(res.scan_pose, res.scan_pose_cov, to_local(log.start_pose, log.true_poses[res.scan_step]))
        )
    avg = np.mean(runs, axis=0)
    lo, hi = nees_band(3, R)
    assert avg.size > 80
    assert np.mean((avg >= lo) & (avg <= hi)) >= 0.9


def test_known_and_unknown_association_agree_on_separated_landmarks() -> None:
    rng = np.random.default_rng(7)
    route = [[45, 0], [45, 45], [0, 45], [0, 0]]
    world = LandmarkWorld.random(25, (-15, 60, -15, 60), rng, min_separation=12.0, waypoints=route)
    sim_cfg = SimConfig(n_loops=1)
    log = simulate(world, sim_cfg, np.random.default_rng(8))
    known = _run(log, FastSLAMConfig(n_particles=50), sim_cfg, 9)
    unknown = _run(log, FastSLAMConfig(n_particles=50, association="unknown"), sim_cfg, 9)
    assert log.true_landmarks is not None
    assert len(unknown.final.map) == len(known.final.map) == log.landmarks_seen().size
    # One-to-one: each known-association landmark has its own unknown-association landmark nearby, far closer
    # than the 12 m separation (the two runs draw different resampling ancestors once any particle's
    # association differs, so they agree to within the maps' uncertainty, about a metre, not exactly).
    d = np.linalg.norm(known.final.map.means[:, None] - unknown.final.map.means[None], axis=2)
    assert np.all(d.min(axis=1) < 2.0)
    assert np.unique(d.argmin(axis=1)).size == len(known.final.map)
    mk = map_errors(known.final.map, log.start_pose, log.true_landmarks)
    mu = map_errors_unknown(unknown.final.map, log.start_pose, log.true_landmarks)
    assert mu.n == mk.n
    assert mu.rmse_m < 2.0 * mk.rmse_m + 0.5 and mk.rmse_m < 2.0 * mu.rmse_m + 0.5
    assert np.max(np.hypot(*(known.path[:, :2] - unknown.path[:, :2]).T)) < 3.0


# ----------------------------------------------------------------------------------------------- bad input
def test_bad_input_raises_clear_errors(rng: np.random.Generator) -> None:
    with pytest.raises(ConfigError):
        FastSLAMConfig.create(n_particles=0)
    with pytest.raises(ConfigError):
        FastSLAM(FastSLAMConfig(), BicycleModel(), 0.1, 0.02, rng=rng)  # known association without n_landmarks
    with pytest.raises(ConfigError):
        FastSLAM(
            FastSLAMConfig(gate_associate=30.0, gate_new=25.0, association="unknown"),
            BicycleModel(),
            0.1,
            0.02,
            rng=rng,
        )
    fs = FastSLAM(FastSLAMConfig(n_particles=10), BicycleModel(), 0.1, 0.02, rng=rng, n_landmarks=3)
    with pytest.raises(InputError, match="out of range"):
        fs.update([[5.0, 0.1]], [3])
    with pytest.raises(InputError, match="out of range"):
        fs.update([[5.0, 0.1]], [-1])
    with pytest.raises(InputError, match="NaN"):
        fs.update([[np.nan, 0.1]], [0])
    with pytest.raises(InputError):
        fs.update([[5.0, 0.1]])  # ids missing
    with pytest.raises(InputError):
        fs.predict([[3.0, np.inf]], 0.025)
    with pytest.raises(InputError):
        fs.predict([[3.0, 0.0]], -1.0)


def test_repeated_id_in_one_scan_and_empty_scans(rng: np.random.Generator) -> None:
    fs = FastSLAM(FastSLAMConfig(n_particles=20), BicycleModel(), 0.1, 0.02, rng=rng, n_landmarks=2)
    info = fs.update(np.zeros((0, 2)), np.zeros(0, dtype=int))
    assert info.n_observations == 0
    info = fs.update([[10.0, 0.1], [10.05, 0.1], [7.0, -0.3]], [0, 0, 1])
    assert info.n_new == 2 and info.n_associated == 1
    assert np.all(fs.particles.lm_exists[:, :2])
