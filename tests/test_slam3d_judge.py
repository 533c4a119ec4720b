"""Issue 18: the judgement of every match, the time-aware motion model, times.txt beside a scan folder, the
recovery after a rejected match, lost frames and re-anchoring, and the simulated stress presets."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.lidar import LidarScan
from icpslam.datasets.scan_folder import ScanFolder
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.geometry import se3
from icpslam.posegraph.graph import EdgeKind
from icpslam.registration import RegistrationConfig, Status, TargetCache, register
from icpslam.registration.icp import METHODS
from icpslam.registration.judge import (
    REASONS,
    MatchEvidence,
    MatchJudge,
    MatchJudgeConfig,
    MotionSpread,
    Verdict,
    surface_fit,
)
from icpslam.runs.slam3d import summary_rows
from icpslam.slam3d.frontend import constant_velocity, horizontal_chi2
from icpslam.slam3d.mim_slam import MimSlam, MimSlamConfig
from icpslam.slam3d.recovery import Hypothesis, RecoveryConfig, choose, grid_search

# ------------------------------------------------------------------------------------------------ the judge


def _evidence(**kw: object) -> MatchEvidence:
    """A match that passes every gate, with ``kw`` changed."""
    base: dict[str, object] = dict(
        status=Status.CONVERGED, inlier_fraction=0.8, overlap=0.8, residual_m=0.05, consensus=0.8, fit_cost=0.2,
        degenerate=False, dt_s=0.1, dt_prev_s=0.1, motion_m=1.0, motion_deg=1.0, deviation_m=0.01,
        deviation_deg=0.1, spread_m=0.05, spread_deg=0.5,
    )  # fmt: skip
    base.update(kw)
    return MatchEvidence(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "reason"),
    [
        ({"status": Status.DIVERGED}, "registration"),
        ({"inlier_fraction": 0.05}, "inliers"),
        ({"consensus": 0.1}, "consensus"),
        ({"overlap": 0.1}, "overlap"),
        ({"deviation_m": 1.0}, "deviation"),
        ({"deviation_deg": 10.0}, "deviation"),
        (
            {
                "disagreement_m": 1.0,
                "disagreement_deg": 0.0,
                "disagreement_spread_m": 0.05,
                "disagreement_spread_deg": 0.5,
            },
            "disagreement",
        ),
        ({"motion_m": 10.0}, "motion"),  # 100 m/s over 0.1 s
        ({"motion_deg": 50.0}, "motion"),  # 500 deg/s
    ],
)
def test_each_gate_rejects_with_its_reason(change: dict[str, object], reason: str) -> None:
    judge = MatchJudge()
    assert judge.judge(_evidence()).accepted
    v = judge.judge(_evidence(**change))
    assert not v.accepted and v.reasons == (reason,), v.describe()
    assert reason in REASONS and v.details


def test_relative_gates_follow_the_accepted_matches_only() -> None:
    cfg = MatchJudgeConfig(warmup=3)
    judge = MatchJudge(cfg)
    for _ in range(3):
        judge.learn(_evidence(overlap=0.9, residual_m=0.04))
    # Below 0.6 x the median overlap of the accepted ones (0.9): rejected, though above min_overlap.
    assert judge.judge(_evidence(overlap=0.5)).reasons == ("overlap",)
    assert judge.judge(_evidence(residual_m=0.1)).reasons == ("residual",)
    # A search for a lost match keeps the absolute gates only.
    assert judge.judge(_evidence(overlap=0.5, residual_m=0.1), mode="recover").accepted
    assert judge.judge(_evidence(overlap=0.1), mode="recover").reasons == ("overlap",)
    # Two registrations of a degenerate scan slide apart along the weak direction: their disagreement is no
    # evidence; its departure from the prediction still is (a wrong match held by the ground alone is degenerate).
    apart = {"disagreement_m": 1.0, "disagreement_deg": 0.0, "disagreement_spread_m": 0.05,
             "disagreement_spread_deg": 0.5}  # fmt: skip
    assert judge.judge(_evidence(**apart, degenerate=True, status=Status.DEGENERATE)).accepted
    assert judge.judge(_evidence(**apart)).reasons == ("disagreement",)
    assert judge.judge(_evidence(deviation_m=1.0, degenerate=True, status=Status.DEGENERATE)).reasons == ("deviation",)
    # Rejected matches do not move the baselines.
    before = judge.baselines()
    judge.judge(_evidence(overlap=0.3))
    assert judge.baselines() == before


def test_motion_spread_grows_with_the_gap_and_learns() -> None:
    s = MotionSpread(5.0, 100.0, 5, 1e-6, 1e-6, 40.0, 360.0)
    m1, _ = s.spread(0.1, 0.1)
    m5, _ = s.spread(0.5, 0.5)
    # a dt (dt + dt_prev) / 2: 25 times the spread for five times the gap.
    assert m1 == pytest.approx(5.0 * 0.01, rel=1e-6) and m5 / m1 == pytest.approx(25.0, rel=1e-6)
    # Without a measured velocity: any motion the platform can make over the gap.
    assert s.spread(0.5, None)[0] == pytest.approx(20.0)
    for _ in range(200):
        s.learn(0.001, 0.01, 0.1, 0.1)  # a smooth platform: 0.1 m/s^2
    # The RMS over the last 50 (window) with the prior counted 5 times: sqrt((5 x 25 + 50 x 0.01) / 55) m/s^2.
    assert s.acceleration()[0] == pytest.approx(math.sqrt((5 * 25 + 50 * 0.01) / 55), rel=1e-9)
    assert s.spread(0.1, 0.1)[0] < 0.35 * m1


def test_surface_fit_on_a_plane() -> None:
    rng = np.random.default_rng(0)
    xy = rng.uniform(-10, 10, (4000, 2))
    plane = np.column_stack([xy, np.zeros(len(xy))])
    cache = TargetCache()
    cfg = RegistrationConfig.create(method="point_to_plane")
    cache.bind(plane, cfg)
    target = cache.model(plane, None, METHODS[cfg.method](cfg))
    on = np.column_stack([rng.uniform(-5, 5, (500, 2)), rng.normal(0, 0.01, 500)])
    fit = surface_fit(on, target, distance=1.0, consensus_distance=0.2)
    assert fit.overlap == 1.0 and fit.residual_m < 0.02 and fit.consensus == 1.0 and fit.cost < 0.01
    off = on + np.array([0.0, 0.0, 0.5])  # above the plane: near it, not on it
    f2 = surface_fit(off, target, distance=1.0, consensus_distance=0.2)
    assert f2.overlap == 1.0 and f2.residual_m == pytest.approx(0.5, abs=0.02) and f2.consensus == 0.0
    far = on + np.array([50.0, 0.0, 0.0])
    assert surface_fit(far, target, distance=1.0, consensus_distance=0.2).overlap == 0.0


# ----------------------------------------------------------------------------------- time-aware motion model


def test_constant_velocity_scales_with_the_real_gap() -> None:
    V = se3.exp(np.array([1.0, 0.2, 0.0, 0.0, 0.0, math.radians(4.0)]))
    recent = [(0.0, np.eye(4)), (0.1, V)]
    np.testing.assert_allclose(constant_velocity(recent, 0.2), V, atol=1e-12)
    # Three times the gap (two dropped frames): the same body twist over 0.3 s.
    P = constant_velocity(recent, 0.4)
    np.testing.assert_allclose(se3.log(P), 3.0 * se3.log(V), atol=1e-9)
    np.testing.assert_allclose(constant_velocity(recent[:1], 0.2), np.eye(4))


def test_prediction_uses_the_gap_and_the_prior_wins() -> None:
    front = MimSlam(MimSlamConfig()).front
    V = se3.exp(np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0]))
    front.state.recent.extend([(0.0, np.eye(4)), (0.5, V)])
    p = front.predict(2.5, None)  # a 2 s gap after a 0.5 s one
    assert p.dt_s == pytest.approx(2.0) and p.dt_prev_s == pytest.approx(0.5) and not p.from_prior
    np.testing.assert_allclose(p.T_last_current[:3, 3], [2.0, 0.0, 0.0], atol=1e-9)
    prior = se3.exp(np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0]))
    q = front.predict(2.5, prior)
    assert q.from_prior
    np.testing.assert_allclose(q.T_last_current, prior, atol=1e-12)


def _scan_folder(root: Path, n: int) -> Path:
    scans = root / "scans"
    scans.mkdir(parents=True)
    rng = np.random.default_rng(1)
    for i in range(n):
        np.save(scans / f"{i:06d}.npy", rng.normal(size=(50, 3)).astype(np.float32))
    return scans


def test_times_txt_beside_the_scan_folder(tmp_path: Path) -> None:
    scans = _scan_folder(tmp_path / "run", 4)
    (tmp_path / "run" / "times.txt").write_text("10.0\n10.5\n12.0\n12.2\n")
    seq = ScanFolder(scans, warn_no_time=False)
    np.testing.assert_allclose(seq.stamps, [10.0, 10.5, 12.0, 12.2])
    assert "beside the folder" in seq.stamp_source
    # A times.txt beside the folder that does not have one stamp per scan belongs to something else: not used.
    other = _scan_folder(tmp_path / "other", 4)
    (tmp_path / "other" / "times.txt").write_text("1.0\n2.0\n")
    seq2 = ScanFolder(other, warn_no_time=False)
    np.testing.assert_allclose(seq2.stamps, [0.0, 0.1, 0.2, 0.3])
    assert seq2.stamp_source.startswith("assumed")


# -------------------------------------------------------------------------- the pipeline: recovery, lost frames


def _urban(n: int, step: int = 3) -> list[LidarScan]:
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    scenario = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0)
    sim = scenario.simulator()
    return [sim.frame(k).scan for k in range(0, step * n, step)]


def _turned(scan: LidarScan, degrees: float) -> LidarScan:
    """The scan of a sensor turned by ``degrees`` about its vertical axis at the same place (points and truth),
    without per-point times (a deskew would use the motion before the turn, in the wrong axes)."""
    R = se3.exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.radians(degrees)]))
    assert scan.T_world_lidar is not None
    pts = scan.points @ R[:3, :3]  # p' = R^T p
    return LidarScan(pts, scan.stamp, scan.index, T_world_lidar=scan.T_world_lidar @ R)


def _ate(slam: MimSlam, scans: list[LidarScan]) -> float:
    gt = np.array([s.T_world_lidar for s in scans])
    E = slam.result().poses
    return absolute_trajectory_error(np.linalg.inv(gt[0]) @ gt, np.linalg.inv(E[0]) @ E).rmse_m


@pytest.mark.slow
def test_a_sudden_turn_is_rejected_then_recovered() -> None:
    """The sensor turns 60 deg between two frames 0.3 s apart (200 deg/s, within the platform's limits) and stays
    turned: the constant-velocity prediction is wrong by 60 deg, level 1 from it is rejected, the search recovers."""
    scans = _urban(24)
    K = 12
    scans = [_turned(s, 0.0) for s in scans[:K]] + [_turned(s, 60.0) for s in scans[K:]]
    slam = MimSlam(MimSlamConfig(levels=2, local_map_keyframes=10, keyframe_distance=3.0))
    frames = [slam.process(s) for s in scans]
    j = slam.result().judgement
    assert frames[K] is not None and not frames[K].lost and frames[K].recovered, slam.result().log
    assert j["frames_lost"] == 0 and j["frames_recovered"] >= 1
    assert j["rejected_level1_deviation"] + j["rejected_level2_deviation"] >= 1
    assert any(f"frame {scans[K].index}: recovered by" in line for line in slam.result().log)
    assert _ate(slam, scans) < 0.5
    # Without the judge the same frames go wrong: the check above can fail.
    plain = MimSlam(
        MimSlamConfig(levels=2, local_map_keyframes=10, keyframe_distance=3.0,
                      judge=MatchJudgeConfig(enabled=False), recovery=RecoveryConfig(enabled=False))
    )  # fmt: skip
    for s in scans:
        plain.process(s)
    assert _ate(plain, scans) > 3 * _ate(slam, scans)


def _hypothesis(label: str, cost: float, departure: float) -> Hypothesis:
    ev = _evidence(fit_cost=cost, deviation_m=departure * 0.05, deviation_deg=0.0)
    reg = register(np.eye(3), np.eye(3), config=RegistrationConfig(min_correspondences=3))
    return Hypothesis(label, np.eye(4), reg, Verdict(ev))


def test_a_wide_start_needs_a_clearly_better_fit_to_win() -> None:
    """A yaw turn or the global start that fits slightly better than the near hypotheses (a sparse view often fits
    a wrong turn a little better) loses to them; one that fits far better (a real turn the near starts missed)
    wins; without near hypotheses it competes on cost alone; far_ratio 1 is the plain cost ranking."""
    near = _hypothesis("level1", 0.33, 1.0)
    slightly = _hypothesis("yaw-30", 0.28, 50.0)
    clearly = _hypothesis("global", 0.15, 60.0)
    assert choose([near, slightly], 0.03, 0.75) is near
    assert choose([near, slightly], 0.03, 1.0) is slightly
    assert choose([near, slightly, clearly], 0.03, 0.75) is clearly
    assert choose([slightly, clearly], 0.03, 0.75) is clearly
    # Ties among the near ones still go to the one closest to the prediction.
    closer = _hypothesis("prediction", 0.34, 0.5)
    assert choose([near, closer, slightly], 0.03, 0.75) is closer


def test_the_search_ranks_on_the_points_above_the_ground_when_measured() -> None:
    """A hypothesis's rank cost (over the points above the ground) ranks it when measured, its fit cost over all
    points otherwise: the ground's rings make a no-motion answer fit all points best (seed 0 of the 2 Hz preset:
    0.340 at no motion against 0.481 at the truth) while the points above the ground prefer the truth (0.584 against
    0.407)."""
    still = _hypothesis("zero_motion", 0.340, 0.5)
    moved = _hypothesis("prediction", 0.481, 1.0)
    assert choose([still, moved], 0.03, 0.75) is still
    still = dataclasses.replace(still, rank_cost=0.584)
    moved = dataclasses.replace(moved, rank_cost=0.407)
    assert moved.ranking == 0.407 and still.cost == 0.340
    assert choose([still, moved], 0.03, 0.75) is moved


def _poles_and_ground(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A sparse scene: a flat ground (z = -1.7 m) and 25 poles 0.3 m wide, as (ground, poles) points."""
    gx, gy = np.meshgrid(np.arange(-30.0, 30.0, 0.5), np.arange(-30.0, 30.0, 0.5))
    ground = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, -1.7)])
    centres = rng.uniform(-25.0, 25.0, size=(25, 2))
    a = rng.uniform(0.0, 2 * np.pi, size=(25, 40))
    z = rng.uniform(-1.7, 3.0, size=(25, 40))
    poles = np.stack([centres[:, :1] + 0.15 * np.cos(a), centres[:, 1:] + 0.15 * np.sin(a), z], axis=-1)
    return ground, poles.reshape(-1, 3)


