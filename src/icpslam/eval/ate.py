"""Absolute and relative trajectory errors (ATE after a rigid alignment, RPE over a fixed step).

ATE (Sturm et al., IROS 2012): the estimated trajectory is aligned to the ground truth by the rigid transform
T_gt_est minimising sum_k ||p_gt,k - T p_est,k||^2 over the positions (Umeyama 1991, without scale: the closed
form of :func:`icpslam.geometry.rigid_align`), then

    ATE = sqrt(mean_k ||p_gt,k - T p_est,k||^2)            (m)
    ARE = sqrt(mean_k angle(R_gt,k^T R R_est,k)^2)         (rad; KISS-ICP's "absolute rotational error")

RPE over a step of ``delta`` frames: for each pair (k, k + delta) the error of the relative motion
E_k = (est_k^-1 est_{k+delta})^-1 (gt_k^-1 gt_{k+delta}); its translation norm (m) and rotation angle (deg) are
summarized by mean, standard deviation (population), RMSE and max. With delta = 1 these are the per-frame
relative errors of the MIM_SLAM paper's tables (mean +- std).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.eval.kitti_metric import check_pose_pair, kitti_metric
from icpslam.geometry import rigid_align, se3

FloatArray = NDArray[np.float64]
Alignment = Literal["se3", "origin", "none"]


def align_trajectories(gt: ArrayLike, est: ArrayLike, alignment: Alignment = "se3") -> FloatArray:
    """The transform T_gt_est that aligns ``est`` to ``gt``.

    ``se3``: least-squares rigid alignment of the positions (Umeyama without scale); ``origin``: the first poses
    coincide (T = gt_0 est_0^-1); ``none``: identity. Fewer than 3 poses (or collinear positions) fall back to
    ``origin``, since a rigid alignment is then not unique.
    """
    G, E = check_pose_pair(gt, est)
    if G.shape[0] == 0:
        raise InputError("cannot align empty trajectories")
    if alignment == "none":
        return np.eye(4)
    if alignment == "origin":
        return G[0] @ np.linalg.inv(E[0])
    if alignment != "se3":
        raise InputError(f"alignment must be 'se3', 'origin' or 'none', got {alignment!r}")
    try:
        return rigid_align(E[:, :3, 3], G[:, :3, 3])
    except InputError:
        # Collinear or too few positions: the rotation about the line is free; anchor at the first pose.
        return G[0] @ np.linalg.inv(E[0])


@dataclass(frozen=True)
class Summary:
    """Mean, population standard deviation, RMSE, median and maximum of one error column."""

    mean: float
    std: float
    rmse: float
    median: float
    max: float
    n: int

    @classmethod
    def of(cls, values: FloatArray) -> Summary:
        v = np.asarray(values, dtype=float)
        if v.size == 0:
            nan = float("nan")
            return cls(nan, nan, nan, nan, nan, 0)
        return cls(
            float(v.mean()),
            float(v.std()),
            float(np.sqrt(np.mean(v**2))),
            float(np.median(v)),
            float(v.max()),
            int(v.size),
        )

    def __str__(self) -> str:
        return f"{self.mean:.4g} +- {self.std:.4g}"


@dataclass(frozen=True)
class AteResult:
    """Absolute trajectory error after alignment."""

    translation: Summary
    """Position errors (m); ``translation.rmse`` is the ATE."""
    rotation_rad: Summary
    """Rotation angle errors (rad); ``rotation_rad.rmse`` is KISS-ICP's ARE."""
    T_gt_est: FloatArray
    errors_m: FloatArray
    alignment: str

    @property
    def rmse_m(self) -> float:
        return self.translation.rmse

    def metrics(self, prefix: str = "ate_") -> dict[str, Any]:
        t, r = self.translation, self.rotation_rad
        return {
            f"{prefix}rmse_m": t.rmse,
            f"{prefix}mean_m": t.mean,
            f"{prefix}median_m": t.median,
            f"{prefix}std_m": t.std,
            f"{prefix}max_m": t.max,
            f"{prefix}rot_rmse_deg": float(np.rad2deg(r.rmse)),
        }


def absolute_trajectory_error(gt: ArrayLike, est: ArrayLike, alignment: Alignment = "se3") -> AteResult:
    """ATE / ARE of ``est`` against ``gt`` (one pose per frame each) after ``alignment``."""
    G, E = check_pose_pair(gt, est)
    T = align_trajectories(G, E, alignment)
    A = T @ E
    e = np.linalg.norm(A[:, :3, 3] - G[:, :3, 3], axis=1)
    D = np.einsum("nji,njk->nik", G[:, :3, :3], A[:, :3, :3])
    ang = se3.rotation_angle(D)
    return AteResult(Summary.of(e), Summary.of(ang), T, e, alignment)


@dataclass(frozen=True)
class RpeResult:
    """Relative pose error over pairs (k, k + delta)."""

    translation_m: Summary
    rotation_deg: Summary
    delta: int
    translation_errors_m: FloatArray
    rotation_errors_deg: FloatArray

    def metrics(self, prefix: str = "rpe_") -> dict[str, Any]:
        t, r = self.translation_m, self.rotation_deg
        return {
            f"{prefix}delta_frames": self.delta,
            f"{prefix}trans_mean_m": t.mean,
            f"{prefix}trans_std_m": t.std,
            f"{prefix}trans_rmse_m": t.rmse,
            f"{prefix}trans_max_m": t.max,
            f"{prefix}rot_mean_deg": r.mean,
            f"{prefix}rot_std_deg": r.std,
            f"{prefix}rot_rmse_deg": r.rmse,
            f"{prefix}rot_max_deg": r.max,
        }


def relative_pose_error(gt: ArrayLike, est: ArrayLike, delta: int = 1) -> RpeResult:
    """RPE over every pair of frames ``delta`` apart (translation in m, rotation in deg)."""
    G, E = check_pose_pair(gt, est)
    if delta < 1:
        raise InputError(f"delta must be >= 1 frame, got {delta}")
    n = G.shape[0]
    if n <= delta:
        empty = np.zeros(0)
        return RpeResult(Summary.of(empty), Summary.of(empty), delta, empty, empty)
    i = np.arange(n - delta)
    j = i + delta
    dG = np.linalg.inv(G[i]) @ G[j]
    dE = np.linalg.inv(E[i]) @ E[j]
    err = np.linalg.inv(dE) @ dG
    t = np.linalg.norm(err[:, :3, 3], axis=1)
    r = np.rad2deg(se3.rotation_angle(err[:, :3, :3]))
    return RpeResult(Summary.of(t), Summary.of(r), delta, t, r)


def trajectory_scores(
    gt: ArrayLike, est: ArrayLike, alignment: Alignment = "se3", rpe_delta: int = 1
) -> dict[str, Any]:
    """KITTI metric, ATE and RPE of ``est`` against ``gt`` as one flat metrics dict (``icpslam eval kitti``)."""
    out: dict[str, Any] = {"frames": len(np.asarray(gt))}
    out.update(kitti_metric(gt, est).metrics())
    out.update(absolute_trajectory_error(gt, est, alignment).metrics())
    out.update(relative_pose_error(gt, est, rpe_delta).metrics())
    return out
