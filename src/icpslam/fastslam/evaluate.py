"""Errors of a FastSLAM run against ground truth: pose and landmark RMSE, aligned map RMSE, NEES of the poses.

The filter works in its local frame (the start pose); ground truth is in the world frame. Estimates are taken
to the world with ``T_world_local = log.start_pose`` (the simulator knows it; for real data it is the first
ground-truth pose). "Aligned" landmark RMSE first fits the rigid transform that best maps the estimated map onto
the true one (closed form, :func:`icpslam.geometry.rigid_align`), removing the global drift that SLAM without an
absolute reference cannot observe.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import InputError
from icpslam.eval.consistency import nees
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.models import UnicycleModel, inverse_observation, propagate
from icpslam.geometry.alignment import rigid_align
from icpslam.geometry.se2 import compose_poses, from_xytheta, inverse, to_xytheta, transform_points, wrap_angle

if TYPE_CHECKING:
    from icpslam.fastslam.run import FastSLAMResult

FloatArray = NDArray[np.float64]


def to_world(start_pose: FloatArray, local: FloatArray) -> FloatArray:
    """Local (n, 3) poses -> world, with the local frame at ``start_pose`` in the world."""
    return compose_poses(np.broadcast_to(start_pose, local.shape), local)


def to_local(start_pose: FloatArray, world: FloatArray) -> FloatArray:
    """World (n, 3) poses -> the local frame of ``start_pose``."""
    T = inverse(from_xytheta(start_pose))
    return to_xytheta(T[None] @ from_xytheta(world))


def path_errors(est_world: FloatArray, true_world: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Position error norms (n,) m and wrapped heading errors (n,) rad."""
    d = est_world[:, :2] - true_world[:, :2]
    return np.hypot(d[:, 0], d[:, 1]), wrap_angle(est_world[:, 2] - true_world[:, 2])


@dataclass(frozen=True)
class MapErrors:
    n: int
    rmse_m: float
    aligned_rmse_m: float
    T_true_est: FloatArray  # 3x3, the rigid fit of the estimated (world-frame) map onto the truth


def map_errors(
    local_map: LocalMap, start_pose: FloatArray, true_landmarks: FloatArray, ids: NDArray[np.intp] | None = None
) -> MapErrors:
    """RMSE of landmark positions (world frame) against the truth; ``ids`` gives the true id of each map entry
    (default: the map's own ids, as with known association)."""
    lid = local_map.ids if ids is None else np.asarray(ids)
    keep = lid >= 0
    if not np.any(keep):
        return MapErrors(0, float("nan"), float("nan"), np.eye(3))
    est = transform_points(from_xytheta(start_pose), local_map.means[keep])
    true = true_landmarks[lid[keep]]
    rmse = float(np.sqrt(np.mean(np.sum((est - true) ** 2, axis=1))))
    if est.shape[0] >= 2:
        T = rigid_align(est, true)
        aligned = transform_points(T, est)
        arm = float(np.sqrt(np.mean(np.sum((aligned - true) ** 2, axis=1))))
    else:
        T, arm = np.eye(3), rmse
    return MapErrors(int(est.shape[0]), rmse, arm, T)


_EIG_FLOOR = 1e-12  # eigenvalues of a pose covariance below this fraction of its largest are round-off


def pose_nees(est_local: FloatArray, cov: FloatArray, true_local: FloatArray) -> FloatArray:
    """NEES (:func:`icpslam.eval.consistency.nees`, 3 dof) of each pose against the true pose in the same frame.

    The covariance is taken in its eigenbasis with every eigenvalue raised to at least 1e-12 of the largest. When
    the filter's weight sits on one particle, eq 8 is a spread of order 1e-18 whose smallest eigenvalues are pure
    round-off and may come out negative: a plain solve then returned a NEES of -8e20 (Bailey reference seed 1,
    filter seed 1, t = 227.9 s, N_eff = 1.03), or raised for an exactly singular covariance. With the floor such a
    covariance gives a very large positive NEES, which is what its over-confidence is (all zeros: above 1e300).
    :class:`InputError` for a NaN or inf covariance."""
    e = true_local - est_local
    e[:, 2] = wrap_angle(e[:, 2])
    C = np.asarray(cov, dtype=float)
    if not np.all(np.isfinite(C)):
        raise InputError("a pose covariance has NaN or inf: NEES undefined")
    lam, V = np.linalg.eigh(0.5 * (C + np.swapaxes(C, -1, -2)))
    lam = np.maximum(lam, np.maximum(lam[:, -1:] * _EIG_FLOOR, np.finfo(float).tiny))
    with np.errstate(over="ignore", divide="ignore"):
        return nees(np.einsum("nij,ni->nj", V, e), lam[:, :, None] * np.eye(3))