def test_the_blind_grid_finds_a_motion_outside_every_local_basin() -> None:
    """The correlative grid over x, y and yaw (``blind_grid``) scores the points above the ground against the map
    at every pose of the grid: a 3 m, 9 deg motion among poles, which the search's ICP from no motion misses, is
    found to the grid's resolution (0.25 m, 1 deg),
    seeded (the same answer twice), and a grid without yaw (``grid_yaw`` 0) still finds the shift of a pure
    translation."""
    ground, poles = _poles_and_ground(np.random.default_rng(4))
    target = np.vstack([ground, poles])
    T_true = se3.from_rt(se3.so3_exp([0.0, 0.0, math.radians(9.0)]), [3.0, 0.4, 0.0])
    above = se3.transform_points(se3.inverse(T_true), poles)  # the poles as the moved sensor sees them
    cfg = RecoveryConfig()
    # The search's ICP from no motion, on the whole scan, does not get there.
    scan = se3.transform_points(se3.inverse(T_true), target)
    r = register(scan, target, init=np.eye(4), config=cfg.registration())
    assert np.linalg.norm((se3.inverse(T_true) @ r.T_target_source)[:3, 3]) > 1.0
    T = grid_search(above, target, np.eye(4), cfg, np.random.default_rng(0))
    D = se3.inverse(T_true) @ T
    assert np.linalg.norm(D[:3, 3]) <= cfg.grid_step
    assert math.degrees(se3.rotation_angle(D[:3, :3])) <= cfg.grid_yaw_step
    assert np.array_equal(T, grid_search(above, target, np.eye(4), cfg, np.random.default_rng(0)))
    # A centre elsewhere: the grid is about it, in its own frame.
    T_c = se3.from_rt(se3.so3_exp([0.0, 0.0, 0.5]), [10.0, -4.0, 0.0])
    T = grid_search(se3.transform_points(se3.inverse(T_c @ T_true), poles), target, T_c, cfg, np.random.default_rng(1))
    D = se3.inverse(T_c @ T_true) @ T
    assert np.linalg.norm(D[:3, 3]) <= cfg.grid_step
    shift = se3.from_rt(np.eye(3), [-2.5, 1.75, 0.0])
    flat = RecoveryConfig(grid_yaw=0.0)
    T = grid_search(se3.transform_points(se3.inverse(shift), poles), target, np.eye(4), flat, np.random.default_rng(0))
    assert np.array_equal(T[:3, :3], np.eye(3)) and np.allclose(T, shift, atol=1e-9)


