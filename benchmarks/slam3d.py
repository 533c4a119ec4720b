"""MIM_SLAM against standard ICP and KISS-ICP, in one run, on the same frames; and the KITTI metric against its peers.

1. **KITTI metric** on KISS-ICP's own reference pose files (sequences 00 and 01): our translational and rotational
   errors and ATE next to the numbers KISS-ICP printed, its C++ implementation (``kiss_icp_pybind``) and evo's
   APE, with the time each takes.
2. **kitti_mini** (10 real HDL-64E frames of sequences 01, 03 and 05): relative error per frame (mean +- std) of
   standard ICP (MIM_SLAM level 1 only: scan-to-scan point-to-plane), MIM_SLAM (all three levels) and KISS-ICP.
   KISS-ICP reads the frames as its own KITTI loader does (its ``_correct_kitti_scan``, no per-point times).
3. **Simulated sequences** (``urban`` and ``sparse`` presets of ``icpslam.sim.lidar3d``, HDL-64E at 10 Hz, a
   figure eight driven twice with a lane change, so every place is revisited): ATE after alignment, the KITTI
   metric, RPE per frame, loop closures found and false (edge off by more than 1 m from the truth), and time per
   frame, for standard ICP, MIM_SLAM without loop closure (levels 1 and 2), MIM_SLAM, and KISS-ICP. The frames are
   simulated once into ``--cache`` (KITTI layout) and read back for every method. KISS-ICP gets the per-point times
   and deskews to the end of each sweep; its poses are moved back to the sweep start (the frames' stamp, where the
   ground truth is) with its own last relative motion. It is also run without deskewing, which it does better
   with on these frames; the frames/s ratio is against that run (against the deskewing run when it is missing).

Timing: each method's ``process`` / ``register_frame`` call only (reading the frame from disk excluded), on this
shared 2-core machine; KISS-ICP runs its C++ core on all cores. Ratios are ours over KISS-ICP's frames/s.

    nice -n 5 .venv/bin/python benchmarks/slam3d.py [--length 2000] [--presets urban,sparse]
        [--cache /tmp/icpslam-bench] [--order mim,kiss,kiss_nodeskew,l1,l2] [--prefix l1=1000,l2=1000]
        [--out benchmarks/results/slam3d.md]

The simulated runs go in priority order (method-major over the presets, ``--order``); each finished run is stored
at once in ``<cache>/runs_<length>m_seed<seed>.json`` and skipped by a restart, so an interrupted benchmark resumes
and a finished one only rebuilds its report. ``--prefix`` runs the named methods on the first N frames only (the
table says how many frames each row ran). Memory: the process's RSS is sampled every 100 frames.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np

from _machine import cpu_model, current_rss_mb, load_average, peak_rss_mb, provenance
from icpslam.data import data_root
from icpslam.datasets.kitti import KittiSequence
from icpslam.datasets.trajectory import read_kitti_trajectory
from icpslam.eval.ate import absolute_trajectory_error, relative_pose_error
from icpslam.eval.kitti_metric import kitti_metric
from icpslam.outputs import write_text
from icpslam.runs.slam3d import loop_truth
from icpslam.slam3d.loop_closure import LoopClosure3DConfig
from icpslam.slam3d.mim_slam import MimSlam, MimSlamConfig

FloatArray = np.ndarray
PAPER = (
    "standard ICP 0.213 +- 0.148 m / 2.5 +- 1.9 deg; LOAM 0.064 +- 0.057 / 1.8 +- 1.2; "
    "MIM_SLAM 0.052 +- 0.043 / 1.6 +- 1.4"
)


# ------------------------------------------------------------------------------------------------ KITTI metric


def metric_section(root: Path) -> list[str]:
    ref = root / "lidar3d" / "kitti_reference_kissicp"
    printed = {"00": (0.527, 0.002, 3.515), "01": (0.786, 0.001, 3.150)}
    lines = [
        "## 1. KITTI metric on KISS-ICP's reference poses",
        "",
        "| seq | implementation | t_err (%) | r_err (deg/m) | ATE (m) | ms |",
        "|---|---|---|---|---|---|",
    ]
    try:
        from kiss_icp.pybind import kiss_icp_pybind as kp
    except ImportError:
        kp = None
    try:
        from evo.core import metrics as evo_metrics
        from evo.tools import file_interface
    except ImportError:
        evo_metrics = None
    for seq in ("00", "01"):
        gt_f, est_f = ref / f"{seq}_{seq}_gt_kitti.txt", ref / f"{seq}_{seq}_poses_kitti.txt"
        G, E = read_kitti_trajectory(gt_f).poses, read_kitti_trajectory(est_f).poses
        t_, r_, a_ = printed[seq]
        lines.append(f"| {seq} | KISS-ICP's log (printed) | {t_:.3f} | {r_:.3f} | {a_:.3f} | - |")
        t0 = time.perf_counter()
        m = kitti_metric(G, E)
        a = absolute_trajectory_error(G, E)
        ms = (time.perf_counter() - t0) * 1e3
        lines.append(
            f"| {seq} | icpslam.eval | {m.t_err_percent:.4f} | {m.r_err_deg_per_m:.5f} | {a.rmse_m:.4f} | {ms:.0f} |"
        )
        if kp is not None:
            t0 = time.perf_counter()
            tk, rk = kp._kitti_seq_error(G, E)
            _, ak = kp._absolute_trajectory_error(G, E)
            ms = (time.perf_counter() - t0) * 1e3
            lines.append(f"| {seq} | kiss_icp_pybind (C++) | {tk:.4f} | {rk:.5f} | {ak:.4f} | {ms:.0f} |")
        if evo_metrics is not None:
            t0 = time.perf_counter()
            tg = file_interface.read_kitti_poses_file(str(gt_f))
            te = file_interface.read_kitti_poses_file(str(est_f))
            te.align(tg, correct_scale=False)
            ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
            ape.process_data((tg, te))
            ms = (time.perf_counter() - t0) * 1e3
            rmse = ape.get_statistic(evo_metrics.StatisticsType.rmse)
            lines.append(f"| {seq} | evo APE (SE(3) Umeyama) | - | - | {rmse:.4f} | {ms:.0f} |")
    lines += [
        "",
        "evo has no KITTI segment metric (its RPE uses fixed deltas), so only its ATE is compared. KISS-ICP's printed",
        "ATE (3.515 / 3.150 m) differs from what its own installed C++ function gives on the same files",
        "(3.5156 / 3.1485 m, identical to ours and evo's to 1e-6): the logs were produced by another version.",
        "",
    ]
    return lines


# ------------------------------------------------------------------------------------------------- methods


def run_mim(scans: Callable[[], Iterable[Any]], config: MimSlamConfig) -> dict[str, Any]:
    slam = MimSlam(config)
    ms: list[float] = []
    for scan in scans():
        t0 = time.perf_counter()
        slam.process(scan)
        ms.append((time.perf_counter() - t0) * 1e3)
    res = slam.result()
    return {"poses": res.poses, "ms": np.array(ms), "result": res}


def run_kiss(scans: Callable[[], Iterable[Any]], kitti: bool, deskew: bool = True) -> dict[str, Any]:
    from kiss_icp.config import load_config
    from kiss_icp.kiss_icp import KissICP
    from kiss_icp.pybind import kiss_icp_pybind as kp

    cfg = load_config(None)
    cfg.data.deskew = deskew
    odo = KissICP(cfg)
    poses, ms = [], []
    for scan in scans():
        P = np.ascontiguousarray(scan.points, dtype=np.float64)
        if kitti:
            P = np.asarray(kp._correct_kitti_scan(kp._Vector3dVector(P)))
            ts = np.array([])
        else:
            ts = np.asarray(scan.times, dtype=np.float64) if scan.times is not None and deskew else np.array([])
        t0 = time.perf_counter()
        odo.register_frame(P, ts)
        ms.append((time.perf_counter() - t0) * 1e3)
        T = odo.last_pose.copy()
        if ts.size:
            # KISS-ICP deskews to the end of the sweep: back to the stamp (sweep start) with its own last motion.
            T = T @ np.linalg.inv(odo.last_delta)
        poses.append(T)
    return {"poses": np.array(poses), "ms": np.array(ms), "result": None}


FINE: dict[str, Any] = {"map_voxel": 0.25, "level2_refine_points": 8000}
"""The fine configuration: levels 1 and 2 onto a 0.25 m map, level 2's pose refined by GICP of 8000 kept points."""


