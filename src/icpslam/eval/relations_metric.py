"""The relations metric of Kuemmerle et al. 2009 ("On measuring the accuracy of SLAM algorithms", Auton. Robots
27(4)): score a trajectory by the relative poses it gives between pairs of scans, against manually verified ones.

For relation k between the scans stamped t1 and t2 with true relative pose delta*_k (the pose at t2 in the frame
of the pose at t1), the estimate gives delta_k = x_t1^-1 (+) x_t2 and the error is eps_k = delta*_k^-1 (+) delta_k.
Its translational part has norm ||t(delta_k) - t(delta*_k)|| (the rotation R*^T does not change a norm), its
rotational part is wrap(theta_k - theta*_k). Reported, as in the paper's tables: mean and standard deviation of the
absolute translational error (m), the squared translational error (m^2), the absolute rotational error (deg) and
the squared rotational error (deg^2). The standard deviation is the population one (ddof = 0).

Relations reference scans by their ipc timestamps (the FLASER stamps of the log); the trajectory must hold a pose
at every referenced stamp (matched within ``tolerance`` seconds), otherwise :class:`InputError` says how many and
which stamps are missing: silently dropping relations would make a trajectory look better than it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.relations import Relations
from icpslam.errors import InputError
from icpslam.eval.ate import Summary
from icpslam.geometry import se2

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RelationsResult:
    """Per-relation errors and their summary (Kuemmerle et al. 2009, Table format)."""

    translation_errors: FloatArray
    """(N,) |t(delta) - t(delta*)| per relation (m)."""
    rotation_errors: FloatArray
    """(N,) |wrap(theta - theta*)| per relation (rad)."""
    i1: NDArray[np.int64]
    i2: NDArray[np.int64]

    def __len__(self) -> int:
        return int(self.translation_errors.shape[0])

    @property
    def abs_translation(self) -> Summary:
        return Summary.of(self.translation_errors)

    @property
    def sq_translation(self) -> Summary:
        return Summary.of(self.translation_errors**2)

    @property
    def abs_rotation_deg(self) -> Summary:
        return Summary.of(np.degrees(self.rotation_errors))

    @property
    def sq_rotation_deg2(self) -> Summary:
        return Summary.of(np.degrees(self.rotation_errors) ** 2)

    def to_metrics(self, prefix: str = "relations") -> dict[str, Any]:
        """Flat metrics with units in the names (metrics.json)."""
        out: dict[str, Any] = {f"{prefix}_count": len(self)}
        for name, ms in (
            ("abs_trans_m", self.abs_translation),
            ("sq_trans_m2", self.sq_translation),
            ("abs_rot_deg", self.abs_rotation_deg),
            ("sq_rot_deg2", self.sq_rotation_deg2),
        ):
            out[f"{prefix}_{name}_mean"] = ms.mean
            out[f"{prefix}_{name}_std"] = ms.std
        out[f"{prefix}_max_trans_m"] = float(self.translation_errors.max()) if len(self) else float("nan")
        out[f"{prefix}_max_rot_deg"] = float(np.degrees(self.rotation_errors.max())) if len(self) else float("nan")
        return out

    def summary_rows(self) -> list[tuple[str, str, str]]:
        """(quantity, unit, mean +- std) rows for a table."""
        return [
            ("abs. translational error", "m", str(self.abs_translation)),
            ("squared translational error", "m^2", str(self.sq_translation)),
            ("abs. rotational error", "deg", str(self.abs_rotation_deg)),
            ("squared rotational error", "deg^2", str(self.sq_rotation_deg2)),
        ]


def relation_errors(poses: ArrayLike, i1: ArrayLike, i2: ArrayLike, delta: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """(translational (m), rotational (rad)) error of each relation, from (N, 3) poses and index pairs.

    ``delta`` (M, 3) holds the true relative poses (x, y, theta) of pose i2 in the frame of pose i1.
    """
    P = np.asarray(poses, dtype=float)
    a = np.asarray(i1, dtype=np.int64)
    b = np.asarray(i2, dtype=np.int64)
    D = np.asarray(delta, dtype=float).reshape(-1, 3)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"poses must be (N, 3) (x, y, theta), got shape {P.shape}")
    if not (a.shape == b.shape == (D.shape[0],)):
        raise InputError(f"index pairs {a.shape}, {b.shape} do not match {D.shape[0]} relations")
    if a.size and (min(a.min(), b.min()) < 0 or max(a.max(), b.max()) >= P.shape[0]):
        raise InputError("relation indices out of the trajectory's range")
    est = se2.to_xytheta(se2.inverse(se2.from_xytheta(P[a])) @ se2.from_xytheta(P[b]))
    dt = np.hypot(est[:, 0] - D[:, 0], est[:, 1] - D[:, 1])
    dr = np.abs(se2.wrap_angle(est[:, 2] - D[:, 2]))
    return dt, dr


def evaluate_relations(
    stamps: ArrayLike, poses: ArrayLike, relations: Relations, tolerance: float = 1e-4
) -> RelationsResult:
    """Score a trajectory (stamps (N,), poses (N, 3) T_world_base) against a relations file.

    Every relation stamp must match a trajectory stamp within ``tolerance`` (s); otherwise :class:`InputError`.
    """
    t = np.asarray(stamps, dtype=float).reshape(-1)
    P = np.asarray(poses, dtype=float)
    if P.shape != (t.shape[0], 3):
        raise InputError(f"need one (x, y, theta) pose per stamp, got {P.shape} poses for {t.shape[0]} stamps")
    if t.size == 0:
        raise InputError("the trajectory is empty")
    if not np.all(np.isfinite(P)):
        raise InputError("the trajectory has NaN or inf poses")
    i1, i2 = relations.match(t, tolerance)
    missing = (i1 < 0) | (i2 < 0)
    if np.any(missing):
        k = int(np.flatnonzero(missing)[0])
        raise InputError(
            f"{int(missing.sum())} of {len(relations)} relations reference stamps the trajectory does not hold "
            f"(first: relation {k}, t1={relations.t1[k]!r}, t2={relations.t2[k]!r}); "
            "the trajectory needs a pose at every scan of the log"
        )
    dt, dr = relation_errors(P, i1, i2, relations.delta)
    return RelationsResult(dt, dr, i1, i2)