def test_the_blind_grid_on_several_threads_is_the_same_grid() -> None:
    """``MimSlamConfig.workers`` reaches the grid start's k-d tree queries (``recover(..., workers=)``): the pose on
    two threads, or on all cores (0 and -1, as the config allows), equals the one-thread pose to the bit."""
    ground, poles = _poles_and_ground(np.random.default_rng(4))
    target = np.vstack([ground, poles])
    T_true = se3.from_rt(se3.so3_exp([0.0, 0.0, math.radians(9.0)]), [3.0, 0.4, 0.0])
    above = se3.transform_points(se3.inverse(T_true), poles)
    one = grid_search(above, target, np.eye(4), RecoveryConfig(), np.random.default_rng(0))
    for workers in (2, 0, -1):
        T = grid_search(above, target, np.eye(4), RecoveryConfig(), np.random.default_rng(0), workers=workers)
        assert np.array_equal(T, one), workers


def test_the_pipeline_gives_the_grid_its_workers(monkeypatch: pytest.MonkeyPatch) -> None:
    """The first motion's search (no velocity yet) runs the grid with the pipeline's ``workers``."""
    import icpslam.slam3d.recovery as recovery

    seen: list[int] = []
    real = recovery.grid_search

    def spy(*args: object, workers: int = 1, **kwargs: object) -> np.ndarray:
        seen.append(workers)
        return real(*args, workers=workers, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(recovery, "grid_search", spy)
    _stress_run("regular", 0, MimSlamConfig(levels=2, workers=2), sweeps=3)
    assert seen and set(seen) == {2}


@pytest.mark.slow
def test_a_blind_first_match_finds_a_large_first_motion() -> None:
    """The sparse world at 2 Hz: the first motion is 3.0 m and 8.7 deg, the prediction no motion at all. The
    ground's rings move with the sensor and hold a match started there at no motion (2.8 m short); the blind
    level-1 match (coarse to fine, on the points above the ground) finds the step. Off, with the search for want of
    a velocity off too, the old failure shows."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    sensor = sensor_preset("hdl64e", columns=720)
    sc, kept = stress_scenario("2hz", sensor, length=300.0, seed=0, world=WorldConfig(preset="sparse", length=300.0,
                                                                                       laps=1))  # fmt: skip
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in kept[:4]]
    gt = np.array([s.T_world_lidar for s in scans])

    def first_step_error(cfg: MimSlamConfig) -> float:
        slam = MimSlam(cfg)
        for s in scans:
            slam.process(s)
        E = slam.result().poses
        D = se3.inverse(se3.inverse(gt[0]) @ gt[1]) @ (se3.inverse(E[0]) @ E[1])
        return float(np.linalg.norm(D[:3, 3]))

    assert np.linalg.norm(gt[1][:3, 3] - gt[0][:3, 3]) > 2.5
    assert first_step_error(MimSlamConfig(levels=2)) < 0.2
    # That first match is degenerate (the sparse world's ground holds z, roll and pitch; little else x, y): the log
    # says that the velocity it starts is unchecked, once, at that frame.
    slam = MimSlam(MimSlamConfig(levels=2))
    for s in scans:
        slam.process(s)
    said = [line for line in slam.result().log if "first motion's match is degenerate" in line]
    assert len(said) == 1 and said[0].startswith(f"frame {scans[1].index}:"), slam.result().log
    plain = {"blind_without_ground": False, "blind_pyramid_voxel_sizes": ()}
    no_search = RecoveryConfig(search_without_velocity=False)
    assert first_step_error(MimSlamConfig(levels=2, recovery=no_search, **plain)) > 1.0
    # The search for want of a velocity catches most of that failure on its own (0.34 m).
    assert first_step_error(MimSlamConfig(levels=2, **plain)) < 0.5


def _first_step_errors(name: str, seed: int, recovery: dict[str, bool]) -> list[float]:
    """Translation error (m) of each of the first three motions of a stress preset's draw (4 scans, levels 1+2)."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    world = WorldConfig(preset="sparse", length=300.0, laps=1)
    sc, kept = stress_scenario(name, sensor_preset("hdl64e", columns=720), length=300.0, seed=seed, world=world)
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in kept[:4]]
    slam = MimSlam(MimSlamConfig(levels=2, recovery=RecoveryConfig(**recovery)))
    for s in scans:
        slam.process(s)
    gt, E = np.array([s.T_world_lidar for s in scans]), slam.result().poses
    steps = [se3.inverse(se3.inverse(gt[k - 1]) @ gt[k]) @ (se3.inverse(E[k - 1]) @ E[k]) for k in (1, 2, 3)]
    return [float(np.linalg.norm(D[:3, 3])) for D in steps]


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "seed", "off", "bound", "old"),
    [
        # The blind match locked onto other trees, 5.7 m off, and every later match kept that speed (ATE 26 m).
        ("2hz", 1, {"search_without_velocity": False}, 0.2, 3.0),
        # Ranked on all points, the ground's rings made a start near no motion the winner (2.4 m short).
        ("2hz", 0, {"rank_above_ground": False}, 0.1, 1.0),
        # Ranked on a sweep deskewed with no motion, a hypothesis 0.36 m off beat level 2's continuous-time answer
        # (each hypothesis deskewed with its own motion, or both sweeps matched raw, prevents it).
        ("regular", 0, {"raw_first_motion": False, "deskew_hypotheses": False}, 0.1, 0.3),
        # Every start slid along the ground, 1.5 m or more from the 3 m step: the grid's start finds it ...
        ("2hz", 3, {"blind_grid": False}, 0.1, 3.0),
        # ... and ranks first only when both sweeps are matched raw: against a first scan deskewed with level 1's
        # wrong motion (6.7 m) the truth fit worse than a wrong answer did.
        ("2hz", 3, {"raw_first_motion": False}, 0.1, 3.0),
    ],
)
def test_the_first_motion_is_searched_and_ranked_fairly(
    name: str, seed: int, off: dict[str, bool], bound: float, old: float
) -> None:
    """The first motion has no velocity to check it: the search runs (``search_without_velocity``), with a start
    from a correlative grid (``blind_grid``), on both sweeps as swept (``raw_first_motion``), ranks its hypotheses
    on the points above the ground (``rank_above_ground``), and the level's answer stands unless beaten. Each
    option off shows its failure on the first motion (the bounds can fail)."""
    assert _first_step_errors(name, seed, {})[0] < bound
    assert _first_step_errors(name, seed, off)[0] > old


