"""FastSLAM benchmark: wall time of full two-loop Bailey runs, scaling with the number of particles, accuracy
over seeds, side by side with Bailey's own FastSLAM 2.0 on identical inputs, and MR.CLAM Dataset6 per robot.
Writes benchmarks/results/fastslam.md and the figure docs/images/fastslam_replay.png.

    .venv/bin/python benchmarks/fastslam.py                      # ~15 min on 2 cores (1,000 and 10,000 particles)
    .venv/bin/python benchmarks/fastslam.py --quick              # fewer repeats, seeds and steps
    .venv/bin/python benchmarks/fastslam.py --sections replay --out /tmp/replay.md   # one section only

Side by side: the reference runs of Bailey and Nieto's MATLAB FastSLAM 2.0 under GNU Octave 7.3
(``shared/data/multirobot/bailey_reference/seedN``) record the noisy controls and observations their filter got;
ours runs on exactly those inputs (``icpslam.fastslam.replay``) with several filter seeds, since the two filters
draw different random numbers, and both estimates are scored by the same functions.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import sys
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import chi2

from _machine import cpu_model, load_average, provenance
from icpslam.datasets.bailey_reference import read_bailey_reference
from icpslam.datasets.mrclam import mrclam_log, read_mrclam
from icpslam.fastslam import FastSLAMConfig, MrclamConfig, UnicycleModel, run_fastslam
from icpslam.fastslam.evaluate import (
    dead_reckoning,
    dead_reckoning_map,
    map_errors,
    path_errors,
    pose_nees,
    run_metrics,
    to_local,
    to_world,
)
from icpslam.fastslam.models import propagate
from icpslam.fastslam.presets import BAILEY_ALGORITHM, bicycle_model, preset
from icpslam.fastslam.replay import ReplayResult, replay
from icpslam.sim.landmarks import bailey_world, simulate

OUT = Path(__file__).parent / "results" / "fastslam.md"
FIGURE = Path(__file__).parent.parent / "docs" / "images" / "fastslam_replay.png"
FILTER_SEEDS = (1, 2, 3, 4, 5)
NEES_HI = float(chi2.ppf(0.975, 3))  # upper bound of the two-sided 95 % band of one run's 3-dof NEES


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


def _nees_per_scan(rep: ReplayResult) -> np.ndarray:
    log, res = rep.log, rep.result
    assert log.true_poses is not None
    return pose_nees(res.scan_pose, res.scan_pose_cov, to_local(log.start_pose, log.true_poses[res.scan_step]))


def _in_band_until(t_scan: np.ndarray, nees: np.ndarray, t_end: float) -> float:
    """The time (s) of the first scan whose NEES is above the 95 % band's upper bound (``t_end`` if none is)."""
    over = np.flatnonzero(nees > NEES_HI)
    return float(t_scan[over[0]]) if over.size else float(t_end)


def _fmt(v: float) -> str:
    return "-" if not math.isfinite(v) else (f"{v:,.0f}" if abs(v) >= 1000 else f"{v:.2f}")


def _row(name: str, m: dict[str, float | int], ne_run: np.ndarray | str, half: np.ndarray, wall: str) -> str:
    """One estimator's row; ``ne_run`` is its NEES per scan, or the text to show instead."""
    nm = (
        ne_run
        if isinstance(ne_run, str)
        else f"{_fmt(float(np.median(ne_run)))} / {_fmt(float(np.median(ne_run[half])))}"
    )
    return (
        f"| {name} | {m['final_pose_error_m']:.2f} | {m['pose_rmse_m']:.2f} | {m['landmark_rmse_m']:.2f} | "
        f"{m['landmark_rmse_aligned_m']:.2f} | {nm} | {m['n_resamples']} | {_fmt(float(m['n_eff_min']))} | {wall} |"
    )


