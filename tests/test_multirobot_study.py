"""The paper's Monte Carlo study: one trial, Dask with 1 and 2 workers, resuming, trials without alignment, CLI."""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.errors import ConfigError, InputError
from icpslam.experiments import multirobot as mr
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.runs.folder import RunFolder
from icpslam.sim.landmarks import SimConfig

# Short runs: 45 s of the routes (72 rendezvous steps, the maps start to overlap after ~30 s), 20 particles.
SHORT = {"max_time_s": 45.0, "n_particles": 20}


def test_one_trial_record_and_the_rendezvous_keeps_until_maps_overlap() -> None:
    cfg = mr.study_config(trials=1, settings=("paper",), **SHORT)
    rec = mr.run_trial(cfg, "paper", 0)
    assert rec.aligned and rec.n_steps == 72
    np.testing.assert_allclose(rec.truth, [74.555, -76.090, 2.618], atol=1e-9)
    ren, pl = rec.methods["rendezvous"], rec.methods["plicp"]
    first = pl.first_update_step
    assert first is not None and first > 10  # no overlap at the start: the rendezvous estimate is kept ...
    e_r, e_p = np.array(ren.error), np.array(pl.error)
    np.testing.assert_array_equal(e_r[: first - 1], e_p[: first - 1])
    assert not np.array_equal(e_r[first - 1], e_p[first - 1])  # ... until more than c correspondences exist
    n_corr = rec.n_correspondences_plicp
    assert all(n <= 5 for n in n_corr[: first - 1]) and n_corr[first - 1] > 5
    assert set(rec.methods) == set(mr.METHODS)
    # a trial is a pure function of (study seed, trial index)
    again = mr.run_trial(cfg, "paper", 0)
    assert again.without_timing() == rec.without_timing()
    other = mr.run_trial(cfg, "paper", 1)
    assert other.methods["rendezvous"].error != rec.methods["rendezvous"].error
    # the record is what trials.jsonl holds: its JSON reads back to the same record, key for key
    line = json.dumps(rec.to_json())
    assert mr.TrialRecord.from_json(json.loads(line)) == rec
    assert json.dumps(mr.TrialRecord.from_json(json.loads(line)).to_json()) == line


def test_results_identical_with_1_and_2_dask_workers_and_in_process(tmp_path: Path) -> None:
    cfg = mr.study_config(trials=2, settings=("paper", "obs_x2"), methods=("plicp",), **SHORT)
    runs = {}
    for w in (0, 1, 2):
        run = mr.run_study(cfg, tmp_path / f"w{w}", workers=w)
        assert run.computed == 4 and len(run.records) == 4
        runs[w] = [r.without_timing() for r in run.records]
    assert runs[1] == runs[0] and runs[2] == runs[0]
    assert mr.metrics(runs[2], cfg) == mr.metrics(runs[0], cfg)