@pytest.mark.slow
def test_a_degenerate_start_takes_its_horizontal_motion_above_the_ground() -> None:
    """The sparse world's drop20 draw of seed 3 starts where little but the ground constrains x, y and yaw (every
    match degenerate there), and the ground's rings, moving with the sensor, pull the horizontal motion towards
    none: the whole scan's matches kept the first 0.6 m steps 0.15-0.17 m short, the four-sweep gap after them
    multiplied that speed error, and the pose was 0.87 m off after 0.6 s (the seed's ATE 0.175 m). With x, y and
    yaw from the points above the ground (``degenerate_above_ground``) it stays within 0.1 m: there the
    points above the ground reject the whole scan's answer, so the chi-square gate lets the split through."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    sensor = sensor_preset("hdl64e", columns=720)
    world = WorldConfig(preset="sparse", length=300.0, laps=1)
    sc, kept = stress_scenario("drop20", sensor, length=300.0, seed=3, world=world)
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in kept[:6]]
    gt = np.array([s.T_world_lidar for s in scans])
    gt = np.linalg.inv(gt[0]) @ gt
    assert scans[3].stamp - scans[2].stamp > 0.35  # the gap after the first steps

    def worst_position_error(cfg: MimSlamConfig) -> float:
        slam = MimSlam(cfg)
        E = np.array([slam.process(s).T_world_lidar for s in scans])
        return float(np.max(np.linalg.norm(E[:, :3, 3] - gt[:, :3, 3], axis=1)))

    assert worst_position_error(MimSlamConfig(levels=2, degenerate_above_ground=True)) < 0.1
    # The split only while the local map is the first keyframe's scan alone (single_keyframe_above_ground) covers
    # these six frames: measured 0.081 m, as with the split everywhere.
    assert worst_position_error(MimSlamConfig(levels=2, single_keyframe_above_ground=True)) < 0.1
    # Without either (the default): 1.02 m with the first motion searched against a first scan deskewed with level
    # 1's motion; 0.36 m with both sweeps matched raw (the search's start is better, level 2 still pulls it short).
    before = RecoveryConfig(raw_first_motion=False)
    assert worst_position_error(MimSlamConfig(levels=2, recovery=before)) > 0.5
    assert worst_position_error(MimSlamConfig(levels=2)) > 0.25


def test_horizontal_chi2_of_a_split() -> None:
    """The gate's statistic: the x, y, yaw change in the target frame (t = t^ + dt, R = Exp(dtheta) R^) under the
    covariance's x, y, yaw block; z, roll and pitch play no part; NaN without a usable covariance."""
    T0 = se3.exp(np.array([1.0, 2.0, 0.3, 0.01, -0.02, 0.4]))
    T1 = T0.copy()
    T1[:3, 3] += (0.03, -0.04, 0.5)  # 3 and 4 sd in x and y; z is not judged
    T1[:3, :3] = se3.so3_exp(np.array([0.0, 0.0, 0.002])) @ T0[:3, :3]  # 2 sd in yaw
    cov = np.diag([1e-4, 1e-4, 1e-9, 1e-9, 1e-9, 1e-6])
    assert horizontal_chi2(T0, T1, cov) == pytest.approx(9.0 + 16.0 + 4.0, rel=1e-6)
    assert horizontal_chi2(T0, T0, cov) == 0.0
    assert math.isnan(horizontal_chi2(T0, T1, None))
    assert math.isnan(horizontal_chi2(T0, T1, np.full((6, 6), np.nan)))


