"""A MIM_SLAM run: open the LiDAR sequence, run the three levels, score against the ground truth the sequence carries,
write the run folder (``icpslam slam3d``, ``icpslam benchmark lidar``, the demo, the benchmarks, the tests).

| file | content |
|---|---|
| ``trajectory_tum.txt`` | T_world_lidar of every processed frame |
| ``trajectory_kitti.txt`` | the same in KITTI's format (in the cam0 frame when the sequence has a calib.txt) |
| ``map.ply``, ``map.pcd`` | the point map from the optimized keyframes (x y z: keyframes keep no intensity) |
| ``pose_graph.g2o`` | the keyframe pose graph |
| ``loop_candidates.csv`` | every loop candidate with its score and verdict |
| ``frames.csv`` | per frame: levels' outcomes, fitness, threshold, keyframe, loops, time |
| ``trajectory_top.png``, ``error_vs_distance.png`` | figures (with ``plots``) |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | every option; the figures (KITTI metric, ATE, RPE); the log |
"""

from __future__ import annotations

import csv
import io
import time
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.config import read_yaml_mapping
from icpslam.datasets.lidar import FileSequence, LidarScan, NoPointTimeWarning, open_lidar
from icpslam.datasets.pointcloud import write_map
from icpslam.datasets.runbag import RunTrack, check_bag_location, write_run_bag
from icpslam.datasets.trajectory import read_trajectory, write_kitti_trajectory, write_tum_trajectory
from icpslam.errors import ConfigError, InputError
from icpslam.eval.ate import absolute_trajectory_error, relative_pose_error
from icpslam.eval.kitti_metric import kitti_metric
from icpslam.outputs import write_text, write_with
from icpslam.posegraph.io import write_graph
from icpslam.registration.judge import REASONS, Verdict
from icpslam.runs.folder import Progress, RunFolder
from icpslam.slam3d.loop_closure import CANDIDATE_COLUMNS
from icpslam.slam3d.mim_slam import (
    FrameResult,
    MimSlamConfig,
    MimSlamResult,
    OdometryPrior,
    run_mim_slam,
)
from icpslam.slam3d.observe import slam3d_observer
from icpslam.slam3d.recovery import RECOVERY_KINDS
from icpslam.spatial.preprocess import estimates_point_times
from icpslam.viz.observer import Observer

FloatArray = NDArray[np.float64]


OLD_SECTIONS = ("LoopClosure3DConfig", "OptimizerConfig")


def load_config(path: str | Path | None, **overrides: Any) -> MimSlamConfig:
    """The MimSlamConfig of a config.yaml written by a previous run (its ``MimSlamConfig`` section, with the loop
    closure and the optimizer nested in it as ``loop`` and ``optimizer``), with ``overrides`` (those not None)
    applied. A file in the old layout (separate LoopClosure3DConfig / OptimizerConfig sections) is a ConfigError
    that says how to convert it."""
    doc: dict[str, Any] = {}
    if path is not None:
        doc = read_yaml_mapping(path, "a mapping with a MimSlamConfig section")
        old = [name for name in OLD_SECTIONS if name in doc]
        if old:
            raise ConfigError(
                f"{path}: {' and '.join(old)} sections are the old layout: the loop closure and the optimizer are "
                "now nested in MimSlamConfig; move the fields of LoopClosure3DConfig under MimSlamConfig.loop and "
                "those of OptimizerConfig under MimSlamConfig.optimizer (indented one level more), or start from "
                "the config.yaml of a new run"
            )
        unknown = set(doc) - {"MimSlamConfig", "run"}
        if unknown:
            raise ConfigError(f"{path}: unknown sections {sorted(unknown)} (expected MimSlamConfig, run)")
    values = dict(doc.get("MimSlamConfig") or {})
    return MimSlamConfig.create(**{**values, **{k: v for k, v in overrides.items() if v is not None}})


def ground_truth_for(result: Any, sequence: Any) -> FloatArray | None:
    """Ground truth T_world_lidar of the processed frames, re-based so that the first processed frame is the
    identity (the estimate's world frame), or None when the sequence has none."""
    gt = sequence.ground_truth
    if gt is None:
        return None
    ids = np.asarray(sequence.frame_ids)
    pos = {int(f): k for k, f in enumerate(ids)}
    try:
        sel = np.array([pos[int(i)] for i in result.frame_indices], dtype=np.intp)
    except KeyError:
        return None
    G = np.asarray(gt)[sel]
    return np.linalg.inv(G[0]) @ G


