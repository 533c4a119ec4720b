"""The one multi-robot pipeline: its stages on two simulated robots, both ways through it, the trial record's JSON,
and the one NEES."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.eval.consistency import nees
from icpslam.experiments import multirobot as mr
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.presets import preset
from icpslam.geometry import se2
from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
from icpslam.multirobot.estimate import AlignmentEstimate, fuse_estimates
from icpslam.multirobot.pipeline import (
    MultiRobotConfig,
    RobotInput,
    align_at_every_rendezvous,
    map_robots,
    refine,
    run_pipeline,
)
from icpslam.multirobot.rendezvous import RendezvousMeasurement, rendezvous_transform
from icpslam.multirobot.scenario import rendezvous_steps, robot_inputs, scenario, simulate_rendezvous
from icpslam.sim.landmarks import SimConfig, simulate_fleet


def _robots(seconds: float, every: int, seed: int = 5) -> tuple[list[RobotInput], SimConfig, FastSLAMConfig]:
    """Two robots of the study's world, driving ``seconds`` s, meeting at every ``every``-th rendezvous step."""
    sim_cfg, fs_cfg = preset("paper", {"sigma_steer_deg": 1.0}, {"n_particles": 20})
    world, vehicles = scenario("progressive", np.random.default_rng(0))
    sim_rng, meas_rng, ra, rb = np.random.default_rng(seed).spawn(4)
    n = math.floor(seconds / sim_cfg.dt_control_s)
    la, lb = (lg.truncated(n) for lg in simulate_fleet(world, vehicles, sim_cfg, sim_rng))
    steps = rendezvous_steps(min(la.n_steps, lb.n_steps), sim_cfg.dt_control_s, 1.6)[every - 1 :: every]
    meas, _ = simulate_rendezvous(la, lb, steps, sim_cfg, meas_rng)
    return robot_inputs((la, lb), meas, sim_cfg, fs_cfg.noise_inflation, (ra, rb)), sim_cfg, fs_cfg


def test_every_rendezvous_is_its_own_prior_refined_with_the_maps_of_that_moment() -> None:
    robots, _, fs_cfg = _robots(40.0, 4)
    cfg = MultiRobotConfig()
    runs = map_robots(robots, fs_cfg, cfg, query_map=True)
    steps = align_at_every_rendezvous(runs, 1, 2, cfg, ("rendezvous", "plicp", "oracle"), np.random.default_rng(0))
    assert len(steps) == len(robots[0].sightings[2]) > 5
    assert [s.event.t for s in steps] == sorted(s.event.t for s in steps)
    for s in steps:
        e = s.event
        # stage 2 is eqs 9-12 with both filters' weighted estimates at the rendezvous step (not a fused prior)
        direct = rendezvous_transform(e.pose_a.pose, e.pose_b.pose, e.measurement, e.pose_a.pose_cov, e.pose_b.pose_cov)
        np.testing.assert_array_equal(e.estimate.x, direct.x)
        assert s.estimates["rendezvous"].estimate is e.estimate and not s.estimates["rendezvous"].updated
        # stage 3 is Table I on the maps of that moment
        ma, mb = s.maps
        plain = align_maps(ma, mb, e.estimate, cfg.alignment)
        np.testing.assert_array_equal(s.estimates["plicp"].estimate.x, plain.estimate.x)
        assert s.estimates["plicp"].updated == plain.updated
    assert any(s.estimates["plicp"].updated for s in steps)  # the maps overlap before 40 s


def test_run_pipeline_fuses_every_rendezvous_and_merges_the_final_maps() -> None:
    robots, sim_cfg, fs_cfg = _robots(40.0, 8)
    cfg = MultiRobotConfig(pose_graph_methods=("rendezvous", "plicp"))
    res = run_pipeline(robots, cfg, fs_cfg, methods=("plicp", "point_to_point"))
    (pair,) = res.pairs
    assert (pair.a, pair.b, pair.kind, pair.n_events) == (1, 2, "mutual", len(robots[0].sightings[2]))
    # the prior is every event's eqs 9-12 estimate fused by its covariance
    runs = res.runs
    events = []
    for s_ab, s_ba in zip(robots[0].sightings[2], robots[1].sightings[1], strict=True):
        ea, eb = runs[1].at(s_ab.t), runs[2].at(s_ba.t)
        sr, sp = sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad
        meas = RendezvousMeasurement(s_ab.r, s_ab.phi, s_ba.r, s_ba.phi, sr, sp, sr, sp, s_ab.t)
        events.append(rendezvous_transform(ea.pose, eb.pose, meas, ea.pose_cov, eb.pose_cov))
    np.testing.assert_allclose(pair.estimates["rendezvous"].x, fuse_estimates(events).x, atol=1e-12)
    # refined by Table I with the final maps
    plain = align_maps(runs[1].final_map, runs[2].final_map, pair.estimates["rendezvous"], cfg.alignment)
    np.testing.assert_array_equal(pair.estimates["plicp"].x, plain.estimate.x)
    assert pair.statuses["plicp"] == plain.status == "updated" and pair.statuses["rendezvous"] == "mutual"
    # stage 4: a pose graph per method and the truth, every merged map in robot 1's frame scored against the truth
    assert set(res.frames) == {"rendezvous", "plicp", "truth"}
    assert set(res.merged_scores) == {"rendezvous", "plicp", "truth"}
    assert res.merged_scores["plicp"]["n_wrong_merges"] == 0 and res.merged_scores["plicp"]["landmark_rmse_m"] < 2.0
    assert {r for src in res.merged["plicp"].sources for r, _ in src} == {1, 2}


