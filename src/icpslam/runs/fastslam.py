"""FastSLAM runs: Bailey's landmark simulator, MR.CLAM per robot and the replay of Bailey's reference runs
(``icpslam fastslam sim`` / ``mrclam`` / ``replay``).

| file | content |
|---|---|
| ``trajectory_tum.txt`` | the filter's estimate at every control step (world frame) |
| ``ground_truth_tum.txt`` | the true path (simulation, MR.CLAM's Vicon) |
| ``dead_reckoning_tum.txt`` | MR.CLAM: the odometry integrated alone (the baseline) |
| ``landmarks.csv`` | the final weighted map: id, position and covariance (world frame), true position |
| ``paths.png``, ``errors.png`` | figures (with ``plots``) |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the options, the figures against the truth, the log |

Files get a ``_<vehicle>`` suffix when a run has several vehicles or robots. A replay draws the reference's
estimate into both figures and adds its figures to metrics.json (``reference_*``: its max-weight particle,
``reference_wmean_*``: its weighted mean, both scored by our functions; ``reference_summary_*``: its own summary).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.bailey_reference import read_bailey_reference
from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.datasets.mrclam import mrclam_log, read_mrclam
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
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
from icpslam.fastslam.models import UnicycleModel
from icpslam.fastslam.plots import plot_errors, plot_paths
from icpslam.fastslam.presets import bicycle_model
from icpslam.fastslam.replay import replay
from icpslam.fastslam.run import FastSLAMResult, run_fastslam
from icpslam.geometry import se2
from icpslam.runs.folder import Progress, RunFolder
from icpslam.sim.landmarks import LandmarkWorld, SimConfig, VehicleSpec, bailey_world, paper_scenario, simulate_fleet

FloatArray = NDArray[np.float64]

COLUMNS = [
    ("pose_rmse_m", "pose m", ".2f"),
    ("final_pose_error_m", "final m", ".2f"),
    ("heading_rmse_deg", "head deg", ".1f"),
    ("landmark_rmse_m", "map m", ".2f"),
    ("landmark_rmse_aligned_m", "map al. m", ".2f"),
    ("n_map_landmarks", "lm", "d"),
    ("nees_median", "NEES med", ".1f"),
    ("filter_wall_time_s", "time s", ".2f"),
]
"""The columns of the table the commands print: (metric, header, format)."""


@dataclass
class FastSLAMRun:
    """One command's runs: per vehicle (or robot) a row of figures; ``metrics`` flat for metrics.json."""

    metrics: dict[str, Any]
    rows: list[tuple[str, dict[str, Any]]] = field(default_factory=list)
    log: list[str] = field(default_factory=list)

    def table(self, columns: list[tuple[str, str, str]] = COLUMNS) -> tuple[list[str], list[list[str]]]:
        """(header, rows) of the printed table: '-' where a figure is missing or not finite."""
        header = ["run"] + [head for _, head, _ in columns]
        rows = []
        for name, m in self.rows:
            cells = [name]
            for key, _, fmt in columns:
                v = m.get(key)
                cells.append("-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt))
            rows.append(cells)
        return header, rows


def _landmarks_csv(local_map: Any, start_pose: FloatArray, true_landmarks: FloatArray | None, known: bool) -> str:
    means = se2.transform_points(se2.from_xytheta(start_pose), local_map.means) if len(local_map) else np.zeros((0, 2))
    R = se2.rot2(start_pose[2])
    lines = ["# id,x_m,y_m,cov_xx_m2,cov_xy_m2,cov_yy_m2,true_x_m,true_y_m  (world frame)"]
    for i, (lid, m) in enumerate(zip(local_map.ids, means, strict=True)):
        c = R @ local_map.covs[i] @ R.T
        tx, ty = ("", "")
        if known and true_landmarks is not None:
            tx, ty = f"{true_landmarks[lid, 0]:.6f}", f"{true_landmarks[lid, 1]:.6f}"
        lines.append(f"{lid},{m[0]:.6f},{m[1]:.6f},{c[0, 0]:.6g},{c[0, 1]:.6g},{c[1, 1]:.6g},{tx},{ty}")
    return "\n".join(lines) + "\n"


def write_products(
    folder: RunFolder,
    suffix: str,
    log: LandmarkLog,
    res: FastSLAMResult,
    dr_path: FloatArray | None,
    plots: bool,
    others: tuple[tuple[str, FloatArray], ...] = (),
) -> None:
    """The files of the table above for one vehicle into the open ``folder``; ``others`` = (label, world-frame
    path) of further estimators drawn into the figures."""
    est_world = to_world(log.start_pose, res.path)
    write_tum_trajectory(folder.file(f"trajectory_tum{suffix}.txt"), se2.to_se3(est_world), log.t)
    if log.true_poses is not None:
        write_tum_trajectory(folder.file(f"ground_truth_tum{suffix}.txt"), se2.to_se3(log.true_poses), log.t)
    dr_world = None
    if dr_path is not None:
        dr_world = to_world(log.start_pose, dr_path)
        write_tum_trajectory(folder.file(f"dead_reckoning_tum{suffix}.txt"), se2.to_se3(dr_world), log.t)
    folder.write_text(
        f"landmarks{suffix}.csv", _landmarks_csv(res.final.map, log.start_pose, log.true_landmarks, res.filter.known)
    )
    if not plots:
        return
    title = f"{log.name}: FastSLAM {res.filter.config.variant[-1]}.0, {res.filter.config.n_particles} particles"
    plot_paths(
        folder.file(f"paths{suffix}.png"), title, log.start_pose, est_world, res.final.map, log.true_poses,
        log.true_landmarks, dr_world, others,
    )  # fmt: skip
    if log.true_poses is not None:
        pe, _ = path_errors(est_world, log.true_poses)
        dre = path_errors(dr_world, log.true_poses)[0] if dr_world is not None else None
        ne = None
        if log.n_scans and dr_path is None:
            tru = to_local(log.start_pose, log.true_poses[res.scan_step])
            ne = pose_nees(res.scan_pose, res.scan_pose_cov, tru)
        other_err = tuple((label, path_errors(p, log.true_poses)[0]) for label, p in others)
        plot_errors(folder.file(f"errors{suffix}.png"), title, log.t, pe, dre, log.t[res.scan_step], ne, other_err)


# ------------------------------------------------------------------------------------------------ simulation


def simulated_world(which: str, world_rng: np.random.Generator) -> tuple[LandmarkWorld, list[VehicleSpec]]:
    """The world and vehicles of ``fastslam sim``: Bailey's webmap, the multi-robot paper's scenario, or a file."""
    if which == "paper":
        return paper_scenario(world_rng)
    w = bailey_world() if which == "webmap" else LandmarkWorld.from_file(which)
    return w, [VehicleSpec(w.waypoints, name=w.name)]


def fastslam_sim(
    sim_cfg: SimConfig,
    fs_cfg: FastSLAMConfig,
    out: str | Path | None = None,
    *,
    world: str = "webmap",
    seed: int = 1,
    info: dict[str, Any] | None = None,
    plots: bool = True,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> FastSLAMRun:
    """Simulate the landmark world (Bailey's simulator) and run FastSLAM on every vehicle; figures against the
    truth. Seeds: world, simulation and filters are independent streams spawned from ``seed``."""
    folder = None if out is None else RunFolder(out, overwrite)
    rng = np.random.default_rng(seed)
    world_rng, sim_rng, filt_rng = rng.spawn(3)
    w, vehicles = simulated_world(world, world_rng)
    t0 = time.perf_counter()
    logs = simulate_fleet(w, vehicles, sim_cfg, sim_rng)
    sim_time = time.perf_counter() - t0
    run = FastSLAMRun({"simulation_wall_time_s": sim_time})
    run.log.append(f"world {world} ({w.landmarks.shape[0]} landmarks), seed {seed}")
    run.log.append(f"simulated {len(logs)} vehicle(s) in {sim_time:.3f} s")
    motion = bicycle_model(sim_cfg)
    results = []
    for log, frng in zip(logs, filt_rng.spawn(len(logs)), strict=True):
        res = run_fastslam(
            log, fs_cfg, motion, sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad, frng, progress=progress
        )
        m = run_metrics(log, res)
        prefix = "" if len(logs) == 1 else f"{log.name}_"
        run.metrics.update({prefix + k: v for k, v in m.items()})
        run.log.append(
            f"{log.name}: {log.n_steps} steps, {log.n_scans} scans, {m['n_landmarks_seen']} landmarks seen, "
            f"{m['n_resamples']} resamples, {res.wall_time_s:.2f} s"
        )
        run.rows.append((log.name, m))
        results.append((log, res))
    if folder is not None:
        with folder:
            for log, res in results:
                write_products(folder, "" if len(logs) == 1 else f"_{log.name}", log, res, None, plots)
            run_info = {"command": "fastslam sim", "world": world, "seed": seed, **(info or {})}
            folder.save_config(sim_cfg, fs_cfg, extra={"run": run_info})
            folder.save_metrics(run.metrics)
            folder.log_lines(run.log)
    return run


# ---------------------------------------------------------------------------------------------------- MR.CLAM


def fastslam_mrclam(
    dataset: str | Path,
    fs_cfg: FastSLAMConfig,
    mr_cfg: MrclamConfig,
    out: str | Path | None = None,
    *,
    robots: list[int] | None = None,
    seed: int = 1,
    plots: bool = True,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> FastSLAMRun:
    """FastSLAM per robot of an MR.CLAM dataset (landmarks by barcode), with dead reckoning as the baseline; both
    scored against the Vicon ground truth."""
    folder = None if out is None else RunFolder(out, overwrite)
    robots = robots or [1, 2, 3, 4, 5]
    ds = read_mrclam(dataset, robots)
    motion = UnicycleModel(mr_cfg.sigma_v, mr_cfg.sigma_w)
    run = FastSLAMRun({})
    results = []
    streams = np.random.default_rng(seed).spawn(len(robots))
    for r, frng in zip(robots, streams, strict=True):
        log, st = mrclam_log(ds, r, mr_cfg.duration_s)
        run.log.append(
            f"robot {r}: {st.n_measurements} measurements: {st.n_landmark_observations} of landmarks, "
            f"{st.n_robot_observations} of robots (excluded), {st.n_unknown_barcodes} unknown barcodes "
            f"{list(st.unknown_barcodes)} (skipped), {st.n_outside_odometry} outside the odometry span; "
            f"{st.n_scans} scans, {st.n_steps} steps, {st.duration_s:.1f} s"
        )
        res = run_fastslam(
            log, fs_cfg, motion, mr_cfg.sigma_range_m, math.radians(mr_cfg.sigma_bearing_deg), frng, progress=progress
        )
        m = run_metrics(log, res)
        m.update(n_robot_observations=st.n_robot_observations, n_unknown_barcodes=st.n_unknown_barcodes)
        dr = dead_reckoning(log)
        dm = _dead_reckoning_metrics(log, dr)
        run.metrics.update({f"robot{r}_{k}": v for k, v in m.items()})
        run.metrics.update({f"robot{r}_dr_{k}": v for k, v in dm.items()})
        run.rows.append((f"r{r} FastSLAM", m))
        run.rows.append((f"r{r} dead reck.", dm))
        results.append((r, log, res, dr))
    if folder is not None:
        with folder:
            for r, log, res, dr in results:
                write_products(folder, "" if len(robots) == 1 else f"_robot{r}", log, res, dr, plots)
            run_info = {"command": "fastslam mrclam", "dataset": str(dataset), "robots": robots, "seed": seed}
            folder.save_config(fs_cfg, mr_cfg, extra={"run": run_info})
            folder.save_metrics(run.metrics)
            folder.log_lines(run.log)
    return run


def _dead_reckoning_metrics(log: LandmarkLog, dr: FloatArray) -> dict[str, Any]:
    """The figures of the odometry alone (its path, and the landmarks placed from it), against the truth."""
    if log.true_poses is None or log.true_landmarks is None:
        return {}
    pe, he = path_errors(to_world(log.start_pose, dr), log.true_poses)
    dme = map_errors(dead_reckoning_map(log, dr), log.start_pose, log.true_landmarks)
    return {
        "pose_rmse_m": float(np.sqrt(np.mean(pe**2))),
        "final_pose_error_m": float(pe[-1]),
        "heading_rmse_deg": float(np.degrees(np.sqrt(np.mean(he**2)))),
        "landmark_rmse_m": dme.rmse_m,
        "landmark_rmse_aligned_m": dme.aligned_rmse_m,
        "n_map_landmarks": dme.n,
    }


# ------------------------------------------------------------------------------------------- Bailey's reference


def fastslam_replay(
    reference: str | Path,
    sim_cfg: SimConfig,
    fs_cfg: FastSLAMConfig,
    out: str | Path | None = None,
    *,
    seed: int = 1,
    plots: bool = True,
    overwrite: bool = False,
    progress: Progress | None = None,
) -> FastSLAMRun:
    """Our filter on exactly the controls and observations of a reference run of Bailey's FastSLAM 2.0
    (:func:`icpslam.fastslam.replay.replay`), and the reference's estimate scored the same way."""
    folder = None if out is None else RunFolder(out, overwrite)
    ref = read_bailey_reference(reference)
    rep = replay(ref, fs_cfg, sim_cfg, np.random.default_rng(seed), progress=progress)
    run = FastSLAMRun(rep.summary())
    run.log.append(
        f"reference {reference} (seed {ref.seed}): {rep.log.n_steps} steps, {rep.log.n_scans} observation steps, "
        f"{rep.log.z.shape[0]} observations; filter seed {seed}"
    )
    run.log.append(f"ours: {rep.metrics['n_resamples']} resamples, {rep.result.wall_time_s:.2f} s")
    run.rows.append(("ours", rep.metrics))
    run.rows.append(("reference", rep.reference_metrics))
    if folder is not None:
        with folder:
            others = (("Bailey reference (max-weight particle)", ref.estimate_best),)
            write_products(folder, "", rep.log, rep.result, None, plots, others)
            run_info = {"command": "fastslam replay", "reference": str(reference), "seed": seed}
            folder.save_config(sim_cfg, fs_cfg, extra={"run": run_info})
            folder.save_metrics(run.metrics)
            folder.log_lines(run.log)
    return run
