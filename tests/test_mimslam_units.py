"""MIM_SLAM building blocks: keyframe selection, Algorithm 2's candidate search and gates, loop-edge uncertainty,
and the false-loop defence in a repetitive scene (fitness gate, then the robust kernel)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.posegraph.graph import EdgeKind, from_matrix, to_matrix
from icpslam.posegraph.optimizer import IncrementalOptimizer, OptimizerConfig
from icpslam.slam3d.config import MimSlamConfig, default_optimizer_config
from icpslam.slam3d.frontend import FrontEnd, deskew_twist, extrapolation_error, window_twist
from icpslam.slam3d.keyframes import Keyframe3D, KeyframeStore, keyframe_needed
from icpslam.slam3d.loop_closure import (
    LoopClosure3DConfig,
    find_candidates,
    fitness_gate,
    floored_information,
    loop_information,
    search_radius,
    target_to_tangent_covariance,
    verify_candidate,
)
from icpslam.spatial import voxel_downsample
from icpslam.spatial.deskew import convert_twist, twist_from_poses


def _pose(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return se3.exp(np.array([x, y, 0.0, 0.0, 0.0, yaw]))


def _scene(rng: np.random.Generator, n: int = 6000) -> np.ndarray:
    """A street-like scene: ground, two building fronts whose setbacks depend on ``rng``, some poles."""
    width, phase, period = rng.uniform(5, 12), rng.uniform(0, 2 * np.pi, 2), rng.uniform(6, 15)
    pts = [np.column_stack([rng.uniform(-40, 40, n), rng.uniform(-12, 12, n), rng.normal(-1.7, 0.01, n)])]
    for k, side in enumerate((-1, 1)):
        x = rng.uniform(-40, 40, n // 2)
        depth = width + 3 * np.sin(x / 3.7 + phase[k]) + 2 * np.sign(np.sin(x / period + phase[k]))
        pts.append(np.column_stack([x, side * depth, rng.uniform(-1.7, 6, n // 2)]))
    for px, py in rng.uniform([-35, -6], [35, 6], (12, 2)):
        a = rng.uniform(0, 2 * np.pi, 150)
        pts.append(np.column_stack([px + 0.2 * np.cos(a), py + 0.2 * np.sin(a), rng.uniform(-1.7, 3, 150)]))
    return np.vstack(pts)


def _periodic_scene(rng: np.random.Generator, period: float = 10.0) -> np.ndarray:
    """A repetitive scene: ground and two walls with identical pillars every ``period`` m (a colonnade)."""
    n = 8000
    pts = [np.column_stack([rng.uniform(-60, 60, n), rng.uniform(-8, 8, n), np.full(n, -1.7)])]
    for side in (-1, 1):
        pts.append(np.column_stack([rng.uniform(-60, 60, n), np.full(n, side * 8.0), rng.uniform(-1.7, 5, n)]))
        for x0 in np.arange(-60, 61, period):
            m = 300
            pts.append(
                np.column_stack(
                    [x0 + rng.uniform(-0.5, 0.5, m), side * rng.uniform(6.5, 8.0, m), rng.uniform(-1.7, 5, m)]
                )
            )
    return np.vstack(pts)


def _view(world: np.ndarray, T_world_sensor: np.ndarray, rng: np.random.Generator, radius: float = 30.0) -> np.ndarray:
    """The points of ``world`` within ``radius`` m of the sensor, in the sensor frame, with 1 cm noise."""
    Ti = se3.inverse(T_world_sensor)
    P = world @ Ti[:3, :3].T + Ti[:3, 3]
    P = P[np.linalg.norm(P[:, :2], axis=1) < radius]
    return P + rng.normal(0, 0.01, P.shape)


# ---------------------------------------------------------------------------------------------- keyframes


def test_keyframe_selection_by_distance_and_angle() -> None:
    a = _pose()
    assert not keyframe_needed(a, _pose(1.9), 2.0, math.radians(10))
    assert keyframe_needed(a, _pose(2.0), 2.0, math.radians(10))
    assert keyframe_needed(a, _pose(0.1, yaw=math.radians(10.5)), 2.0, math.radians(10))
    assert not keyframe_needed(a, _pose(0.1, yaw=math.radians(9.5)), 2.0, math.radians(10))


def test_keyframe_store_local_map_follows_poses(rng: np.random.Generator) -> None:
    store = KeyframeStore(map_voxel=0.5, local_keyframes=2)
    cloud = rng.uniform(-5, 5, (500, 3)).astype(np.float32)
    for k in range(3):
        store.add(Keyframe3D(k, k, float(k), cloud, _pose(10.0 * k), path_m=10.0 * k))
    local = store.local_map()
    # Only the two most recent keyframes (at x = 10 and 20), each cloud moved by its pose.
    assert local[:, 0].min() >= 5 - 1e-9 and local[:, 0].max() <= 25 + 1e-9
    assert store.local_map() is local  # cached while nothing changes
    store.set_poses({2: _pose(100.0)})
    assert store.local_map()[:, 0].max() > 90
    with pytest.raises(InputError, match="consecutive"):
        store.add(Keyframe3D(7, 7, 7.0, cloud, _pose(), path_m=0.0))


# -------------------------------------------------------------------------------------------- Algorithm 2


def test_candidates_exclude_recent_keyframes_and_come_nearest_first() -> None:
    # A path out along x and back along a parallel lane 1 m to the side.
    out = np.column_stack([np.arange(0, 50, 2.0), np.zeros(25), np.zeros(25)])
    back = np.column_stack([np.arange(48, -2, -2.0), np.ones(25), np.zeros(25)])
    P = np.vstack([out, back])
    s = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    q = 45  # on the way back, at x = 8
    ids, d = find_candidates(P, s, q, radius=5.0, min_path_separation=30.0)
    assert ids.size and np.all(np.diff(d) >= 0)
    assert np.all(s[ids] <= s[q] - 30.0)
    assert np.all(np.linalg.norm(P[ids] - P[q], axis=1) <= 5.0)
    assert ids[0] == 4  # (8, 0): the nearest
    # Nothing old enough near the start of the run.
    assert find_candidates(P, s, 3, radius=100.0, min_path_separation=30.0)[0].size == 0
    with pytest.raises(InputError):
        find_candidates(P, s, 99, 5.0, 30.0)


def test_search_radius_grows_with_drift_and_is_bounded() -> None:
    cfg = LoopClosure3DConfig(base_radius=10.0, radius_sigma_factor=3.0, max_radius=30.0)
    assert search_radius(cfg, 0.0) == 10.0
    assert search_radius(cfg, 4.0) == pytest.approx(16.0)
    assert search_radius(cfg, 1e6) == 30.0


def test_fitness_gate_rises_with_the_baseline_up_to_its_cap() -> None:
    cfg = LoopClosure3DConfig(fitness_threshold=0.15, fitness_ratio=1.5, fitness_threshold_max=0.5)
    assert fitness_gate(cfg, None) == 0.15
    assert fitness_gate(cfg, 0.05) == 0.15  # a dense scene: the absolute threshold
    assert fitness_gate(cfg, 0.2) == pytest.approx(0.3)  # a sparse one: 1.5 times its baseline
    assert fitness_gate(cfg, 1.0) == 0.5  # never above the cap
    assert fitness_gate(cfg, float("nan")) == 0.15
    assert fitness_gate(cfg.replace(fitness_ratio=0.0), 0.2) == 0.15


def test_true_match_accepted_and_wrong_place_rejected(rng: np.random.Generator) -> None:
    world = _scene(rng)
    T_wi, T_wj = _pose(0.0), _pose(3.0, 1.0, 0.2)
    src = _view(world, T_wj, rng)
    tgt = _view(world, T_wi, rng)
    T_true = se3.inverse(T_wi) @ T_wj
    T_init = T_true @ _pose(0.8, -0.6, 0.05)  # the drifted estimate
    cfg = LoopClosure3DConfig()
    c = verify_candidate(src, tgt, T_init, cfg, query=5, candidate=1, radius_m=10.0)
    assert c.accepted, c.reason
    assert np.linalg.norm((se3.inverse(T_true) @ c.T_i_j)[:3, 3]) < 0.05
    assert c.fitness_score < cfg.fitness_threshold and c.overlap >= cfg.min_overlap
    assert c.row()["verdict"] == "accepted"
    # A different place (another random street) from the same estimate: the fitness gate says no.
    other = _view(_scene(np.random.default_rng(99)), T_wi, rng)
    bad = verify_candidate(src, other, T_init, cfg, radius_m=10.0)
    assert not bad.accepted
    assert "fitness score" in bad.reason or "overlap" in bad.reason
    assert bad.row()["verdict"] == "rejected"


def test_repetitive_scene_false_loop_defeated_by_the_robust_kernel(rng: np.random.Generator) -> None:
    """In a colonnade with a 10 m period, a place 10 m away registers as well as the right one: the fitness gate
    cannot tell them apart, so the false edge reaches the graph; the robust kernel on loop edges keeps it from
    bending the trajectory, which it does without the kernel."""
    period = 10.0
    world = _periodic_scene(rng, period)
    cfg = LoopClosure3DConfig()
    # The robot drove out along x and came back on the same line; its estimate at the end is off by 4 m.
    T_wi, T_wj_true = _pose(0.0), _pose(period, 0.0)
    src = _view(world, T_wj_true, rng)
    tgt = _view(world, T_wi, rng)
    T_init = se3.inverse(T_wi) @ _pose(period - 4.0)  # estimate: 6 m apart; truth: 10 m
    false = verify_candidate(src, tgt, T_init, cfg, radius_m=15.0)
    assert false.accepted, false.reason  # the gate is fooled ...
    err = np.linalg.norm((se3.inverse(se3.inverse(T_wi) @ T_wj_true) @ false.T_i_j)[:3, 3])
    assert err > 0.8 * period  # ... by the aliased place one period away

    # A loop of 40 keyframes (square 50 m x 50 m), odometry from the truth, one true and one false closure.
    n = 40
    side = n // 4
    truth = []
    T = np.eye(4)
    for k in range(n):
        truth.append(T.copy())
        T = T @ (_pose(5.0, yaw=math.pi / 2) if (k + 1) % side == 0 else _pose(5.0))
    info_odo = np.diag([1e4] * 3 + [1e6] * 3)

    def solve(config: OptimizerConfig) -> list[np.ndarray]:
        opt = IncrementalOptimizer(3, config)
        opt.add_node(0, from_matrix(truth[0]))
        for k in range(1, n):
            opt.add_node(k, from_matrix(truth[k]))
            opt.add_edge(k - 1, k, from_matrix(se3.inverse(truth[k - 1]) @ truth[k]), info_odo)
        opt.add_edge(0, n - 1, from_matrix(se3.inverse(truth[0]) @ truth[n - 1]), loop_information(false, cfg),
                     kind=EdgeKind.LOOP)  # fmt: skip
        # The false edge: keyframe 20 matched to keyframe 2 with the aliased transform (one period off).
        Z = (se3.inverse(truth[2]) @ truth[20]) @ _pose(period)
        opt.add_edge(2, 20, from_matrix(Z), loop_information(false, cfg), kind=EdgeKind.LOOP)
        opt.update(10)
        est = opt.estimate
        return [to_matrix(est[k]) for k in range(n)]

    def worst(poses: list[np.ndarray]) -> float:
        return max(float(np.linalg.norm(p[:3, 3] - t[:3, 3])) for p, t in zip(poses, truth, strict=True))

    assert worst(solve(OptimizerConfig(robust="none"))) > 2.0
    assert worst(solve(default_optimizer_config())) < 0.5


# ------------------------------------------------------------------------------------------- uncertainty


def test_registration_covariance_moves_to_the_edge_frame(rng: np.random.Generator) -> None:
    """Monte Carlo: perturb T = T^ in the target frame (t + dt, Exp(dtheta) R) and read the right perturbation
    xi = Log(T^-1 T); its covariance must be J C J^T."""
    T_hat = se3.exp(np.array([1.0, 2.0, 0.5, 0.3, -0.2, 1.1]))
    A = rng.normal(size=(6, 6)) * 0.01
    C = A @ A.T
    d = rng.multivariate_normal(np.zeros(6), C, 20000)
    T = np.tile(np.eye(4), (d.shape[0], 1, 1))
    T[:, :3, :3] = se3.so3_exp(d[:, 3:]) @ T_hat[:3, :3]
    T[:, :3, 3] = T_hat[:3, 3] + d[:, :3]
    mc = np.cov(se3.log(se3.inverse(T_hat) @ T).T)
    pred = target_to_tangent_covariance(C, T_hat)
    np.testing.assert_allclose(pred, mc, atol=0.05 * np.abs(pred).max())


def test_floored_information() -> None:
    info = floored_information(None, 1.0, 0.1, 0.01)
    np.testing.assert_allclose(np.diag(info), [100] * 3 + [1e4] * 3)
    big = floored_information(np.eye(6), 1.0, 0.1, 0.01)
    assert np.all(np.linalg.eigvalsh(big) > 0) and np.all(np.diag(big) < np.diag(info))
    nan = floored_information(np.full((6, 6), np.nan), 1.0, 0.1, 0.01)
    np.testing.assert_allclose(nan, info)


def test_archived_keyframes_keep_a_coarser_cloud(rng: np.random.Generator) -> None:
    store = KeyframeStore(map_voxel=0.5, local_keyframes=2, archive_voxel=1.0, archive_after=3)
    cloud = voxel_downsample(rng.uniform(-10, 10, (20000, 3)), 0.5).astype(np.float32)
    for k in range(6):
        store.add(Keyframe3D(k, k, float(k), cloud.copy(), _pose(2.0 * k), path_m=2.0 * k))
    sizes = [kf.cloud.shape[0] for kf in store.keyframes]
    # The 3 newest keep their cloud; the older ones are archived at 1 m.
    assert sizes[0] == sizes[1] == sizes[2] < 0.5 * cloud.shape[0]
    assert sizes[3:] == [cloud.shape[0]] * 3


def test_loop_edge_removes_heading_drift() -> None:
    """Odometry with a 0.3 deg heading bias per 5 m edge around a 50 m square, closed by one loop edge with the
    pipeline's information matrices: the optimized loop is at least three times closer to the truth."""
    n, side = 40, 10
    truth, odo = [np.eye(4)], [np.eye(4)]
    for k in range(1, n):
        step = _pose(5.0, yaw=math.pi / 2) if k % side == 0 else _pose(5.0)
        truth.append(truth[-1] @ step)
        odo.append(odo[-1] @ step @ _pose(yaw=math.radians(0.3)))
    cfg = LoopClosure3DConfig()
    s_t, s_r = 0.01 * 5.0, 2e-4 * 5.0  # MimSlamConfig's odometry_sigma_* per metre times the edge length
    info_odo = floored_information(None, 1.0, s_t, s_r)
    opt = IncrementalOptimizer(3, default_optimizer_config())
    opt.add_node(0, from_matrix(odo[0]))
    for k in range(1, n):
        opt.add_node(k, from_matrix(odo[k]))
        opt.add_edge(k - 1, k, from_matrix(se3.inverse(odo[k - 1]) @ odo[k]), info_odo)
    opt.update()
    cand_cov = np.diag([1e-6] * 3 + [1e-8] * 3)
    info_loop = floored_information(
        cand_cov, cfg.covariance_scale, cfg.sigma_floor_translation, cfg.sigma_floor_rotation
    )
    opt.add_edge(0, n - 1, from_matrix(se3.inverse(truth[0]) @ truth[n - 1]), info_loop, kind=EdgeKind.LOOP)
    opt.update(5)
    est = [to_matrix(opt.estimate[k]) for k in range(n)]

    def ate(poses: list[np.ndarray]) -> float:
        from icpslam.eval.ate import absolute_trajectory_error

        return absolute_trajectory_error(np.array(truth), np.array(poses)).rmse_m

    assert ate(est) < ate(odo) / 3
    # The same loop under a Cauchy kernel of the usual width is treated as an outlier: the drift stays.
    opt2 = IncrementalOptimizer(3, OptimizerConfig(robust="cauchy"))
    opt2.add(opt.graph.nodes.values(), opt.graph.edges)
    opt2.update(5)
    assert ate([to_matrix(opt2.estimate[k]) for k in range(n)]) > 0.8 * ate(odo)