def score(result: Any, gt: FloatArray | None, Tr: FloatArray | None = None) -> dict[str, Any]:
    """Metrics of a run against ground truth: KITTI metric (in the cam0 frame when ``Tr`` = T_cam0_lidar is known,
    as KITTI's devkit sees it), ATE after alignment, ATE of the odometry (front end) poses, RPE per frame."""

    out: dict[str, Any] = {}
    if gt is None:
        return out
    E = result.poses
    if Tr is not None:
        Tinv = np.linalg.inv(Tr)
        km = kitti_metric(Tr @ gt @ Tinv, Tr @ E @ Tinv)
    else:
        km = kitti_metric(gt, E)
    out.update(km.metrics())
    out.update(absolute_trajectory_error(gt, E).metrics())
    out.update(absolute_trajectory_error(gt, result.poses_odometry).metrics("ate_odometry_"))
    out.update(relative_pose_error(gt, E, 1).metrics())
    return out


def candidate_errors(result: Any, gt: FloatArray, accepted_only: bool = False) -> list[tuple[Any, float]]:
    """Each loop candidate of ``result`` (or only the accepted ones) with the translation error (m) of its
    registered relative pose T_i_j against the ground truth ``gt`` (one pose per processed frame)."""
    out = []
    for c in result.candidates:
        if accepted_only and not c.accepted:
            continue
        fi, fj = result.keyframes[c.candidate].frame, result.keyframes[c.query].frame
        T = np.linalg.inv(gt[fi]) @ gt[fj]
        out.append((c, float(np.linalg.norm((np.linalg.inv(T) @ c.T_i_j)[:3, 3]))))
    return out


def loop_truth(result: Any, gt: FloatArray | None, tolerance_m: float = 1.0) -> dict[str, Any]:
    """Accepted loop edges checked against ground truth: a closure whose relative pose is off by more than
    ``tolerance_m`` is counted false."""
    out: dict[str, Any] = {}
    if gt is None:
        return out
    e = np.asarray([err for _, err in candidate_errors(result, gt, accepted_only=True)])
    out["loop_closures_false"] = int(np.count_nonzero(e > tolerance_m))
    out["loop_edge_error_median_m"] = float(np.median(e)) if e.size else float("nan")
    out["loop_edge_error_max_m"] = float(e.max()) if e.size else float("nan")
    return out


FRAME_COLUMNS = (
    "index",
    "stamp",
    "skipped",
    "level1",
    "level2",
    "fitness_score_m2",
    "threshold_m",
    "keyframe",
    "loops",
    "total_ms",
    "level1_verdict",
    "level2_verdict",
    "overlap",
    "consensus",
    "residual_m",
    "recovered",
    "lost",
)


def _verdict(v: Verdict | None) -> str:
    """A judgement in frames.csv: ``accepted``, the reasons of a rejection (``overlap+residual``), or empty."""
    if v is None:
        return ""
    return "accepted" if v.accepted else "+".join(v.reasons)


def _fit(f: FrameResult) -> tuple[str, str, str]:
    """Overlap, consensus and residual of the frame's last judged match (level 2, else level 1)."""
    v = f.verdict2 or f.verdict1
    if v is None:
        return "", "", ""
    ev = v.evidence
    return f"{ev.overlap:.3f}", f"{ev.consensus:.3f}", f"{ev.residual_m:.4f}"


def frame_row(f: FrameResult) -> dict[str, Any]:
    """One line of frames.csv (columns: :data:`FRAME_COLUMNS`)."""
    values = (
        f.index,
        f"{f.stamp:.6f}",
        f.skipped or "",
        f.level1,
        f.level2,
        f"{f.fitness_score:.5f}",
        f"{f.threshold_m:.4f}",
        "" if f.keyframe is None else f.keyframe,
        f.loops,
        f"{f.time_ms.get('total', float('nan')):.2f}",
        _verdict(f.verdict1),
        _verdict(f.verdict2),
        *_fit(f),
        f.recovered,
        int(f.lost),
    )
    return dict(zip(FRAME_COLUMNS, values, strict=True))


