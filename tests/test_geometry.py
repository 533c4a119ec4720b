"""SE(2) / SE(3) algebra and the closed-form rigid alignment."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.geometry import rigid_align, se2, se3

finite = st.floats(-50, 50, allow_nan=False)
angle = st.floats(-np.pi + 1e-6, np.pi - 1e-6, allow_nan=False)
rotvec = st.tuples(*[st.floats(-1.7, 1.7, allow_nan=False)] * 3).filter(lambda w: np.linalg.norm(w) < np.pi - 1e-3)


@given(x=finite, y=finite, th=angle)
def test_se2_roundtrip_and_inverse(x: float, y: float, th: float) -> None:
    T = se2.from_xytheta([x, y, th])
    np.testing.assert_allclose(se2.to_xytheta(T), [x, y, th], atol=1e-12)
    np.testing.assert_allclose(T @ se2.inverse(T), np.eye(3), atol=1e-12)
    np.testing.assert_allclose(se2.exp(se2.log(T)), T, atol=1e-9)


@given(a=st.tuples(finite, finite, angle), b=st.tuples(finite, finite, angle))
def test_se2_pose_composition_matches_matrices(a: tuple, b: tuple) -> None:
    ab = se2.compose_poses(a, b)
    np.testing.assert_allclose(se2.from_xytheta(ab), se2.from_xytheta(a) @ se2.from_xytheta(b), atol=1e-9)
    np.testing.assert_allclose(se2.from_xytheta(se2.relative_pose(a, ab)), se2.from_xytheta(b), atol=1e-8)


def test_se2_batched_and_wrap() -> None:
    poses = np.array([[1, 2, 3.0], [0, 0, -3.0], [5, -1, 0.1]])
    T = se2.from_xytheta(poses)
    assert T.shape == (3, 3, 3)
    np.testing.assert_allclose(se2.to_xytheta(T), poses, atol=1e-12)
    np.testing.assert_allclose(se2.inverse(T) @ T, np.broadcast_to(np.eye(3), (3, 3, 3)), atol=1e-12)
    assert np.all(se2.wrap_angle([np.pi, -np.pi, 3 * np.pi, 7.0]) < np.pi)
    np.testing.assert_allclose(se2.wrap_angle(7.0), 7.0 - 2 * np.pi)


def test_se2_interpolate_takes_short_arc() -> None:
    mid = se2.interpolate([0, 0, np.pi - 0.1], [2, 2, -np.pi + 0.1], 0.5)
    np.testing.assert_allclose(mid[:2], [1, 1])
    assert abs(abs(mid[2]) - np.pi) < 1e-9


def test_se2_adjoint() -> None:
    T = se2.from_xytheta([1.0, -2.0, 0.7])
    xi = np.array([0.3, -0.2, 0.1])
    np.testing.assert_allclose(T @ se2.exp(xi) @ se2.inverse(T), se2.exp(se2.adjoint(T) @ xi), atol=1e-12)


@given(w=rotvec, v=st.tuples(finite, finite, finite))
def test_se3_exp_log_roundtrip(w: tuple, v: tuple) -> None:
    xi = np.array([*v, *w])
    T = se3.exp(xi)
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(se3.log(T), xi, atol=1e-8)
    np.testing.assert_allclose(se3.inverse(T) @ T, np.eye(4), atol=1e-10)


def test_so3_log_near_pi_and_zero() -> None:
    for w in ([np.pi - 1e-9, 0, 0], [0, 1e-12, 0], [0, 0, 0], [0.0, np.pi / np.sqrt(2), np.pi / np.sqrt(2)]):
        R = se3.so3_exp(w)
        np.testing.assert_allclose(se3.so3_exp(se3.so3_log(R)), R, atol=1e-9)


@given(w=rotvec)
def test_quaternion_roundtrip(w: tuple) -> None:
    R = se3.so3_exp(w)
    q = se3.matrix_to_quat(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    np.testing.assert_allclose(se3.quat_to_matrix(q), R, atol=1e-12)


def test_quaternion_batched_and_bad() -> None:
    Rs = se3.so3_exp(np.random.default_rng(1).normal(size=(50, 3)))
    np.testing.assert_allclose(se3.quat_to_matrix(se3.matrix_to_quat(Rs)), Rs, atol=1e-12)
    with pytest.raises(InputError):
        se3.quat_to_matrix([0, 0, 0, 0])


def test_rpy_roundtrip_and_adjoint() -> None:
    R = se3.rpy_to_matrix(0.1, -0.4, 2.0)
    np.testing.assert_allclose(se3.matrix_to_rpy(R), [0.1, -0.4, 2.0], atol=1e-12)
    T = se3.exp([1, 2, 3, 0.1, 0.2, -0.3])
    xi = np.array([0.1, -0.2, 0.3, 0.05, 0.02, -0.01])
    np.testing.assert_allclose(T @ se3.exp(xi) @ se3.inverse(T), se3.exp(se3.adjoint(T) @ xi), atol=1e-12)


def test_se3_interpolate_endpoints() -> None:
    A, B = se3.exp([0, 0, 0, 0, 0, 0.1]), se3.exp([1, 2, 3, 0.3, -0.2, 1.0])
    np.testing.assert_allclose(se3.interpolate(A, B, 0.0), A, atol=1e-12)
    np.testing.assert_allclose(se3.interpolate(A, B, 1.0), B, atol=1e-9)
    q = se3.slerp(se3.matrix_to_quat(A[:3, :3]), se3.matrix_to_quat(B[:3, :3]), 0.5)
    np.testing.assert_allclose(se3.quat_to_matrix(q), se3.interpolate(A, B, 0.5)[:3, :3], atol=1e-9)


@settings(max_examples=50)
@given(seed=st.integers(0, 2**32 - 1), dim=st.sampled_from([2, 3]))
def test_rigid_align_recovers_transform_and_never_reflects(seed: int, dim: int) -> None:
    rng = np.random.default_rng(seed)
    P = rng.normal(size=(20, dim)) * 3
    if dim == 2:
        T = se2.from_xytheta([*rng.normal(size=2), rng.uniform(-np.pi, np.pi)])
        X = se2.transform_points(T, P)
    else:
        T = se3.exp(np.concatenate([rng.normal(size=3), rng.normal(size=3)]))
        X = se3.transform_points(T, P)
    est = rigid_align(P, X, weights=rng.uniform(0.5, 2.0, 20))
    np.testing.assert_allclose(est, T, atol=1e-9)
    # A mirrored target: the best *rotation* is returned, never a reflection.
    mirrored = X * np.r_[-1.0, np.ones(dim - 1)]
    assert np.linalg.det(rigid_align(P, mirrored)[:dim, :dim]) > 0


def test_rigid_align_bad_input() -> None:
    with pytest.raises(InputError):
        rigid_align(np.zeros((5, 2)), np.zeros((5, 3)))
    with pytest.raises(InputError):
        rigid_align(np.full((5, 2), np.nan), np.zeros((5, 2)))
    with pytest.raises(DegenerateGeometryError):
        rigid_align(np.zeros((1, 3)), np.zeros((1, 3)))
    line = np.column_stack([np.arange(5.0), np.zeros(5), np.zeros(5)])
    with pytest.raises(DegenerateGeometryError, match="degenerate"):
        rigid_align(line, line + 1.0)
    # Collinear 2D points still fix the rotation (their direction is known from the pairs).
    line2 = np.column_stack([np.arange(5.0), np.zeros(5)])
    T = se2.from_xytheta([1, 2, 0.5])
    np.testing.assert_allclose(rigid_align(line2, se2.transform_points(T, line2)), T, atol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 1e-8, 1e-6, 1e-4, 0.0199, 0.0201, 0.5, 3.0])
def test_exp_log_accurate_at_small_angles(angle: float) -> None:
    """No precision lost near 0 or at the series switch (at 1e-8 the [w]x v / 2 term was once dropped)."""
    xi3 = np.array([0.0, 0.0, 3.0, 0.0, angle, 0.0])
    T = se3.exp(xi3)
    # w = (0, t, 0), v = (0, 0, 3): the translation is v + B (w x v) + C w x (w x v) = (3 t B, 0, 3 - 3 t^2 C),
    # with B = (1 - cos t) / t^2 = 2 sin^2(t/2) / t^2 and C = (t - sin t) / t^3 (long series: exact here).
    B = 0.5 if angle == 0 else 2 * np.sin(angle / 2) ** 2 / angle**2
    C = sum((-1) ** k * angle ** (2 * k) / math.factorial(2 * k + 3) for k in range(12))
    np.testing.assert_allclose(T[:3, 3], [3 * angle * B, 0.0, 3 - 3 * angle**2 * C], rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(se3.log(T), xi3, rtol=1e-13, atol=1e-15)
    T2 = se2.exp([0.0, 3.0, angle])
    np.testing.assert_allclose(T2[0, 2], -3 * angle * B, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(se2.log(T2), [0.0, 3.0, angle], rtol=1e-13, atol=1e-15)