def test_deskew_twist_averages_the_tilt_rates_only(rng: np.random.Generator) -> None:
    """A vehicle at 6 m/s turning and pitching at constant rates, each pose estimate off by ~1 cm and 1 mrad: over
    50 noise draws the mean twist over 10 frames is several times closer to the true one than the last frame's
    motion; the deskew twist takes roll and pitch rates from it and speed and yaw rate from the last frame."""
    xi_true = np.array([6.0, 0.0, 0.3, 0.0, 0.02, 0.1])  # v (m/s), omega (rad/s), body frame
    dt = 0.1
    truth = [se3.exp(k * dt * xi_true) for k in range(31)]
    err_one, err_ten, err_tilt_one, err_tilt_mixed = [], [], [], []
    for _ in range(50):
        noisy = [T @ se3.exp(np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 1e-3, 3)]) for T in truth]
        history = [(k * dt, noisy[k]) for k in range(30)]
        T_end, t_end = noisy[30], 30 * dt
        one = window_twist(history, T_end, t_end, 1)
        ten = window_twist(history, T_end, t_end, 10)
        mixed = deskew_twist(history, T_end, t_end, 10)
        assert one is not None and ten is not None and mixed is not None
        np.testing.assert_array_equal(one, twist_from_poses(noisy[29], T_end, t_end - history[-1][0]))
        np.testing.assert_array_equal(ten, twist_from_poses(noisy[20], T_end, t_end - history[-10][0]))
        np.testing.assert_array_equal(mixed[3:5], ten[3:5])
        np.testing.assert_array_equal(mixed[[0, 1, 2, 5]], one[[0, 1, 2, 5]])
        np.testing.assert_array_equal(deskew_twist(history, T_end, t_end, 1), one)
        err_one.append(one - xi_true)
        err_ten.append(ten - xi_true)
        err_tilt_one.append(one[3:5] - xi_true[3:5])
        err_tilt_mixed.append(mixed[3:5] - xi_true[3:5])

    def rms(e: list[np.ndarray]) -> float:
        return float(np.sqrt(np.mean(np.square(e))))

    assert rms(err_ten) < rms(err_one) / 4
    assert rms(err_tilt_mixed) < rms(err_tilt_one) / 4
    # Fewer frames than the window: the oldest one; nothing earlier: no twist.
    np.testing.assert_array_equal(
        window_twist(history[-3:], T_end, t_end, 10), twist_from_poses(noisy[27], T_end, t_end - history[-3][0])
    )
    assert window_twist([], T_end, t_end, 10) is None
    assert deskew_twist([(t_end, noisy[29])], T_end, t_end, 10) is None