def test_refine_shares_one_table_i_run_and_rejects_unknown_methods() -> None:
    rng = np.random.default_rng(2)
    lm = rng.uniform(-20, 20, (30, 2))
    T = np.array([3.0, -2.0, 0.4])
    covs = np.tile(np.eye(2) * 0.01, (30, 1, 1))
    lm_b = se2.transform_points(se2.inverse(se2.from_xytheta(T)), lm)
    ma, mb = LocalMap(np.arange(30), lm, covs), LocalMap(np.arange(30), lm_b, covs)
    prior = AlignmentEstimate(T + [0.5, -0.4, 0.03], np.diag([0.3, 0.3, 0.01]))
    out = refine(prior, ma, mb, ("rendezvous", "plicp", "fused_plicp", "oracle"), MapAlignmentConfig(), rng)
    np.testing.assert_allclose(out["plicp"].estimate.x, T, atol=1e-9)
    np.testing.assert_allclose(out["oracle"].estimate.x, T, atol=1e-9)
    # without the particles the fused method is the independent fusion of align_maps(fuse=True)
    fused = align_maps(ma, mb, prior, MapAlignmentConfig(fuse=True))
    np.testing.assert_array_equal(out["fused_plicp"].estimate.x, fused.estimate.x)
    assert out["fused_plicp"].map_calibrated is None
    with pytest.raises(InputError, match="unknown alignment method"):
        refine(prior, ma, mb, ("magic",), MapAlignmentConfig(), rng)


def test_map_robots_needs_two_distinct_robots() -> None:
    robots, _, fs_cfg = _robots(5.0, 1)
    with pytest.raises(InputError, match="two distinct robots"):
        map_robots(robots[:1], fs_cfg, MultiRobotConfig())
    with pytest.raises(InputError, match="two distinct robots"):
        map_robots([robots[0], robots[0]], fs_cfg, MultiRobotConfig())


# ----------------------------------------------------------------------------------------------- the trial record

# Records as the study wrote them before the record was a dataclass (trials.jsonl lines of a study folder).
OLD_LINES = (
    '{"setting": "paper", "trial": 3, "aligned": false, "message": "InputError: bad"}',
    '{"setting": "paper", "trial": 4, "aligned": false, "retry": true, "message": "unexpected ValueError: x"}',
    '{"setting": "obs_x2", "trial": 0, "seed": [2012, 0], "truth": [74.555, -76.09, 2.618], "n_candidate_steps": 12, '
    '"n_unpaired_sightings": 3, "aligned": false, "message": "the robots never observed each other (12 candidate '
    'steps)", "n_steps": 0}',
)


@pytest.mark.parametrize("line", OLD_LINES)
def test_old_records_read_back_and_are_written_byte_for_byte(line: str) -> None:
    rec = mr.TrialRecord.from_json(json.loads(line))
    assert json.dumps(rec.to_json()) == line
    assert not rec.aligned


def test_an_aligned_record_round_trips_and_drops_its_timing() -> None:
    cfg = mr.study_config(trials=1, settings=("paper",), methods=("plicp", "fused_plicp"), max_time_s=30.0,
                          n_particles=10)  # fmt: skip
    rec = mr.run_trial(cfg, "paper", 0)
    line = json.dumps(rec.to_json())
    assert list(json.loads(line))[-4:] == list(mr.TIMING_KEYS)
    back = mr.TrialRecord.from_json(json.loads(line))
    assert back == rec and json.dumps(back.to_json()) == line
    assert "nees_final_map_calibrated" in json.loads(line)["methods"]["fused_plicp"]
    assert "nees_final_map_calibrated" not in json.loads(line)["methods"]["plicp"]
    assert all(k not in rec.without_timing().to_json() for k in mr.TIMING_KEYS)
    with pytest.raises(InputError, match="not a multi-robot study trial record"):
        mr.TrialRecord.from_json({"trial": 1})
    broken = json.loads(line)
    del broken["methods"]["plicp"]["final_error"]
    with pytest.raises(InputError, match="malformed study trial record"):
        mr.TrialRecord.from_json(broken)


# ----------------------------------------------------------------------------------------------- NEES


def test_nees_is_the_quadratic_form_and_undefined_for_a_singular_covariance() -> None:
    rng = np.random.default_rng(4)
    A = rng.normal(size=(50, 3, 3))
    C = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    e = rng.normal(size=(50, 3))
    want = np.array([ei @ np.linalg.inv(Ci) @ ei for ei, Ci in zip(e, C, strict=True)])
    np.testing.assert_allclose(nees(e, C), want, rtol=1e-10)
    # whitened errors of a calibrated estimator: mean dof
    L = np.linalg.cholesky(C)
    z = rng.normal(size=(50, 4000, 3))
    errs = np.einsum("nij,nkj->nki", L, z).reshape(-1, 3)
    assert abs(np.mean(nees(errs, np.repeat(C, 4000, axis=0))) - 3.0) < 0.05
    with pytest.raises(InputError, match="singular"):
        nees(e[:1], np.zeros((1, 3, 3)))
    with pytest.raises(InputError, match="errors"):
        nees(e, C[:3])
