"""2D ICP-SLAM on the Radish benchmark (Intel, ACES) and on the simulated laboratory, side by side with the
published Cartographer / Graph Mapping numbers.

    .venv/bin/python benchmarks/slam2d.py                     # everything (about 15 min on 2 cores)
    .venv/bin/python benchmarks/slam2d.py --datasets aces --modes full --no-sim
    .venv/bin/python benchmarks/slam2d.py --perturb 5         # ... and 5 perturbed runs of each log

``--perturb N`` runs the full pipeline N more times on each log, run i (1..N) with the log started i scans later
and odometry noise added to every step (1 mm in x and y, 0.05 deg in heading, drawn from seed i and integrated):
one default configuration must hold on all of them. ``--reference`` also times the full pipeline with the NumPy
registration loop instead of the compiled one, in the same invocation (the gain of the compiled kernel). The
results file names the commit it ran on and the machine's load average before and after every timed run.

For each real log and each level of the pipeline (odometry only, scan-to-scan = the paper's method, the submap
front end without loop closure, the full pipeline) it runs the default configuration end to end, scores the
trajectory with the relations metric (Kuemmerle et al. 2009) and times it (wall clock and CPU time of this
process, the log's duration, the real-time factor). The simulated laboratory loop and corridor give ATE / RPE
against ground truth, the map's IoU against the world, and the localization error in the saved map.

Cartographer could not be run here (no package on PyPI for this machine): its rows are the published ones
(Hess et al., ICRA 2016, Tables II and V, Xeon E5-1650 3.2 GHz).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _machine import cpu_model, load_average, provenance  # noqa: E402
from icpslam.data import data_path  # noqa: E402
from icpslam.datasets.laserscan import Laser2DLog, load_laser2d  # noqa: E402
from icpslam.datasets.relations import Relations, read_relations  # noqa: E402
from icpslam.eval.relations_metric import evaluate_relations  # noqa: E402
from icpslam.geometry import se2  # noqa: E402
from icpslam.runs.slam2d import relations_within  # noqa: E402
from icpslam.slam2d.pipeline import Slam2DConfig, run_slam2d  # noqa: E402

PUBLISHED = {
    # dataset: (Cartographer abs transl mean, std, abs rot mean, std, GM transl mean, std, Cartographer wall s)
    "intel": (0.0229, 0.0239, 0.453, 1.335, 0.031, 0.026, 179.0),
    "aces": (0.0375, 0.0426, 0.373, 0.469, 0.044, 0.044, 41.0),
}
MODES = ("odometry", "scan_to_scan", "frontend", "full")
MODE_NAMES = {
    "odometry": "odometry only",
    "scan_to_scan": "scan-to-scan (the paper's method)",
    "frontend": "scan-to-submap front end, no loop closure",
    "full": "full pipeline (icpslam)",
}


def machine() -> str:
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (
        f"{cpu_model()}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}, "
        f"load average {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)"
    )


def perturbed(
    log: Laser2DLog, seed: int, skip: int, sigma_xy: float = 0.001, sigma_theta_deg: float = 0.05
) -> Laser2DLog:
    """``log`` started ``skip`` scans later, with noise on every odometry step: each increment between consecutive
    scans, T_odom_base(k-1)^-1 T_odom_base(k), is composed with N(0, sigma_xy) in x and y and N(0, sigma_theta) in
    heading (drawn from ``seed``) and the odometry integrated again from the first kept scan's pose."""
    from dataclasses import replace

    scans = log.scans[skip:]
    odo = np.array([s.odom_pose for s in scans], dtype=float)
    rng = np.random.default_rng(seed)
    noise = np.column_stack(
        [rng.normal(0.0, sigma_xy, (len(scans) - 1, 2)), rng.normal(0.0, np.deg2rad(sigma_theta_deg), len(scans) - 1)]
    )
    inc = se2.relative_pose(odo[:-1], odo[1:])
    noisy = se2.compose_poses(inc, noise)
    new = [odo[0]]
    for d in noisy:
        new.append(se2.compose_one(new[-1], d))
    out = [replace(s, odom_pose=np.asarray(p, dtype=float)) for s, p in zip(scans, new, strict=True)]
    logged = None if log.logged_poses is None else log.logged_poses[skip:]
    return Laser2DLog(out, log.report, None, log.ground_truth, dict(log.params), logged)


