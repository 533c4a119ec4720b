"""Motion and observation models of landmark SLAM, batched over any leading dimensions.

Motion. Both models move the pose (x, y, phi) by a translation along the angle ``phi + offset`` and a heading
change that does not depend on the pose:

- bicycle (Bailey's simulator, controls u = (V, G), speed and steer angle, wheelbase B):
  x += V dt cos(G + phi), y += V dt sin(G + phi), phi += V dt sin(G) / B;
- unicycle (wheel odometry, controls u = (v, w), forward and angular velocity):
  x += v dt cos(phi), y += v dt sin(phi), phi += w dt.

Because the heading change is pose-independent, a block of K steps propagates for all particles at once with
cumulative sums (:func:`propagate`), and the Jacobian of step k with respect to the pose is I + e_k e_3^T with
e_k = (-s_k sin a_k, s_k cos a_k, 0) (s_k = step length, a_k = translation angle). Products of such matrices stay
in that form, I + (sum e) e_3^T, so the EKF covariance of a whole block (FastSLAM 2.0's per-particle pose
prediction) is a sum over steps (:func:`propagate_covariance`), without a Python loop over steps.

Observation: range-bearing of a point landmark, z = (|m - p|, atan2(m_y - y, m_x - x) - phi), its Jacobians
with respect to the pose (Hv, 2x3) and the landmark (Hf, 2x2), and the inverse model that initialises a landmark.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.geometry.se2 import wrap_angle

FloatArray = NDArray[np.float64]


class MotionModel(Protocol):
    """A pose-decoupled motion model (see the module docstring); every method broadcasts over leading dims."""

    @property
    def name(self) -> str: ...

    def step_terms(self, u: FloatArray, dt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(step length m, translation angle offset rad, heading change rad) of controls ``u`` held for ``dt``."""
        ...

    def control_jacobian(self, u: FloatArray, dt: FloatArray, alpha: FloatArray) -> FloatArray:
        """d(dx, dy, dphi)/du, shape (..., 3, 2), at translation angle ``alpha = phi + offset``."""
        ...

    def control_std(self, u: FloatArray, dt: FloatArray) -> FloatArray:
        """Standard deviation of each control component over one step, shape (..., 2)."""
        ...


