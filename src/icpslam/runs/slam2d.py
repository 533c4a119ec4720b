"""What a 2D SLAM run writes into its ``--out`` folder (every file atomically, only after the run succeeded).

| file | content |
|---|---|
| ``trajectory.tum`` | T_map_base of every scan (TUM: stamp tx ty tz qx qy qz qw) |
| ``keyframes.tum`` | the keyframes' optimized poses |
| ``map_odom.tum`` | the map -> odom correction T_map_odom = T_map_base T_odom_base^-1 per scan (with odometry) |
| ``corrected.clf`` | the input as a CARMEN log whose laser-pose fields hold the corrected laser poses |
| ``pose_graph.g2o`` | the optimized pose graph (VERTEX_SE2 / EDGE_SE2 with information) |
| ``map.pgm`` + ``map.yaml`` | the occupancy grid rebuilt from the optimized poses, ROS ``map_server`` format |
| ``map.png`` / ``map.npz`` | a picture with the trajectory / the raw log-odds |
| ``loop_candidates.csv`` | every loop-closure candidate with its scores and the gate that rejected it |
"""

from __future__ import annotations

import csv
import io
from dataclasses import replace
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.laserscan import Laser2DLog
from icpslam.eval.trajectory import write_tum_trajectory
from icpslam.geometry import se2
from icpslam.mapping.map2d import MapResult, build_map, write_map
from icpslam.outputs import write_text
from icpslam.posegraph.io import write_graph
from icpslam.slam2d.pipeline import Slam2DResult

FloatArray = NDArray[np.float64]


def se2_to_se3(poses: FloatArray) -> FloatArray:
    """(N, 3) planar poses -> (N, 4, 4) homogeneous transforms (z = 0, rotation about z)."""
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    T = np.tile(np.eye(4), (P.shape[0], 1, 1))
    c, s = np.cos(P[:, 2]), np.sin(P[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = P[:, 0], P[:, 1]
    return T


def map_from_result(result: Slam2DResult, log: Laser2DLog) -> MapResult:
    """The occupancy grid rebuilt from the optimized poses (keyframes only, or every scan): the one the run built
    (:func:`~icpslam.slam2d.pipeline.run_slam2d`), else built now."""
    if result.map is not None:
        return result.map
    return build_map(log, result.map_poses(), result.config.grid)


def candidates_csv(result: Slam2DResult) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(
        [
            "current",
            "candidate",
            "distance_m",
            "radius_m",
            "angular_window_deg",
            "correlative_score",
            "fitness",
            "rmse_m",
            "overlap",
            "refine_shift_m",
            "flatness",
            "through",
            "in_free",
            "status",
            "gate",
            "x_m",
            "y_m",
            "theta_deg",
        ]
    )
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
    """Write every product of a run into ``out``; returns (files, the map, notes for the log)."""
    from icpslam.datasets.carmen import write_carmen

    o = Path(out)
    files: dict[str, Path] = {}
    notes: list[str] = []
    files["trajectory"] = write_tum_trajectory(o / "trajectory.tum", se2_to_se3(result.poses), result.stamps)
    if result.keyframe_scans:
        kf = np.asarray(result.keyframe_scans)
        files["keyframes"] = write_tum_trajectory(o / "keyframes.tum", se2_to_se3(result.poses[kf]), result.stamps[kf])
    mo = result.map_odom()
    if mo is not None:
        files["map_odom"] = write_tum_trajectory(o / "map_odom.tum", se2_to_se3(mo), result.stamps)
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