def _csv(rows: list[dict[str, Any]], columns: Sequence[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns))
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_outputs(
    run: RunFolder,
    result: MimSlamResult,
    frames: list[FrameResult],
    *,
    Tr: FloatArray | None = None,
    gt: FloatArray | None = None,
    map_voxel: float | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Write every product of a run into the open folder ``run``, atomically; returns name -> path."""

    paths: dict[str, Path] = {}
    paths["trajectory_tum"] = write_tum_trajectory(run.file("trajectory_tum.txt"), result.poses, result.stamps)
    K = result.poses if Tr is None else Tr @ result.poses @ np.linalg.inv(Tr)
    paths["trajectory_kitti"] = write_kitti_trajectory(run.file("trajectory_kitti.txt"), K)
    P = result.global_map(map_voxel)
    if P.shape[0]:
        paths["map"] = write_map(run.file("map.ply"), P)
        paths["map_pcd"] = write_map(run.file("map.pcd"), P)
    if len(result.graph):
        paths["pose_graph"] = write_graph(result.graph, run.file("pose_graph.g2o"))
    rows_c = [c.row() for c in result.candidates]
    paths["loop_candidates"] = write_text(run.file("loop_candidates.csv"), _csv(rows_c, CANDIDATE_COLUMNS))
    rows = [frame_row(f) for f in frames]
    paths["frames"] = write_text(run.file("frames.csv"), _csv(rows, FRAME_COLUMNS))
    if plots:
        try:
            paths.update(write_figures(run, result, gt))
        except ImportError:  # pragma: no cover - matplotlib is in the plot/test extras
            run.log("matplotlib not installed: no figures")
    return paths


def write_figures(run: RunFolder, result: MimSlamResult, gt: FloatArray | None) -> dict[str, Path]:
    """trajectory_top.png (estimate, odometry and ground truth from above, loop edges) and, with ground truth,
    error_vs_distance.png (aligned position error against distance travelled)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out: dict[str, Path] = {}
    E = result.poses
    T_align = np.eye(4) if gt is None else absolute_trajectory_error(gt, E).T_gt_est
    A = T_align @ E
    O = T_align @ result.poses_odometry
    fig, ax = plt.subplots(figsize=(7, 7))
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 1, 3], "k-", lw=1.5, label="ground truth")
    ax.plot(O[:, 0, 3], O[:, 1, 3], "-", color="tab:orange", lw=0.8, label="front end (as estimated)")
    ax.plot(A[:, 0, 3], A[:, 1, 3], "-", color="tab:blue", lw=1.0, label="MIM_SLAM (optimized)")
    kfp = (T_align @ result.keyframes.poses())[:, :3, 3] if len(result.keyframes) else np.zeros((0, 3))
    for c in result.candidates:
        if c.accepted:
            a, b = kfp[c.candidate], kfp[c.query]
            ax.plot([a[0], b[0]], [a[1], b[1]], "g-", lw=0.6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"trajectory, top view ({result.n_loops} loop closures in green)")
    ax.legend(loc="best", fontsize=8)
    out["trajectory_top"] = write_with(run.file("trajectory_top.png"), lambda p: fig.savefig(p, dpi=120, format="png"))
    plt.close(fig)
    if gt is not None:
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1))])
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(d, np.linalg.norm(A[:, :3, 3] - gt[:, :3, 3], axis=1), label="MIM_SLAM (optimized)")
        T_o = absolute_trajectory_error(gt, result.poses_odometry).T_gt_est
        O2 = T_o @ result.poses_odometry
        ax.plot(d, np.linalg.norm(O2[:, :3, 3] - gt[:, :3, 3], axis=1), label="front end (as estimated)")
        ax.set_xlabel("distance travelled (m)")
        ax.set_ylabel("position error after alignment (m)")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        out["error_vs_distance"] = write_with(
            run.file("error_vs_distance.png"), lambda p: fig.savefig(p, dpi=120, format="png")
        )
        plt.close(fig)
    return out


