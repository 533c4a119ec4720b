"""Errors of estimated node poses against ground truth, after the rigid alignment that removes the gauge."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from icpslam.errors import InputError
from icpslam.geometry import rigid_align, se3
from icpslam.posegraph.graph import to_matrix


@dataclass(frozen=True)
class PoseErrors:
    """Absolute pose errors over the nodes present in both, after aligning the estimate to the truth."""

    nodes: int
    translation_rmse_m: float
    translation_max_m: float
    rotation_rmse_deg: float
    rotation_max_deg: float

    def metrics(self, prefix: str = "gt_") -> dict[str, float | int]:
        return {
            f"{prefix}nodes": self.nodes,
            f"{prefix}translation_rmse_m": self.translation_rmse_m,
            f"{prefix}translation_max_m": self.translation_max_m,
            f"{prefix}rotation_rmse_deg": self.rotation_rmse_deg,
            f"{prefix}rotation_max_deg": self.rotation_max_deg,
        }


def pose_errors(estimate: Mapping[int, ArrayLike], truth: Mapping[int, ArrayLike], *, align: bool = True) -> PoseErrors:
    """Translation and rotation errors of ``estimate`` against ``truth`` (id -> pose vector or matrix).

    With ``align`` the estimate is first moved by the rigid transform that best fits its positions to the true
    ones (least squares, :func:`icpslam.geometry.rigid_align`): a pose graph is only defined up to that gauge.
    """
    ids = sorted(set(estimate) & set(truth))
    if len(ids) < 3:
        raise InputError(f"need at least 3 common nodes to compare with ground truth, got {len(ids)}")
    E = np.stack([_mat(estimate[k]) for k in ids])
    G = np.stack([_mat(truth[k]) for k in ids])
    if E.shape != G.shape:
        raise InputError(f"estimate and ground truth differ in dimension: {E.shape[1:]} vs {G.shape[1:]}")
    d = E.shape[-1] - 1
    if align:
        A = rigid_align(E[:, :d, d], G[:, :d, d])
        E = A @ E
    dt = np.linalg.norm(E[:, :d, d] - G[:, :d, d], axis=1)
    dR = np.swapaxes(G[:, :d, :d], 1, 2) @ E[:, :d, :d]
    if d == 2:
        ang = np.abs(np.arctan2(dR[:, 1, 0], dR[:, 0, 0]))
    else:
        ang = se3.rotation_angle(dR)
    deg = np.degrees(ang)
    return PoseErrors(
        nodes=len(ids),
        translation_rmse_m=float(np.sqrt(np.mean(dt**2))),
        translation_max_m=float(dt.max()),
        rotation_rmse_deg=float(np.sqrt(np.mean(deg**2))),
        rotation_max_deg=float(deg.max()),
    )


def _mat(pose: ArrayLike) -> np.ndarray:
    a = np.asarray(pose, dtype=float)
    return a if a.ndim == 2 else to_matrix(a)