def _diagnostics(ref: Any, reps: list[ReplayResult], pe: np.ndarray, pr: np.ndarray) -> list[str]:
    """Where the two filters could part: their weights (N_eff at every update step, collapses) and their position
    errors along the run (30-s windows: is the reference inside the range of our filter seeds?)."""
    upd = [np.isin(r.result.scan_step, ref.resample_step) for r in reps]
    ne_ours = [r.result.n_eff[u] for r, u in zip(reps, upd, strict=True)]
    t = reps[0].log.t
    edges = np.arange(0.0, t[-1], 30.0)
    inside = below = 0
    for a in edges:
        sel = (t >= a) & (t < a + 30.0)
        mine = pe[:, sel].mean(axis=1)
        theirs = float(pr[sel].mean())
        inside += int(mine.min() <= theirs <= mine.max())
        below += int(np.median(mine) <= theirs)
    med = statistics.median
    return [
        "| where the filters could part | ours (median of the filter seeds) | reference |",
        "|---|---|---|",
        f"| update steps (scans with a re-observed landmark) | {int(upd[0].sum())} | {ref.resample_step.size} |",
        f"| N_eff before resampling, median over the update steps | {med([float(np.median(n)) for n in ne_ours]):.1f} "
        f"| {float(np.median(ref.resample_n_eff)):.1f} |",
        f"| update steps with N_eff < 10 (weight on a few particles) | {med([int((n < 10).sum()) for n in ne_ours])} "
        f"| {int((ref.resample_n_eff < 10).sum())} |",
        f"| 30-s windows whose mean position error of the reference lies inside the range of ours | | "
        f"{inside} of {edges.size} |",
        f"| 30-s windows where our median is at or below the reference | {below} of {edges.size} | |",
    ]


def _dead_reckoning(rep: ReplayResult) -> dict[str, float | int]:
    """The same controls integrated without any observation, and each landmark at the mean of its inverse
    observations from those poses: what the filter must beat."""
    log = rep.log
    assert log.true_poses is not None and log.true_landmarks is not None
    path = np.vstack(
        [np.zeros((1, 3)), propagate(bicycle_model(preset("bailey")[0]), np.zeros((1, 3)), log.controls, log.dt)[0]]
    )
    pe, _ = path_errors(path, log.true_poses)
    me = map_errors(dead_reckoning_map(log, path), log.start_pose, log.true_landmarks)
    nan = float("nan")
    return {
        "final_pose_error_m": float(pe[-1]),
        "pose_rmse_m": float(np.sqrt(np.mean(pe**2))),
        "landmark_rmse_m": me.rmse_m,
        "landmark_rmse_aligned_m": me.aligned_rmse_m,
        "n_resamples": 0,
        "n_eff_min": nan,
    }


_NO_COV = "n/a (no covariance recorded)"
_PCT_KEYS = (
    ("landmark_rmse_m", "landmark RMSE m"),
    ("landmark_rmse_aligned_m", "aligned landmark RMSE m"),
    ("final_pose_error_m", "final pose error m"),
    ("pose_rmse_m", "pose RMSE m"),
)