def load_prior(path: str | Path, format: str = "auto", Tr: FloatArray | None = None) -> Any:
    """An :class:`~icpslam.slam3d.mim_slam.OdometryPrior` from a TUM file (interpolated at the scan stamps) or a
    KITTI pose file (one pose per input frame; in KITTI's cam0 convention, converted with ``Tr`` = T_cam0_lidar
    when the sequence has a calib.txt, as ``trajectory_kitti.txt`` is written). A malformed file is a
    DataFormatError naming its line (TUM stamps must be strictly increasing, KITTI rotations must be rotations)."""

    if format not in ("auto", "kitti", "tum"):
        raise ConfigError(f"prior format must be auto, kitti or tum, got {format!r}")
    traj = read_trajectory(path, format, increasing=True)  # type: ignore[arg-type]
    if len(traj) == 0:
        raise InputError(f"{path}: the odometry prior has no pose (empty file, or only comments)")
    poses = traj.poses
    if traj.stamps is None and Tr is not None:
        poses = np.linalg.inv(Tr) @ poses @ Tr
    try:
        return OdometryPrior(poses, traj.stamps)
    except InputError as exc:
        raise InputError(f"{path}: {exc}") from None


def prior_misses(prior: Any, sequence: Any) -> str | None:
    """Why ``prior`` gives a pose to no frame of ``sequence`` (a KITTI prior shorter than the first selected frame
    number; TUM stamps on another clock or of another recording), or None when it covers some. A prior that
    covers only part of the frames is fine: the others use the constant-velocity guess."""

    if prior.stamps is None:
        ids = np.asarray(sequence.frame_ids)
        if np.any((ids >= 0) & (ids < prior.poses.shape[0])):
            return None
        return f"{prior.poses.shape[0]} poses (frames 0..{prior.poses.shape[0] - 1}), frames {ids.min()}..{ids.max()}"
    if isinstance(sequence, FileSequence):
        t = np.asarray(sequence.stamps, dtype=float)
        if np.any((t >= prior.stamps[0]) & (t <= prior.stamps[-1])):
            return None
        first, last = float(t.min()), float(t.max())
    else:  # a bag: its stamps are read from every message; the first and last scans bound them
        first, last = float(sequence[0].stamp), float(sequence[-1].stamp)
        if first <= prior.stamps[-1] and prior.stamps[0] <= last:
            return None
    return f"prior stamps {prior.stamps[0]:.3f}..{prior.stamps[-1]:.3f} s, scan stamps {first:.3f}..{last:.3f} s"


def _prior_used(prior: Any, frames: list[Any]) -> str:
    n = sum(1 for f in frames if prior.pose_at(f.stamp, f.index) is not None)
    return f"odometry prior: poses for {n} of {len(frames)} frames (the others: constant velocity)"


@dataclass
class Slam3DRun:
    """A finished MIM_SLAM run: the result, every frame's record, the figures."""

    result: MimSlamResult
    frames: list[FrameResult]
    metrics: dict[str, Any]
    log: list[str] = field(default_factory=list)

    def summary(self) -> list[tuple[str, str]]:
        return summary_rows(self.metrics)


def slam3d_run(
    scans: Iterable[LidarScan],
    config: MimSlamConfig,
    *,
    prior: OdometryPrior | None = None,
    log: list[str] | None = None,
    total: int | None = None,
    progress: Progress | None = None,
    observer: Observer | None = None,
) -> tuple[MimSlamResult, list[FrameResult], float]:
    """MIM_SLAM over ``scans``: (result, every frame's record, wall time in s); ``observer`` gets a viewer frame
    after every frame (``--viz``)."""
    lines = [] if log is None else log
    frames: list[FrameResult] = []
    hook = None if observer is None else slam3d_observer(observer)
    current: list[LidarScan] = []

    def watched(items: Iterable[LidarScan]) -> Iterable[LidarScan]:
        for scan in items:  # the scan the pipeline is processing, for the observer
            current[:] = [scan]
            yield scan

    def record(frame: FrameResult) -> None:
        frames.append(frame)
        if hook is not None:
            hook(current[0], frame)
        if progress is not None:
            progress(len(frames), total or 0)

    t0 = time.perf_counter()
    feed = scans if hook is None else watched(scans)
    result = run_mim_slam(feed, config, log=lines.append, progress=record, prior=prior)
    return result, frames, time.perf_counter() - t0


def scores(result: MimSlamResult, gt: FloatArray | None, Tr: FloatArray | None = None) -> dict[str, Any]:
    """The run's own figures, and (with ground truth) the KITTI metric, ATE, RPE and the false loop closures."""
    metrics: dict[str, Any] = dict(result.metrics())
    metrics.update(score(result, gt, Tr))
    metrics.update(loop_truth(result, gt))
    return metrics


