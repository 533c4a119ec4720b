"""Continuous-time registration of one sweep (icpslam.registration.continuous): pose and twist together."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.registration import RegistrationConfig, register
from icpslam.registration.continuous import MotionPrior, register_sweep
from icpslam.spatial.deskew import deskew, motion_exp, twist_from_poses

SPAN = 0.1  # s, one sweep


def _world(rng: np.random.Generator) -> np.ndarray:
    """A walled yard: a floor, four walls and a few pillars (every direction constrained)."""
    floor = np.column_stack([rng.uniform(-25, 25, (6000, 2)), np.full(6000, -1.8)])
    walls = []
    for axis, pos in ((0, -20.0), (0, 22.0), (1, -18.0), (1, 16.0)):
        w = np.column_stack([rng.uniform(-25, 25, 2500), rng.uniform(-1.8, 4.0, 2500)])
        walls.append(np.insert(w, axis, pos, axis=1))
    pillars = []
    for cx, cy in ((6.0, 4.0), (-7.0, 5.0), (3.0, -8.0), (-5.0, -6.0), (12.0, -3.0)):
        a, z = rng.uniform(0, 2 * np.pi, 800), rng.uniform(-1.8, 4.0, 800)
        pillars.append(np.column_stack([cx + 0.4 * np.cos(a), cy + 0.4 * np.sin(a), z]))
    return np.vstack([floor, *walls, *pillars])


def _sweep(
    world: np.ndarray, T_b: np.ndarray, xi: np.ndarray, rng: np.random.Generator, n: int = 4000,
    motion: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """``n`` world points measured by a sensor spinning once over SPAN while it moves at the body twist ``xi``
    from ``T_b`` (or by ``motion(t)``, the poses relative to T_b at times t): each point at the time its azimuth
    comes round, in the sensor frame of that instant."""
    pick = world[rng.choice(world.shape[0], n, replace=False)]
    local = se3.transform_points(se3.inverse(T_b), pick)
    t = (np.arctan2(local[:, 1], local[:, 0]) + np.pi) / (2 * np.pi) * SPAN
    T_t = T_b @ (se3.exp(t[:, None] * xi[None, :]) if motion is None else motion(t))
    T_inv = se3.inverse(T_t)
    raw = np.einsum("nij,nj->ni", T_inv[:, :3, :3], pick) + T_inv[:, :3, 3]
    return raw + rng.normal(0.0, 0.01, raw.shape), t


_CT_CONFIG = RegistrationConfig.create(
    method="point_to_plane", max_correspondence_distance=1.5, kernel="geman_mcclure", kernel_scale=0.5,
    max_iterations=30,
)  # fmt: skip
"""The registration settings of the turning sweeps below."""


def _end_error(T_b: np.ndarray, xi: np.ndarray, T_true: np.ndarray, xi_true: np.ndarray) -> float:
    E = se3.inverse(T_true @ se3.exp(SPAN * xi_true)) @ (T_b @ se3.exp(SPAN * xi))
    return float(np.linalg.norm(E[:3, 3]) + 10.0 * se3.rotation_angle(E[:3, :3]))  # m + rad at 10 m


def test_continuous_time_recovers_a_turning_sweep_that_rigid_deskew_bends() -> None:
    """A sensor entering a turn: 8 m/s, yaw rate 60 deg/s, while the motion before the sweep turned at 30 deg/s.
    The rigid registration of the sweep deskewed with that earlier twist (the constant-velocity deskew) ends up
    off; the continuous-time estimate recovers the rate and the end pose."""
    rng = np.random.default_rng(7)
    world = _world(rng)
    xi_true = np.array([8.0, 0.0, 0.0, 0.0, 0.0, math.radians(60.0)])
    xi_before = np.array([8.0, 0.0, 0.0, 0.0, 0.0, math.radians(30.0)])
    T_b = se3.exp(np.array([1.0, -2.0, 0.0, 0.0, 0.0, 0.3]))
    raw, t = _sweep(world, T_b, xi_true, rng)
    init = T_b @ se3.exp(np.array([0.15, -0.1, 0.02, 0.0, 0.0, 0.01]))
    cfg = _CT_CONFIG

    rigid = register(deskew(raw, t, xi_before, reference="stamp"), world, init=init, config=cfg)
    rigid_error = _end_error(rigid.T_target_source, xi_before, T_b, xi_true)

    # The previous frame: one sweep earlier, at the earlier twist.
    prior = MotionPrior.from_acceleration(
        T_b @ se3.exp(-SPAN * xi_before), SPAN, SPAN, acceleration=1.0, angular_acceleration=math.radians(200.0)
    )
    ct = register_sweep(raw, t, world, init, xi_before, prior, cfg, point_sigma=0.05)
    ct_error = _end_error(ct.registration.T_target_source, ct.twist, T_b, xi_true)

    assert ct.registration.valid
    assert rigid_error > 0.3  # the bent sweep: the constant-velocity deskew is visibly wrong here
    assert ct_error < 0.25 * rigid_error, (ct_error, rigid_error)
    assert abs(math.degrees(ct.twist[5]) - 60.0) < 3.0, np.degrees(ct.twist[3:])
    E = se3.inverse(T_b) @ ct.registration.T_target_source
    assert np.linalg.norm(E[:3, 3]) < 0.05 and math.degrees(se3.rotation_angle(E[:3, :3])) < 0.2
    # The points come back deskewed with the estimated twist.
    np.testing.assert_allclose(ct.points, deskew(raw, t, ct.twist, reference="stamp"))


def test_a_rate_that_changes_within_the_sweep_is_followed_from_the_previous_twist() -> None:
    """A sensor swinging back: its yaw rate falls linearly from the previous sweep's +45 deg/s (at that sweep's
    middle, one sweep earlier) through +15 deg/s at this sweep's middle, at 8 m/s. One constant twist over the sweep
    leaves it bent; with ``previous_twist`` the twist changes linearly between the two and the sweep comes out
    straight: the pose and the rate are closer to the truth."""
    rng = np.random.default_rng(11)
    world = _world(rng)
    xi_prev = np.array([8.0, 0.0, 0.0, 0.0, 0.0, math.radians(45.0)])
    xi_true = np.array([8.0, 0.0, 0.0, 0.0, 0.0, math.radians(15.0)])
    t_c = SPAN / 2
    alpha = (xi_true - xi_prev) / SPAN
    T_b = se3.exp(np.array([1.0, -2.0, 0.0, 0.0, 0.0, 0.3]))
    raw, t = _sweep(
        world, T_b, xi_true, rng,
        motion=lambda t: se3.exp(t[:, None] * xi_true[None, :] + (0.5 * t**2 - t_c * t)[:, None] * alpha[None, :]),
    )  # fmt: skip
    cfg = _CT_CONFIG
    init = T_b @ se3.exp(np.array([0.1, -0.05, 0.0, 0.0, 0.0, 0.01]))
    T_previous = T_b @ se3.exp(-SPAN * 0.5 * (xi_prev + xi_true))
    prior = MotionPrior.from_acceleration(T_previous, SPAN, SPAN, 1.0, math.radians(400.0))
    errors = {}
    for name, previous in (("constant", None), ("rate", xi_prev)):
        ct = register_sweep(raw, t, world, init, xi_prev, prior, cfg, point_sigma=0.05, previous_twist=previous)
        assert ct.registration.valid and (ct.rate is None) == (previous is None)
        E = se3.inverse(T_b) @ ct.registration.T_target_source
        errors[name] = (float(np.linalg.norm(E[:3, 3])), math.degrees(se3.rotation_angle(E[:3, :3])))
        if previous is not None:
            assert abs(math.degrees(ct.twist[5]) - 15.0) < 2.0, np.degrees(ct.twist[3:])
            np.testing.assert_allclose(ct.rate[0], (ct.twist - xi_prev) / SPAN)
    assert errors["rate"][0] < 0.5 * errors["constant"][0], errors
    assert errors["rate"][1] < 0.5 * errors["constant"][1], errors
    assert errors["rate"][0] < 0.02 and errors["rate"][1] < 0.1, errors


def test_a_sensor_swinging_on_a_straight_line_is_registered_under_the_decoupled_model() -> None:
    """A sensor carried straight on at 6 m/s while it swings at 60 deg/s, as it did over the gap before (the
    previous pose 0.1 s back on the same line). The screw model ties the twist to a helix, whose velocity turns
    with the sensor: it deskews the sweep and ties it to the previous pose wrongly. The decoupled model holds the
    velocity in the world and comes out closer, in pose and in the sweep's velocity."""
    rng = np.random.default_rng(5)
    world = _world(rng)
    v_world = np.array([6.0, 0.0, 0.0])
    w = np.array([0.0, 0.0, math.radians(60.0)])
    T_b = se3.from_rt(se3.so3_exp(np.array([0.0, 0.0, 0.3])), np.array([1.0, -2.0, 0.0]))
    T_previous = se3.from_rt(T_b[:3, :3] @ se3.so3_exp(-SPAN * w), T_b[:3, 3] - SPAN * v_world)
    xi_true = np.concatenate([T_b[:3, :3].T @ v_world, w])  # the velocity in the frame at the stamp
    raw, t = _sweep(world, T_b, xi_true, rng, motion=lambda t: motion_exp(t[:, None] * xi_true[None, :], "decoupled"))
    cfg = _CT_CONFIG
    init = T_b @ se3.exp(np.array([0.1, -0.05, 0.0, 0.0, 0.0, 0.01]))
    errors = {}
    for model in ("screw", "decoupled"):
        guess = twist_from_poses(T_previous, T_b, SPAN, model)
        prior = MotionPrior.from_acceleration(T_previous, SPAN, SPAN, 0.5, math.radians(200.0), model=model)
        ct = register_sweep(raw, t, world, init, guess, prior, cfg, point_sigma=0.05)
        assert ct.registration.valid
        E = se3.inverse(T_b) @ ct.registration.T_target_source
        errors[model] = (float(np.linalg.norm(E[:3, 3])), float(np.linalg.norm(ct.twist[:3] - xi_true[:3])))
    assert errors["decoupled"][0] < 0.01 and errors["decoupled"][1] < 0.1, errors
    assert errors["decoupled"][0] < 0.5 * errors["screw"][0], errors
    assert errors["decoupled"][1] < 0.5 * errors["screw"][1], errors


