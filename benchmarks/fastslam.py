"""FastSLAM benchmark: wall time of full two-loop Bailey runs, scaling with the number of particles, accuracy
over seeds, and MR.CLAM Dataset6 per robot. Writes benchmarks/results/fastslam.md.

    .venv/bin/python benchmarks/fastslam.py            # ~10 min on 2 cores (1,000 and 10,000 particles)
    .venv/bin/python benchmarks/fastslam.py --quick    # fewer repeats, seeds and steps

There is no Python peer to run side by side here; the reference is the README's measurement of Bailey's own
MATLAB FastSLAM 2.0 under GNU Octave 7.3 on this kind of machine (690-880 s per two-loop run, seeds 1-3).
"""

from __future__ import annotations

import argparse
import math
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from _machine import cpu_model
from icpslam.datasets.mrclam import mrclam_log, read_mrclam
from icpslam.fastslam import FastSLAMConfig, MrclamConfig, UnicycleModel, run_fastslam
from icpslam.fastslam.evaluate import dead_reckoning, dead_reckoning_map, map_errors, path_errors, run_metrics, to_world
from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.sim.landmarks import bailey_world, simulate

OUT = Path(__file__).parent / "results" / "fastslam.md"


def machine() -> str:
    cpu = cpu_model()
    import os

    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"{platform.system()} {platform.release()}"
    )


def full_runs(repeats: int) -> list[str]:
    world = bailey_world()
    rows = [
        f"| run | particles | sim s | filter s (median of {repeats}) | total s | control steps/s |",
        "|---|---|---|---|---|---|",
    ]
    for variant, assoc in (("fastslam2", "known"), ("fastslam1", "known"), ("fastslam2", "unknown")):
        sim_cfg, fs_cfg = preset("bailey", None, {"variant": variant, "association": assoc})
        sims, filt = [], []
        for r in range(repeats):
            t0 = time.perf_counter()
            log = simulate(world, sim_cfg, np.random.default_rng(1 + r))
            sims.append(time.perf_counter() - t0)
            res = run_fastslam(
                log,
                fs_cfg,
                bicycle_model(sim_cfg),
                sim_cfg.sigma_range_m,
                sim_cfg.sigma_bearing_rad,
                np.random.default_rng(100 + r),
            )
            filt.append(res.wall_time_s)
        s, f = statistics.median(sims), statistics.median(filt)
        rows.append(
            f"| bailey 2 loops, {variant}, {assoc} association | {fs_cfg.n_particles} | {s:.3f} | {f:.2f} "
            f"| {s + f:.2f} | {log.n_steps / f:,.0f} |"
        )
        print(rows[-1], flush=True)
    return rows


