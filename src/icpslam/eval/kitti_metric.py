"""The KITTI odometry metric (Geiger, Lenz, Urtasun, CVPR 2012; the ``evaluate_odometry`` devkit).

For every first frame i = 0, s, 2s, ... (step s = 10 frames) and every segment length L in 100, 200, ..., 800 m,
the last frame j is the first frame whose distance travelled along the *ground truth* exceeds d_i + L (no
segment when the trajectory ends first). With E = (est_i^-1 est_j)^-1 (gt_i^-1 gt_j) the pose error of the
segment,

    t_err = ||t(E)|| / L                         (translation error per metre)
    r_err = arccos(clamp((tr R(E) - 1) / 2)) / L (rotation error per metre, rad/m)

and the sequence score is the plain mean of t_err and r_err over all segments of all lengths: the translational
error is reported in percent (100 * mean t_err), the rotational error in deg/m (KISS-ICP's and the devkit plots'
unit) and deg/100 m. The distance d is the cumulative length of the ground-truth positions, frame to frame; the
rotation angle is the devkit's arccos form (clamped), so the numbers match it bit for bit rather than to 1e-8.

Poses are T_world_body in any frame both trajectories share (KITTI's files: cam0 of frame 0). The metric is
invariant to a common change of world frame and, because it uses relative poses only, needs no alignment.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.trajectory import read_kitti_trajectory
from icpslam.errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

KITTI_LENGTHS_M: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)
"""Segment lengths of the KITTI odometry benchmark (m)."""
KITTI_STEP_FRAMES = 10
"""The devkit starts a segment every 10th frame."""
KITTI_FRAME_PERIOD_S = 0.1
"""The devkit's speed of a segment assumes 10 Hz frames."""


def as_pose_array(poses: ArrayLike, name: str = "poses") -> FloatArray:
    """(N, 4, 4) homogeneous poses from (N, 4, 4), (N, 3, 4) or (N, 12) (KITTI rows); validated.

    Raises :class:`InputError` for another shape, NaN / inf, or a rotation block that is not a rotation.
    """
    try:
        A = np.asarray(poses, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array: {exc}") from None
    if A.ndim == 2 and A.shape[1] == 12:
        A = A.reshape(-1, 3, 4)
    if A.ndim != 3 or A.shape[1:] not in ((4, 4), (3, 4)):
        raise InputError(f"{name}: expected (N, 4, 4), (N, 3, 4) or (N, 12) poses, got shape {A.shape}")
    T = np.tile(np.eye(4), (A.shape[0], 1, 1))
    T[:, :3, :] = A[:, :3, :]
    if not np.all(np.isfinite(T)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(T.reshape(len(T), -1)), axis=1))[0])
        raise InputError(f"{name}: pose {bad} contains NaN or inf")
    R = T[:, :3, :3]
    ortho = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(T) else np.zeros(0)
    bad_rot = np.flatnonzero((ortho > 1e-4) | (np.linalg.det(R) < 0)) if len(T) else np.zeros(0, dtype=int)
    if bad_rot.size:
        k = int(bad_rot[0])
        raise InputError(
            f"{name}: {bad_rot.size} poses have a rotation block that is not a rotation (first: pose {k}, "
            f"max |R^T R - I| = {ortho[k]:.2g})"
        )
    return T


def check_pose_pair(gt: ArrayLike, est: ArrayLike) -> tuple[FloatArray, FloatArray]:
    G = as_pose_array(gt, "ground truth")
    E = as_pose_array(est, "estimate")
    if G.shape[0] != E.shape[0]:
        raise InputError(
            f"the estimate has {E.shape[0]} poses but the ground truth {G.shape[0]}: the KITTI metric needs one "
            "estimated pose per ground-truth frame"
        )
    return G, E


def trajectory_distances(poses: ArrayLike) -> FloatArray:
    """Cumulative distance travelled (m) at each pose: d_0 = 0, d_k = d_{k-1} + ||p_k - p_{k-1}||."""
    T = as_pose_array(poses)
    if T.shape[0] == 0:
        return np.zeros(0)
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def rotation_error_devkit(R: ArrayLike) -> FloatArray:
    """The devkit's rotation angle of an error matrix: arccos(max(min((tr R - 1) / 2, 1), -1)) (rad)."""
    M = np.asarray(R, dtype=float)
    d = 0.5 * (np.trace(M[..., :3, :3], axis1=-2, axis2=-1) - 1.0)
    return np.arccos(np.clip(d, -1.0, 1.0))


@dataclass(frozen=True)
class SegmentErrors:
    """One row per evaluated segment (first frame, length): the devkit's ``errors`` vector."""

    first_frame: IntArray
    last_frame: IntArray
    length_m: FloatArray
    t_err: FloatArray
    """Translation error divided by the segment length (m/m)."""
    r_err: FloatArray
    """Rotation error divided by the segment length (rad/m)."""
    speed_mps: FloatArray
    """Segment length over its duration at the devkit's assumed 10 Hz."""

    def __len__(self) -> int:
        return int(self.first_frame.shape[0])


