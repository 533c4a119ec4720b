"""Multi-robot study benchmark: time per trial (and its parts), one map alignment beside peers, and the whole
200-trial study's wall time in this process, on a Dask LocalCluster of 1 worker and of 2 workers.
Writes benchmarks/results/multirobot.md.

    .venv/bin/python benchmarks/multirobot.py            # 3 x 200 trials of the paper setting: ~10 min, 2 busy cores
    .venv/bin/python benchmarks/multirobot.py --trials 20

Peers timed side by side: for one alignment of two landmark maps, our Table I loop (PLICP and point-to-point)
against the registration core's ``register(method="point_to_line")`` (the same metric in the generic ICP loop) and
Open3D's point-to-point ``registration_icp`` on the same maps; for the study, the serial loop without Dask against
Dask with 1 and 2 workers.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from icpslam.experiments import multirobot as mr
from icpslam.fastslam.presets import bicycle_model
from icpslam.fastslam.run import run_fastslam
from icpslam.multirobot.alignment import MapAlignmentConfig, align_maps
from icpslam.multirobot.rendezvous import rendezvous_transform, simulate_measurement
from icpslam.multirobot.scenario import scenario
from icpslam.registration import RegistrationConfig, register
from icpslam.sim.landmarks import PAPER_T_1_2, simulate_fleet

OUT = Path(__file__).parent / "results" / "multirobot.md"


def machine() -> str:
    cpu = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import dask

    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"Dask {dask.__version__}, {platform.system()} {platform.release()}"
    )


def load() -> str:
    try:
        return ", ".join(f"{v:.1f}" for v in os.getloadavg())
    except OSError:
        return "?"


def trial_parts(n: int) -> list[str]:
    cfg = mr.study_config(trials=n, settings=("paper",))
    recs = [mr.run_trial(cfg, "paper", i) for i in range(n)]
    rows = ["| part | median s | min s | max s |", "|---|---|---|---|"]
    for key, label in (
        ("time_sim_s", "simulation of both robots and the rendezvous measurements"),
        ("time_filter_s", "FastSLAM 2.0 of both robots (100 particles), estimate read at every rendezvous"),
        ("time_align_s", f"map alignment: {len(cfg.methods) - 1} methods x {recs[0].n_steps} rendezvous steps"),
        ("time_total_s", "whole trial"),
    ):
        v = [float(getattr(r, key)) for r in recs]
        rows.append(f"| {label} | {statistics.median(v):.3f} | {min(v):.3f} | {max(v):.3f} |")
    return rows


def alignment_peers(repeats: int) -> list[str]:
    """One alignment of the two robots' final maps (paper setting, trial 0) from its rendezvous estimate."""
    cfg = mr.study_config()
    sim_cfg, fs_cfg = mr.setting_configs(cfg, "paper")
    world, vehicles = scenario(cfg.scenario, np.random.default_rng(cfg.world_seed), n_landmarks=cfg.n_landmarks)
    rng = np.random.default_rng([cfg.seed, 0])
    sim_rng, fa, fb, meas_rng, _ = rng.spawn(5)
    la, lb = simulate_fleet(world, vehicles, sim_cfg, sim_rng)
    K = min(la.n_steps, lb.n_steps)
    assert la.true_poses is not None and lb.true_poses is not None
    motion = bicycle_model(sim_cfg)
    runs = [
        run_fastslam(lg, fs_cfg, motion, sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad, r, query_steps=[K])
        for lg, r in ((la, fa), (lb, fb))
    ]
    ea, eb = runs[0].queries[0], runs[1].queries[0]
    assert ea.map is not None and eb.map is not None
    m = simulate_measurement(la.true_poses[K], lb.true_poses[K], 0.1, np.radians(1.0), meas_rng)
    prior = rendezvous_transform(ea.pose, eb.pose, m, ea.pose_cov, eb.pose_cov)
    truth = np.array(PAPER_T_1_2)
    import open3d as o3d

    def o3d_p2p() -> np.ndarray:
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.c_[eb.map.means, np.zeros(len(eb.map))]))
        tgt = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.c_[ea.map.means, np.zeros(len(ea.map))]))
        T0 = np.eye(4)
        T0[:2, :2], T0[:2, 3] = prior.T[:2, :2], prior.T[:2, 2]
        est = o3d.pipelines.registration.TransformationEstimationPointToPoint()
        crit = o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=10)
        r = o3d.pipelines.registration.registration_icp(src, tgt, 2.0, T0, est, crit)
        T = np.asarray(r.transformation)
        return np.array([T[0, 3], T[1, 3], np.arctan2(T[1, 0], T[0, 0])])

    def core_plicp() -> np.ndarray:
        T = register(eb.map.means, ea.map.means, init=prior.T, config=core).T_target_source
        return np.array([T[0, 2], T[1, 2], np.arctan2(T[1, 0], T[0, 0])])

    core = RegistrationConfig(method="point_to_line", max_iterations=10, max_correspondence_distance=2.0,
                              max_segment_length=1e9, covariance="none", min_correspondences=6)  # fmt: skip
    cases = {
        "ours: Table I, PLICP (eq 14)": lambda: align_maps(ea.map, eb.map, prior).estimate.x,
        "ours: Table I, point-to-point (eq 13)": lambda: (
            align_maps(ea.map, eb.map, prior, MapAlignmentConfig(method="point_to_point")).estimate.x
        ),
        "ours: Table I, Mahalanobis": lambda: (
            align_maps(ea.map, eb.map, prior, MapAlignmentConfig(method="mahalanobis")).estimate.x
        ),
        "ours: registration core register(point_to_line)": core_plicp,
        "peer: Open3D registration_icp point-to-point": o3d_p2p,
    }
    rows = [
        f"Maps of {len(ea.map)} and {len(eb.map)} landmarks, from the rendezvous estimate of the last step "
        f"(error {np.round(prior.error(truth), 3).tolist()}); gate 2 m, at most 10 iterations.",
        "",
        "| implementation | median ms | ratio to Table I PLICP | error (t_x m, t_y m, theta rad) |",
        "|---|---|---|---|",
    ]
    base = None
    for name, fn in cases.items():
        x = fn()
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        ms = 1e3 * statistics.median(ts)
        base = base or ms
        e = x - truth
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
        rows.append(f"| {name} | {ms:.3f} | {ms / base:.2f} | {np.round(e, 3).tolist()} |")
    return rows