def test_the_prior_holds_the_twist_where_the_sweep_says_nothing() -> None:
    """On a flat floor alone the points fix height, roll and pitch (and their rates), but neither x, y, yaw nor
    the speed and the yaw rate: there the estimate keeps the constant-velocity relation of the prior (the twist
    is the motion from the previous pose to this one over its gap), the rates the floor fixes come out true."""
    rng = np.random.default_rng(3)
    floor = np.column_stack([rng.uniform(-25, 25, (20000, 2)), np.full(20000, -1.8)])
    xi = np.array([5.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    raw, t = _sweep(floor, np.eye(4), xi, rng, n=3000)
    cfg = RegistrationConfig.create(method="point_to_plane", max_correspondence_distance=1.0, max_iterations=20)
    T_previous = se3.exp(-0.1 * xi)
    prior = MotionPrior.from_acceleration(T_previous, 0.1, SPAN, 1.0, math.radians(100.0))
    ct = register_sweep(raw, t, floor, np.eye(4), np.zeros(6), prior, cfg, point_sigma=0.05)
    implied = se3.log(se3.inverse(T_previous) @ ct.registration.T_target_source) / 0.1
    np.testing.assert_allclose(ct.twist[[0, 1, 5]], implied[[0, 1, 5]], atol=0.02)
    np.testing.assert_allclose(ct.twist[[2, 3, 4]], 0.0, atol=0.02)
    assert abs(ct.registration.T_target_source[2, 3]) < 0.02


def test_bad_sweep_input_is_refused() -> None:
    P = np.zeros((10, 3))
    prior = MotionPrior.from_acceleration(np.eye(4), 0.1, SPAN, 1.0, 1.0)
    cfg = RegistrationConfig()
    with pytest.raises(InputError, match="times"):
        register_sweep(P, np.zeros(9), P, np.eye(4), np.zeros(6), prior, cfg, 0.1)
    with pytest.raises(InputError, match="must be > 0"):
        register_sweep(P, np.zeros(10), P, np.eye(4), np.zeros(6), prior, cfg, 0.0)
    with pytest.raises(InputError, match="previous_twist"):
        register_sweep(P, np.zeros(10), P, np.eye(4), np.zeros(6), prior, cfg, 0.1, previous_twist=np.zeros(5))
    with pytest.raises(InputError, match="previous_twist"):
        register_sweep(P, np.zeros(10), P, np.eye(4), np.zeros(6), prior, cfg, 0.1, previous_twist=np.full(6, np.nan))
    with pytest.raises(InputError, match="motion model"):
        deskew(P, np.zeros(10), np.zeros(6), model="spline")  # type: ignore[arg-type]