@pytest.mark.slow
def test_a_well_constrained_degenerate_match_keeps_the_whole_scan() -> None:
    """The degeneracy test is relative (the weakest eigenvalue against the largest): where the ground is most of a
    scan (the sparse world with the 2 km benchmark's HDL-64E) it calls nearly every match degenerate in x and y,
    though the structure above the ground fixes them to millimetres. Splitting all of them swapped the whole scan's
    answer for that of a seventh of its points (the 2 km sparse sequence: step error 6.4 -> 7.4 mm RMS, ATE
    0.0228 -> 0.0239 m); with the chi-square gate the split replaces it only where the points above the ground
    reject it (there 81 of 6661 degenerate matches at the default 99.9 % point; ATE 0.0203 m)."""
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset

    sc = make_scenario(WorldConfig(preset="sparse", length=300.0, laps=1), sensor_preset("hdl64e"), seed=1)
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in range(20)]

    def counts(cfg: MimSlamConfig) -> dict[str, int]:
        slam = MimSlam(cfg)
        for s in scans:
            slam.process(s)
        return slam.result().counts

    on = {"degenerate_above_ground": True}
    gated = counts(MimSlamConfig(levels=2, **on))
    every = counts(MimSlamConfig(levels=2, degenerate_split_chi2=0.0, **on))
    matches = 2 * (len(scans) - 1)
    assert gated["degenerate"] >= 0.9 * (len(scans) - 1)  # the relative test calls almost every frame degenerate
    assert every["degenerate_split"] >= 0.9 * matches
    assert gated["degenerate_split"] <= 0.5 * matches