def timed_run(log: Laser2DLog, cfg: Slam2DConfig, rel: Relations) -> tuple[Any, Any, float, float, tuple[float, float]]:
    """(result, relations score, wall s, CPU s, load average before / after) of one pipeline run."""
    load0 = load_average()
    w0, c0 = time.perf_counter(), time.process_time()
    res = run_slam2d(log, cfg)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    return res, evaluate_relations(res.stamps, res.poses, rel), wall, cpu, (load0, load_average())


def run_perturbed(name: str, runs: int) -> list[dict[str, Any]]:
    """The full pipeline on ``runs`` perturbed copies of the log (see :func:`perturbed`)."""
    folder = data_path("laser2d", name)
    log = load_laser2d(folder / f"{name}.clf.bz2")
    rel = read_relations(folder / f"{name}.relations")
    rows = []
    for i in range(1, runs + 1):
        plog = perturbed(log, seed=i, skip=i)
        res, ev, wall, cpu, load = timed_run(plog, Slam2DConfig(), relations_within(rel, plog.stamps)[0])
        m = res.metrics()
        row = {
            "dataset": name,
            "run": i,
            "seed": i,
            "skip": i,
            "relations": len(ev),
            "abs_trans_m": (ev.abs_translation.mean, ev.abs_translation.std),
            "abs_rot_deg": (ev.abs_rotation_deg.mean, ev.abs_rotation_deg.std),
            "max_trans_m": float(ev.translation_errors.max()),
            "loops": m["loop_closures_accepted"],
            "removed": m["loop_edges_removed"],
            "conflict": m.get("map_check_conflict_fraction", float("nan")),
            "consistent": m.get("map_check_consistent", True),
            "wall_s": wall,
            "cpu_s": cpu,
            "load": load,
        }
        rows.append(row)
        print(json.dumps(row), flush=True)
    return rows


def run_real(name: str, modes: list[str]) -> list[dict[str, Any]]:
    folder = data_path("laser2d", name)
    t0 = time.perf_counter()
    log = load_laser2d(folder / f"{name}.clf.bz2")
    t_read = time.perf_counter() - t0
    rel = read_relations(folder / f"{name}.relations")
    duration = float(np.ptp(log.stamps))
    rows = []
    for mode in modes:
        res, ev, wall, cpu, load = timed_run(log, Slam2DConfig(mode=mode), rel)  # type: ignore[arg-type]
        m = res.metrics()
        row = {
            "dataset": name,
            "mode": mode,
            "relations": len(ev),
            "abs_trans_m": (ev.abs_translation.mean, ev.abs_translation.std),
            "sq_trans_m2": (ev.sq_translation.mean, ev.sq_translation.std),
            "abs_rot_deg": (ev.abs_rotation_deg.mean, ev.abs_rotation_deg.std),
            "sq_rot_deg2": (ev.sq_rotation_deg2.mean, ev.sq_rotation_deg2.std),
            "wall_s": wall + t_read,
            "cpu_s": cpu,
            "read_s": t_read,
            "duration_s": duration,
            "rtf": duration / (wall + t_read),
            "scans": m["scans"],
            "keyframes": m["keyframes"],
            "loops": m["loop_closures_accepted"],
            "candidates": m["loop_candidates"],
            "removed": m["loop_edges_removed"],
            "conflict": m.get("map_check_conflict_fraction", float("nan")),
            "through": m.get("map_check_through_fraction", float("nan")),
            "in_free": m.get("map_check_in_free_fraction", float("nan")),
            "flagged": m.get("map_check_flagged_regions", 0) + m.get("map_check_flagged_windows", 0),
            "worst_region": (m.get("map_check_worst_region", "-"), m.get("map_check_worst_region_conflict", np.nan)),
            "worst_window": (m.get("map_check_worst_window", "-"), m.get("map_check_worst_window_conflict", np.nan)),
            "rejected_evidence": m.get("loop_rejected_negative_evidence", 0),
            "load": load,
            "timings": res.timings,
        }
        rows.append(row)
        print(json.dumps({k: v for k, v in row.items() if k != "timings"}), flush=True)
    return rows


