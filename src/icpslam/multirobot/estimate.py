"""The estimate of the transform between two robots' map frames, and the two ways of combining evidence about it.

:class:`AlignmentEstimate` is ``T_A_B`` (maps points of robot b's map frame B into a's frame A) as the additive
parameters ``x = (t_x, t_y, theta)`` with a covariance over the same parameters (``t = t_hat + dt``, ``theta =
theta_hat + dtheta``: the registration core's convention); every stage of the multi-robot pipeline produces and
consumes it (rendezvous, map alignment, pose graph over robot frames, merge).

- :func:`fuse_estimates`: the information-weighted mean of independent estimates of one transform;
- :func:`mahalanobis_solve`: the transform from corresponding points with covariances, argmin over (t, theta) of
  sum e^T (C_q + R C_p R^T)^-1 e with e = q - (R p + t), by Gauss-Newton (the rendezvous from one-way sightings
  and the ``mahalanobis`` map alignment both use it). Its Jacobians J = [I, perp(R p)] and the covariance from
  an information matrix are shared with the map alignment's covariances
  (:func:`~icpslam.multirobot.alignment.point_to_line_covariance`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.geometry import se2

FloatArray = NDArray[np.float64]

PERP = np.array([[0.0, -1.0], [1.0, 0.0]])  # rotation by +90 deg: perp(v) = PERP v


@dataclass(frozen=True)
class AlignmentEstimate:
    """``T_A_B`` as ``x = (t_x m, t_y m, theta rad)`` with its covariance over the same parameters (additive)."""

    x: FloatArray
    cov: FloatArray | None = None

    @property
    def T(self) -> FloatArray:
        """The 3x3 matrix ``T_A_B`` (maps points of frame B into frame A)."""
        return se2.from_xytheta(self.x)

    @classmethod
    def from_matrix(cls, T: ArrayLike, cov: FloatArray | None = None) -> AlignmentEstimate:
        return cls(se2.to_xytheta(T), cov)

    def error(self, truth: ArrayLike) -> FloatArray:
        """(t_x, t_y, theta) minus the truth, theta wrapped to [-pi, pi)."""
        e = self.x - np.asarray(truth, dtype=float)
        e[2] = float(se2.wrap_angle(e[2]))
        return e


def fuse_estimates(estimates: Sequence[AlignmentEstimate]) -> AlignmentEstimate:
    """Information-weighted mean of several estimates of one transform (angles unwrapped around the first).

    Treats the estimates as independent; estimates without covariance get equal weights."""
    if not estimates:
        raise InputError("fuse_estimates needs at least one estimate")
    if len(estimates) == 1:
        return estimates[0]
    x0 = estimates[0].x
    infos, xs = [], []
    for e in estimates:
        d = e.x - x0
        d[2] = float(se2.wrap_angle(d[2]))
        xs.append(x0 + d)
        infos.append(np.eye(3) if e.cov is None else np.linalg.pinv(e.cov, hermitian=True))
    Isum = np.sum(infos, axis=0)
    C = np.linalg.pinv(Isum, hermitian=True)
    x = C @ np.sum([I @ v for I, v in zip(infos, xs, strict=True)], axis=0)
    x[2] = float(se2.wrap_angle(x[2]))
    have_cov = all(e.cov is not None for e in estimates)
    return AlignmentEstimate(x, 0.5 * (C + C.T) if have_cov else None)


def rotated_perp(T: FloatArray, p: FloatArray) -> FloatArray:
    """d(R(theta) p)/d theta = perp(R p), row per point."""
    return (p @ T[:2, :2].T) @ PERP.T


def transform_jacobians(T: FloatArray, p: FloatArray) -> FloatArray:
    """(N, 2, 3) Jacobians of R p + t with respect to (t_x, t_y, theta)."""
    J = np.zeros((p.shape[0], 2, 3))
    J[:, 0, 0] = 1.0
    J[:, 1, 1] = 1.0
    J[:, :, 2] = rotated_perp(T, p)
    return J


def pair_covariances(T: FloatArray, Cp: FloatArray, Cq: FloatArray) -> FloatArray:
    """(N, 2, 2) covariance of each residual q - (R p + t): C_q + R C_p R^T."""
    R = T[:2, :2]
    return Cq + R @ Cp @ R.T


def covariance_of_information(H: FloatArray) -> FloatArray | None:
    """H^-1 (symmetrised), or None when the information H is not finite or too ill-conditioned to invert."""
    if not np.all(np.isfinite(H)) or np.linalg.cond(H) > 1e12:
        return None
    C = np.linalg.inv(H)
    return 0.5 * (C + C.T)


def mahalanobis_solve(
    p: FloatArray, q: FloatArray, Cp: FloatArray, Cq: FloatArray, T0: FloatArray, iterations: int = 10
) -> tuple[FloatArray, FloatArray | None]:
    """argmin over (t, theta) of sum e^T (C_q + R C_p R^T)^-1 e, e = q - (R p + t), by Gauss-Newton from T0.

    Returns (T, covariance over (t_x, t_y, theta) = inverse information at the solution, or None if singular)."""
    x = se2.to_xytheta(T0)
    H = np.eye(3)
    for _ in range(iterations):
        T = se2.from_xytheta(x)
        W = np.linalg.inv(pair_covariances(T, Cp, Cq))
        e = q - (p @ T[:2, :2].T + T[:2, 2])
        J = transform_jacobians(T, p)
        JtW = np.einsum("nki,nkl->nil", J, W)
        H = np.einsum("nil,nlj->ij", JtW, J)
        g = np.einsum("nil,nl->i", JtW, e)
        try:
            dx = np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            raise DegenerateGeometryError("Mahalanobis alignment: singular normal equations") from None
        x = x + dx
        x[2] = float(se2.wrap_angle(x[2]))
        if np.all(np.abs(dx) < 1e-12):
            break
    T = se2.from_xytheta(x)
    W = np.linalg.inv(pair_covariances(T, Cp, Cq))
    J = transform_jacobians(T, p)
    H = np.einsum("nki,nkl,nlj->ij", J, W, J)
    return T, covariance_of_information(H)