def test_interrupted_study_resumes_where_it_stopped(tmp_path: Path) -> None:
    cfg = mr.study_config(trials=3, settings=("paper",), methods=("plicp",), **SHORT)
    first = mr.run_study(cfg, tmp_path, workers=0)
    path = tmp_path / "trials.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    # as if killed while writing the third record: two complete lines and half of the third
    path.write_text("".join(lines[:2]) + lines[2][: len(lines[2]) // 2])
    seen: list[tuple[int, int]] = []
    again = mr.run_study(cfg, tmp_path, workers=0, progress=lambda d, t: seen.append((d, t)))
    assert again.resumed == 2 and again.computed == 1
    assert seen[0] == (2, 3) and seen[-1] == (3, 3)
    assert [r.without_timing() for r in again.records] == [r.without_timing() for r in first.records]
    assert len(path.read_text().splitlines()) == 3
    # more trials later: only the new ones run
    more = mr.run_study(cfg.replace(trials=4), tmp_path, workers=0)
    assert more.resumed == 3 and more.computed == 1
    # a different study in the same folder is refused
    with pytest.raises(ConfigError, match="other settings"):
        mr.run_study(cfg.replace(seed=99), tmp_path, workers=0)
    assert mr.run_study(cfg.replace(seed=99), tmp_path, workers=0, restart=True).computed == 3


def test_a_changed_filter_default_changes_the_fingerprint(monkeypatch: pytest.MonkeyPatch) -> None:
    """The filter config comes from a preset, not from a StudyConfig field: a library default that changes it (here
    the importance weight's form) must change the fingerprint, so that a study folder does not resume and mix
    trials of the two filters."""
    sc = importlib.import_module("icpslam.experiments.multirobot.study_config")
    cfg = mr.study_config(trials=3, settings=("paper",), methods=("plicp",), **SHORT)
    before = cfg.fingerprint()
    assert cfg.fingerprint() == before  # deterministic
    plain = sc.preset

    def flipped(name: str, sim: Any = None, fastslam: Any = None) -> tuple[SimConfig, FastSLAMConfig]:
        sim_cfg, filt = plain(name, sim, fastslam)
        return sim_cfg, filt.replace(weight_form="sampled" if filt.weight_form == "marginal" else "marginal")

    monkeypatch.setattr(sc, "preset", flipped)
    assert cfg.fingerprint() != before


def test_trials_without_alignment_are_reported_and_the_study_completes(tmp_path: Path) -> None:
    # sensor mode: the robots start 106 m apart at 3 m/s each, so within 8 s they stay more than 30 m apart
    cfg = mr.study_config(trials=2, settings=("paper",), rendezvous_mode="sensor", max_time_s=8.0, n_particles=10)
    out = tmp_path / "study"
    with RunFolder(out, resumable=True) as folder:
        run = mr.run_study(cfg, folder.staging, workers=0)
        assert len(run.records) == 2 and not any(r.aligned for r in run.records)
        assert all("never observed each other" in r.message for r in run.records)
        m = mr.write_products(run, cfg, folder, plots=False)
    assert m["paper_trials_without_alignment"] == 2 and "mae_plicp" not in m
    assert "trial 1: the robots never observed each other" in (out / "tables.md").read_text()
    assert "no alignment: paper trial 0" in (out / "log.txt").read_text()


def test_bad_settings_and_methods_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="unknown setting"):
        mr.study_config(settings=("noisy",))
    with pytest.raises(ConfigError, match="unknown methods"):
        mr.study_config(methods=("magic",))
    assert mr.setting_multipliers("obs_x4") == (4.0, 1.0) and mr.setting_multipliers("ctrl_x8") == (1.0, 8.0)
    cfg = mr.study_config(methods=("plicp",))
    assert cfg.methods == ("rendezvous", "plicp")  # the baseline is always there


def test_cli_experiment_writes_metrics_tables_and_fig3(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ["experiment", "multirobot", "--out", str(out), "--trials", "2", "--settings", "paper,ctrl_x2",
            "--methods", "plicp,point_to_point", "--workers", "0", "--quiet", "--set", "max_time_s=45",
            "--set", "n_particles=20", "--set", "alignment.max_distance_m=2.5"]  # fmt: skip
    rc = main(args)
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("mae_rendezvous", "mae_plicp", "ctrl_x2_mae_rendezvous", "ctrl_x2_mae_point_to_point"):
        assert len(m[key]) == 3 and all(v >= 0 for v in m[key])
    assert m["paper_trials"] == 2
    cfg = (out / "config.yaml").read_text()
    assert "max_distance_m: 2.5" in cfg
    tables = (out / "tables.md").read_text()
    assert "Table III" in tables and "(1.686)" in tables  # the paper's number beside ours
    fig = (out / "fig3.csv").read_text().splitlines()
    assert fig[0].startswith("step,rendezvous_std_t_x") and len(fig) == 73
    assert (out / "fig3.png").stat().st_size > 1000
    assert (out / "routes.png").stat().st_size > 1000
    assert main(["experiment", "multirobot", "--out", str(out), "--settings", "bogus", "--workers", "0"]) == 1


def test_filter_with_rendezvous_queries_is_the_plain_fastslam_run() -> None:
    from icpslam.fastslam import run_fastslam
    from icpslam.fastslam.presets import bicycle_model, preset
    from icpslam.sim.landmarks import paper_scenario, simulate_fleet

    sim_cfg, fs_cfg = preset("paper", None, {"n_particles": 20})
    world, vehicles = paper_scenario(np.random.default_rng(0))
    log = simulate_fleet(world, vehicles, sim_cfg, np.random.default_rng(1))[0].truncated(200)
    args = (log, fs_cfg, bicycle_model(sim_cfg), sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad)
    plain = run_fastslam(*args, np.random.default_rng(2))
    steps = [int(log.scan_step[3]), int(log.scan_step[3]) + 3, 150]  # on a scan step, between scans
    q = run_fastslam(*args, np.random.default_rng(2), query_steps=steps, record_path=False)
    # (the prediction blocks are cut at the query steps: the same filter up to round-off)
    np.testing.assert_allclose(q.final.map.means, plain.final.map.means, atol=1e-9)
    np.testing.assert_allclose(q.final.pose, plain.final.pose, atol=1e-9)
    # at a scan step the query reads the same weighted estimate as run_fastslam (before resampling)
    np.testing.assert_allclose(q.at(steps[0]).pose, plain.scan_pose[3], atol=1e-12)
    np.testing.assert_allclose(q.at(steps[0]).pose_cov, plain.scan_pose_cov[3], atol=1e-12)
    with pytest.raises(InputError, match="no estimate"):
        q.at(5)


def test_progressive_routes_overlap_from_about_step_28_and_keep_growing() -> None:
    import math

    from icpslam.fastslam.presets import preset
    from icpslam.geometry.se2 import relative_pose
    from icpslam.multirobot.scenario import scenario
    from icpslam.sim.landmarks import PAPER_T_1_2, drive, range_bearing, visible

    sim_cfg, _ = preset("paper")
    world, vehicles = scenario("progressive", np.random.default_rng(0))
    np.testing.assert_allclose(relative_pose(vehicles[0].start_pose, vehicles[1].start_pose), PAPER_T_1_2, atol=1e-9)
    runs = [drive(v.waypoints, sim_cfg, v.start_pose) for v in vehicles]
    K = min(P.shape[0] for P, _, _ in runs) - 1
    steps = [round(k / 1.6 / sim_cfg.dt_control_s) for k in range(1, math.floor(K * sim_cfg.dt_control_s * 1.6) + 1)]

    def seen(P: np.ndarray, obs: np.ndarray, upto: int) -> set[int]:
        o = obs[obs <= upto]
        v = visible(range_bearing(P[o], world.landmarks), sim_cfg.max_range_m, math.radians(sim_cfg.fov_deg))
        return set(np.flatnonzero(v.any(axis=0)).tolist())

    common = [len(seen(runs[0][0], runs[0][2], s) & seen(runs[1][0], runs[1][2], s)) for s in steps]
    first = next(i + 1 for i, c in enumerate(common) if c > 5)  # the paper: no update in the first 27 steps
    assert 24 <= first <= 32 and 95 <= len(steps) <= 110  # Fig. 3's axis ends near step 100
    assert common[9] == 0 and common[39] > 2 * common[first - 1]  # no overlap at first, then growing
