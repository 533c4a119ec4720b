"""Rendezvous: the transform between two robots' map frames from mutual range-bearing measurements (eqs 9-12).

Robot a (pose ``x_a = (x_a, y_a, theta_a)`` in its map frame A, covariance ``P_a``, paper eqs 7-8) measures the
range and bearing ``(r_ab, phi_ab)`` of robot b; b (pose ``x_b`` in its frame B, ``P_b``) measures
``(r_ba, phi_ba)`` of a, close in time. The extracted paper text lost the symbols of eqs 9-12; the relations
below are the geometry of Fig. 1, derived here.

Eq 9, one relative observation: both ranges measure the same distance, so they are fused by their variances,

    r = (r_ab / s_ab^2 + r_ba / s_ba^2) / (1 / s_ab^2 + 1 / s_ba^2)          (the mean for equal noise)

while the bearings carry different information: ``phi_ab`` is the direction of b in a's body frame and
``phi_ba`` fixes b's heading relative to a (the line of sight seen from b points back at a, so
``theta_rel + phi_ba = phi_ab + pi``). The pose of b in a's body frame is therefore
``z = (r cos phi_ab, r sin phi_ab, phi_ab - phi_ba + pi)``, and ``T_A_B = X_a Z X_b^-1``:

    theta = theta_a + phi_ab - phi_ba + pi - theta_b                           (eq 10)
    t_x   = x_a + r cos(theta_a + phi_ab) - (x_b cos theta - y_b sin theta)   (eq 11)
    t_y   = y_a + r sin(theta_a + phi_ab) - (x_b sin theta + y_b cos theta)   (eq 12)

Covariance: first-order propagation of the ten independent inputs ``u = (x_a, x_b, r_ab, phi_ab, r_ba, phi_ba)``
with ``Sigma_u = blockdiag(P_a, P_b, s_ab^2, s_phi_ab^2, s_ba^2, s_phi_ba^2)``: ``C = J Sigma_u J^T``, J analytic
(:func:`rendezvous_jacobian`; tested against finite differences and Monte Carlo). Every covariance in this package
is over the additive parameters ``(t_x, t_y, theta)`` of ``T_A_B`` (``t = t_hat + dt``, ``theta = theta_hat +
dtheta``), the registration core's convention.

Also here: pairing the two robots' measurement streams in time (:func:`pair_measurements`), simulating mutual
measurements from ground truth (:func:`simulate_measurement`), and the alignment from one-way observations
(:func:`one_way_alignment`: each sighting of b by a, or of a by b, is a point known in both frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.geometry import se2
from icpslam.geometry.alignment import rigid_align
from icpslam.multirobot.estimate import AlignmentEstimate, mahalanobis_solve

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RendezvousMeasurement:
    """A mutual observation: a sees b at (r_ab m, phi_ab rad), b sees a at (r_ba, phi_ba), with noise stds."""

    r_ab: float
    phi_ab: float
    r_ba: float
    phi_ba: float
    sigma_r_ab: float
    sigma_phi_ab: float
    sigma_r_ba: float
    sigma_phi_ba: float
    t: float = 0.0  # time of the (paired) measurement, s

    def __post_init__(self) -> None:
        vals = (self.r_ab, self.phi_ab, self.r_ba, self.phi_ba)
        if not all(math.isfinite(v) for v in vals):
            raise InputError(f"rendezvous measurement is not finite: {vals}")
        if self.r_ab < 0 or self.r_ba < 0:
            raise InputError(f"rendezvous ranges must be >= 0, got {self.r_ab}, {self.r_ba}")
        sig = (self.sigma_r_ab, self.sigma_phi_ab, self.sigma_r_ba, self.sigma_phi_ba)
        if not all(math.isfinite(s) and s >= 0 for s in sig):
            raise InputError(f"rendezvous noise stds must be finite and >= 0, got {sig}")

    def combined_range(self) -> tuple[float, float, float]:
        """Eq 9: the fused range, its variance, and the weight of r_ab (1 - weight for r_ba)."""
        va, vb = self.sigma_r_ab**2, self.sigma_r_ba**2
        if va + vb == 0.0:
            return 0.5 * (self.r_ab + self.r_ba), 0.0, 0.5
        w = vb / (va + vb)  # = (1/va) / (1/va + 1/vb)
        return w * self.r_ab + (1.0 - w) * self.r_ba, va * vb / (va + vb), w

    def relative_pose(self) -> FloatArray:
        """The pose of b in a's body frame, (x, y, theta), from eq 9 and the two bearings."""
        r, _, _ = self.combined_range()
        return np.array(
            [r * math.cos(self.phi_ab), r * math.sin(self.phi_ab), se2.wrap_angle(self.phi_ab - self.phi_ba + math.pi)]
        )