def slam3d(
    data: str | Path,
    config: MimSlamConfig,
    out: str | Path | None = None,
    *,
    options: dict[str, Any] | None = None,
    reader: str | None = None,
    prior: str | Path | None = None,
    prior_format: str = "auto",
    plots: bool = True,
    overwrite: bool = False,
    progress: Progress | None = None,
    observer: Observer | None = None,
    bag_out: str | Path | None = None,
) -> Slam3DRun:
    """``icpslam slam3d``: open the sequence ``data`` (``options``: start, count, stride, sequence, topic), run
    MIM_SLAM, score it against the sequence's ground truth and (with ``out``) write the run folder, whole or not
    at all; ``bag_out`` also the run as a ROS 2 mcap bag (:func:`write_slam3d_bag`)."""
    folder = None if out is None else RunFolder(out, overwrite)
    if bag_out is not None:
        check_bag_location(bag_out, overwrite)
    if prior_format not in ("auto", "kitti", "tum"):
        raise ConfigError(f"prior format must be auto, kitti or tum, got {prior_format!r}")
    opts = dict(options or {})
    seq = open_lidar(data, reader=reader, **opts)
    if len(seq) == 0:
        raise InputError(f"{data}: no frames selected ({opts})")
    Tr = getattr(seq, "Tr", None)
    odo = None if prior is None else load_prior(prior, prior_format, Tr)
    lines: list[str] = [f"icpslam slam3d {data}", f"reader: {type(seq).__name__}, {len(seq)} frames"]
    note = getattr(seq, "note", None)  # a bag read by scanning its chunks (its index was damaged)
    if note:
        lines.append(f"warning: {note}")
    stamps = getattr(seq, "stamp_source", None)
    if stamps:
        lines.append(f"stamps: {stamps}")
    if odo is not None:
        miss = prior_misses(odo, seq)
        if miss is not None:
            raise InputError(f"{prior}: the odometry prior covers none of the {len(seq)} frames ({miss})")
        lines.append(f"odometry prior: {prior} ({len(odo.poses)} poses)")
    with warnings.catch_warnings():
        # The reader warns for every scan without per-point times: once is enough, in the log.
        warnings.simplefilter("ignore", NoPointTimeWarning)
        first = seq[0]
        if first.times is None and estimates_point_times(first, config.preprocess().point_times):
            lines.append(
                f"{first.source or data}: scans without per-point time: times estimated from the azimuth"
                + (" (raw spinning sweeps)" if first.raw_spinning_sweep else "")
            )
        elif first.times is None:
            lines.append(f"{first.source or data}: the scans carry no per-point time: they are not deskewed")
        result, frames, wall = slam3d_run(
            seq, config, prior=odo, log=lines, total=len(seq), progress=progress, observer=observer
        )
    if odo is not None:
        lines.append(_prior_used(odo, frames))
    gt = ground_truth_for(result, seq)
    metrics: dict[str, Any] = {"input": str(data), "wall_s": wall, "wall_frames_per_s": len(frames) / max(wall, 1e-9)}
    metrics.update(scores(result, gt, Tr))
    for line in result.log:
        if line not in lines:
            lines.append(line)
    run = Slam3DRun(result, frames, metrics, lines)
    if folder is not None:
        extra = {**opts, **({"prior": str(prior), "prior_format": prior_format} if prior is not None else {})}
        extra = {k: str(v) if isinstance(v, Path) else v for k, v in extra.items()}
        with folder:
            write_slam3d_run(folder, run, config, {"data": str(data), **extra}, Tr=Tr, gt=gt, plots=plots)
    if bag_out is not None:
        write_slam3d_bag(bag_out, run, seq, overwrite=overwrite)
    return run