def _car(k: int, dt: float = 0.1) -> np.ndarray:
    """A car at 6 m/s turning at 30 deg/s: a constant twist in its own frame (a screw)."""
    return se3.exp(k * dt * np.array([6.0, 0.0, 0.0, 0.0, 0.0, np.radians(30.0)]))


def _swing(k: int, dt: float = 0.1) -> np.ndarray:
    """A sensor carried at 6 m/s along x that swings in yaw by +-30 deg every 2 s: its velocity stays put in the
    world while it turns."""
    T = np.eye(4)
    T[:3, :3] = se3.so3_exp(np.array([0.0, 0.0, np.radians(30.0) * np.sin(np.pi * k * dt)]))
    T[:3, 3] = [6.0 * k * dt, 0.0, 0.0]
    return T


def test_extrapolation_error_tells_a_car_from_a_swinging_sensor() -> None:
    """Each model extrapolates its own motion exactly and the other's by centimetres (the 0.6 m step of a frame)."""
    car = [(0.1 * k, _car(k)) for k in range(3)]
    swing = [(0.1 * k, _swing(k)) for k in range(3, 6)]
    assert extrapolation_error(car, "screw") == pytest.approx(0.0, abs=1e-9)
    assert extrapolation_error(car, "decoupled") > 0.02
    assert extrapolation_error(swing, "decoupled") < 0.002  # the yaw rate changes a little from frame to frame
    assert extrapolation_error(swing, "screw") > 0.02
    assert extrapolation_error(car[:2], "screw") is None
    assert extrapolation_error([car[0], car[1], (0.1, car[2][1])], "screw") is None  # no time between two