def run_reference(name: str) -> dict[str, Any]:
    """The full pipeline on the NumPy reference registration (``registration.backend: numpy``) instead of the
    compiled one."""
    folder = data_path("laser2d", name)
    t0 = time.perf_counter()
    log = load_laser2d(folder / f"{name}.clf.bz2")
    t_read = time.perf_counter() - t0
    rel = read_relations(folder / f"{name}.relations")
    base = Slam2DConfig()
    fe, lc = base.frontend, base.loop
    cfg = base.replace(
        frontend=fe.replace(registration=fe.registration.replace(backend="numpy")),
        loop=lc.replace(registration=lc.registration.replace(backend="numpy")),
    )
    res, ev, wall, cpu, load = timed_run(log, cfg, rel)
    row = {
        "dataset": name,
        "abs_trans_m": (ev.abs_translation.mean, ev.abs_translation.std),
        "wall_s": wall + t_read,
        "cpu_s": cpu,
        "read_s": t_read,
        "duration_s": float(np.ptp(log.stamps)),
        "load": load,
        "timings": res.timings,
    }
    print(json.dumps({k: v for k, v in row.items() if k != "timings"}), flush=True)
    return row


def run_sim() -> dict[str, Any]:
    from icpslam.eval.ate import absolute_trajectory_error, relative_pose_error
    from icpslam.geometry.se2 import to_se3 as se2_to_se3
    from icpslam.mapping.grid import occupancy_iou
    from icpslam.runs.slam2d import map_from_result
    from icpslam.sim.laser2d import (
        DiffDriveConfig,
        OdometryErrorConfig,
        laboratory_route,
        laboratory_world,
        laser_preset,
        long_corridor_world,
        simulate_run,
    )
    from icpslam.slam2d.localization import MapModel, run_localization

    bad = OdometryErrorConfig(left_scale_error=0.01, right_scale_error=-0.01, wheelbase_error=0.03, wheel_noise=0.005)
    out: dict[str, Any] = {"lab": [], "corridor": []}
    world = laboratory_world()
    rng = np.random.default_rng(7)
    lab = simulate_run(
        world,
        laboratory_route(),
        laser_preset("sick_lms200"),
        rng,
        odometry_error=bad,
        robot=DiffDriveConfig(scan_rate=5.0),
    )
    truth = lab.true_poses()
    gt = se2_to_se3(truth)
    for mode in MODES:
        w0 = time.perf_counter()
        res = run_slam2d(lab, Slam2DConfig(mode=mode))  # type: ignore[arg-type]
        wall = time.perf_counter() - w0
        a = absolute_trajectory_error(gt, se2_to_se3(res.poses), "se3")
        r = relative_pose_error(gt, se2_to_se3(res.poses), 5)
        iou = float("nan")
        if mode != "odometry":
            mres = map_from_result(res, lab)
            g = mres.grid
            occ = g.occupied()
            true_occ = world.occupancy(g.resolution, g.origin, g.shape)
            iou = occupancy_iou(occ, true_occ, g.known())
        out["lab"].append(
            {
                "mode": mode,
                "ate_rmse_m": a.rmse_m,
                "ate_max_m": a.translation.max,
                "rpe5_trans_mean_m": r.translation_m.mean,
                "rpe5_rot_mean_deg": r.rotation_deg.mean,
                "map_iou": iou,
                "wall_s": wall,
                "loops": res.metrics()["loop_closures_accepted"],
            }
        )
        print(json.dumps(out["lab"][-1]), flush=True)
        if mode == "full":
            full = res
    out["lab_info"] = {
        "scans": len(lab.scans),
        "path_m": float(lab.params["path_length_m"]),
        "duration_s": float(lab.params["duration_s"]),
    }
    # localization in the map the full pipeline saved, on a second run with a 0.5 m / 10 deg initial error
    import tempfile

    from icpslam.mapping.mapfiles import save_ros_map

    with tempfile.TemporaryDirectory() as tmp:
        mres = map_from_result(full, lab)
        yp, _ = save_ros_map(mres.grid, Path(tmp) / "map.yaml")
        model = MapModel.load(yp)
        second = simulate_run(
            world,
            laboratory_route(["S1", "N2"]),
            laser_preset("sick_lms200"),
            np.random.default_rng(8),
            robot=DiffDriveConfig(scan_rate=5.0),
        )
        t2 = second.true_poses()
        init = t2[0] + np.array([0.35, 0.35, np.deg2rad(10.0)])
        w0 = time.perf_counter()
        loc = run_localization(second, model, initial=init)
        wall = time.perf_counter() - w0
        # the saved map's frame is the SLAM map frame: align it to the world before comparing
        from icpslam.eval.ate import align_trajectories

        T = align_trajectories(gt, se2_to_se3(full.poses), "se3")
        P = se2_to_se3(loc.poses)
        Pw = np.einsum("ij,njk->nik", T, P)
        err = np.hypot(Pw[:, 0, 3] - t2[:, 0], Pw[:, 1, 3] - t2[:, 1])
        out["localization"] = {
            "scans": len(second.scans),
            "mean_m": float(np.mean(err[1:])),
            "max_m": float(np.max(err[1:])),
            "tracking": loc.status.count("tracking"),
            "lost": loc.status.count("lost"),
            "wall_s": wall,
        }
        print(json.dumps(out["localization"]), flush=True)
        # global relocalization from 10 unknown starts along the second run
        ok = 0
        starts = np.linspace(20, len(second.scans) - 20, 10).astype(int)
        for s0 in starts:
            part = Laser2DLog(second.scans[s0 : s0 + 3], second.report)
            r0 = run_localization(part, model)
            if r0.status[0] == "relocalized":
                pw = T @ se2_to_se3(r0.poses[:1])[0]
                ok += int(np.hypot(pw[0, 3] - t2[s0, 0], pw[1, 3] - t2[s0, 1]) < 0.2)
        out["relocalization"] = {"tries": len(starts), "correct": ok}
        print(json.dumps(out["relocalization"]), flush=True)
    rng = np.random.default_rng(3)
    cor = simulate_run(
        long_corridor_world(60.0, 2.0),
        np.array([[2.0, 1.0], [55.0, 1.0]]),
        laser_preset("sick_lms200", range_max=8.0),
        rng,
        odometry_error=bad,
        robot=DiffDriveConfig(scan_rate=5.0),
    )
    ct = cor.true_poses()
    for mode in ("odometry", "scan_to_scan", "frontend"):
        res = run_slam2d(cor, Slam2DConfig(mode=mode))  # type: ignore[arg-type]
        step = np.abs(np.hypot(*np.diff(res.poses[:, :2], axis=0).T) - np.hypot(*np.diff(ct[:, :2], axis=0).T))
        out["corridor"].append(
            {
                "mode": mode,
                "max_lateral_m": float(np.max(np.abs(res.poses[:, 1] - ct[:, 1]))),
                "end_along_m": float(res.poses[-1, 0] - ct[-1, 0]),
                "max_step_err_m": float(step.max()),
                "degenerate_scans": res.metrics().get("frontend_degenerate", 0),
            }
        )
        print(json.dumps(out["corridor"][-1]), flush=True)
    return out