def replay_side_by_side(
    filter_seeds: tuple[int, ...], extra_particles: int | None, n_percentile: int
) -> tuple[list[str], list[str], list[str]]:
    """Per reference seed: ours (each filter seed, their median) against the reference, both scored the same way;
    the NEES target (median over the filter seeds, per scan, below the 95 % band's upper bound); where the
    reference's figures fall among ``n_percentile`` filter seeds of ours (the first ones are ``filter_seeds``);
    the figure."""
    from icpslam.data import data_path
    from icpslam.viz.figures import pyplot, save_figure

    sim_cfg, fs_cfg = preset("bailey")
    folders = sorted(data_path("multirobot", "bailey_reference").glob("seed*"))
    head = (
        "| estimator | final pose error m | pose RMSE m | landmark RMSE m | aligned landmark RMSE m | "
        "NEES median (whole run / first half) | resamples | min N_eff | filter s |"
    )
    tables: list[str] = []
    targets = [
        "| reference seed | landmark RMSE m: ours median / reference | final pose error m: ours median / reference "
        "| per-scan median NEES <= " + f"{NEES_HI:.2f}" + ": until (s) / share of the first half's scans |",
        "|---|---|---|---|",
    ]
    pct = [
        "| reference seed | "
        + " | ".join(f"{label}: ours median / reference (its percentile)" for _, label in _PCT_KEYS)
        + " |",
        "|---|" + "---|" * len(_PCT_KEYS),
    ]
    plt = pyplot()
    fig, axes = plt.subplots(2, len(folders), figsize=(5.2 * len(folders), 7.0), squeeze=False, sharex=True)
    for col, folder in enumerate(folders):
        ref = read_bailey_reference(folder)
        reps = []
        for f in filter_seeds:
            reps.append(replay(ref, fs_cfg, sim_cfg, np.random.default_rng(f)))
            print(f"replay {folder.name} filter seed {f}: {reps[-1].result.wall_time_s:.1f} s", flush=True)
        log = reps[0].log
        assert log.true_poses is not None
        t_scan = log.t[log.scan_step]
        half = t_scan <= 0.5 * log.t[-1]
        ne = np.array([_nees_per_scan(r) for r in reps])
        ne_med = np.median(ne, axis=0)
        rows = [f"### Reference seed {ref.seed}", "", head, "|---|---|---|---|---|---|---|---|---|"]

        for f, r, n in zip(filter_seeds, reps, ne, strict=True):
            rows.append(_row(f"ours, filter seed {f}", r.metrics, n, half, f"{r.result.wall_time_s:.2f}"))
        keys = (
            "final_pose_error_m",
            "pose_rmse_m",
            "landmark_rmse_m",
            "landmark_rmse_aligned_m",
            "n_resamples",
            "n_eff_min",
        )
        med = {k: float(np.median([r.metrics[k] for r in reps])) for k in keys}
        rows.append(
            f"| **ours, median of {len(reps)}** | **{med['final_pose_error_m']:.2f}** | **{med['pose_rmse_m']:.2f}** | "
            f"**{med['landmark_rmse_m']:.2f}** | **{med['landmark_rmse_aligned_m']:.2f}** | "
            f"{_fmt(float(np.median(ne_med)))} / {_fmt(float(np.median(ne_med[half])))} (of the per-scan median) | "
            f"{med['n_resamples']:.0f} | {med['n_eff_min']:.2f} | |"
        )
        if extra_particles:
            cfg_many = fs_cfg.model_copy(update={"n_particles": extra_particles})
            big = replay(ref, cfg_many, sim_cfg, np.random.default_rng(filter_seeds[0]))
            print(f"replay {folder.name} {extra_particles} particles: {big.result.wall_time_s:.1f} s", flush=True)
            rows.append(
                _row(
                    f"ours, {extra_particles:,} particles, filter seed {filter_seeds[0]}",
                    big.metrics,
                    _nees_per_scan(big),
                    half,
                    f"{big.result.wall_time_s:.2f}",
                )
            )
        rows.append(_row("dead reckoning (the same controls, no observation)", _dead_reckoning(reps[0]), "-", half, ""))
        rm = reps[0].reference_metrics
        cpu = f"{ref.summary.get('cpu_time_s', float('nan')):.0f} (CPU)"
        rows.append(_row("**Bailey's FastSLAM 2.0 (Octave), max-weight particle**", rm, _NO_COV, half, cpu))
        rows.append(
            _row("Bailey's FastSLAM 2.0 (Octave), weighted mean", reps[0].reference_wmean_metrics, _NO_COV, half, "")
        )
        pe = np.array([path_errors(r.result.path, log.true_poses)[0] for r in reps])
        pr = path_errors(ref.estimate_best, ref.true_poses)[0]
        rows += ["", *_diagnostics(ref, reps, pe, pr), ""]
        tables += rows
        until = _in_band_until(t_scan, ne_med, log.t[-1])
        targets.append(
            f"| {ref.seed} | {med['landmark_rmse_m']:.2f} / {rm['landmark_rmse_m']:.2f} "
            f"({'met' if med['landmark_rmse_m'] <= rm['landmark_rmse_m'] else 'not met'}) | "
            f"{med['final_pose_error_m']:.2f} / {rm['final_pose_error_m']:.2f} "
            f"({'met' if med['final_pose_error_m'] <= rm['final_pose_error_m'] else 'not met'}) | "
            f"{until:.1f} / {np.mean(ne_med[half] <= NEES_HI):.2f} "
            f"({'met' if until >= 0.5 * log.t[-1] else 'not met'}) |"
        )
        if n_percentile:
            more = [r.metrics for r in reps]
            for f in range(max(filter_seeds) + 1, max(filter_seeds) + 1 + n_percentile - len(reps)):
                more.append(replay(ref, fs_cfg, sim_cfg, np.random.default_rng(f)).metrics)
            print(f"replay {folder.name}: {len(more)} filter seeds for the percentiles", flush=True)
            cells = []
            for k, _ in _PCT_KEYS:
                v = np.array([float(m[k]) for m in more])
                cells.append(f"{np.median(v):.2f} / {rm[k]:.2f} ({100.0 * np.mean(v < rm[k]):.0f} %)")
            pct.append(f"| {ref.seed} | " + " | ".join(cells) + " |")
        ax = axes[0, col]
        ax.fill_between(
            log.t,
            pe.min(axis=0),
            pe.max(axis=0),
            color="tab:blue",
            alpha=0.2,
            lw=0,
            label=f"ours, range of {len(reps)} filter seeds",
        )
        ax.plot(log.t, np.median(pe, axis=0), color="tab:blue", lw=0.9, label="ours, median")
        ax.plot(log.t, pr, color="tab:red", lw=0.8, label="Bailey (Octave), max-weight particle")
        ax.set_title(f"reference seed {ref.seed}")
        ax.set_ylabel("position error (m)")
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper left")
        ax2 = axes[1, col]
        ax2.semilogy(
            t_scan, np.maximum(ne_med, 1e-3), ".", ms=1.5, color="tab:blue", label="ours: median NEES per scan"
        )
        ax2.axhline(NEES_HI, color="k", lw=0.7, ls="--", label="95 % band, upper bound")
        ax2.axvline(0.5 * log.t[-1], color="gray", lw=0.7, ls=":", label="half of the run")
        ax2.set_xlabel("time (s)")
        ax2.set_ylabel("pose NEES (3 dof)")
        ax2.grid(True, lw=0.3)
        ax2.legend(fontsize=7, loc="upper left")
    fig.suptitle("FastSLAM 2.0, 100 particles, on the identical inputs of Bailey's reference runs")
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, FIGURE, bbox_inches="tight")
    return tables, targets, pct if n_percentile else []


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