def methods(loop: LoopClosure3DConfig) -> dict[str, Callable[[Callable[[], Iterable[Any]], bool], dict[str, Any]]]:
    return {
        "standard ICP (level 1)": lambda s, k: run_mim(s, MimSlamConfig(levels=1, loop=loop)),
        "MIM_SLAM levels 1+2 (no loop closure)": lambda s, k: run_mim(s, MimSlamConfig(levels=2, loop=loop)),
        "MIM_SLAM (3 levels)": lambda s, k: run_mim(s, MimSlamConfig(levels=3, loop=loop)),
        # The configuration that meets kitti_mini's target (docs/slam3d.md, "The fine configuration"): its cost here.
        "MIM_SLAM (3 levels, fine)": lambda s, k: run_mim(s, MimSlamConfig(levels=3, loop=loop, **FINE)),
        "KISS-ICP": lambda s, k: run_kiss(s, k),
        "KISS-ICP (no deskew)": lambda s, k: run_kiss(s, k, deskew=False),
    }


SHORT = {
    "l1": "standard ICP (level 1)",
    "l2": "MIM_SLAM levels 1+2 (no loop closure)",
    "mim": "MIM_SLAM (3 levels)",
    "mim_fine": "MIM_SLAM (3 levels, fine)",
    "kiss": "KISS-ICP",
    "kiss_nodeskew": "KISS-ICP (no deskew)",
}