def nees_band(dof: int, n_runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the NEES averaged over ``n_runs`` independent runs (Bar-Shalom et al. 2001, 5.4.2)."""
    a = 0.5 * (1.0 - confidence)
    return float(chi2.ppf(a, dof * n_runs) / n_runs), float(chi2.ppf(1.0 - a, dof * n_runs) / n_runs)


def dead_reckoning(log: LandmarkLog) -> FloatArray:
    """Odometry (unicycle controls, e.g. MR.CLAM's) integrated from the local origin: (K+1, 3) poses in the local
    frame."""
    path = propagate(UnicycleModel(0.0, 0.0), np.zeros((1, 3)), log.controls, log.dt)[0]
    return np.vstack([np.zeros((1, 3)), path])


def dead_reckoning_map(log: LandmarkLog, path_local: FloatArray) -> LocalMap:
    """Landmarks placed by dead reckoning: the mean of every inverse observation of each id from ``path_local``."""
    steps = np.repeat(log.scan_step, np.diff(log.scan_offsets))
    m, _ = inverse_observation(path_local[steps], log.z)
    ids = np.unique(log.ids)
    sums = np.zeros((log.n_landmarks, 2))
    np.add.at(sums, log.ids, m)
    counts = np.bincount(log.ids, minlength=log.n_landmarks)
    means = sums[ids] / counts[ids, None]
    return LocalMap(ids.astype(np.intp), means, np.zeros((ids.size, 2, 2)))


def run_metrics(log: LandmarkLog, result: FastSLAMResult) -> dict[str, float | int]:
    """Flat metrics of one run against the log's ground truth (units in the key names)."""
    out: dict[str, float | int] = {
        "n_control_steps": log.n_steps,
        "n_scans": log.n_scans,
        "n_observations": int(log.z.shape[0]),
        "n_landmarks_seen": int(log.landmarks_seen().size),
        "n_resamples": result.n_resamples,
        "n_eff_min": float(result.n_eff.min()) if result.n_eff.size else float("nan"),
        "n_eff_median": float(np.median(result.n_eff)) if result.n_eff.size else float("nan"),
        "n_map_landmarks": len(result.final.map),
        "filter_wall_time_s": result.wall_time_s,
    }
    if log.true_poses is not None:
        est = to_world(log.start_pose, result.path)
        pe, he = path_errors(est, log.true_poses)
        out.update(
            pose_rmse_m=float(np.sqrt(np.mean(pe**2))),
            heading_rmse_deg=float(np.degrees(np.sqrt(np.mean(he**2)))),
            final_pose_error_m=float(pe[-1]),
            final_heading_error_deg=float(np.degrees(abs(he[-1]))),
        )
        if log.n_scans:
            tru = to_local(log.start_pose, log.true_poses[result.scan_step])
            try:
                ne = pose_nees(result.scan_pose, result.scan_pose_cov, tru)
                lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
                out.update(
                    nees_mean=float(np.mean(ne)),
                    nees_median=float(np.median(ne)),
                    nees_fraction_in_95_band=float(np.mean((ne >= lo) & (ne <= hi))),
                )
            except InputError:
                out.update(nees_mean=float("nan"), nees_median=float("nan"), nees_fraction_in_95_band=float("nan"))
    if log.true_landmarks is not None and result.filter.known:
        me = map_errors(result.final.map, log.start_pose, log.true_landmarks)
        out.update(landmark_rmse_m=me.rmse_m, landmark_rmse_aligned_m=me.aligned_rmse_m)
    elif log.true_landmarks is not None:
        me = map_errors_unknown(result.final.map, log.start_pose, log.true_landmarks)
        out.update(landmark_rmse_m=me.rmse_m, landmark_rmse_aligned_m=me.aligned_rmse_m)
    return out


def map_errors_unknown(local_map: LocalMap, start_pose: FloatArray, true_landmarks: FloatArray) -> MapErrors:
    """Map errors when the map's ids are not landmark identities: each estimated landmark is scored against
    the nearest true one (world frame)."""
    if len(local_map) == 0:
        return MapErrors(0, float("nan"), float("nan"), np.eye(3))
    est = transform_points(from_xytheta(start_pose), local_map.means)
    d = np.linalg.norm(est[:, None, :] - true_landmarks[None], axis=2)
    return map_errors(local_map, start_pose, true_landmarks, ids=d.argmin(axis=1).astype(np.intp))