@pytest.mark.slow
def test_a_frame_nothing_explains_is_lost_and_the_map_reanchors() -> None:
    """A scan that fits nothing (seeded random points off the ground, stamped in sequence) passes no hypothesis:
    the frame is marked lost, logged, its keyframe's odometry edge carries the platform's motion limits as stds,
    the map re-anchors and the frames after it are tracked again."""
    scans = _urban(16)
    K = 8
    rng = np.random.default_rng(3)
    noise = np.column_stack([rng.uniform(-30, 30, (3000, 2)), rng.uniform(2, 20, 3000)])
    seq = scans[:K] + [LidarScan(noise, scans[K].stamp, scans[K].index)] + scans[K + 1 :]
    slam = MimSlam(MimSlamConfig(levels=2, local_map_keyframes=10, keyframe_distance=3.0))
    frames = [slam.process(s) for s in seq]
    res = slam.result()
    assert frames[K] is not None and frames[K].lost, res.log
    assert res.judgement["frames_lost"] >= 1
    assert any(f"frame {scans[K].index}: LOST" in line for line in res.log)
    assert slam.keyframes.anchor > 0
    lost_kf = frames[K].keyframe
    assert lost_kf is not None
    edge = next(e for e in res.graph.edges if e.kind is EdgeKind.ODOMETRY and e.j == lost_kf)
    assert np.sqrt(1.0 / np.diag(edge.information))[0] >= 1.0  # metres: the motion limits, not a registration
    # After the re-anchor the pipeline goes on: the frames after the lost one are tracked again.
    after = [f for f in frames[K + 2 :] if f is not None]
    assert after and all(not f.lost for f in after), [(f.index, f.lost) for f in after]


