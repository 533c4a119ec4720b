"""A 2D ICP-SLAM run: open the laser log, run the pipeline, score it against what the input carries, write the folder.

Used by ``icpslam slam2d``, the demo, the benchmarks and the tests: one path from a log to a run folder.

| file | content |
|---|---|
| ``trajectory_tum.txt`` | T_map_base of every scan (TUM: stamp tx ty tz qx qy qz qw) |
| ``keyframes_tum.txt`` | the keyframes' optimized poses |
| ``map_odom_tum.txt`` | the map -> odom correction T_map_odom = T_map_base T_odom_base^-1 per scan (with odometry) |
| ``ground_truth_tum.txt`` | the input's ground truth at the scans (TRUEPOS lines, a truth topic), if it has one |
| ``corrected.clf`` | the input as a CARMEN log whose laser-pose fields hold the corrected laser poses |
| ``pose_graph.g2o`` | the optimized pose graph (VERTEX_SE2 / EDGE_SE2 with information) |
| ``map.pgm`` + ``map.yaml`` | the occupancy grid rebuilt from the optimized poses, ROS ``map_server`` format |
| ``map.png`` / ``map.npz`` | a picture with the trajectory / the raw log-odds |
| ``loop_candidates.csv`` | every loop-closure candidate with its scores and the gate that rejected it |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | every option (and the input's), the figures, what happened |
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.carmen import write_carmen
from icpslam.datasets.laserscan import Laser2DLog, load_laser2d
from icpslam.datasets.registry import reader_for
from icpslam.datasets.relations import Relations, read_relations
from icpslam.datasets.runbag import GridData, RunTrack, write_run_bag
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.errors import InputError
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.eval.relations_metric import RelationsResult, evaluate_relations
from icpslam.geometry import se2
from icpslam.mapping.map2d import MapResult, build_map, write_map
from icpslam.outputs import write_text
from icpslam.posegraph.io import write_graph
from icpslam.runs.folder import Progress, RunFolder
from icpslam.slam2d.observe import slam2d_observer
from icpslam.slam2d.pipeline import Slam2DConfig, Slam2DResult, run_slam2d
from icpslam.viz.observer import Observer

FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------------------------------------- the input


@dataclass(frozen=True)
class LaserInput:
    """Where the scans come from and which of them are used (the command line's input options)."""

    path: Path
    reader: str | None = None
    """carmen or rosbag2d; None = from the path."""
    range_max: float | None = None
    """CARMEN: readings at or beyond are no-returns (m)."""
    scan_topic: str | None = None
    odom_topic: str | None = None
    truth_topic: str | None = None
    base_frame: str | None = None
    start: int = 0
    count: int | None = None
    stride: int = 1

    def reader_options(self) -> dict[str, Any]:
        """The options given for the reader (CARMEN's range_max, a bag's topics and frame)."""
        names = ("range_max", "scan_topic", "odom_topic", "truth_topic", "base_frame")
        return {k: getattr(self, k) for k in names if getattr(self, k) is not None}

    def to_dict(self) -> dict[str, Any]:
        return {"path": str(self.path), "reader": self.reader, **self.reader_options(),
                "start": self.start, "count": self.count, "stride": self.stride}  # fmt: skip


def open_laser_log(inp: LaserInput) -> Laser2DLog:
    """The selected scans of the log (``start``, ``count``, ``stride``); no usable scan is an InputError."""
    options = inp.reader_options()
    bag_only = {k for k in options if k != "range_max"}
    if bag_only and not _is_bag(inp):
        raise InputError(f"{inp.path}: {', '.join(sorted(bag_only))} apply to ROS bags only")
    if "range_max" in options and _is_bag(inp):
        raise InputError(f"{inp.path}: --range-max applies to CARMEN logs only (a bag's scans carry range_max)")
    log = load_laser2d(inp.path, reader=inp.reader, **options).select(inp.start, inp.count, inp.stride)
    if len(log.scans) == 0:
        raise InputError(f"{inp.path}: no usable scans (after start {inp.start}, stride {inp.stride}).\n"
                         f"{log.report.summary()}")  # fmt: skip
    return log


def _is_bag(inp: LaserInput) -> bool:

    return reader_for(inp.path, kind="laser2d", name=inp.reader).name != "carmen"


# ------------------------------------------------------------------------------------------------ the scores


def ground_truth_scores(truth: FloatArray, poses: FloatArray, prefix: str = "ate_") -> dict[str, Any]:
    """ATE of ``poses`` (N, 3) against ``truth`` (N, 3; NaN rows where the input has no ground truth), after the
    rigid alignment; {} when fewer than two scans have both."""
    ok = np.all(np.isfinite(truth), axis=1) & np.all(np.isfinite(poses), axis=1)
    if np.count_nonzero(ok) < 2:
        return {}
    m = absolute_trajectory_error(se2.to_se3(truth[ok]), se2.to_se3(poses[ok])).metrics(prefix)
    m[f"{prefix}scans"] = int(np.count_nonzero(ok))
    return m


def relations_within(relations: Relations, stamps: FloatArray) -> tuple[Relations, int]:
    """The relations whose two stamps are both among ``stamps`` (a selected part of a log), and how many were
    left out."""
    i1, i2 = relations.match(stamps)
    inside = (i1 >= 0) & (i2 >= 0)
    if inside.all():
        return relations, 0
    kept = Relations(relations.t1[inside], relations.t2[inside], relations.relation6[inside], relations.path)
    return kept, int((~inside).sum())


# -------------------------------------------------------------------------------------------------- the run


@dataclass
class Slam2DRun:
    """A finished 2D SLAM run: the pipeline's result, its figures and what the log says about it."""

    result: Slam2DResult
    log: Laser2DLog
    metrics: dict[str, Any]
    relations: RelationsResult | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def truth(self) -> FloatArray:
        return self.log.true_poses()

    def summary(self) -> list[tuple[str, str]]:
        """The rows of the short table the command prints."""
        m = self.metrics
        rows = [
            ("scans", str(m["scans"])),
            ("keyframes", str(m["keyframes"])),
            ("loop closures accepted / candidates", f"{m['loop_closures_accepted']} / {m['loop_candidates']}"),
            ("loop edges removed by the back end", str(m.get("loop_edges_removed", 0))),
            ("front end fell back (scans)", str(m.get("frontend_fallback", 0))),
            ("degenerate matches (scans)", str(m.get("frontend_degenerate", 0))),
            ("wall time (s)", f"{m['time_total_s']:.1f}"),
            ("scans/s", f"{m['scans_per_s']:.0f}"),
            ("real-time factor", f"{m['real_time_factor']:.1f}"),
        ]
        check = self.result.map_check
        if check is not None:
            rows.append(("map self-check: beams contradicting the map", f"{100 * check.conflict:.1f} %"))
        if "ate_rmse_m" in m:
            rows.append(("ATE against the input's ground truth (m)", f"{m['ate_rmse_m']:.4f}"))
        if self.relations is not None:
            rows += [(f"relations: {q} ({u})", v) for q, u, v in self.relations.summary_rows()]
        return rows

    def warnings(self) -> list[str]:
        """What the console should warn about: a map that contradicts itself (the self-check's flagged bins)."""
        check = self.result.map_check
        if check is None or check.consistent:
            return []
        worst = check.flagged()[0]
        return [
            f"the map contradicts itself in {len(check.flagged())} regions / time windows (worst {worst.label}: "
            f"{100 * worst.conflict:.0f} % of its beams cross walls or end in free space); see log.txt"
        ]


def slam2d_run(
    log: Laser2DLog,
    config: Slam2DConfig | None = None,
    relations: Relations | None = None,
    progress: Progress | None = None,
    observer: Observer | None = None,
) -> Slam2DRun:
    """Run the pipeline on ``log`` and score it: against the log's own ground truth (ATE) when it has one, and
    against ``relations`` (Kuemmerle et al. 2009) when given (only those within the selected scans); ``observer``
    gets a viewer frame after every scan (``--viz``)."""
    n = len(log.scans)
    tick = None if progress is None else (lambda i: progress(i, n))
    hook = None if observer is None else slam2d_observer(observer)
    result = run_slam2d(log, config or Slam2DConfig(), progress=tick, observer=hook)
    metrics: dict[str, Any] = result.metrics()
    truth = log.true_poses()
    metrics.update(ground_truth_scores(truth, result.poses))
    metrics.update(ground_truth_scores(truth, log.odom_poses(), "ate_odometry_"))
    score = None
    notes: list[str] = []
    if relations is not None:
        rel, left_out = relations_within(relations, result.stamps)
        if left_out:
            notes.append(f"relations: {len(rel)} of {len(relations)} lie within the selected scans")
        score = evaluate_relations(result.stamps, result.poses, rel)
        metrics.update(score.to_metrics())
    metrics.update(log.report.to_metrics())
    return Slam2DRun(result, log, metrics, score, notes)


def slam2d(
    inp: LaserInput,
    config: Slam2DConfig | None = None,
    out: str | Path | None = None,
    *,
    relations: str | Path | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
    observer: Observer | None = None,
    bag_out: str | Path | None = None,
) -> Slam2DRun:
    """``icpslam slam2d``: open, run, score and (with ``out``) write the run folder, whole or not at all; with
    ``bag_out`` also the run as a ROS 2 mcap bag (:func:`write_slam2d_bag`)."""
    folder = None if out is None else RunFolder(out, overwrite)  # the output location is checked before work
    if bag_out is not None and Path(bag_out).exists() and not overwrite:
        raise InputError(f"--bag-out {bag_out}: exists (pass --overwrite to replace it)")
    rel = None if relations is None else read_relations(relations)
    run = slam2d_run(open_laser_log(inp), config, rel, progress, observer)
    if folder is not None:
        with folder:
            write_slam2d_run(folder, run, {**inp.to_dict(), "relations": None if relations is None else str(relations)})
    if bag_out is not None:
        write_slam2d_bag(bag_out, run, overwrite=overwrite)
    return run


def write_slam2d_bag(path: str | Path, run: Slam2DRun, overwrite: bool = False) -> Path:
    """The run as a ROS 2 mcap bag for RViz / Foxglove: the input scans, map -> odom -> base_link per scan, the
    final grid, path, keyframes and loop closures (:mod:`icpslam.datasets.runbag`)."""
    res = run.result
    grid = map_from_result(res, run.log).grid
    ox, oy = grid.origin
    kf = res.keyframe_poses
    pairs = np.array([(c.candidate, c.current) for c in res.candidates if c.accepted], dtype=np.int64).reshape(-1, 2)
    z = np.zeros((len(kf), 1))
    kf3 = np.hstack([kf[:, :2], z])
    loops = np.stack([kf3[pairs[:, 0]], kf3[pairs[:, 1]]], axis=1) if len(pairs) else np.zeros((0, 2, 3))
    track = RunTrack(res.stamps, res.poses, res.odometry)
    return write_run_bag(
        path, track, scans=run.log.scans, grid=GridData(grid.classes(), (float(ox), float(oy)), grid.resolution),
        loops=loops, keyframes=kf3, overwrite=overwrite,
    )  # fmt: skip


# ------------------------------------------------------------------------------------------------ the folder


def write_slam2d_run(folder: RunFolder, run: Slam2DRun, input_info: dict[str, Any]) -> dict[str, Path]:
    """Every product of ``run`` into the open ``folder``: the files of the table above."""
    files, mres, notes = write_slam_outputs(run.result, run.log, folder.staging)
    metrics = dict(run.metrics)
    metrics.update(
        {
            f"map_{k}": v
            for k, v in mres.metrics().items()
            if k in ("cells_occupied", "cells_free", "map_width_m", "map_height_m")
        }
    )
    truth = run.truth
    ok = np.all(np.isfinite(truth), axis=1)
    if ok.any():
        files["ground_truth"] = write_tum_trajectory(
            folder.file("ground_truth_tum.txt"), se2.to_se3(truth[ok]), run.result.stamps[ok]
        )
    folder.log(run.log.report.summary())
    folder.log_lines([*run.notes, *notes, *run.result.log])
    folder.log("files: " + ", ".join(p.name for p in files.values()))
    folder.save_config(run.result.config, extra={"input": input_info})
    folder.save_metrics(metrics)
    run.metrics = metrics
    return files


def map_from_result(result: Slam2DResult, log: Laser2DLog) -> MapResult:
    """The occupancy grid rebuilt from the optimized poses (keyframes only, or every scan): the one the run built
    (:func:`~icpslam.slam2d.pipeline.run_slam2d`), else built now."""
    if result.map is not None:
        return result.map
    return build_map(log, result.map_poses(), result.config.grid)


CANDIDATE_COLUMNS = (
    "current", "candidate", "distance_m", "radius_m", "angular_window_deg", "correlative_score", "fitness",
    "rmse_m", "overlap", "refine_shift_m", "flatness", "through", "in_free", "status", "gate", "x_m", "y_m",
    "theta_deg",
)  # fmt: skip


def candidates_csv(result: Slam2DResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CANDIDATE_COLUMNS)
    for c in result.candidates:
        w.writerow(
            [
                c.current,
                c.candidate,
                f"{c.distance:.4f}",
                f"{c.radius:.4f}",
                f"{np.degrees(c.angular_window):.3f}",
                f"{c.correlative_score:.4f}",
                f"{c.fitness:.4f}",
                f"{c.rmse:.5f}",
                f"{c.overlap:.4f}",
                f"{c.refine_shift:.4f}",
                f"{c.flatness:.4f}",
                f"{c.through:.4f}",
                f"{c.in_free:.4f}",
                c.status,
                c.gate,
                *(
                    ("", "", "")
                    if c.pose is None
                    else (f"{c.pose[0]:.4f}", f"{c.pose[1]:.4f}", f"{np.degrees(c.pose[2]):.3f}")
                ),
            ]
        )
    return buf.getvalue()


def corrected_log(result: Slam2DResult, log: Laser2DLog) -> tuple[Laser2DLog, str]:
    """The input log with corrected laser poses (T_map_base T_base_laser) in its logged-pose fields.

    A log without odometry gets the corrected base poses as its odometry too (CARMEN laser lines need one);
    the returned note says so.
    """
    mounts = np.array([s.T_base_laser for s in log.scans]).reshape(-1, 3)
    laser = se2.compose_poses(result.poses, mounts)
    note = ""
    scans = log.scans
    if any(s.odom_pose is None for s in scans):
        scans = [
            replace(s, odom_pose=p) if s.odom_pose is None else s for s, p in zip(scans, result.poses, strict=True)
        ]
        note = "the input has no odometry: corrected.clf carries the corrected poses in its odometry fields too"
    return Laser2DLog(scans, log.report, log.odometry, None, dict(log.params), laser), note


def write_slam_outputs(
    result: Slam2DResult, log: Laser2DLog, out: str | Path
) -> tuple[dict[str, Path], MapResult, list[str]]:
    """Write every product of a run into the folder ``out``; returns (files, the map, notes for the log)."""
    o = Path(out)
    files: dict[str, Path] = {}
    notes: list[str] = []
    files["trajectory"] = write_tum_trajectory(o / "trajectory_tum.txt", se2.to_se3(result.poses), result.stamps)
    if result.keyframe_scans:
        kf = np.asarray(result.keyframe_scans)
        files["keyframes"] = write_tum_trajectory(
            o / "keyframes_tum.txt", se2.to_se3(result.poses[kf]), result.stamps[kf]
        )
    mo = result.map_odom()
    if mo is not None:
        files["map_odom"] = write_tum_trajectory(o / "map_odom_tum.txt", se2.to_se3(mo), result.stamps)
    clog, note = corrected_log(result, log)
    if note:
        notes.append(note)
    files["corrected_log"] = write_carmen(o / "corrected.clf", clog)
    if len(result.graph):
        files["pose_graph"] = write_graph(result.graph, o / "pose_graph.g2o", "g2o")
    mres = map_from_result(result, log)
    for key, path in write_map(mres, o, "map").items():
        files[f"map_{key}"] = path
    files["loop_candidates"] = write_text(o / "loop_candidates.csv", candidates_csv(result))
    return files, mres, notes