def scores(gt: FloatArray, out: dict[str, Any], Tr: FloatArray | None) -> dict[str, Any]:
    E = out["poses"]
    G = np.linalg.inv(gt[0]) @ gt
    E = np.linalg.inv(E[0]) @ E
    rpe = relative_pose_error(G, E)
    s: dict[str, Any] = {
        "rpe_t_mean_m": rpe.translation_m.mean,
        "rpe_t_std_m": rpe.translation_m.std,
        "rpe_r_mean_deg": rpe.rotation_deg.mean,
        "rpe_r_std_deg": rpe.rotation_deg.std,
        "ate_m": absolute_trajectory_error(G, E).rmse_m,
        "ms_median": float(np.median(out["ms"])),
        "ms_mean": float(np.mean(out["ms"])),
        "fps": float(1e3 / np.mean(out["ms"])),
    }
    if Tr is not None:
        km = kitti_metric(Tr @ G @ np.linalg.inv(Tr), Tr @ E @ np.linalg.inv(Tr))
    else:
        km = kitti_metric(G, E)
    s["kitti_t_pct"] = km.t_err_percent
    s["kitti_r_deg_per_m"] = km.r_err_deg_per_m
    res = out["result"]
    if res is not None:
        s["loops"] = res.n_loops
        s["candidates"] = len(res.candidates)
        s.update(loop_truth(res, G))
        s["keyframe_mb"] = res.keyframes.nbytes / 2**20
    return s


# ---------------------------------------------------------------------------------------------- kitti_mini


def kitti_mini_section(root: Path, loop: LoopClosure3DConfig) -> tuple[list[str], dict[str, Any]]:
    lines = [
        "## 2. kitti_mini: 10 real frames per sequence, relative error per frame",
        "",
        "| seq | method | trans. error (m) | rot. error (deg) | ms/frame (median) |",
        "|---|---|---|---|---|",
    ]
    raw: dict[str, Any] = {}
    for seq in ("01", "03", "05"):
        ks = KittiSequence(root / "lidar3d" / "kitti_mini" / "sequences" / seq)
        frames = [ks[i] for i in range(len(ks))]
        gt = ks.ground_truth
        assert gt is not None
        for name, fn in methods(loop).items():
            if "no loop" in name or "no deskew" in name:
                continue  # identical to the full system on 10 frames (no revisit); KITTI frames carry no times
            out = fn(lambda frames=frames: frames, True)
            s = scores(gt, out, ks.Tr)
            raw[f"{seq}/{name}"] = s
            lines.append(
                f"| {seq} | {name} | {s['rpe_t_mean_m']:.4f} +- {s['rpe_t_std_m']:.4f} | "
                f"{s['rpe_r_mean_deg']:.3f} +- {s['rpe_r_std_deg']:.3f} | {s['ms_median']:.0f} |"
            )
    lines += ["", f"For reference, the paper's Table (its own sequences A/B): {PAPER}.", ""]
    return lines, raw


# ------------------------------------------------------------------------------------------- real sequences (issue 18)

FASTLIO = ("HKU_MB_2020-09-20-13-34-51_bag", "HKU_1_bag")


def run_small_gicp(scans: Callable[[], Iterable[Any]], kitti: bool) -> dict[str, Any]:
    """small_gicp GICP frame to frame (its ``align`` with its defaults: 0.25 m downsampling, 1 m pair gate), each
    scan onto the previous one from the last relative motion (constant velocity), one thread."""
    import small_gicp

    poses, ms = [np.eye(4)], []
    prev: FloatArray | None = None
    V = np.eye(4)
    for scan in scans():
        P = np.ascontiguousarray(scan.points, dtype=np.float64)
        t0 = time.perf_counter()
        if prev is not None:
            res = small_gicp.align(prev, P, init_T_target_source=V, registration_type="GICP", num_threads=1)
            V = np.asarray(res.T_target_source)
            poses.append(poses[-1] @ V)
        ms.append((time.perf_counter() - t0) * 1e3)
        prev = P
    return {"poses": np.array(poses), "ms": np.array(ms[1:] or [0.0]), "result": None}