# The filter configurations of the weight section: the default, Bailey's weight alone, and every choice of Bailey's
# fastslam2_sim.m at once (the bailey_algorithm preset: his algorithm step by step).
WEIGHT_CONFIGS: dict[str, Mapping[str, object]] = {
    "marginal": {"weight_form": "marginal"},
    "sampled": {"weight_form": "sampled"},
    "bailey": BAILEY_ALGORITHM,
}


def weight_forms(n_seeds: int) -> tuple[list[str], dict[str, object]]:
    """FastSLAM 2.0's two importance weights on the reference's identical inputs: the marginal likelihood (ours,
    the default) and Bailey's p(z|x) p(x|x_prev) / q(x) at the drawn pose (``weight_form="sampled"``), and Bailey's
    whole algorithm (the ``bailey_algorithm`` preset), each over filter seeds 1..n_seeds, against the reference's one
    run."""
    from icpslam.data import data_path

    sim_cfg, fs_cfg = preset("bailey")
    rows = [
        "| reference seed | weight | "
        + " | ".join(f"{label}: ours median / reference (its percentile)" for _, label in _PCT_KEYS)
        + f" | per-scan median NEES: first half's median / in the band (<= {NEES_HI:.2f}) until (s) |",
        "|---|---|" + "---|" * (len(_PCT_KEYS) + 1),
    ]
    results: dict[str, object] = {}
    for folder in sorted(data_path("multirobot", "bailey_reference").glob("seed*")):
        ref = read_bailey_reference(folder)
        for form, update in WEIGHT_CONFIGS.items():
            cfg = fs_cfg.replace(**update)
            reps = [replay(ref, cfg, sim_cfg, np.random.default_rng(f)) for f in range(1, n_seeds + 1)]
            rm = reps[0].reference_metrics
            runs = [r.metrics for r in reps]
            cells = []
            for k, _ in _PCT_KEYS:
                v = np.array([float(m[k]) for m in runs])
                cells.append(f"{np.median(v):.2f} / {rm[k]:.2f} ({100.0 * np.mean(v < rm[k]):.0f} %)")
                results[f"seed{ref.seed}_{form}_{k}_median"] = float(np.median(v))
                results[f"seed{ref.seed}_{form}_{k}_reference_percentile"] = float(100.0 * np.mean(v < rm[k]))
            # The consistency target of issue 22 (as the replay section scores it): the median over the filter
            # seeds of each scan's NEES, below the 95 % band's upper bound for the first half of the run. The
            # reference recorded no covariance, so Bailey's algorithm is scored through our transcription of it.
            log = reps[0].log
            t_scan = log.t[log.scan_step]
            ne_med = np.median(np.array([_nees_per_scan(r) for r in reps]), axis=0)
            until = _in_band_until(t_scan, ne_med, log.t[-1])
            half_median = float(np.median(ne_med[t_scan <= 0.5 * log.t[-1]]))
            cells.append(f"{_fmt(half_median)} / {until:.1f} of {log.t[-1]:.0f}")
            results[f"seed{ref.seed}_{form}_nees_first_half_median"] = half_median
            results[f"seed{ref.seed}_{form}_nees_in_band_until_s"] = until
            rows.append(f"| {ref.seed} | {form} | " + " | ".join(cells) + " |")
            print(rows[-1], flush=True)
    return rows, results


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument(
        "--sections",
        default="full,scaling,accuracy,replay,mrclam",
        help="comma-separated subset of: full, scaling, accuracy, replay, mrclam, weight (not in the default set)",
    )
    ap.add_argument("--out", type=Path, default=OUT, help="the markdown file to write")
    args = ap.parse_args()
    sections = set(args.sections.split(","))
    repeats = 1 if args.quick else 3
    seeds = [1, 2, 3] if args.quick else list(range(1, 11))
    filter_seeds = FILTER_SEEDS[:2] if args.quick else FILTER_SEEDS
    cmd = "`.venv/bin/python benchmarks/fastslam.py" + (" --quick" if args.quick else "")
    cmd += ("" if args.sections == ap.get_default("sections") else f" --sections {args.sections}") + "`"
    load0 = load_average()
    start = provenance()  # at the start: the code that runs (the tree may change while it does)
    parts = [
        "# FastSLAM benchmark",
        "",
        f"Command: {cmd}. Commit: {start['commit']}. Machine: {machine()}. 1-minute load average at the start: "
        f"{load0:.1f} (the machine is shared: wall times grow with the load).",
        "",
        "Reference: Bailey and Nieto's MATLAB FastSLAM 2.0 on the same configuration under GNU Octave 7.3 on this kind "
        "of machine took 313-448 s of CPU per two-loop run (seeds 1-3), with final pose error 1.8-4.1 m, landmark "
        "RMSE 3.1-3.9 m, 0.7-1.7 m after rigid alignment (shared/data/multirobot/bailey_reference); its FastSLAM 1.0 "
        "produced NaN weights on 2 of 3 seeds (ours keeps log-weights and never does).",
        "",
    ]
    if "full" in sections:
        parts += [
            "## Full two-loop `bailey` runs (17,382 control steps, 1,931 scans, 100 particles)",
            "",
            "The filter's wall time inside this process (`run_fastslam` alone: no interpreter start, imports, "
            "simulation, progress bar or output files; `icpslam fastslam sim` as a whole process is timed in "
            "docs/fastslam.md).",
            "",
            *full_runs(repeats),
            "",
        ]
    if "scaling" in sections:
        parts += [
            "## Cost as the number of particles grows (bailey, known association)",
            "",
            "10,000 particles run on the first 6,000 control steps (2,000 with --quick) to bound the time.",
            "",
            *scaling(args.quick),
            "",
        ]
    if "accuracy" in sections:
        parts += [
            "## Accuracy over seeds (bailey, world frame; sim seed s, filter seed s + 1)",
            "",
            *accuracy(seeds),
            "",
        ]
    if "replay" in sections:
        n_pct = 0 if args.quick else 20
        tables, targets, pct = replay_side_by_side(filter_seeds, None if args.quick else 1000, n_pct)
        parts += [
            "## Side by side with Bailey's FastSLAM 2.0 on identical inputs (`icpslam fastslam replay`)",
            "",
            "Ours: FastSLAM 2.0, 100 particles, known association, the models of Bailey's configfile.m, on the noisy "
            "controls and observations the reference filter got; filter seeds "
            + ", ".join(map(str, filter_seeds))
            + ". Ours is the weighted mean (eqs 5-8); the reference's targets use its max-weight particle (what its "
            "code shows and its summary.json's top-level figures); its weighted mean is listed too. Both are scored "
            "by the same functions (`run_metrics`, `reference_metrics`; the latter reproduce the reference's own "
            "summary.json figures). The reference files hold no covariance, so its NEES cannot be computed. "
            "The targets are issue 22's: on every reference seed our median over the filter seeds at or below the "
            "reference, and the per-scan median NEES below the upper bound of the 95 % band of one run "
            f"(chi2(3) 97.5 % = {NEES_HI:.2f}) for at least the first half of the run.",
            "",
            *targets,
            "",
            *(
                [
                    f"Where the reference falls among {n_pct} filter seeds of ours (filter seeds 1-{n_pct}; the "
                    "percentile is the share of our runs below the reference's figure):",
                    "",
                    *pct,
                    "",
                ]
                if pct
                else []
            ),
            f"![pose error and NEES along the run]({Path('..') / '..' / 'docs' / 'images' / FIGURE.name})",
            "",
            *tables,
        ]
    if "weight" in sections:
        n_w = 4 if args.quick else 20
        w_rows, w_results = weight_forms(n_w)
        parts += [
            "## The importance weight of FastSLAM 2.0: marginal likelihood, Bailey's form, Bailey's algorithm",
            "",
            f"Both on the reference's identical inputs (bailey preset, 100 particles), filter seeds 1-{n_w}. "
            "`marginal` (the default): the scan's likelihood with the pose marginalised, N(v; 0, H P H^T + S). "
            "`sampled`: Bailey's sample_proposal.m, p(z|x_s) p(x_s|x_prev) / q(x_s) at the drawn pose x_s (the "
            "same value for a linear model). `bailey`: every choice of Bailey's fastslam2_sim.m (sequential "
            "proposal linearised once per observation, the sampled weight, stratified resampling), which reproduces "
            "his filter step by step when fed the same random numbers (tests/test_bailey_reference.py). The "
            "percentile is the share of our runs below the reference's figure. The last column is issue 22's "
            "consistency target as the replay section scores it (each scan's NEES, median over the filter seeds, "
            "at most the 95 % band's upper bound for the first half of the run); the reference recorded no "
            "covariance, so its algorithm is scored through the `bailey` rows.",
            "",
            *w_rows,
            "",
        ]
        json_out = args.out.with_suffix(".json")
        json_out.write_text(json.dumps({"provenance": start, "filter_seeds": n_w, **w_results}, indent=2))
    if "mrclam" in sections:
        parts += [
            "## MR.CLAM Dataset6, per robot (FastSLAM 2.0, MrclamConfig defaults, filter seed = robot number)",
            "",
            *mrclam(),
            "",
        ]
    parts.append(f"1-minute load average at the end: {load_average():.1f}.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, "\n".join(parts) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