def segment_errors(
    gt: ArrayLike,
    est: ArrayLike,
    lengths: tuple[float, ...] = KITTI_LENGTHS_M,
    step: int = KITTI_STEP_FRAMES,
) -> SegmentErrors:
    """Errors of every KITTI segment (see the module docstring), vectorized over first frames."""
    G, E = check_pose_pair(gt, est)
    if step < 1:
        raise InputError(f"step must be >= 1 frame, got {step}")
    if not lengths or any(not (L > 0 and np.isfinite(L)) for L in lengths):
        raise InputError(f"segment lengths must be positive and finite, got {lengths}")
    dist = trajectory_distances(G)
    n = G.shape[0]
    firsts = np.arange(0, n, step, dtype=np.intp)
    rows: list[tuple[IntArray, IntArray, FloatArray]] = []
    for L in lengths:
        # The devkit's lastFrameFromSegmentLength: the first frame j >= i with dist[j] > dist[i] + L.
        last = np.searchsorted(dist, dist[firsts] + L, side="right").astype(np.intp)
        ok = last < n
        rows.append((firsts[ok], last[ok], np.full(int(ok.sum()), float(L))))
    i = np.concatenate([r[0] for r in rows]) if rows else np.zeros(0, dtype=np.intp)
    j = np.concatenate([r[1] for r in rows]) if rows else np.zeros(0, dtype=np.intp)
    L_arr = np.concatenate([r[2] for r in rows]) if rows else np.zeros(0)
    if i.size == 0:
        empty = np.zeros(0)
        return SegmentErrors(i, j, L_arr, empty, empty, empty)
    dG = np.linalg.inv(G[i]) @ G[j]
    dE = np.linalg.inv(E[i]) @ E[j]
    err = np.linalg.inv(dE) @ dG
    t_err = np.linalg.norm(err[:, :3, 3], axis=1) / L_arr
    r_err = rotation_error_devkit(err[:, :3, :3]) / L_arr
    speed = L_arr / (KITTI_FRAME_PERIOD_S * (j - i + 1))
    return SegmentErrors(i, j, L_arr, t_err, r_err, speed)


@dataclass(frozen=True)
class KittiMetric:
    """The KITTI odometry score of one sequence and its breakdown by segment length."""

    t_err_percent: float
    """Mean translation error over all segments (%); NaN when no segment fits (path shorter than 100 m)."""
    r_err_deg_per_m: float
    """Mean rotation error over all segments (deg/m)."""
    n_segments: int
    path_length_m: float
    n_frames: int
    by_length: dict[float, tuple[float, float, int]] = field(default_factory=dict)
    """Segment length (m) -> (t_err %, r_err deg/m, number of segments)."""
    segments: SegmentErrors | None = field(default=None, repr=False)

    @property
    def r_err_deg_per_100m(self) -> float:
        return 100.0 * self.r_err_deg_per_m

    @property
    def valid(self) -> bool:
        return self.n_segments > 0

    def metrics(self, prefix: str = "kitti_") -> dict[str, Any]:
        """Flat metrics with units in the key names (for metrics.json)."""
        out: dict[str, Any] = {
            f"{prefix}t_err_percent": self.t_err_percent,
            f"{prefix}r_err_deg_per_m": self.r_err_deg_per_m,
            f"{prefix}r_err_deg_per_100m": self.r_err_deg_per_100m,
            f"{prefix}segments": self.n_segments,
            f"{prefix}path_length_m": self.path_length_m,
        }
        for L, (t, r, k) in self.by_length.items():
            out[f"{prefix}{int(L)}m_t_err_percent"] = t
            out[f"{prefix}{int(L)}m_r_err_deg_per_m"] = r
            out[f"{prefix}{int(L)}m_segments"] = k
        return out


def kitti_metric(
    gt: ArrayLike,
    est: ArrayLike,
    lengths: tuple[float, ...] = KITTI_LENGTHS_M,
    step: int = KITTI_STEP_FRAMES,
) -> KittiMetric:
    """Score ``est`` against ``gt`` (same number of poses, same world frame) with the KITTI odometry metric."""
    seg = segment_errors(gt, est, lengths, step)
    G = as_pose_array(gt, "ground truth")
    dist = trajectory_distances(G)
    by_length: dict[float, tuple[float, float, int]] = {}
    for L in lengths:
        m = seg.length_m == float(L)
        k = int(m.sum())
        if k:
            by_length[float(L)] = (100.0 * float(seg.t_err[m].mean()), float(np.rad2deg(seg.r_err[m].mean())), k)
    if len(seg):
        t = 100.0 * float(seg.t_err.mean())
        r = float(np.rad2deg(seg.r_err.mean()))
    else:
        t = r = float("nan")
    return KittiMetric(
        t_err_percent=t,
        r_err_deg_per_m=r,
        n_segments=len(seg),
        path_length_m=float(dist[-1]) if dist.size else 0.0,
        n_frames=int(G.shape[0]),
        by_length=by_length,
        segments=seg,
    )


def kitti_metric_files(est_path: str | Path, gt_path: str | Path) -> KittiMetric:
    """The KITTI metric of two KITTI pose files (12 numbers per line)."""

    est = read_kitti_trajectory(est_path).poses
    gt = read_kitti_trajectory(gt_path).poses
    return kitti_metric(gt, est)
