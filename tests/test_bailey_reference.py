"""Bailey's FastSLAM 2.0 reference runs: the reader, its errors, the replay of their inputs and the CLI."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.bailey_reference import read_bailey_reference
from icpslam.datasets.registry import reader_for
from icpslam.errors import DataFormatError, DataNotFoundError
from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.fastslam.replay import reference_log, reference_metrics
from icpslam.sim.landmarks import bailey_world, drive, range_bearing


@pytest.fixture
def seed1(shared_data: Path) -> Path:
    return shared_data / "multirobot" / "bailey_reference" / "seed1"


def _truncate(src: Path, dst: Path, k_max: int) -> Path:
    """A valid small reference folder: the first ``k_max`` steps of every per-step file."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.suffix != ".csv" or f.name == "landmarks_estimate.csv":
            shutil.copy(f, dst / f.name)
            continue
        lines = f.read_text().splitlines()
        keep = [lines[0]] + [ln for ln in lines[1:] if int(ln.split(",")[0]) <= k_max]
        (dst / f.name).write_text("\n".join(keep) + "\n")
    return dst


@pytest.fixture(scope="module")
def pristine(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from conftest import skip_unless_required
    from icpslam.data import data_root

    src = data_root() / "multirobot" / "bailey_reference" / "seed1"
    if not src.is_dir():
        skip_unless_required(f"{src} not found (set ICPSLAM_DATA)", "it")
    return _truncate(src, tmp_path_factory.mktemp("ref") / "small", 400)


@pytest.fixture
def small(pristine: Path, tmp_path: Path) -> Path:
    """A fresh copy of the first 400 steps of seed 1 (tests edit it)."""
    return Path(shutil.copytree(pristine, tmp_path / "small"))


def test_reader_matches_the_readme_counts_and_our_simulator(seed1: Path) -> None:
    ref = read_bailey_reference(seed1)
    assert reader_for(seed1, "landmark_reference").name == "bailey_reference"
    assert ref.seed == 1 and ref.n_steps == 17382 and ref.n_landmarks == 35
    assert ref.observation_steps.size == 1931 and ref.obs_ids.size == 2050
    assert np.array_equal(ref.observation_steps, np.arange(9, 17382, 9)[: ref.observation_steps.size])
    assert int(ref.resampled.sum()) == ref.summary["number_of_resamples"]
    assert np.isfinite(ref.landmarks_best).all(axis=1).sum() == ref.summary["n_landmarks_mapped"] == 30
    # Bearings are the simulator's unwrapped ones: some lie outside [-pi, pi].
    assert np.abs(ref.obs_z[:, 1]).max() > np.pi
    # Our simulator drives the same true path, observes on the same steps and the same landmarks.
    sim_cfg, _ = preset("bailey")
    world = bailey_world()
    poses, u, steps = drive(world.waypoints, sim_cfg)
    np.testing.assert_allclose(poses, ref.true_poses, atol=1e-9)
    np.testing.assert_allclose(u, ref.true_controls, atol=1e-12)
    np.testing.assert_array_equal(steps, ref.observation_steps)
    np.testing.assert_allclose(world.landmarks, ref.true_landmarks)
    # The noise in the inputs is the noise our filter assumes (the bailey preset = configfile.m): 17,382 and 2,050
    # samples put the std within 2 % of it.
    du = ref.controls - ref.true_controls
    dz = ref.obs_z - ref.obs_z_true
    np.testing.assert_allclose(
        du.std(axis=0), [sim_cfg.sigma_speed_mps, np.radians(sim_cfg.sigma_steer_deg)], rtol=0.02
    )
    np.testing.assert_allclose(dz.std(axis=0), [sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad], rtol=0.02)
    z = range_bearing(ref.true_poses[ref.obs_step], ref.true_landmarks)[np.arange(ref.obs_ids.size), ref.obs_ids]
    np.testing.assert_allclose(z[:, 0], ref.obs_z_true[:, 0], atol=1e-9)
    np.testing.assert_allclose(np.cos(z[:, 1] - ref.obs_z_true[:, 1]), 1.0, atol=1e-12)


def test_reference_scored_by_our_metrics_reproduces_its_summary(seed1: Path) -> None:
    ref = read_bailey_reference(seed1)
    m = reference_metrics(ref, reference_log(ref))
    s = ref.summary
    assert m["final_pose_error_m"] == pytest.approx(s["final_pose_error_m"], rel=1e-9)
    assert m["pose_rmse_m"] == pytest.approx(s["pose_rmse_m"], rel=1e-4)  # we average k = 0..K, it k = 1..K
    assert m["landmark_rmse_m"] == pytest.approx(s["landmark_rmse_unaligned_m"], rel=1e-9)
    assert m["landmark_rmse_aligned_m"] == pytest.approx(s["landmark_rmse_aligned_m"], rel=1e-9)
    assert m["n_resamples"] == s["number_of_resamples"] and m["n_map_landmarks"] == s["n_landmarks_mapped"]
    w, sw = reference_metrics(ref, reference_log(ref), "wmean"), s["weighted_mean_estimate"]
    assert w["final_pose_error_m"] == pytest.approx(sw["final_pose_error_m"], rel=1e-9)
    assert w["pose_rmse_m"] == pytest.approx(sw["pose_rmse_m"], rel=1e-4)
    assert w["landmark_rmse_m"] == pytest.approx(sw["landmark_rmse_unaligned_m"], rel=1e-9)
    assert w["landmark_rmse_aligned_m"] == pytest.approx(sw["landmark_rmse_aligned_m"], rel=1e-9)


def _edit(folder: Path, name: str, line: int, text: str | None) -> None:
    lines = (folder / name).read_text().splitlines()
    if text is None:
        del lines[line - 1]
    else:
        lines[line - 1] = text
    (folder / name).write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    ("name", "line", "text", "message"),
    [
        ("truth.csv", 1, "k,t,x,y,phi", "expected the header"),
        ("controls.csv", 5, "4,3.0,0.1,3", "expected 5 comma-separated values"),
        ("controls.csv", 5, "4,3.0,abc,3,0.1", "not numbers"),
        ("truth.csv", 3, "2,0.05,nan,0,0", "non-finite x_m"),
        ("estimate.csv", 4, None, "expected control step k = 3"),
        ("estimate.csv", 4, "", "blank line inside the table"),
        ("observations.csv", 2, "9,0.225,36,25.9,-1.47,1,1,25.8,-1.47", "landmark_id must be an integer in [1, 35]"),
        ("observations.csv", 2, "9,0.225,1,-25.9,-1.47,1,1,25.8,-1.47", "negative range"),
        ("observations.csv", 2, "5,0.125,1,25.9,-1.47,1,1,25.8,-1.47", "not an observation step"),
        ("observation_steps.csv", 2, "9,0.225,3,0,2,0", "n_visible = 3 at step 9"),
        ("observation_steps.csv", 3, "9,0.45,2,2,0,1", "steps must be increasing"),
        ("resampling.csv", 2, "18,0.45,99.9,2,369.5,0,2", "resampled must be an integer in [0, 1]"),
    ],
)
def test_malformed_files_name_file_and_line(small: Path, name: str, line: int, text: str | None, message: str) -> None:
    read_bailey_reference(small)  # the truncated folder itself is valid
    _edit(small, name, line, text)
    with pytest.raises(DataFormatError, match=re.escape(message)) as exc:
        read_bailey_reference(small)
    assert exc.value.path == str(small / name)
    assert exc.value.line == line