def _check_pose(name: str, pose: ArrayLike, cov: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    p = np.asarray(pose, dtype=float)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InputError(f"{name} must be a finite (x, y, theta), got {np.asarray(pose).tolist()}")
    C = np.zeros((3, 3)) if cov is None else np.asarray(cov, dtype=float)
    if C.shape != (3, 3) or not np.all(np.isfinite(C)):
        raise InputError(f"covariance of {name} must be a finite 3x3 matrix, got shape {C.shape}")
    return p, C


def rendezvous_jacobian(pose_a: ArrayLike, pose_b: ArrayLike, m: RendezvousMeasurement) -> FloatArray:
    """d(t_x, t_y, theta) / d(x_a, y_a, theta_a, x_b, y_b, theta_b, r_ab, phi_ab, r_ba, phi_ba): (3, 10)."""
    pa, pb = np.asarray(pose_a, dtype=float), np.asarray(pose_b, dtype=float)
    r, _, w = m.combined_range()
    theta = pa[2] + m.phi_ab - m.phi_ba + math.pi - pb[2]
    alpha = pa[2] + m.phi_ab
    c, s = math.cos(theta), math.sin(theta)
    ca, sa = math.cos(alpha), math.sin(alpha)
    # d(-R(theta) p_b)/d theta = (x_b s + y_b c, -x_b c + y_b s); d(p_a + r u(alpha))/d alpha = r (-sa, ca).
    gx, gy = pb[0] * s + pb[1] * c, -pb[0] * c + pb[1] * s
    J = np.zeros((3, 10))
    J[0] = [1.0, 0.0, -r * sa + gx, -c, s, -gx, w * ca, -r * sa + gx, (1 - w) * ca, -gx]
    J[1] = [0.0, 1.0, r * ca + gy, -s, -c, -gy, w * sa, r * ca + gy, (1 - w) * sa, -gy]
    J[2] = [0.0, 0.0, 1.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, -1.0]
    return J


def rendezvous_transform(
    pose_a: ArrayLike,
    pose_b: ArrayLike,
    measurement: RendezvousMeasurement,
    cov_a: ArrayLike | None = None,
    cov_b: ArrayLike | None = None,
) -> AlignmentEstimate:
    """``T_A_B`` from both robots' poses in their own map frames and a mutual measurement (eqs 9-12).

    The covariance propagates ``cov_a``, ``cov_b`` (3x3, zero when None) and the measurement noise."""
    pa, Ca = _check_pose("pose_a", pose_a, cov_a)
    pb, Cb = _check_pose("pose_b", pose_b, cov_b)
    m = measurement
    r, _, _ = m.combined_range()
    theta = float(se2.wrap_angle(pa[2] + m.phi_ab - m.phi_ba + math.pi - pb[2]))  # eq 10
    alpha = pa[2] + m.phi_ab
    c, s = math.cos(theta), math.sin(theta)
    tx = pa[0] + r * math.cos(alpha) - (pb[0] * c - pb[1] * s)  # eq 11
    ty = pa[1] + r * math.sin(alpha) - (pb[0] * s + pb[1] * c)  # eq 12
    S = np.zeros((10, 10))
    S[:3, :3] = Ca
    S[3:6, 3:6] = Cb
    S[6:, 6:] = np.diag([m.sigma_r_ab**2, m.sigma_phi_ab**2, m.sigma_r_ba**2, m.sigma_phi_ba**2])
    J = rendezvous_jacobian(pa, pb, m)
    C = J @ S @ J.T
    return AlignmentEstimate(np.array([tx, ty, theta]), 0.5 * (C + C.T))


# ----------------------------------------------------------------------------------------------- simulation


def line_of_sight(pose_a: ArrayLike, pose_b: ArrayLike) -> tuple[float, float, float, float]:
    """True (r_ab, phi_ab, r_ba, phi_ba) between two poses in one (world) frame."""
    pa, pb = np.asarray(pose_a, dtype=float), np.asarray(pose_b, dtype=float)
    dx, dy = pb[0] - pa[0], pb[1] - pa[1]
    r = math.hypot(dx, dy)
    phi_ab = float(se2.wrap_angle(math.atan2(dy, dx) - pa[2]))
    phi_ba = float(se2.wrap_angle(math.atan2(-dy, -dx) - pb[2]))
    return r, phi_ab, r, phi_ba


def mutually_visible(pose_a: ArrayLike, pose_b: ArrayLike, max_range: float, fov_rad: float) -> bool:
    """Both robots inside each other's sensor range and field of view (centred on the heading)."""
    r, pab, _, pba = line_of_sight(pose_a, pose_b)
    half = 0.5 * fov_rad
    return r < max_range and (fov_rad >= 2 * math.pi or (abs(pab) < half and abs(pba) < half))


def simulate_measurement(
    true_pose_a: ArrayLike,
    true_pose_b: ArrayLike,
    sigma_r: float,
    sigma_phi: float,
    rng: np.random.Generator,
    t: float = 0.0,
) -> RendezvousMeasurement:
    """A mutual measurement from world-frame true poses with Gaussian noise (ranges kept >= 0)."""
    r_ab, p_ab, r_ba, p_ba = line_of_sight(true_pose_a, true_pose_b)
    n = rng.standard_normal(4) * np.array([sigma_r, sigma_phi, sigma_r, sigma_phi])
    return RendezvousMeasurement(
        abs(r_ab + n[0]),
        float(se2.wrap_angle(p_ab + n[1])),
        abs(r_ba + n[2]),
        float(se2.wrap_angle(p_ba + n[3])),
        sigma_r,
        sigma_phi,
        sigma_r,
        sigma_phi,
        t,
    )


# ----------------------------------------------------------------------------------------------- real streams


@dataclass(frozen=True)
class Sighting:
    """One robot's range-bearing observation of another: time s, range m, bearing rad."""

    t: float
    r: float
    phi: float


@dataclass(frozen=True)
class Pairing:
    """Mutual pairs (index into a's sightings of b, index into b's sightings of a, |dt| s) and the unpaired."""

    pairs: tuple[tuple[int, int, float], ...]
    unpaired_ab: tuple[int, ...]
    unpaired_ba: tuple[int, ...]


def pair_measurements(t_ab: ArrayLike, t_ba: ArrayLike, tolerance_s: float) -> Pairing:
    """Pair a's sightings of b (times ``t_ab``) with b's sightings of a (``t_ba``), each used at most once.

    Greedy by time difference: the closest pairs first, only those within ``tolerance_s``; the rest are returned
    as unpaired (measurements with no partner in time)."""
    ta, tb = np.asarray(t_ab, dtype=float).reshape(-1), np.asarray(t_ba, dtype=float).reshape(-1)
    if tolerance_s < 0 or not math.isfinite(tolerance_s):
        raise InputError(f"pairing tolerance must be finite and >= 0, got {tolerance_s}")
    if not (np.all(np.isfinite(ta)) and np.all(np.isfinite(tb))):
        raise InputError("measurement times must be finite")
    cand: list[tuple[float, int, int]] = []
    if ta.size and tb.size:
        order = np.argsort(tb, kind="stable")
        tbs = tb[order]
        lo = np.searchsorted(tbs, ta - tolerance_s, side="left")
        hi = np.searchsorted(tbs, ta + tolerance_s, side="right")
        for i in range(ta.size):
            for k in range(int(lo[i]), int(hi[i])):
                j = int(order[k])
                cand.append((abs(float(ta[i] - tb[j])), i, j))
    cand.sort()
    used_a: set[int] = set()
    used_b: set[int] = set()
    pairs: list[tuple[int, int, float]] = []
    for dt, i, j in cand:
        if i in used_a or j in used_b:
            continue
        used_a.add(i)
        used_b.add(j)
        pairs.append((i, j, dt))
    pairs.sort(key=lambda p: ta[p[0]])
    return Pairing(
        tuple(pairs),
        tuple(i for i in range(ta.size) if i not in used_a),
        tuple(j for j in range(tb.size) if j not in used_b),
    )


def sighting_point(pose: ArrayLike, r: float, phi: float) -> FloatArray:
    """The observed robot's position in the observer's map frame: x (+) (r cos phi, r sin phi)."""
    p = np.asarray(pose, dtype=float)
    return np.array([p[0] + r * math.cos(p[2] + phi), p[1] + r * math.sin(p[2] + phi)])


def sighting_point_cov(
    pose: ArrayLike, cov: ArrayLike, r: float, phi: float, sigma_r: float, sigma_phi: float
) -> FloatArray:
    """Covariance (2x2) of :func:`sighting_point` from the observer's pose covariance and the measurement noise."""
    p = np.asarray(pose, dtype=float)
    a = p[2] + phi
    ca, sa = math.cos(a), math.sin(a)
    Jx = np.array([[1.0, 0.0, -r * sa], [0.0, 1.0, r * ca]])
    Jz = np.array([[ca, -r * sa], [sa, r * ca]])
    C = Jx @ np.asarray(cov, dtype=float) @ Jx.T + Jz @ np.diag([sigma_r**2, sigma_phi**2]) @ Jz.T
    return 0.5 * (C + C.T)


def one_way_alignment(
    points_a: ArrayLike,
    points_b: ArrayLike,
    covs_a: ArrayLike | None = None,
    covs_b: ArrayLike | None = None,
    min_spread_m: float = 0.5,
) -> AlignmentEstimate:
    """``T_A_B`` from robot positions known in both frames (the same physical point, row by row).

    Each one-way sighting gives such a point: when a sees b, b's position is :func:`sighting_point` in A and b's
    own pose in B (and the other way round). Two or more points that are at least ``min_spread_m`` apart fix
    the transform: closed-form weighted alignment, refined by Gauss-Newton on the Mahalanobis distances when
    covariances are given (covariance from the same information)."""
    A = np.asarray(points_a, dtype=float).reshape(-1, 2)
    B = np.asarray(points_b, dtype=float).reshape(-1, 2)
    if A.shape != B.shape or A.shape[0] == 0:
        raise InputError(f"one_way_alignment needs matching non-empty (N, 2) point sets, got {A.shape}, {B.shape}")
    spread = float(np.max(np.linalg.norm(B - B.mean(axis=0), axis=1))) * 2 if B.shape[0] > 1 else 0.0
    if B.shape[0] < 2 or spread < min_spread_m:
        raise DegenerateGeometryError(
            f"one-way sightings cannot fix the rotation: {B.shape[0]} positions spread over {spread:.2f} m "
            f"(need >= 2 positions and {min_spread_m} m)"
        )
    T0 = rigid_align(B, A)
    if covs_a is None or covs_b is None:
        return AlignmentEstimate.from_matrix(T0)
    T, cov = mahalanobis_solve(B, A, np.asarray(covs_b, dtype=float), np.asarray(covs_a, dtype=float), T0)
    return AlignmentEstimate.from_matrix(T, cov)