def study_walls(trials: int) -> tuple[list[str], dict[str, float]]:
    cfg = mr.study_config(trials=trials, settings=("paper",))
    rows = [
        "| executor | trials | wall s | wall s per trial | speed-up vs serial | median s inside one trial "
        "| identical records | load avg at start |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ref = None
    walls: dict[str, float] = {}
    serial = None
    for label, workers in (("serial, this process (no Dask)", 0), ("Dask LocalCluster, 1 worker", 1),
                           ("Dask LocalCluster, 2 workers", 2)):  # fmt: skip
        tmp = Path(tempfile.mkdtemp(prefix="icpslam-bench-"))
        la = load()
        t0 = time.perf_counter()
        run = mr.run_study(cfg, tmp, workers=workers)
        wall = time.perf_counter() - t0
        shutil.rmtree(tmp, ignore_errors=True)
        inside = statistics.median(float(r.time_total_s or 0.0) for r in run.records)
        recs = [r.without_timing() for r in run.records]
        ref = ref or recs
        serial = serial or wall
        walls[label] = wall
        rows.append(
            f"| {label} | {trials} | {wall:.1f} | {wall / trials:.2f} | {serial / wall:.2f} | {inside:.2f} "
            f"| {recs == ref} | {la} |"
        )
    return rows, walls


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=200, help="trials of the whole-study timing (the paper: 200)")
    ap.add_argument("--trial-samples", type=int, default=10, help="trials timed part by part")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args(argv)
    cmd = "python benchmarks/multirobot.py" + ("" if args.trials == 200 else f" --trials {args.trials}")
    lines = [
        "# Multi-robot study benchmark",
        "",
        f"Command: `.venv/bin/{cmd}`. Machine: {machine()}. The machine is shared: the load average is given "
        "beside each timing.",
        "",
        f"## One trial, part by part (paper setting, trials 0-{args.trial_samples - 1}, this process; load {load()})",
        "",
        *trial_parts(args.trial_samples),
        "",
        "## One map alignment beside the peers (median of 200 calls)",
        "",
        *alignment_peers(200),
        "",
        f"## The whole study: {args.trials} trials of the paper setting, all methods",
        "",
    ]
    rows, _ = study_walls(args.trials)
    lines += rows
    lines += [
        "",
        "Every trial is seeded from (study seed, trial index) and runs single-threaded (BLAS limited to 1 thread), so"
        " the records are identical whatever the executor (the column 'identical records' compares them without their"
        " timing fields). 'median s inside one trial' is each trial's own wall time where it ran: when it grows with"
        " the number of workers, the workers are sharing cores with other processes of the machine.",
    ]
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