def real_methods() -> dict[str, tuple[str, Callable[[Callable[[], Iterable[Any]], bool], dict[str, Any] | None]]]:
    """Key of the results file -> (name in the table, run); a run returns None for a sequence it does not apply to."""
    return {
        "mim": ("MIM_SLAM (3 levels, default: point-to-plane)", lambda s, k: run_mim(s, MimSlamConfig())),
        "mim_gicp": ("MIM_SLAM (3 levels, method gicp)", lambda s, k: run_mim(s, MimSlamConfig(method="gicp"))),
        # finer source voxels (the default registers a 1.5 m voxel of the scan): what the registration can do on
        # these scans when its cost per frame is not the constraint (small_gicp registers a 0.25 m voxel)
        "mim_gicp_s05": (
            "MIM_SLAM (3 levels, method gicp, source_voxel 0.5 m)",
            lambda s, k: run_mim(s, FINER["mim_gicp_s05"]),
        ),
        "mim_gicp_025": (
            "MIM_SLAM (3 levels, method gicp, source_voxel and map_voxel 0.25 m)",
            lambda s, k: run_mim(s, FINER["mim_gicp_025"]),
        ),
        # The fine configuration: levels 1 and 2 as by default (point-to-plane on a 1.5 m voxel of the scan) onto a
        # 0.25 m map, then GICP of the scan's 0.25 m kept points onto the local map (level2_refine_points): 8000 of
        # them drawn with level2_refine_seed (the seed rows show what the draw moves, KITTI only), or all of them.
        "mim_fine": (
            "MIM_SLAM (3 levels, map_voxel 0.25 m, level2_refine_points 8000)",
            lambda s, k: run_mim(s, FINER["mim_fine"]),
        ),
        "mim_fine_seed1": (
            "MIM_SLAM (the same, level2_refine_seed 1; KITTI only)",
            lambda s, k: run_mim(s, FINER["mim_fine"].with_overrides({"level2_refine_seed": 1})) if k else None,
        ),
        "mim_fine_seed2": (
            "MIM_SLAM (the same, level2_refine_seed 2; KITTI only)",
            lambda s, k: run_mim(s, FINER["mim_fine"].with_overrides({"level2_refine_seed": 2})) if k else None,
        ),
        "mim_fine_all": (
            "MIM_SLAM (3 levels, map_voxel 0.25 m, level2_refine_points 1000000: every kept point)",
            lambda s, k: run_mim(s, FINER["mim_fine_all"]),
        ),
        # KITTI's .bin sweeps carry no per-point time: times from each point's azimuth (continuous time at level 2
        # then estimates each sweep's twist). Only on KITTI: the FAST-LIO keyframes are a Livox cone's, deskewed.
        # Since the KITTI reader marks its scans raw spinning sweeps, the default does this on KITTI (deskew auto):
        # this row equals the default there; "deskew off" is the default before.
        "mim_azimuth": (
            "MIM_SLAM (3 levels, deskew azimuth; KITTI only)",
            lambda s, k: run_mim(s, MimSlamConfig(deskew="azimuth")) if k else None,
        ),
        "mim_deskew_off": (
            "MIM_SLAM (3 levels, deskew off; KITTI only)",
            lambda s, k: run_mim(s, MimSlamConfig(deskew="off")) if k else None,
        ),
        # The straight-line motion model and a twist that changes over the sweep (a sensor that swings): only where
        # the points carry times (KITTI's azimuth times; the FAST-LIO keyframes have none, so it equals the default).
        "mim_swing": (
            "MIM_SLAM (3 levels, sweep_motion decoupled, ct_twist_rate; KITTI only)",
            lambda s, k: run_mim(s, MimSlamConfig(sweep_motion="decoupled", ct_twist_rate=True)) if k else None,
        ),
        # The motion model chosen from the data (auto: the one that extrapolates the recent poses better).
        "mim_auto": (
            "MIM_SLAM (3 levels, sweep_motion auto, ct_twist_rate; KITTI only)",
            lambda s, k: run_mim(s, MimSlamConfig(sweep_motion="auto", ct_twist_rate=True)) if k else None,
        ),
        "kiss": ("KISS-ICP", lambda s, k: run_kiss(s, k, deskew=False)),
        "small_gicp": ("small_gicp GICP (frame to frame)", run_small_gicp),
    }


def real_section(root: Path) -> tuple[list[str], dict[str, Any]]:
    """Item 7 of issue 18: the FAST-LIO keyframe sequences (ATE against the SLAM reference, in % of its path) and
    kitti_mini 01/03/05 (mean frame-to-frame error), every method on the same frames in this run."""
    from icpslam.datasets.scan_folder import ScanFolder

    raw: dict[str, Any] = {}
    lines = [
        "## Real sequences",
        "",
        "| sequence | frames | path (m) | method | ATE (m) | ATE (% of path) | RPE per frame (m) | rejected l1 / l2 "
        "| recovered | lost | ms/frame (median) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    jobs: list[tuple[str, Callable[[], list[Any]], FloatArray, FloatArray | None, bool]] = []
    for name in FASTLIO:
        run = root / "lidar3d" / "fastlio_keyframes" / name
        sf = ScanFolder(run / "scans", warn_no_time=False)
        gt = read_kitti_trajectory(run / "poses_reference_kitti.txt").poses
        jobs.append((name.split("_20")[0], lambda sf=sf: [sf[i] for i in range(len(sf))], gt, None, False))
    for seq in ("01", "03", "05"):
        ks = KittiSequence(root / "lidar3d" / "kitti_mini" / "sequences" / seq)
        assert ks.ground_truth is not None
        jobs.append((f"kitti_mini {seq}", lambda ks=ks: [ks[i] for i in range(len(ks))], ks.ground_truth, ks.Tr, True))
    for label, frames_of, gt, Tr, kitti in jobs:
        frames = frames_of()
        path = float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum())
        for key, (method, fn) in real_methods().items():
            out = fn(lambda frames=frames: frames, kitti)
            if out is None:  # a method for other sequences only
                continue
            s = scores(gt, out, Tr)
            s["path_m"] = path
            s["ate_pct"] = 100.0 * s["ate_m"] / path
            res = out["result"]
            j = res.judgement if res is not None else {}
            if res is not None:
                s.update({k: int(v) for k, v in j.items()})
                s["rejected_level1"] = int(res.counts.get("level1_failures", 0))
                s["rejected_level2"] = int(res.counts.get("level2_failures", 0))
            raw[f"{label.replace(' ', '_')}/{key}"] = s
            rej = f"{s['rejected_level1']} / {s['rejected_level2']}" if res is not None else "-"
            rec = str(j.get("frames_recovered", "-")) if res is not None else "-"
            lost = str(j.get("frames_lost", "-")) if res is not None else "-"
            lines.append(
                f"| {label} | {len(frames)} | {path:.1f} | {method} | {s['ate_m']:.3f} | {s['ate_pct']:.2f} | "
                f"{s['rpe_t_mean_m']:.4f} | {rej} | {rec} | {lost} | {s['ms_median']:.0f} |"
            )
            print(lines[-1], flush=True)
    lines += [
        "",
        "Targets (issue 18, item 7): on each FAST-LIO sequence ATE below 1 % of the path and below KISS-ICP's; on",
        "kitti_mini a mean frame-to-frame error at or below small_gicp GICP's. KISS-ICP runs with its defaults and",
        "no deskewing (the scans carry no per-point time; KITTI frames are corrected as its KITTI loader does).",
        "small_gicp: its `align` defaults (GICP, 0.25 m downsampling, 1 m pair gate), one thread, each scan onto the",
        "previous one from the last relative motion. ATE after SE(3) alignment (icpslam.eval.ate).",
        "",
    ]
    return lines, raw


