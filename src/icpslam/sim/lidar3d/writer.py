"""Simulated sweeps written as a KITTI odometry sequence with icpslam's sidecars, and the ``icpslam sim lidar3d``
run (:func:`icpslam.runs.sim.sim_lidar3d`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from icpslam.datasets.kitti import LABELS_DIR, RINGS_DIR, TIMES_DIR, write_calib, write_velodyne_bin
from icpslam.datasets.trajectory import write_kitti_trajectory, write_tum_trajectory
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.outputs import atomic_open, write_text
from icpslam.sim.lidar3d.raycast import LidarSimulator

FloatArray = NDArray[np.float64]


# LiDAR -> cam0 axes as in KITTI (x right, y down, z forward in the camera), with KITTI-like offsets.
T_CAM0_LIDAR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27], [0.0, 0.0, 0.0, 1.0]])


def revisit_stats(positions: FloatArray, stamps: FloatArray, radius: float = 5.0, min_gap: float = 30.0) -> int:
    """Frames that come within ``radius`` m of a frame at least ``min_gap`` s older (loop-closure chances)."""
    if positions.shape[0] < 2:
        return 0
    tree = cKDTree(positions[:, :2])
    pairs = tree.query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return 0
    dt = np.abs(stamps[pairs[:, 1]] - stamps[pairs[:, 0]])
    late = np.maximum(pairs[:, 0], pairs[:, 1])[dt >= min_gap]
    return int(np.unique(late).size)


def write_kitti_sequence(
    out: str | Path,
    sim: LidarSimulator,
    frames: range | None = None,
    sequence: str = "00",
    log: Any = None,
) -> dict[str, Any]:
    """Simulate ``frames`` and write them in the KITTI odometry layout under ``out/sequences/<sequence>/``.

    Files: ``velodyne/%06d.bin`` (float32 x y z intensity), ``calib.txt`` (Tr = T_cam0_lidar), ``times.txt``,
    ``poses.txt`` (cam0 frame like KITTI's ground truth, also as ``out/poses/<sequence>.txt``), and icpslam's
    sidecars ``velodyne_times/%06d.bin`` (float32 s from the stamp), ``velodyne_rings/%06d.bin`` (uint16) and
    ``labels/%06d.label`` (SemanticKITTI layout), plus ``poses_lidar_tum.txt`` (T_world_lidar with stamps, in the
    LiDAR frame of frame 0). Returns per-frame statistics. Each file is written atomically.
    """

    root = Path(out)
    seq_dir = root / "sequences" / sequence
    ks = list(frames if frames is not None else range(sim.n_frames))
    if not ks:
        raise InputError("no frames to write (trajectory shorter than one sweep?)")
    stamps: list[float] = []
    poses: list[FloatArray] = []
    ms: list[float] = []
    npts: list[int] = []
    for k in ks:
        fr = sim.frame(k)
        sc = fr.scan
        name = f"{len(stamps):06d}"
        write_velodyne_bin(seq_dir / "velodyne" / f"{name}.bin", sc.points, sc.intensity)
        assert sc.times is not None and sc.ring is not None and sc.labels is not None
        for sub, arr, suffix in (
            (TIMES_DIR, sc.times.astype(np.float32), ".bin"),
            (RINGS_DIR, sc.ring.astype(np.uint16), ".bin"),
            (LABELS_DIR, sc.labels.astype(np.uint32), ".label"),
        ):
            with atomic_open(seq_dir / sub / f"{name}{suffix}", "wb") as fh:
                fh.write(arr.tobytes())
        stamps.append(sc.stamp)
        assert sc.T_world_lidar is not None
        poses.append(sc.T_world_lidar)
        ms.append(fr.timing_ms["total_ms"])
        npts.append(len(sc))
        if log is not None:
            log(f"frame {name}: {len(sc)} points, {fr.timing_ms['total_ms']:.0f} ms")
    T_w = np.asarray(poses)
    T_0k = se3.inverse(T_w[0]) @ T_w  # world = LiDAR frame of frame 0, like KITTI
    Tr = T_CAM0_LIDAR
    P_cam = Tr @ T_0k @ se3.inverse(Tr)
    write_calib(seq_dir / "calib.txt", Tr, P=np.array([[700.0, 0, 610, 0], [0, 700.0, 185, 0], [0, 0, 1, 0]]))
    st = np.asarray(stamps)
    write_text(seq_dir / "times.txt", "".join(f"{t:.6e}\n" for t in st))
    write_kitti_trajectory(seq_dir / "poses.txt", P_cam)
    write_kitti_trajectory(root / "poses" / f"{sequence}.txt", P_cam)
    write_tum_trajectory(seq_dir / "poses_lidar_tum.txt", T_0k, st)
    steps = np.linalg.norm(np.diff(T_w[:, :3, 3], axis=0), axis=1) if len(ks) > 1 else np.zeros(0)
    return {
        "frames": len(ks),
        "points_per_frame_mean": float(np.mean(npts)),
        "sim_ms_per_frame_median": float(np.median(ms)),
        "path_length_m": float(steps.sum()),
        "revisit_frames": revisit_stats(T_w[:, :3, 3], st),
        "T_world_lidar0": T_w[0].tolist(),
    }