# ------------------------------------------------------------------------------------------ the stress presets

STRESS_SWEEPS = 100  # 10 s of the sparse world at 6 m/s: 60 m


def _stress_run(
    name: str, seed: int, config: MimSlamConfig | None = None, sweeps: int | None = None
) -> tuple[MimSlam, list[LidarScan]]:
    """The pipeline (``config``, default: the default levels 1+2) over 10 s (``sweeps`` sweeps of 0.1 s) of stress
    preset ``name``'s draw ``seed`` of the sparse world."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    world = WorldConfig(preset="sparse", length=300.0, laps=1)
    sc, kept = stress_scenario(name, sensor_preset("hdl64e", columns=720), length=300.0, seed=seed, world=world)
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in kept if k < (STRESS_SWEEPS if sweeps is None else sweeps)]
    slam = MimSlam(config or MimSlamConfig(levels=2))
    for s in scans:
        slam.process(s)
    return slam, scans


@pytest.fixture(scope="module")
def stress_runs() -> dict[str, tuple[float, float, dict[str, int]]]:
    """Each stress preset over the same 10 s of the same route: (ATE, path length, judgement counts)."""
    from icpslam.sim.lidar3d import STRESS_PRESETS

    out = {}
    for name in STRESS_PRESETS:
        slam, scans = _stress_run(name, seed=0)
        gt = np.array([s.T_world_lidar for s in scans])
        path = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
        out[name] = (_ate(slam, scans), path, slam.result().judgement)
    return out


STRESS = ["2hz", "drop20", "turns60", "cone70"]


@pytest.mark.slow
@pytest.mark.parametrize("name", STRESS)
def test_stress_preset_loses_no_frame(stress_runs: dict[str, tuple[float, float, dict[str, int]]], name: str) -> None:
    _, path, judgement = stress_runs[name]
    assert path > 40.0
    assert judgement["frames_lost"] == 0, judgement


NOT_REACHED = {"turns60", "cone70"}
"""Presets whose ATE is still above twice the regular preset's (issue 18, item 7 not reached there): strict xfails,
so that reaching the target shows."""


@pytest.mark.slow
@pytest.mark.parametrize(
    "name",
    [
        pytest.param(n, marks=pytest.mark.xfail(strict=True, reason="issue 18 item 7: ATE above 2x regular"))
        if n in NOT_REACHED
        else n
        for n in STRESS
    ],
)
def test_stress_preset_ate_within_twice_the_regular(
    stress_runs: dict[str, tuple[float, float, dict[str, int]]], name: str
) -> None:
    ate = stress_runs[name][0]
    regular_ate = stress_runs["regular"][0]
    assert ate <= 2.0 * regular_ate, (name, ate, regular_ate)


@pytest.mark.slow
def test_a_degenerate_start_stays_within_twice_the_regular() -> None:
    """Seed 3's degenerate start (:func:`test_a_degenerate_start_takes_its_horizontal_motion_above_the_ground`):
    drop20 was 0.175 m against the regular preset's 0.045 m (the first steps' speed error multiplied by a
    four-sweep gap); with the horizontal motion from the structure above the ground (``degenerate_above_ground``
    on) it is within twice the regular preset's over the 10 s."""
    cfg = MimSlamConfig(levels=2, degenerate_above_ground=True)
    ates = {name: _ate(*_stress_run(name, seed=3, config=cfg)) for name in ("regular", "drop20")}
    assert ates["drop20"] <= 2.0 * ates["regular"], ates