def scaling(quick: bool) -> list[str]:
    world = bailey_world()
    rows = [
        "| particles | variant | control steps | scans | filter s | control steps/s | scans/s | particle-steps/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n in (100, 1_000, 10_000):
        steps = 17_382 if n <= 1000 else (2_000 if quick else 6_000)
        for variant in ("fastslam2", "fastslam1"):
            sim_cfg, fs_cfg = preset("bailey", None, {"variant": variant, "n_particles": n})
            log = simulate(world, sim_cfg, np.random.default_rng(1)).truncated(steps)
            res = run_fastslam(
                log,
                fs_cfg,
                bicycle_model(sim_cfg),
                sim_cfg.sigma_range_m,
                sim_cfg.sigma_bearing_rad,
                np.random.default_rng(2),
            )
            f = res.wall_time_s
            rows.append(
                f"| {n:,} | {variant} | {log.n_steps:,} | {log.n_scans:,} | {f:.2f} | "
                f"{log.n_steps / f:,.0f} | {log.n_scans / f:,.0f} | {n * log.n_steps / f:,.0f} |"
            )
            print(rows[-1], flush=True)
    return rows


def accuracy(seeds: list[int]) -> list[str]:
    world = bailey_world()
    rows = [
        "| variant | particles | seeds | final pose error m | pose RMSE m | landmark RMSE m | aligned landmark "
        "RMSE m | NEES median | resamples |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def rng_str(v: list[float]) -> str:
        return f"{min(v):.1f}-{max(v):.1f} (median {statistics.median(v):.1f})"

    for variant, n in (("fastslam2", 100), ("fastslam1", 100), ("fastslam2", 1000)):
        sim_cfg, fs_cfg = preset("bailey", None, {"variant": variant, "n_particles": n})
        ms = []
        for s in seeds:
            log = simulate(world, sim_cfg, np.random.default_rng(s))
            res = run_fastslam(
                log,
                fs_cfg,
                bicycle_model(sim_cfg),
                sim_cfg.sigma_range_m,
                sim_cfg.sigma_bearing_rad,
                np.random.default_rng(s + 1),
            )
            ms.append(run_metrics(log, res))
        col = {k: [float(m[k]) for m in ms] for k in ms[0]}
        rows.append(
            f"| {variant} | {n} | {seeds[0]}-{seeds[-1]} | {rng_str(col['final_pose_error_m'])} | "
            f"{rng_str(col['pose_rmse_m'])} | {rng_str(col['landmark_rmse_m'])} | "
            f"{rng_str(col['landmark_rmse_aligned_m'])} | {rng_str(col['nees_median'])} | "
            f"{statistics.median(col['n_resamples']):.0f} |"
        )
        print(rows[-1], flush=True)
    return rows


def mrclam() -> list[str]:
    from icpslam.data import data_path

    ds = read_mrclam(data_path("multirobot", "mrclam", "Dataset6"))
    cfg = MrclamConfig()
    rows = [
        "| robot | method | pose RMSE m | final pose error m | landmark RMSE m | aligned landmark RMSE m | "
        "landmark obs. used | robot obs. excluded | unknown barcodes skipped | filter s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in sorted(ds.robots):
        log, st = mrclam_log(ds, r)
        res = run_fastslam(
            log,
            FastSLAMConfig(),
            UnicycleModel(cfg.sigma_v, cfg.sigma_w),
            cfg.sigma_range_m,
            math.radians(cfg.sigma_bearing_deg),
            np.random.default_rng(r),
        )
        m = run_metrics(log, res)
        dr = dead_reckoning(log)
        assert log.true_poses is not None and log.true_landmarks is not None
        pe, _ = path_errors(to_world(log.start_pose, dr), log.true_poses)
        dm = map_errors(dead_reckoning_map(log, dr), log.start_pose, log.true_landmarks)
        rows.append(
            f"| {r} | FastSLAM 2.0, 100 particles | {m['pose_rmse_m']:.2f} | {m['final_pose_error_m']:.2f} | "
            f"{m['landmark_rmse_m']:.2f} | {m['landmark_rmse_aligned_m']:.2f} | "
            f"{st.n_landmark_observations} | {st.n_robot_observations} | {st.n_unknown_barcodes} | "
            f"{res.wall_time_s:.1f} |"
        )
        rows.append(
            f"| {r} | dead reckoning | {math.sqrt(float(np.mean(pe**2))):.2f} | {pe[-1]:.2f} | "
            f"{dm.rmse_m:.2f} | {dm.aligned_rmse_m:.2f} | | | | |"
        )
        print(rows[-2], rows[-1], sep="\n", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    repeats = 1 if args.quick else 3
    seeds = [1, 2, 3] if args.quick else list(range(1, 11))
    cmd = "`.venv/bin/python benchmarks/fastslam.py" + (" --quick`" if args.quick else "`")
    parts = [
        "# FastSLAM benchmark",
        "",
        f"Command: {cmd}. Machine: {machine()}.",
        "",
        "No Python peer is timed here. Reference: Bailey's MATLAB FastSLAM 2.0 on the same configuration under GNU "
        "Octave 7.3 on this kind of machine took 690-880 s per two-loop run (seeds 1-3), with final mean pose error "
        "1.8-3.9 m, landmark RMSE 3.1-3.9 m, 0.7-1.7 m after rigid alignment (shared/data/README.md); its FastSLAM "
        "1.0 produced NaN weights on 2 of 3 seeds (ours keeps log-weights and never does).",
        "",
        "## Full two-loop `bailey` runs (17,382 control steps, 1,931 scans, 100 particles)",
        "",
        *full_runs(repeats),
        "",
        "## Cost as the number of particles grows (bailey, known association)",
        "",
        "10,000 particles run on the first 6,000 control steps (2,000 with --quick) to bound the time.",
        "",
        *scaling(args.quick),
        "",
        "## Accuracy over seeds (bailey, world frame; sim seed s, filter seed s + 1)",
        "",
        *accuracy(seeds),
        "",
        "## MR.CLAM Dataset6, per robot (FastSLAM 2.0, MrclamConfig defaults, filter seed = robot number)",
        "",
        *mrclam(),
        "",
    ]
    OUT.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(OUT, "\n".join(parts))
    print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