def _flat(row: dict[str, Any]) -> dict[str, Any]:
    """A row for the JSON results file: (mean, std) pairs as ``key_mean`` / ``key_std``, (before, after) load as
    ``load_before`` / ``load_after``, (label, value) worst bins as ``key_label`` / ``key_value``."""
    out: dict[str, Any] = {}
    for k, v in row.items():
        if isinstance(v, tuple) and len(v) == 2:
            names = (
                ("before", "after") if k == "load" else ("label", "value") if k.startswith("worst") else ("mean", "std")
            )
            out[f"{k}_{names[0]}"], out[f"{k}_{names[1]}"] = v
        else:
            out[k] = v
    return out


def perturb_summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean, worst, best, spread and std of the perturbed runs' mean absolute translational errors, and the runs."""
    v = np.array([r["abs_trans_m"][0] for r in rows])
    return {
        "runs": len(rows),
        "mean_m": float(v.mean()),
        "worst_m": float(v.max()),
        "best_m": float(v.min()),
        "spread_m": float(np.ptp(v)),
        "std_m": float(v.std()),
        "all_below_cartographer": bool(np.all(v < PUBLISHED[rows[0]["dataset"]][0])),
        "rows": [_flat(r) for r in rows],
    }


def ms(v: tuple[float, float], digits: int = 4) -> str:
    return f"{v[0]:.{digits}f} +- {v[1]:.{digits}f}"