def write_slam3d_bag(path: str | Path, run: Slam3DRun, sequence: Any, overwrite: bool = False) -> Path:
    """The run as a ROS 2 mcap bag for RViz / Foxglove (:mod:`icpslam.datasets.runbag`): every processed input
    cloud at its stamp in the LiDAR frame, map -> lidar per frame, the final keyframe point map (``map.ply``'s
    points), the path, keyframes and accepted loop closures. The clouds are read again from ``sequence``."""
    res = run.result
    T_world_kf = np.array([kf.T_world_kf for kf in res.keyframes.keyframes]).reshape(-1, 4, 4)
    kf_xyz = T_world_kf[:, :3, 3]
    pairs = np.array([(c.query, c.candidate) for c in res.candidates if c.accepted], dtype=np.int64).reshape(-1, 2)
    loops = np.stack([kf_xyz[pairs[:, 0]], kf_xyz[pairs[:, 1]]], axis=1) if len(pairs) else np.zeros((0, 2, 3))
    clouds = [sequence[int(i)] for i in res.frame_indices]
    return write_run_bag(
        path, RunTrack(res.stamps, res.poses), clouds=clouds, map_points=res.global_map(), loops=loops,
        keyframes=kf_xyz, sensor_frame="lidar", overwrite=overwrite,
    )  # fmt: skip


def write_slam3d_run(
    folder: RunFolder,
    run: Slam3DRun,
    config: MimSlamConfig,
    input_info: dict[str, Any],
    *,
    Tr: FloatArray | None = None,
    gt: FloatArray | None = None,
    plots: bool = True,
) -> dict[str, Path]:
    """Every product of ``run`` (the files of the table above) into the open ``folder``."""
    folder.log_lines(run.log)
    paths = write_outputs(folder, run.result, run.frames, Tr=Tr, gt=gt, plots=plots)
    folder.save_config(config, extra={"run": input_info})
    folder.save_metrics(run.metrics)
    return paths


def judgement_rows(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """The judge's rows of the summary table: rejected matches per level with their reasons, the frames the search
    recovered and how, the lost frames, the degenerate matches kept."""
    rows = []
    for level in (1, 2):
        counts = {r: int(metrics.get(f"rejected_level{level}_{r}", 0)) for r in REASONS}
        failures = int(metrics.get(f"count_level{level}_failures", 0))
        if f"rejected_level{level}_overlap" not in metrics:
            continue
        why = ", ".join(f"{r} {n}" for r, n in counts.items() if n)
        rows.append((f"level {level} matches rejected", f"{failures}" + (f" ({why})" if why else "")))
    if "frames_recovered" in metrics:
        how = ", ".join(
            f"{k} {int(metrics[f'recovered_by_{k}'])}" for k in RECOVERY_KINDS if metrics.get(f"recovered_by_{k}")
        )
        rows.append(("frames recovered", f"{int(metrics['frames_recovered'])}" + (f" ({how})" if how else "")))
        rows.append(("frames lost (re-anchored)", f"{int(metrics.get('frames_lost', 0))}"))
        rows.append(("frames searched without a velocity", f"{int(metrics.get('frames_searched_blind', 0))}"))
    if "count_degenerate" in metrics and "frames_processed" in metrics:
        # Kept matches whose geometry leaves a direction unconstrained: along it the pose is the start's (the
        # motion model's), which no gate can check. Shown so that a run made mostly of them is not taken on trust.
        matched = max(int(metrics["frames_processed"]) - 1, 0)
        rows.append(("degenerate matches kept", f"{int(metrics['count_degenerate'])} of {matched}"))
    return rows


def summary_rows(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """The rows of the short table ``slam3d`` prints (figures the run does not have are left out)."""
    shown = [
        ("frames processed", "frames_processed", "{:d}"),
        ("keyframes", "keyframes", "{:d}"),
        ("loop closures (candidates)", None, None),
        ("frames/s (pipeline)", "frames_per_s", "{:.1f}"),
        ("peak memory (MB)", "peak_rss_mb", "{:.0f}"),
        ("KITTI t_err (%)", "kitti_t_err_percent", "{:.3f}"),
        ("KITTI r_err (deg/m)", "kitti_r_err_deg_per_m", "{:.4f}"),
        ("ATE (m)", "ate_rmse_m", "{:.3f}"),
        ("ATE odometry (m)", "ate_odometry_rmse_m", "{:.3f}"),
        ("RPE per frame (m)", "rpe_trans_mean_m", "{:.4f}"),
    ]
    rows = []
    for name, key, fmt in shown:
        if name == "frames/s (pipeline)":
            rows.extend(judgement_rows(metrics))
        if key is None:
            rows.append((name, f"{metrics['loop_closures']} ({metrics['loop_candidates']})"))
        elif key in metrics and metrics[key] is not None and fmt is not None:
            v = metrics[key]
            if isinstance(v, float) and not np.isfinite(v):
                continue
            rows.append((name, fmt.format(v)))
    return rows