def test_missing_and_broken_files(small: Path, tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError, match="not found"):
        read_bailey_reference(tmp_path / "nowhere")
    (small / "summary.json").write_text("{not json")
    with pytest.raises(DataFormatError, match=r"summary\.json.*not valid JSON"):
        read_bailey_reference(small)
    (small / "summary.json").write_text(json.dumps({"seed": 1, "pose_rmse_m": 1.0}))
    with pytest.raises(DataFormatError, match="final_pose_error_m"):
        read_bailey_reference(small)
    (small / "controls.csv").unlink()
    with pytest.raises(DataNotFoundError, match=r"controls\.csv"):
        read_bailey_reference(small)
    (small / "truth.csv").write_text("")
    with pytest.raises(DataFormatError, match=r"truth\.csv: empty file"):
        read_bailey_reference(small)


def test_replay_cli_writes_the_run_folder(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay"
    assert main(["fastslam", "replay", str(small), "--out", str(out), "--particles", "20", "--quiet"]) == 0
    for name in (
        "config.yaml",
        "metrics.json",
        "trajectory_tum.txt",
        "ground_truth_tum.txt",
        "landmarks.csv",
        "paths.png",
        "errors.png",
        "log.txt",
    ):
        assert (out / name).is_file(), name
    m = json.loads((out / "metrics.json").read_text())
    assert m["n_control_steps"] == 400 and m["n_scans"] == 44
    assert m["reference_seed"] == 1 and m["reference_final_pose_error_m"] > 0
    assert m["final_pose_error_m"] > 0 and "nees_median" in m and "reference_summary_pose_rmse_m" in m
    assert np.loadtxt(out / "trajectory_tum.txt").shape == (401, 8)
    assert "fastslam replay" in (out / "config.yaml").read_text()
    assert not (tmp_path / "bad1").exists() and not (tmp_path / "bad2").exists()
    assert main(["fastslam", "replay", str(tmp_path / "nowhere"), "--out", str(tmp_path / "bad1"), "--quiet"]) == 1
    bad = ["fastslam", "replay", str(small), "--out", str(tmp_path / "bad2"), "--set", "association=unknown", "-q"]
    assert main(bad) == 1
    assert not (tmp_path / "bad1").exists() and not (tmp_path / "bad2").exists()  # nothing written on an error


def test_unwrapped_bearings_give_the_same_estimate_as_wrapped_ones(seed1: Path, tmp_path: Path) -> None:
    """The reference's bearings are not wrapped (atan2 - phi + noise); the filter wraps every innovation and uses
    the bearing of a new landmark only through cos / sin, so wrapping them first changes nothing."""
    from dataclasses import replace

    from icpslam.fastslam import run_fastslam
    from icpslam.geometry.se2 import wrap_angle

    ref = read_bailey_reference(_truncate(seed1, tmp_path / "first_minute", 2400))
    log = reference_log(ref)
    assert np.abs(log.z[:, 1]).max() > np.pi  # from k = 2223 on, landmark 32 is seen at bearings near -5.27 rad
    z = log.z.copy()
    z[:, 1] = wrap_angle(z[:, 1])
    sim_cfg, fs_cfg = preset("bailey", None, {"n_particles": 30})
    runs = [
        run_fastslam(lg, fs_cfg, bicycle_model(sim_cfg), 0.1, sim_cfg.sigma_bearing_rad, np.random.default_rng(3))
        for lg in (log, replace(log, z=z))
    ]
    np.testing.assert_allclose(runs[0].path, runs[1].path, atol=1e-9)
    np.testing.assert_allclose(runs[0].final.map.means, runs[1].final.map.means, atol=1e-9)


@pytest.mark.slow
def test_replay_of_reference_seed1_is_as_accurate_as_the_reference(seed1: Path) -> None:
    """Our filter on the reference's own inputs against the reference's figures (read from its summary.json).

    The reference is one random draw of its filter; over the benchmark's five filter seeds ours spans 1.6-11.4 m of
    landmark RMSE on this input, and the reference's 3.05 m lies between our second and third best
    (benchmarks/results/fastslam.md). So this asserts no systematic gap (our median of three filter seeds within
    1.5 x the reference on the map, the map after alignment and the final pose) and the same resampling behaviour
    (the number of resamplings within 5 %), not an order between single draws."""
    from icpslam.fastslam.replay import replay

    ref = read_bailey_reference(seed1)
    sim_cfg, fs_cfg = preset("bailey")
    reps = [replay(ref, fs_cfg, sim_cfg, np.random.default_rng(f)) for f in (1, 2, 3)]
    s = ref.summary

    def median(key: str) -> float:
        return float(np.median([r.metrics[key] for r in reps]))

    assert median("landmark_rmse_m") <= 1.5 * s["landmark_rmse_unaligned_m"]
    assert median("landmark_rmse_aligned_m") <= 1.5 * s["landmark_rmse_aligned_m"]
    assert median("final_pose_error_m") <= 1.5 * s["final_pose_error_m"]
    for r in reps:
        assert abs(int(r.metrics["n_resamples"]) - s["number_of_resamples"]) <= 0.05 * s["number_of_resamples"]
        assert r.reference_metrics["landmark_rmse_m"] == pytest.approx(s["landmark_rmse_unaligned_m"], rel=1e-9)


def _bailey_fastslam2(ref, n: int, rng: np.random.Generator):  # type: ignore[no-untyped-def]
    """Bailey and Nieto's fastslam2_sim.m loop written out particle by particle with explicit inverses (predict.m,
    sample_proposal.m, feature_update.m, add_feature.m, resample_particles.m with stratified_resample.m), on the
    reference's inputs. It draws from ``rng`` in the order our filter does (one (n, 3) normal block per update, n
    uniforms per resampling), so both see the same random numbers. Returns poses, landmark means, weights."""
    from icpslam.geometry.se2 import wrap_angle

    Q = np.diag([0.3**2, np.radians(3.0) ** 2])
    R = np.diag([0.1**2, np.radians(1.0) ** 2])
    B, dt = 4.0, 0.025
    xv, Pv, w = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.full(n, 1.0 / n)
    xf, Pf = np.zeros((n, ref.n_landmarks, 2)), np.zeros((n, ref.n_landmarks, 2, 2))
    known = np.zeros(ref.n_landmarks, dtype=bool)

    def gauss(v: np.ndarray, S: np.ndarray) -> float:
        return float(np.exp(-0.5 * v @ np.linalg.solve(S, v)) / np.sqrt(np.linalg.det(2 * np.pi * S)))

    def predicted(x: np.ndarray, m: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        dx, dy = m - x[:2]
        d2 = dx * dx + dy * dy
        d = np.sqrt(d2)
        Hv = np.array([[-dx / d, -dy / d, 0.0], [dy / d2, -dx / d2, -1.0]])
        Hf = -Hv[:, :2]
        return np.array([d, np.arctan2(dy, dx) - x[2]]), Hv, Hf @ P @ Hf.T + R

    def innovation(z: np.ndarray, zp: np.ndarray) -> np.ndarray:
        v = z - zp
        v[1] = wrap_angle(v[1])
        return v

    for k in range(1, ref.dt.size + 1):
        V, G = ref.controls[k - 1]
        for i in range(n):  # predict.m
            a = G + xv[i, 2]
            Gv = np.array([[1, 0, -V * dt * np.sin(a)], [0, 1, V * dt * np.cos(a)], [0, 0, 1]])
            Gu = np.array(
                [[dt * np.cos(a), -V * dt * np.sin(a)], [dt * np.sin(a), V * dt * np.cos(a)],
                 [dt * np.sin(G) / B, V * dt * np.cos(G) / B]]
            )  # fmt: skip
            Pv[i] = Gv @ Pv[i] @ Gv.T + Gu @ Q @ Gu.T
            xv[i] = [xv[i, 0] + V * dt * np.cos(a), xv[i, 1] + V * dt * np.sin(a), xv[i, 2] + V * dt * np.sin(G) / B]
            xv[i, 2] = wrap_angle(xv[i, 2])
        rows = np.flatnonzero(ref.obs_step == k)
        zf = [(int(ref.obs_ids[r]), ref.obs_z[r]) for r in rows if known[ref.obs_ids[r]]]
        zn = [(int(ref.obs_ids[r]), ref.obs_z[r]) for r in rows if not known[ref.obs_ids[r]]]
        if zf:
            noise = rng.standard_normal((n, 3))
            for i in range(n):  # sample_proposal.m: one observation at a time, each at the refined mean
                x, P = xv[i].copy(), Pv[i].copy()
                for j, z in zf:
                    zp, Hv, S = predicted(x, xf[i, j], Pf[i, j])
                    P = np.linalg.inv(Hv.T @ np.linalg.inv(S) @ Hv + np.linalg.inv(P))
                    x = x + P @ Hv.T @ np.linalg.inv(S) @ innovation(z, zp)
                xs = x + np.linalg.cholesky(P) @ noise[i]
                xs[2] = wrap_angle(xs[2])
                like = np.prod([gauss(innovation(z, predicted(xs, xf[i, j], Pf[i, j])[0]),
                                      predicted(xs, xf[i, j], Pf[i, j])[2]) for j, z in zf])  # fmt: skip
                d0, d1 = xv[i] - xs, x - xs
                d0[2], d1[2] = wrap_angle(d0[2]), wrap_angle(d1[2])
                w[i] *= like * gauss(d0, Pv[i]) / gauss(d1, P)
                xv[i], Pv[i] = xs, 0.0
                for j, z in zf:  # feature_update.m: EKF of each landmark at the sampled pose
                    zp, Hv, S = predicted(xs, xf[i, j], Pf[i, j])
                    K = Pf[i, j] @ -Hv[:, :2].T @ np.linalg.inv(S)
                    xf[i, j] = xf[i, j] + K @ innovation(z, zp)
                    Pf[i, j] = Pf[i, j] - K @ S @ K.T
            w = w / w.sum()
            if 1.0 / np.sum(w**2) < 0.75 * n:  # resample_particles.m, stratified_resample.m
                c = np.cumsum(w)
                c[-1] = 1.0
                keep = np.minimum(np.searchsorted(c, (np.arange(n) + rng.random(n)) / n, side="right"), n - 1)
                xv, Pv, xf, Pf, w = xv[keep], Pv[keep], xf[keep], Pf[keep], np.full(n, 1.0 / n)
        if zn:
            if not zf:  # the pose is drawn from its prediction
                noise = rng.standard_normal((n, 3))
                for i in range(n):
                    xv[i] = xv[i] + np.linalg.cholesky(Pv[i]) @ noise[i]
                    xv[i, 2] = wrap_angle(xv[i, 2])
                    Pv[i] = 0.0
            for i in range(n):  # add_feature.m
                for j, (r, b) in zn:
                    c, s = np.cos(xv[i, 2] + b), np.sin(xv[i, 2] + b)
                    xf[i, j] = [xv[i, 0] + r * c, xv[i, 1] + r * s]
                    Gz = np.array([[c, -r * s], [s, r * c]])
                    Pf[i, j] = Gz @ R @ Gz.T
            known[[j for j, _ in zn]] = True
    return xv, xf, w, known


def test_bailey_configuration_is_his_fastslam2_step_by_step(small: Path) -> None:
    """The bailey_algorithm preset (proposal="sequential", proposal_iterations=1, weight_form="sampled",
    resampler="stratified"; here without jitter) is Bailey's fastslam2_sim.m: fed the same random numbers on the
    reference's first 400 steps (44 scans, 26 with two re-observed landmarks, 12 resamplings), poses, maps and
    weights agree to round-off. The joint proposal (our default) linearises both observations at one pose and does
    not."""
    from icpslam.fastslam import run_fastslam

    ref = read_bailey_reference(small)
    n = 20
    xv, xf, w, known = _bailey_fastslam2(ref, n, np.random.default_rng(5))
    for over, equal in (({}, True), ({"proposal": "joint"}, False)):
        sim_cfg, fs_cfg = preset("bailey_algorithm", None, {**over, "n_particles": n, "pose_jitter": 0})
        res = run_fastslam(
            reference_log(ref), fs_cfg, bicycle_model(sim_cfg), sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad,
            np.random.default_rng(5),
        )  # fmt: skip
        P = res.filter.particles
        assert res.n_resamples >= 3
        np.testing.assert_array_equal(P.lm_exists[0], known)
        gap = max(np.abs(P.poses - xv).max(), np.abs(P.lm_mean[:, known] - xf[:, known]).max())
        assert (gap < 1e-9) if equal else (gap > 1e-6), (over, gap)
        if equal:
            np.testing.assert_allclose(P.weights(), w, rtol=1e-7, atol=1e-12)