FINER = {
    "mim": MimSlamConfig(),
    "mim_gicp_s05": MimSlamConfig(method="gicp", source_voxel=0.5),
    "mim_gicp_025": MimSlamConfig(method="gicp", source_voxel=0.25, map_voxel=0.25),
    "mim_fine": MimSlamConfig(**FINE),
    "mim_fine_all": MimSlamConfig(**{**FINE, "level2_refine_points": 1_000_000}),  # every kept point
}
"""The default and the finer-voxel configurations of the real-sequence table, for their costs elsewhere."""


def finer_cost_section(cache: Path, frames: int = 300) -> tuple[list[str], dict[str, Any]]:
    """What the finer-voxel configurations cost on dense scans and in the stress presets: frames/s on the first
    ``frames`` of the simulated urban 2 km sequence (HDL-64E, about 130k points per scan) and the ATE of each stress
    preset (10 s of the sparse world, levels 1+2, as tests/test_slam3d_judge.py runs them)."""
    from icpslam.sim.lidar3d import STRESS_PRESETS, WorldConfig, sensor_preset, stress_scenario

    raw: dict[str, Any] = {}
    ks = KittiSequence(simulate("urban", 2000.0, cache, 1))
    assert ks.ground_truth is not None
    urban = [ks[i] for i in range(min(frames, len(ks)))]
    sensor = sensor_preset("hdl64e", columns=720)

    def stress_scans(name: str, seed: int) -> list[Any]:
        world = WorldConfig(preset="sparse", length=300.0, laps=1)
        sc, kept = stress_scenario(name, sensor, length=300.0, seed=seed, world=world)
        sim = sc.simulator()
        return [sim.frame(k).scan for k in kept if k < 100]

    def stress_ate(config: MimSlamConfig, scans: list[Any]) -> tuple[float, int]:
        slam = MimSlam(config.with_overrides({"levels": 2}))
        for scan in scans:
            slam.process(scan)
        gt = np.array([scan.T_world_lidar for scan in scans])
        E = slam.result().poses
        ate = absolute_trajectory_error(np.linalg.inv(gt[0]) @ gt, np.linalg.inv(E[0]) @ E).rmse_m
        return ate, int(slam.result().judgement.get("frames_lost", 0))

    stress = {name: stress_scans(name, 0) for name in STRESS_PRESETS}
    lines = [
        "## What the finer voxels cost elsewhere",
        "",
        f"Frames/s on the first {len(urban)} frames of the simulated urban 2 km sequence (HDL-64E, "
        f"{np.median([len(f.points) for f in urban[:20]]):.0f} points per scan; the 2 km benchmark asks >= 10), "
        "and the ATE (m) of each stress preset (10 s of the sparse world, levels 1+2, as tests/test_slam3d_judge.py "
        "runs them; frames lost in brackets).",
        "",
        "| configuration | urban frames/s | urban ATE (m) | " + " | ".join(STRESS_PRESETS) + " |",
        "|---|---|---|" + "---|" * len(STRESS_PRESETS),
    ]
    seed0: dict[str, dict[str, tuple[float, int]]] = {}  # per configuration: seed 0 of the tables over seeds below
    for key, config in FINER.items():
        out = run_mim(lambda: urban, config)
        s = scores(ks.ground_truth[: len(urban)], out, ks.Tr)
        row: dict[str, Any] = {"urban_fps": s["fps"], "urban_ate_m": s["ate_m"]}
        cells = []
        for name, scans in stress.items():
            ate, lost = stress_ate(config, scans)
            seed0.setdefault(key, {})[name] = (ate, lost)
            row[f"stress_{name}_ate_m"] = ate
            row[f"stress_{name}_lost"] = lost
            cells.append(f"{ate:.3f} ({lost})")
        raw[key] = row
        label = real_methods()[key][0]
        lines.append(f"| {label} | {row['urban_fps']:.1f} | {row['urban_ate_m']:.3f} | " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    # The presets above are one draw of the scenario (seed 0: the sweeps kept, the sensor's noise). The same presets
    # over more seeds: a figure that holds on seed 0 only is not a property of the method.
    seeds = (0, 1, 2, 3, 4, 5)
    rigid = FINER["mim"].with_overrides({"continuous_time": "off"})
    swing = FINER["mim"].with_overrides({"sweep_motion": "decoupled", "ct_twist_rate": True})
    auto = FINER["mim"].with_overrides({"sweep_motion": "auto", "ct_twist_rate": True})
    tables: tuple[tuple[str, MimSlamConfig, str, str | None], ...] = (
        ("seeds", FINER["mim"], "The default configuration", "mim"),
        ("seeds_rigid", rigid, "The same with `continuous_time: off` (the rigid deskew of every sweep)", None),
        (
            "seeds_swing",
            swing,
            "The same with `sweep_motion: decoupled` and `ct_twist_rate: true` (the straight-line motion model and "
            "a twist that changes over the sweep, for a sensor that swings)",
            None,
        ),
        (
            "seeds_auto",
            auto,
            "The same with `sweep_motion: auto` and `ct_twist_rate: true` (the motion model that extrapolates the "
            "recent poses better, screw or decoupled, chosen as the run goes)",
            None,
        ),
        (
            "seeds_fine",
            FINER["mim_fine"],
            "The fine configuration (`map_voxel` 0.25 m, `level2_refine_points` 8000)",
            "mim_fine",
        ),
    )
    # Each preset and seed is simulated once and run by every configuration (the simulation is about 40 % of a
    # run); the scans are the same whichever configuration comes first.
    by_table: dict[str, dict[str, list[tuple[float, int]]]] = {t: {} for t, _, _, _ in tables}
    for name in STRESS_PRESETS:
        for sd in seeds:
            scans = stress[name] if sd == 0 else stress_scans(name, sd)
            for table, config, _, first in tables:
                r = seed0[first][name] if sd == 0 and first is not None else stress_ate(config, scans)
                by_table[table].setdefault(name, []).append(r)
                print(f"  {table} {name} seed {sd}: {r[0]:.4f} ({r[1]})", flush=True)
            del scans
    for table, _, what, first in tables:
        lines += [
            "",
            f"{what} on the same presets over scenario seeds {seeds[0]}-{seeds[-1]}"
            + (" (seed 0 is the row above)" if first is not None else "")
            + ": ATE (m) per seed, frames lost in brackets.",
            "",
            "| preset | "
            + " | ".join(f"seed {sd}" for sd in seeds)
            + " | median | within 2x of the regular preset's |",
            "|---|" + "---|" * (len(seeds) + 2),
        ]
        by_seed = by_table[table]
        regular = [a for a, _ in by_seed["regular"]]
        for name, runs in by_seed.items():
            ates = [a for a, _ in runs]
            within = sum(a <= 2.0 * r for a, r in zip(ates, regular, strict=True))
            raw.setdefault(table, {})[name] = {
                "ate_m": ates, "lost": [n for _, n in runs], "median_ate_m": float(np.median(ates)),
                "within_2x_regular": within,
            }  # fmt: skip
            cells = " | ".join(f"{a:.3f} ({n})" for a, n in runs)
            lines.append(f"| {name} | {cells} | {np.median(ates):.3f} | {within} of {len(seeds)} |")
            print(lines[-1], flush=True)
    lines.append("")
    return lines, raw


# ------------------------------------------------------------------------------------------------ simulated


def simulate(preset: str, length: float, cache: Path, seed: int, stride: int = 1) -> Path:
    """The sequence of ``preset`` (two laps, HDL-64E), simulated once into ``cache`` (every ``stride``-th sweep)."""
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset, write_kitti_sequence

    out = cache / (f"{preset}_{int(length)}m_seed{seed}" + (f"_stride{stride}" if stride > 1 else ""))
    seq_dir = out / "sequences" / "00"
    done = out / "done.json"
    if done.is_file():
        return seq_dir
    sc = make_scenario(WorldConfig(preset=preset, length=length, laps=2), sensor_preset("hdl64e"), seed=seed)
    sim = sc.simulator()
    t0 = time.perf_counter()
    info = write_kitti_sequence(out, sim, frames=range(0, sim.n_frames, stride))
    info["sim_wall_s"] = time.perf_counter() - t0
    info["n_sweeps"] = sim.n_frames
    done.write_text(json.dumps({k: v for k, v in info.items() if k != "T_world_lidar0"}))
    return seq_dir


def add_sequence_arguments(ap: argparse.ArgumentParser) -> None:
    """SEQUENCE_DIR ... and --cache, for scripts that default to this benchmark's 2 km sequences."""
    ap.add_argument(
        "sequences", type=Path, nargs="*", help="default: the 2 km sparse and urban sequences of benchmarks/slam3d.py"
    )
    ap.add_argument("--cache", type=Path, default=Path("/tmp/icpslam-bench"), help="where those are simulated")


def sequences_of(args: argparse.Namespace) -> list[Path]:
    """The sequences given, or this benchmark's 2 km sparse and urban ones (seed 1), simulated when missing."""
    return list(args.sequences) or [simulate(p, 2000.0, args.cache, 1) for p in ("sparse", "urban")]


def run_one(preset: str, name: str, seq_dir: Path, frames: int | None, loop: LoopClosure3DConfig) -> dict[str, Any]:
    """One (sequence, method) run with RSS samples every 100 frames; the scores as a flat dict."""
    ks = KittiSequence(seq_dir)
    gt = ks.ground_truth
    assert gt is not None
    n = len(ks) if frames is None else min(frames, len(ks))
    samples: list[tuple[int, float]] = []

    def scans() -> Iterable[Any]:
        for i in range(n):
            if i % 100 == 0:
                samples.append((i, current_rss_mb()))
            yield ks[i]

    before = current_rss_mb()
    t0 = time.perf_counter()
    out = methods(loop)[name](scans, False)
    s = scores(gt[:n], out, ks.Tr)
    s["path_km"] = float(np.linalg.norm(np.diff(gt[:n, :3, 3], axis=0), axis=1).sum()) / 1e3
    s.update(
        frames=n,
        wall_s=time.perf_counter() - t0,
        rss_before_mb=before,
        rss_end_mb=current_rss_mb(),
        peak_rss_mb=peak_rss_mb(),
        rss_samples_mb=samples,
        load_end=load_average(),
    )
    return s


def sim_rows(presets: list[str], runs: dict[str, Any], length: float) -> list[str]:
    lines = [
        f"## 3. Simulated sequences: {length / 1000:g} km, HDL-64E, two laps of a figure eight",
        "",
        "| preset | method | frames run | ATE (m) | KITTI t_err (%) | KITTI r_err (deg/m) | trans. error/frame (m) | "
        "rot. error/frame (deg) | loops (false) | ms/frame median (mean) | frames/s | vs KISS-ICP frames/s | "
        "RSS start -> end (MB) | load at the end |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for preset in presets:
        # frames/s reference: KISS-ICP without deskew (its better run on these frames), else with it.
        kiss = runs.get(f"{preset}/KISS-ICP (no deskew)") or runs.get(f"{preset}/KISS-ICP")
        for name in methods(LoopClosure3DConfig()):
            s = runs.get(f"{preset}/{name}")
            if s is None:
                lines.append(f"| {preset} | {name} | not run | | | | | | | | | | | |")
                continue
            loops = f"{s['loops']} ({s['loop_closures_false']})" if "loops" in s else "-"
            ratio = f"{s['fps'] / kiss['fps']:.2f}" if kiss is not None else "-"
            lines.append(
                f"| {preset} | {name} | {s['frames']} | {s['ate_m']:.3f} | {s['kitti_t_pct']:.3f} | "
                f"{s['kitti_r_deg_per_m']:.5f} | {s['rpe_t_mean_m']:.4f} +- {s['rpe_t_std_m']:.4f} | "
                f"{s['rpe_r_mean_deg']:.3f} +- {s['rpe_r_std_deg']:.3f} | {loops} | {s['ms_median']:.0f} "
                f"({s['ms_mean']:.0f}) | {s['fps']:.1f} | {ratio} | {s['rss_before_mb']:.0f} -> "
                f"{s['rss_end_mb']:.0f} | {s['load_end']:.1f} |"
            )
    lines += ["", "Memory along the full pipeline's run (RSS of the benchmark process every 100 frames, MB):", ""]
    for preset in presets:
        s = runs.get(f"{preset}/MIM_SLAM (3 levels)")
        if s is None:
            continue
        samples = s["rss_samples_mb"]
        picks = [samples[round(q * (len(samples) - 1))] for q in (0.0, 0.25, 0.5, 0.75, 1.0)]
        km = s["path_km"]
        lines.append(
            f"- {preset}: " + ", ".join(f"frame {f}: {mb:.0f}" for f, mb in picks)
            + f"; at the end {s['rss_end_mb']:.0f}, peak of the process {s['peak_rss_mb']:.0f}; keyframe clouds "
            f"{s['keyframe_mb']:.1f} MB ({s['keyframe_mb'] / km:.1f} MB per km)"
        )  # fmt: skip
    lines.append("")
    return lines


def sim_section(presets: list[str], length: float, cache: Path, seed: int, loop: LoopClosure3DConfig,
                log: Callable[[str], None], order: list[str], frames: dict[str, int | None],
                runs_file: Path, commit: str) -> tuple[list[str], dict[str, Any]]:  # fmt: skip
    """Every (preset, method) in priority order: method-major, so the most important rows of both presets come
    first; each finished run is stored in ``runs_file`` at once with the commit that made it (a restart on the same
    commit skips it). Runs of other commits are run again, or left out of the table: a results file names one
    commit, so every row in it must come from that commit's code."""
    stored: dict[str, Any] = json.loads(runs_file.read_text()) if runs_file.is_file() else {}
    runs = {k: v for k, v in stored.items() if v.get("commit") == commit and not commit.endswith("+dirty")}
    if len(runs) < len(stored):
        log(f"{len(stored) - len(runs)} stored runs of other commits in {runs_file} are not reused")
    seqs = {}
    for preset in presets:
        seqs[preset] = simulate(preset, length, cache, seed)
        info = json.loads((seqs[preset].parent.parent / "done.json").read_text())
        log(f"{preset}: {info['frames']} frames, {info['path_length_m']:.0f} m, {info['revisit_frames']} revisit")
    for name in order:
        for preset in presets:
            key = f"{preset}/{name}"
            if key in runs:
                continue
            log(f"{time.strftime('%H:%M:%S')} start {key} frames={frames.get(name)}")
            s = run_one(preset, name, seqs[preset], frames.get(name), loop)
            s["commit"] = commit
            runs[key] = s
            stored[key] = s
            tmp = runs_file.with_suffix(".tmp")
            tmp.write_text(json.dumps(stored, indent=1, default=float))
            tmp.replace(runs_file)
            log(f"  {key}: {json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in s.items()})}")
    for key, s in runs.items():
        if "path_km" not in s and key.split("/")[0] in seqs:  # runs stored by an earlier version of this script
            g = KittiSequence(seqs[key.split("/")[0]]).ground_truth
            assert g is not None
            s["path_km"] = float(np.linalg.norm(np.diff(g[: s["frames"], :3, 3], axis=0), axis=1).sum()) / 1e3
    lines = sim_rows(presets, runs, length)
    for preset in presets:
        info = json.loads((seqs[preset].parent.parent / "done.json").read_text())
        lines.insert(-1, f"{preset}: {info['frames']} frames, {info['path_length_m']:.0f} m of path, "
                     f"{info['revisit_frames']} frames revisit a place.")  # fmt: skip
    return lines, runs


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--length", type=float, default=2000.0, help="simulated sequence length (m)")
    ap.add_argument("--presets", default="urban,sparse")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/icpslam-bench"))
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/slam3d.md"))
    ap.add_argument("--skip-sim", action="store_true")
    ap.add_argument(
        "--order",
        default="mim,kiss,kiss_nodeskew,l1,l2",
        help="simulated runs in this priority order (method-major over the presets): " + ", ".join(SHORT),
    )
    ap.add_argument("--prefix", default="", help="run some methods on a prefix only, e.g. l1=1000,l2=1000 (frames)")
    ap.add_argument("--runs", type=Path, default=None, help="store of finished simulated runs (default: cache)")
    ap.add_argument(
        "--real",
        type=Path,
        default=None,
        help="only the real sequences of issue 18 (FAST-LIO keyframes, kitti_mini), written to this .md (+ .json)",
    )
    args = ap.parse_args()
    if args.real is not None:
        return real_main(args.real)
    order = [SHORT[k] for k in args.order.split(",") if k]
    frames: dict[str, int | None] = {
        SHORT[k]: int(v) for k, v in (kv.split("=") for kv in args.prefix.split(",") if kv)
    }
    runs_file = args.runs or args.cache / f"runs_{int(args.length)}m_seed{args.seed}.json"
    root = data_root()
    loop = LoopClosure3DConfig()
    t_start = time.perf_counter()
    load0 = load_average()
    start = provenance()  # at the start: the code that runs (files may change while it does)
    log_lines: list[str] = []

    def log(line: str) -> None:
        print(line, flush=True)
        log_lines.append(line)

    md = [
        "# MIM_SLAM benchmark",
        "",
        f"Command: `nice -n 5 .venv/bin/python benchmarks/slam3d.py --length {args.length:g} --presets "
        f"{args.presets} --seed {args.seed} --order {args.order}"
        + (f" --prefix {args.prefix}`" if args.prefix else "`"),
        "",
        f"Commit {start['commit']} ({start['date']}). Machine: {cpu_model()}, {platform.machine()}, Python "
        f"{platform.python_version()}, NumPy {np.__version__}; load average at start {load0:.2f} (other engineers' "
        "jobs share the 2 cores).",
        "",
    ]
    md += metric_section(root)
    lines, raw_mini = kitti_mini_section(root, loop)
    md += lines
    raw: dict[str, Any] = {"provenance": {**start, "load_start": load0}, "kitti_mini": raw_mini}
    if not args.skip_sim:
        lines, raw_sim = sim_section(
            args.presets.split(","),
            args.length,
            args.cache,
            args.seed,
            loop,
            log,
            order,
            frames,
            runs_file,
            str(start["commit"]),
        )
        md += lines
        raw["sim"] = raw_sim
    md += [
        f"Wall time of the whole benchmark: {(time.perf_counter() - t_start) / 60:.1f} min; load average at the end "
        f"{load_average():.2f}.",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_text(args.out, "\n".join(md))
    write_text(args.out.with_suffix(".json"), json.dumps(raw, indent=1, default=float))
    print("\n".join(md))
    return 0


def real_main(out: Path) -> int:
    load0 = load_average()
    start = provenance()  # at the start: the code that runs (files may change while it does)
    t0 = time.perf_counter()
    lines, raw = real_section(data_root())
    cost_lines, cost = finer_cost_section(Path("/tmp/icpslam-bench"))
    lines += cost_lines
    raw["finer_cost"] = cost
    prov = {
        **start,
        "load_start": load0,
        "load_end": load_average(),
        "wall_min": (time.perf_counter() - t0) / 60,
    }
    md = [
        "# MIM_SLAM on real sequences (issue 18, item 7)",
        "",
        f"Command: `nice -n 10 .venv/bin/python benchmarks/slam3d.py --real {out}`",
        "",
        f"Commit {prov['commit']}, {prov['date']}; {cpu_model()}; load average {load0:.2f} at start, "
        f"{prov['load_end']:.2f} at the end (2 cores shared with other agents); {prov['wall_min']:.1f} min.",
        "",
        *lines,
    ]
    write_text(out, "\n".join(md))
    write_text(out.with_suffix(".json"), json.dumps({"provenance": prov, "runs": raw}, indent=1, default=float))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