TARGET_WALL_S = {"intel": 60.0, "aces": 30.0}  # issue 17's speed targets on this 2-core machine


def _stages(t: dict[str, float]) -> str:
    return f"{t['frontend']:.1f} | {t['loop_closure']:.1f} | {t['optimization']:.1f} | {t.get('map', float('nan')):.1f}"


def markdown_extra(
    real: list[dict[str, Any]], reference: list[dict[str, Any]], perturb: list[dict[str, Any]]
) -> list[str]:
    """The sections on loop-closure safety, speed and the perturbation study."""
    lines: list[str] = []
    full = [r for r in real if r["mode"] == "full"]
    if full:
        lines += [
            "## Loop closures that cannot bend a map",
            "",
            "Loops rejected by negative evidence (the current keyframe and the ones before it, placed by the loop, "
            "cross walls of the candidate submap or end in its free space), loop edges removed by the back end "
            "(chi^2 at the batch solution beyond the 99.9 % quantile), and the self-check of the final map: the "
            "fraction of the keyframes' beams that cross an occupied cell of the final grid or end in its free "
            "space, in total and in the worst region (10 m squares) and time window (60 s).",
            "",
            "| dataset | loops accepted | rejected by negative evidence | removed by the back end | beams "
            "contradicting the map | through walls | ending in free space | worst region | worst window | "
            "flagged |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in full:
            wr, ww = r["worst_region"], r["worst_window"]
            lines.append(
                f"| {r['dataset']} | {r['loops']} | {r['rejected_evidence']} | {r['removed']} | "
                f"{100 * r['conflict']:.1f} % | {100 * r['through']:.1f} % | {100 * r['in_free']:.1f} % | "
                f"{wr[0]}: {100 * wr[1]:.1f} % | {ww[0]}: {100 * ww[1]:.1f} % | {r['flagged']} |"
            )
        lines += [
            "",
            "## Speed",
            "",
            "Wall time of the full pipeline (reading the log included), this process's CPU time, the time per "
            "stage (wall, s) and the 1-minute load average before and after the run (2 cores shared with other "
            "jobs: a load above 2 means waiting for a core). Target (issue 17): Intel <= 60 s, ACES <= 30 s.",
            "",
            "| dataset | configuration | wall (s) | CPU (s) | real-time factor | front end | loop closure | "
            "optimization | map + self-check | load before / after | target |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in full:
            target = TARGET_WALL_S.get(r["dataset"], float("nan"))
            lines.append(
                f"| {r['dataset']} | default (compiled PLICP loop and branch and bound) | {r['wall_s']:.1f} | "
                f"{r['cpu_s']:.1f} | {r['rtf']:.1f} | {_stages(r['timings'])} | {r['load'][0]:.2f} / "
                f"{r['load'][1]:.2f} | {'met' if r['wall_s'] <= target else 'missed'} (<= {target:.0f} s) |"
            )
        for r in reference:
            lines.append(
                f"| {r['dataset']} | reference: NumPy registration (`registration.backend: numpy`), "
                f"{r['abs_trans_m'][0]:.4f} m | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
                f"{r['duration_s'] / r['wall_s']:.1f} | {_stages(r['timings'])} | {r['load'][0]:.2f} / "
                f"{r['load'][1]:.2f} | - |"
            )
        lines.append("")
    if perturb:
        lines += [
            "## Robustness: perturbed runs",
            "",
            "Run i starts the log i scans later and adds odometry noise to every step (1 mm in x and y, 0.05 deg in "
            "heading, seed i); the default configuration throughout. Relations touching a skipped scan are left "
            "out.",
            "",
            "| dataset | run (seed, scans skipped) | relations | abs. transl. (m) | abs. rot. (deg) | max transl. (m) "
            "| loops | removed | beams contradicting the map | below Cartographer |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in perturb:
            carto = PUBLISHED[r["dataset"]][0]
            lines.append(
                f"| {r['dataset']} | {r['run']} | {r['relations']} | {ms(r['abs_trans_m'])} | "
                f"{ms(r['abs_rot_deg'], 3)} | {r['max_trans_m']:.3f} | {r['loops']} | {r['removed']} | "
                f"{100 * r['conflict']:.1f} % | {'yes' if r['abs_trans_m'][0] < carto else 'NO'} |"
            )
        lines += [
            "",
            "| dataset | runs | mean abs. transl. (m) | worst (m) | best (m) | spread (worst - best, m) | std (m) | "
            "Cartographer (m) | all below |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name in dict.fromkeys(r["dataset"] for r in perturb):
            p = perturb_summary([r for r in perturb if r["dataset"] == name])
            lines.append(
                f"| {name} | {p['runs']} | {p['mean_m']:.4f} | {p['worst_m']:.4f} | {p['best_m']:.4f} | "
                f"{p['spread_m']:.4f} | {p['std_m']:.4f} | {PUBLISHED[name][0]:.4f} | "
                f"{'yes' if p['all_below_cartographer'] else 'NO'} |"
            )
        lines.append("")
    return lines


def markdown(
    real: list[dict[str, Any]],
    sim: dict[str, Any] | None,
    command: str,
    env: str,
    reference: list[dict[str, Any]] | None = None,
    perturb: list[dict[str, Any]] | None = None,
    revision: str = "unknown",
) -> str:
    lines = [
        "# 2D ICP-SLAM benchmark",
        "",
        f"Command: `{command}`",
        "",
        f"Commit: {revision}",
        "",
        f"Machine: {env}",
        "",
    ]
    if real:
        lines += [
            "## Relations metric (Kuemmerle et al. 2009) on the Radish logs",
            "",
            "| dataset | method | abs. transl. (m) | abs. rot. (deg) | sq. transl. (m^2) | sq. rot. (deg^2) | "
            "wall (s) | CPU (s) | real-time factor | keyframes | loops |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name in dict.fromkeys(r["dataset"] for r in real):
            p = PUBLISHED[name]
            lines.append(
                f"| {name} | Cartographer (published) | {p[0]:.4f} +- {p[1]:.4f} | {p[2]:.3f} +- {p[3]:.3f} | - | - | "
                f"{p[6]:.0f} (Xeon 3.2 GHz) | - | {({'intel': 2691, 'aces': 1366}[name]) / p[6]:.1f} | - | - |"
            )
            lines.append(
                f"| {name} | Graph Mapping (published) | {p[4]:.3f} +- {p[5]:.3f} | - | - | - | - | - | - | - | - |"
            )
            for r in (r for r in real if r["dataset"] == name):
                lines.append(
                    f"| {name} | {MODE_NAMES[r['mode']]} | {ms(r['abs_trans_m'])} | {ms(r['abs_rot_deg'], 3)} | "
                    f"{ms(r['sq_trans_m2'], 5)} | {ms(r['sq_rot_deg2'], 3)} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} | "
                    f"{r['rtf']:.1f} | {r['keyframes']} | {r['loops']} |"
                )
        lines += [
            "",
            "Wall time includes reading the log; CPU time is this process's. Time per stage of the full "
            "pipeline (wall, s):",
            "",
        ]
        for r in real:
            if r["mode"] == "full":
                t = r["timings"]
                lines.append(
                    f"- {r['dataset']}: front end {t['frontend']:.1f}, loop closure {t['loop_closure']:.1f}, "
                    f"optimization {t['optimization']:.1f}, total {t['total']:.1f}; {r['scans']} scans, "
                    f"{r['candidates']} loop candidates"
                )
        lines.append("")
    lines += markdown_extra(real, reference or [], perturb or [])
    if sim:
        info = sim["lab_info"]
        lines += [
            "## Simulated laboratory (ground truth)",
            "",
            f"The built-in laboratory (40 m x 25 m), the route through all seven labs and back along the corridor: "
            f"{info['scans']} scans (SICK LMS200 preset, 5 Hz), {info['path_m']:.0f} m, wheel odometry with 1 % "
            "wheel-scale and 3 % wheelbase error. ATE after an SE(2) alignment; RPE over 5 scans; IoU of the "
            "occupied cells of the rebuilt 5 cm grid against the world's true occupancy (known cells).",
            "",
            "| method | ATE RMSE (m) | ATE max (m) | RPE(5) transl. (m) | RPE(5) rot. (deg) | map IoU | loops "
            "| wall (s) |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for r in sim["lab"]:
            lines.append(
                f"| {MODE_NAMES[r['mode']]} | {r['ate_rmse_m']:.4f} | {r['ate_max_m']:.3f} | "
                f"{r['rpe5_trans_mean_m']:.4f} | {r['rpe5_rot_mean_deg']:.3f} | {r['map_iou']:.3f} | "
                f"{r['loops']} | {r['wall_s']:.1f} |"
            )
        loc = sim["localization"]
        rl = sim["relocalization"]
        lines += [
            "",
            f"Localization of a second run ({loc['scans']} scans) in the map the full pipeline saved, from a "
            f"0.49 m / 10 deg initial error: mean position error {loc['mean_m']:.4f} m, max {loc['max_m']:.4f} m "
            f"(after aligning the SLAM map to the world), {loc['tracking']} scans tracking, {loc['lost']} lost, "
            f"{loc['wall_s']:.1f} s. Global relocalization from an unknown start: {rl['correct']} of "
            f"{rl['tries']} starts correct (within 0.2 m).",
            "",
            "Long featureless corridor (60 m x 2 m, 8 m range: degenerate along x):",
            "",
            "| method | max lateral error (m) | error along the corridor at the end (m) | max step error (m) "
            "| degenerate scans |",
            "|---|---|---|---|---|",
        ]
        for r in sim["corridor"]:
            lines.append(
                f"| {MODE_NAMES[r['mode']]} | {r['max_lateral_m']:.3f} | {r['end_along_m']:.3f} | "
                f"{r['max_step_err_m']:.3f} | {r['degenerate_scans']} |"
            )
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", default="intel,aces")
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--no-sim", action="store_true")
    ap.add_argument("--perturb", type=int, default=0, metavar="N", help="N perturbed full runs of each log")
    ap.add_argument("--reference", action="store_true", help="also time the NumPy registration loop")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "slam2d.md"))
    args = ap.parse_args()
    command = "python benchmarks/slam2d.py " + " ".join(sys.argv[1:])
    env_start = machine()
    meta = provenance()  # at the start: the code that runs (files may change while it does)
    revision = str(meta["commit"])
    real: list[dict[str, Any]] = []
    reference: list[dict[str, Any]] = []
    perturb: list[dict[str, Any]] = []
    names = [d for d in args.datasets.split(",") if d]
    for name in names:
        real += run_real(name, [m for m in args.modes.split(",") if m])
    if args.reference:
        reference = [run_reference(name) for name in names]
    for name in names if args.perturb > 0 else []:
        perturb += run_perturbed(name, args.perturb)
    sim = None if args.no_sim else run_sim()
    env = env_start + f"; at the end: {machine().split('load average ')[1]}"
    text = markdown(real, sim, command.strip(), env, reference, perturb, revision)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, text + "\n")
    doc = {
        "provenance": meta,
        "load_1min_end": round(load_average(), 2),
        "command": command.strip(),
        "real": {n: {r["mode"]: _flat(r) for r in real if r["dataset"] == n} for n in names},
        "reference": {r["dataset"]: _flat(r) for r in reference},
        "perturb": {n: perturb_summary([r for r in perturb if r["dataset"] == n]) for n in names if perturb},
        "sim": sim,
    }
    write_text(Path(args.out).with_suffix(".json"), json.dumps(doc, indent=1, sort_keys=True, default=float) + "\n")
    print(text)


if __name__ == "__main__":
    main()