@dataclass(frozen=True)
class BicycleModel:
    """Bailey's vehicle: controls (V m/s, G rad), noise std (sigma_speed m/s, sigma_steer rad) per control step."""

    wheelbase: float = 4.0
    sigma_speed: float = 0.3
    sigma_steer: float = float(np.deg2rad(3.0))
    name: str = "bicycle"

    def __post_init__(self) -> None:
        if not self.wheelbase > 0 or self.sigma_speed < 0 or self.sigma_steer < 0:
            raise InputError("bicycle model needs wheelbase > 0 and non-negative noise")

    def step_terms(self, u: FloatArray, dt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        V, G = u[..., 0], u[..., 1]
        s = V * dt
        return s, G, s * np.sin(G) / self.wheelbase

    def control_jacobian(self, u: FloatArray, dt: FloatArray, alpha: FloatArray) -> FloatArray:
        V, G = u[..., 0], u[..., 1]
        ca, sa = np.cos(alpha), np.sin(alpha)
        J = np.empty((*np.broadcast(V, dt, alpha).shape, 3, 2))
        J[..., 0, 0] = dt * ca
        J[..., 1, 0] = dt * sa
        J[..., 2, 0] = dt * np.sin(G) / self.wheelbase
        J[..., 0, 1] = -V * dt * sa
        J[..., 1, 1] = V * dt * ca
        J[..., 2, 1] = V * dt * np.cos(G) / self.wheelbase
        return J

    def control_std(self, u: FloatArray, dt: FloatArray) -> FloatArray:
        out = np.empty((*np.broadcast(u[..., 0], dt).shape, 2))
        out[..., 0] = self.sigma_speed
        out[..., 1] = self.sigma_steer
        return out

    def scaled(self, factor: float) -> BicycleModel:
        """The same model with the noise std multiplied by ``factor``."""
        return BicycleModel(self.wheelbase, self.sigma_speed * factor, self.sigma_steer * factor)


@dataclass(frozen=True)
class UnicycleModel:
    """Wheel odometry (v m/s, w rad/s) with white velocity noise of density sigma_v (m/sqrt(s)), sigma_w
    (rad/sqrt(s)): after T s of driving the integrated noise has std sigma * sqrt(T), whatever the odometry rate
    or however the time grid is split (per-step control std = sigma / sqrt(dt))."""

    sigma_v: float = 0.05
    sigma_w: float = 0.05
    name: str = "unicycle"

    def __post_init__(self) -> None:
        if self.sigma_v < 0 or self.sigma_w < 0:
            raise InputError("unicycle model needs non-negative noise densities")

    def step_terms(self, u: FloatArray, dt: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        v, w = u[..., 0], u[..., 1]
        return v * dt, np.zeros(np.broadcast(v, dt).shape), w * dt

    def control_jacobian(self, u: FloatArray, dt: FloatArray, alpha: FloatArray) -> FloatArray:
        ca, sa = np.cos(alpha), np.sin(alpha)
        dtb = np.broadcast_to(dt, np.broadcast(u[..., 0], dt, alpha).shape)
        J = np.zeros((*dtb.shape, 3, 2))
        J[..., 0, 0] = dtb * ca
        J[..., 1, 0] = dtb * sa
        J[..., 2, 1] = dtb
        return J

    def control_std(self, u: FloatArray, dt: FloatArray) -> FloatArray:
        dtb = np.broadcast_to(np.asarray(dt, dtype=float), np.broadcast(u[..., 0], dt).shape)
        inv = np.where(dtb > 0, 1.0 / np.sqrt(np.where(dtb > 0, dtb, 1.0)), 0.0)
        return np.stack([self.sigma_v * inv, self.sigma_w * inv], -1)

    def scaled(self, factor: float) -> UnicycleModel:
        return UnicycleModel(self.sigma_v * factor, self.sigma_w * factor)


def propagate(model: MotionModel, pose0: FloatArray, u: FloatArray, dt: FloatArray) -> FloatArray:
    """Poses after each of K steps: pose0 (N, 3), controls (K, 2) or (N, K, 2), dt (K,) -> (N, K, 3).

    phi_k = phi_0 + sum_{i<=k} dphi_i (pose-independent), p_k = p_0 + sum_{i<=k} s_i (cos, sin)(phi_{i-1} + o_i).
    """
    s, off, dphi = model.step_terms(u, dt)
    N = pose0.shape[0]
    K = dt.shape[0]
    s = np.broadcast_to(s, (N, K))
    off = np.broadcast_to(off, (N, K))
    dphi = np.broadcast_to(dphi, (N, K))
    phi = pose0[:, 2:3] + np.cumsum(dphi, axis=1)  # heading after each step (unwrapped)
    phi_prev = np.concatenate([pose0[:, 2:3], phi[:, :-1]], axis=1)
    a = phi_prev + off
    out = np.empty((N, K, 3))
    out[..., 0] = pose0[:, 0:1] + np.cumsum(s * np.cos(a), axis=1)
    out[..., 1] = pose0[:, 1:2] + np.cumsum(s * np.sin(a), axis=1)
    out[..., 2] = wrap_angle(phi)
    return out


def propagate_covariance(
    model: MotionModel,
    pose0: FloatArray,
    cov0: FloatArray,
    u: FloatArray,
    dt: FloatArray,
    noise_scale: float = 1.0,
) -> FloatArray:
    """EKF covariance after K steps from (N, 3) poses with (N, 3, 3) covariances: P_K = F P_0 F^T + sum_k F_k
    Gu_k Q_k Gu_k^T F_k^T with F_k = I + E_k e_3^T, E_k = sum_{i>k} e_i (module docstring). Returns (N, 3, 3)."""
    N, K = pose0.shape[0], dt.shape[0]
    s, off, dphi = model.step_terms(u, dt)
    s = np.broadcast_to(s, (N, K))
    off = np.broadcast_to(off, (N, K))
    dphi = np.broadcast_to(dphi, (N, K))
    phi_prev = pose0[:, 2:3] + np.concatenate([np.zeros((N, 1)), np.cumsum(dphi, axis=1)[:, :-1]], axis=1)
    a = phi_prev + off
    e = np.zeros((N, K, 3))
    e[..., 0] = -s * np.sin(a)
    e[..., 1] = s * np.cos(a)
    # E_after[k] = sum of e over the steps after k; E_all = sum over all steps.
    csum = np.cumsum(e, axis=1)
    E_all = csum[:, -1, :]
    E_after = E_all[:, None, :] - csum
    uu = np.broadcast_to(u, (N, K, 2)) if u.ndim == 2 else u
    Gu = model.control_jacobian(uu, np.broadcast_to(dt, (N, K)), a)  # (N, K, 3, 2)
    sd = model.control_std(uu, np.broadcast_to(dt, (N, K))) * noise_scale  # (N, K, 2)
    Gs = Gu * sd[..., None, :]  # columns scaled by the std: M_k = Gs Gs^T
    # F_k Gs: add E_after (outer) row 3 of Gs, since e_3^T Gs = Gs[2, :].
    FG = Gs + E_after[..., :, None] * Gs[..., 2:3, :]
    P = np.einsum("nkij,nklj->nil", FG, FG)
    P += _transport(cov0, E_all)
    return 0.5 * (P + np.swapaxes(P, -1, -2))


def _transport(P: FloatArray, E: FloatArray) -> FloatArray:
    """(I + E e3^T) P (I + E e3^T)^T for (N, 3, 3) P and (N, 3) E."""
    p3 = P[:, :, 2]  # column 3
    out = P + E[:, :, None] * p3[:, None, :] + p3[:, :, None] * E[:, None, :]
    out += P[:, 2, 2][:, None, None] * E[:, :, None] * E[:, None, :]
    return out


def observe(poses: ArrayLike, landmarks: ArrayLike) -> FloatArray:
    """Range and bearing (..., 2) of landmarks (..., 2) seen from poses (..., 3) (broadcasting)."""
    p = np.asarray(poses, dtype=float)
    m = np.asarray(landmarks, dtype=float)
    dx = m[..., 0] - p[..., 0]
    dy = m[..., 1] - p[..., 1]
    return np.stack([np.hypot(dx, dy), wrap_angle(np.arctan2(dy, dx) - p[..., 2])], -1)


def observation_jacobians(poses: FloatArray, landmarks: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Predicted z (..., 2), Hv = dz/dpose (..., 2, 3) and Hf = dz/dlandmark (..., 2, 2)."""
    dx = landmarks[..., 0] - poses[..., 0]
    dy = landmarks[..., 1] - poses[..., 1]
    d2 = np.maximum(dx * dx + dy * dy, 1e-300)
    d = np.sqrt(d2)
    zhat = np.stack([d, wrap_angle(np.arctan2(dy, dx) - poses[..., 2])], -1)
    shape = zhat.shape[:-1]
    Hf = np.empty((*shape, 2, 2))
    Hf[..., 0, 0] = dx / d
    Hf[..., 0, 1] = dy / d
    Hf[..., 1, 0] = -dy / d2
    Hf[..., 1, 1] = dx / d2
    Hv = np.zeros((*shape, 2, 3))
    Hv[..., :, :2] = -Hf
    Hv[..., 1, 2] = -1.0
    return zhat, Hv, Hf


def inverse_observation(poses: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Landmark positions (..., 2) from observations z (..., 2) at poses (..., 3), and dm/dz (..., 2, 2)."""
    r, b = z[..., 0], z[..., 1]
    ang = poses[..., 2] + b
    c, s = np.cos(ang), np.sin(ang)
    m = np.stack([poses[..., 0] + r * c, poses[..., 1] + r * s], -1)
    Gz = np.empty((*m.shape[:-1], 2, 2))
    Gz[..., 0, 0] = c
    Gz[..., 0, 1] = -r * s
    Gz[..., 1, 0] = s
    Gz[..., 1, 1] = r * c
    return m, Gz