@pytest.mark.parametrize(("path", "expected"), [(_car, "screw"), (_swing, "decoupled")])
def test_auto_sweep_motion_follows_the_data(path: object, expected: str) -> None:
    """``sweep_motion: auto`` starts as the screw and takes the model that extrapolates the frames better; the
    configured model when it is not auto."""
    assert callable(path)
    for motion in ("auto", "screw", "decoupled"):
        front = FrontEnd(MimSlamConfig(sweep_motion=motion), KeyframeStore(map_voxel=0.5, local_keyframes=2))
        for k in range(20):
            front.advance(0.1 * k, path(k), np.zeros((0, 3)), None)
        chosen = expected if motion == "auto" else motion
        assert front.state.motion == chosen
        assert sum(front.state.motion_frames.values()) == 20
        if motion != "auto":
            assert front.state.motion_errors == {} and front.state.motion_frames[motion] == 20


def test_a_switch_of_motion_model_carries_the_sweep_twist_over() -> None:
    """When ``sweep_motion: auto`` switches, the previous sweep's twist (the next sweep's guess and the start of its
    twist's rate) is re-expressed in the new model, the same motion over a sweep: before, the screw's numbers were
    read as the straight line's. Without a switch it stays as it was."""
    front = FrontEnd(MimSlamConfig(sweep_motion="auto"), KeyframeStore(map_voxel=0.5, local_keyframes=2))
    switched = 0
    for k in range(20):
        twist = twist_from_poses(_swing(k - 1), _swing(k), 0.1) if k else None
        front.state.sweep_twist = twist
        before = front.state.motion
        front.advance(0.1 * k, _swing(k), np.zeros((0, 3)), None)
        if front.state.motion != before:
            switched += 1
            assert twist is not None and front.state.sweep_twist is not None
            expected = convert_twist(twist, front.config.sweep_period, before, front.state.motion)
            np.testing.assert_array_equal(front.state.sweep_twist, expected)
            assert np.linalg.norm(front.state.sweep_twist[:3] - twist[:3]) > 1e-3
        else:
            assert front.state.sweep_twist is twist
    assert switched == 1 and front.state.motion == "decoupled"