@pytest.mark.slow
@pytest.mark.parametrize("seed", [3, 5])
def test_the_2hz_preset_holds_where_its_first_step_was_missed(seed: int) -> None:
    """Seeds 3 and 5 of the 2 Hz preset ended 7.9 and 1.5 m off: no start of the first motion's search reached the
    3 m step and the constant-velocity model carried the wrong speed. With the grid start and both sweeps matched
    raw (``blind_grid``, ``raw_first_motion``) they are within twice the regular preset's ATE over the 10 s
    (measured 0.026 and 0.041 m against 0.050 and 0.041 m)."""
    ates = {name: _ate(*_stress_run(name, seed=seed)) for name in ("regular", "2hz")}
    assert ates["2hz"] <= 2.0 * ates["regular"], ates


@pytest.mark.slow
def test_continuous_time_holds_the_turning_preset(stress_runs: dict[str, tuple[float, float, dict[str, int]]]) -> None:
    """turns60 is limited by the deskew (the yaw rate reverses every second): the rigid registration of sweeps
    deskewed with the last motion (``continuous_time: off``) against the default, which estimates each sweep's
    twist with its pose. Measured on seed 0: 0.142 m against 0.032 m."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    world = WorldConfig(preset="sparse", length=300.0, laps=1)
    sc, kept = stress_scenario("turns60", sensor_preset("hdl64e", columns=720), length=300.0, seed=0, world=world)
    sim = sc.simulator()
    scans = [sim.frame(k).scan for k in kept if k < STRESS_SWEEPS]
    slam = MimSlam(MimSlamConfig(levels=2, continuous_time="off"))
    for s in scans:
        slam.process(s)
    rigid = _ate(slam, scans)
    assert stress_runs["turns60"][0] < 0.5 * rigid, (stress_runs["turns60"][0], rigid)


# ------------------------------------------------------------------------------------- metrics and summary


@pytest.mark.data
def test_rejections_by_reason_in_metrics_and_summary(shared_data: Path, tmp_path: Path) -> None:
    seq = shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05"
    out = tmp_path / "run"
    assert main(["slam3d", str(seq), "--out", str(out), "--count", "5", "--quiet", "--no-plots"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for level in (1, 2):
        for reason in REASONS:
            assert isinstance(m[f"rejected_level{level}_{reason}"], int)
    for key in ("frames_recovered", "frames_lost", "frames_searched_blind", "recovered_by_yaw"):
        assert isinstance(m[key], int)
    names = [name for name, _ in summary_rows(m)]
    assert "level 1 matches rejected" in names and "frames lost (re-anchored)" in names
    header = (out / "frames.csv").read_text().splitlines()[0].split(",")
    assert {"level1_verdict", "level2_verdict", "recovered", "lost"} <= set(header)
    # Summary of a run with rejections names their reasons.
    m2 = {**m, "count_level1_failures": 3, "rejected_level1_overlap": 2, "rejected_level1_deviation": 1}
    row = dict(summary_rows(m2))["level 1 matches rejected"]
    assert row == "3 (overlap 2, deviation 1)"
    # The degenerate matches kept are counted against the matched frames (all but the first).
    assert dict(summary_rows(m))["degenerate matches kept"] == f"{m['count_degenerate']} of {m['frames_processed'] - 1}"
    m3 = {**m, "count_degenerate": 4}
    assert dict(summary_rows(m3))["degenerate matches kept"] == f"4 of {m['frames_processed'] - 1}"


def test_auto_sweep_motion_switches_to_decoupled_on_a_swinging_sensor() -> None:
    """turns60 (the sensor swings at up to 60 deg/s while it drives straight on): ``sweep_motion: auto`` leaves the
    screw within the first 1.5 s, says so in the log, and counts the frames under each model."""
    slam, scans = _stress_run("turns60", 0, MimSlamConfig(levels=2, sweep_motion="auto"), sweeps=25)
    res = slam.result()
    switches = [line for line in res.log if "motion model screw -> decoupled" in line]
    assert switches, res.log
    counts = res.counts
    assert 0 < counts["motion_screw_frames"] <= 15 and counts["motion_decoupled_frames"] > 0
    assert counts["motion_decoupled_frames"] + counts["motion_screw_frames"] == len(scans)
