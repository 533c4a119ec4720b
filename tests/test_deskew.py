"""Motion compensation: exact under a constant twist, and removing the simulator's sweep distortion."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.datasets.lidar import LidarScan
from icpslam.errors import InputError
from icpslam.geometry import se3
from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset
from icpslam.spatial.deskew import (
    azimuth_times,
    convert_twist,
    deskew,
    deskew_scan,
    motion_exp,
    reference_time,
    twist_from_poses,
)


def _constant_twist_sweep(rng: np.random.Generator, xi: np.ndarray, n: int = 3000) -> tuple[np.ndarray, ...]:
    """World points seen by a sensor moving at body twist xi from the identity: raw points and true times."""
    t = np.sort(rng.uniform(0.0, 0.1, n))
    world = rng.uniform(-40, 40, (n, 3))
    T = se3.exp(t[:, None] * xi[None, :])  # T_world_sensor(t), starting at the identity
    Tinv = se3.inverse(T)
    raw = np.einsum("nij,nj->ni", Tinv[:, :3, :3], world) + Tinv[:, :3, 3]
    return raw, t, world


def test_deskew_is_exact_under_a_constant_twist(rng: np.random.Generator) -> None:
    xi = np.array([12.0, 0.8, 0.1, 0.02, -0.03, 0.6])  # 12 m/s forward, turning at 34 deg/s
    raw, t, world = _constant_twist_sweep(rng, xi)
    out = deskew(raw, t, xi, reference=0.0, max_poses=10**6)
    np.testing.assert_allclose(out, world, atol=1e-9)
    assert np.linalg.norm(raw - world, axis=1).max() > 1.0  # the distortion was large


def test_deskew_with_a_rate_is_exact_for_a_turn_whose_rate_changes(rng: np.random.Generator) -> None:
    """A sensor turning about a fixed axis at a yaw rate that grows linearly over the sweep (30 -> 90 deg/s): its
    pose at t is exp of the integrated rate, which ``rate`` (alpha, t_c) gives exactly; one constant twist (the
    sweep's mean rate) leaves the points bent."""
    t = np.sort(rng.uniform(0.0, 0.1, 3000))
    t_c = 0.05
    xi = np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.radians(60.0)])  # the rate at the sweep's middle
    alpha = np.array([0.0, 0.0, 0.0, 0.0, 0.0, np.radians(600.0)])  # per second^2
    world = rng.uniform(-40, 40, (t.size, 3))
    T = se3.exp(t[:, None] * xi[None, :] + (0.5 * t**2 - t_c * t)[:, None] * alpha[None, :])
    Tinv = se3.inverse(T)
    raw = np.einsum("nij,nj->ni", Tinv[:, :3, :3], world) + Tinv[:, :3, 3]
    out = deskew(raw, t, xi, reference=0.0, max_poses=10**6, rate=(alpha, t_c))
    np.testing.assert_allclose(out, world, atol=1e-9)
    bent = deskew(raw, t, xi, reference=0.0, max_poses=10**6)
    assert np.linalg.norm(bent - world, axis=1).max() > 0.05
    with pytest.raises(InputError, match="rate"):
        deskew(raw, t, xi, rate=(np.zeros(5), t_c))
    # A zero rate is the constant twist, to the bit.
    np.testing.assert_array_equal(
        deskew(raw, t, xi, reference="stamp", rate=(np.zeros(6), t_c)), deskew(raw, t, xi, reference="stamp")
    )


def test_the_decoupled_model_is_exact_for_a_sensor_that_turns_on_a_straight_line(rng: np.random.Generator) -> None:
    """A sensor carried straight ahead at 6 m/s (world frame) while it yaws at 60 deg/s: under ``"decoupled"`` its
    pose at t is (Exp(t omega), t v) and the deskew is exact; the screw model with the same twist puts the sensor
    on an arc (the velocity turning with it) and leaves centimetres. ``twist_from_poses`` gives back that twist
    from the end poses under either model, and the decoupled poses' translation is the straight line's."""
    t = np.sort(rng.uniform(0.0, 0.1, 3000))
    xi = np.array([6.0, 0.0, 0.0, 0.0, 0.0, np.radians(60.0)])
    world = rng.uniform(-40, 40, (t.size, 3))
    T = motion_exp(t[:, None] * xi[None, :], "decoupled")
    np.testing.assert_allclose(T[:, :3, 3], t[:, None] * xi[None, :3])
    Tinv = se3.inverse(T)
    raw = np.einsum("nij,nj->ni", Tinv[:, :3, :3], world) + Tinv[:, :3, 3]
    out = deskew(raw, t, xi, reference=0.0, max_poses=10**6, model="decoupled")
    np.testing.assert_allclose(out, world, atol=1e-9)
    screw = deskew(raw, t, xi, reference=0.0, max_poses=10**6)
    assert np.linalg.norm(screw - world, axis=1).max() > 0.02
    T0, T1 = np.eye(4), motion_exp(0.1 * xi, "decoupled")
    np.testing.assert_allclose(twist_from_poses(T0, T1, 0.1, "decoupled"), [6.0 * np.cos(np.radians(6.0)),
                               -6.0 * np.sin(np.radians(6.0)), 0, 0, 0, np.radians(60.0)], atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(twist_from_poses(T0, se3.exp(0.1 * xi), 0.1), xi, atol=1e-12)
    with pytest.raises(InputError, match="motion model"):
        twist_from_poses(T0, T1, 0.1, "spline")  # type: ignore[arg-type]


def test_a_twist_carried_into_the_other_motion_model_ends_at_the_same_pose(rng: np.random.Generator) -> None:
    """``convert_twist``: the twist under the other model reaches, over the span, the pose the given one reaches
    (both directions, and back to the same numbers); unchanged under the same model; the two paths differ in
    between (a helix against a straight line), and its numbers differ from the given twist's."""
    for _ in range(20):
        xi = rng.normal(size=6) * np.array([6, 1, 0.2, 0.05, 0.05, 1.0])
        for a, b in (("screw", "decoupled"), ("decoupled", "screw")):
            out = convert_twist(xi, 0.1, a, b)  # type: ignore[arg-type]
            np.testing.assert_allclose(motion_exp(0.1 * out, b), motion_exp(0.1 * xi, a), atol=1e-12)  # type: ignore[arg-type]
            np.testing.assert_allclose(convert_twist(out, 0.1, b, a), xi, atol=1e-9)  # type: ignore[arg-type]
            assert np.linalg.norm(out[:3] - xi[:3]) > 1e-3
        np.testing.assert_array_equal(convert_twist(xi, 0.1, "screw", "screw"), xi)
    xi = np.array([6.0, 0.0, 0.0, 0.0, 0.0, np.radians(60.0)])
    mid_screw = motion_exp(0.05 * xi, "screw")[:3, 3]
    mid_line = motion_exp(0.05 * convert_twist(xi, 0.1, "screw", "decoupled"), "decoupled")[:3, 3]
    assert np.linalg.norm(mid_screw - mid_line) > 1e-3
    with pytest.raises(InputError, match="span"):
        convert_twist(xi, 0.0, "screw", "decoupled")
    for a, b in (("screw", "spline"), ("spline", "screw"), ("spline", "spline")):
        with pytest.raises(InputError, match="motion model 'spline'"):
            convert_twist(xi, 0.1, a, b)  # type: ignore[arg-type]


def test_reference_times_and_frames(rng: np.random.Generator) -> None:
    xi = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.3])
    raw, t, world = _constant_twist_sweep(rng, xi)
    assert reference_time(t, "start") == t.min() and reference_time(t, "end") == t.max()
    assert reference_time(t, "middle") == pytest.approx(0.5 * (t.min() + t.max()))
    assert reference_time(t, "stamp") == 0.0 and reference_time(t, 0.03) == 0.03
    for ref in ("start", "middle", "end"):
        t_ref = reference_time(t, ref)  # type: ignore[arg-type]
        out = deskew(raw, t, xi, ref, max_poses=10**6)  # type: ignore[arg-type]
        # In the frame at t_ref: world = T(t_ref) p_ref
        np.testing.assert_allclose(se3.transform_points(se3.exp(t_ref * xi), out), world, atol=1e-9)
    with pytest.raises(InputError):
        reference_time(t, "later")  # type: ignore[arg-type]


def test_time_binning_error_bound(rng: np.random.Generator) -> None:
    xi = np.array([10.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    raw, t, world = _constant_twist_sweep(rng, xi, 20000)
    out = deskew(raw, t, xi, reference=0.0, max_poses=256)
    width = (t.max() - t.min()) / 256
    r_max = np.linalg.norm(raw, axis=1).max()
    bound = 0.5 * width * (10.0 + 0.2 * r_max) + 1e-9
    assert np.linalg.norm(out - world, axis=1).max() <= bound


def test_twist_from_poses_inverts_the_exponential(rng: np.random.Generator) -> None:
    xi = rng.normal(size=6) * np.array([5, 1, 0.2, 0.05, 0.05, 0.5])
    T0 = se3.exp(rng.normal(size=6))
    T1 = T0 @ se3.exp(0.1 * xi)
    np.testing.assert_allclose(twist_from_poses(T0, T1, 0.1), xi, atol=1e-9)
    with pytest.raises(InputError):
        twist_from_poses(T0, T1, 0.0)


def test_deskew_scan_without_times_refuses(rng: np.random.Generator) -> None:
    scan = LidarScan(points=rng.normal(size=(10, 3)), stamp=1.0, source="velodyne/000000.bin")
    with pytest.raises(InputError, match=r"000000.bin.*no per-point times.*cannot be deskewed"):
        deskew_scan(scan, np.zeros(6))
    with pytest.raises(InputError, match=r"twist"):
        deskew(scan.points, np.zeros(10), np.zeros(5))
    with pytest.raises(InputError, match=r"times"):
        deskew(scan.points, np.zeros(9), np.zeros(6))


@pytest.mark.parametrize("preset", ["urban", "sparse"])
def test_deskew_removes_the_simulated_sweep_distortion(preset: str) -> None:
    """At 10 m/s, with the velocity taken from the previous pair of ground-truth poses (the constant-velocity
    model of an odometry front end), the deskewed sweep is within 2 cm of the motion-free one."""
    sensor = sensor_preset("hdl64e", columns=1024)
    sc = make_scenario(WorldConfig(preset=preset, length=1500, speed=10.0, extent=500), sensor, seed=4)  # type: ignore[arg-type]
    sim = sc.simulator()
    checked = 0
    for k in range(5, 600, 23):
        T = sim.ground_truth(range(k - 1, k + 1))
        xi = twist_from_poses(T[0], T[1], sensor.period)
        if np.linalg.norm(xi[:3]) < 9.5:  # slowing down for a street corner: not the 10 m/s case
            continue
        checked += 1
        if checked > 4:
            break
        fr = sim.frame(k)
        raw_err = np.linalg.norm(fr.scan.points - fr.points_undistorted, axis=1)
        scan = deskew_scan(fr.scan, xi, reference="stamp")
        err = np.linalg.norm(scan.points - fr.points_undistorted, axis=1)
        assert raw_err.max() > 0.9  # the raw sweep is distorted by ~v x 0.1 s
        assert err.max() < 0.02, f"frame {k}: deskew residual {err.max():.4f} m"
        assert scan.stamp == fr.scan.stamp
    assert checked >= 4


def test_deskew_scan_moves_stamp_and_pose_to_the_reference() -> None:
    sensor = sensor_preset("vlp16")
    sc = make_scenario(WorldConfig(preset="sparse", length=300, extent=400), sensor, seed=2)
    sim = sc.simulator()
    fr = sim.frame(20)
    T = sim.ground_truth(range(19, 21))
    xi = twist_from_poses(T[0], T[1], sensor.period)
    out = deskew_scan(fr.scan, xi, reference="end")
    assert fr.scan.times is not None and out.times is not None
    assert out.stamp == pytest.approx(fr.scan.stamp + fr.scan.times.max())
    assert out.times.max() == pytest.approx(0.0)
    true_end = sc.trajectory.poses_at(np.array([out.stamp]))[0]
    assert out.T_world_lidar is not None and out.meta["T_world_lidar_extrapolated"]
    assert np.linalg.norm(out.T_world_lidar[:3, 3] - true_end[:3, 3]) < 0.01


def test_azimuth_times_estimate_the_firing_times() -> None:
    sensor = sensor_preset("hdl64e", columns=800)
    sc = make_scenario(WorldConfig(preset="urban", length=300, extent=400), sensor, seed=1)
    fr = sc.simulator().frame(5)
    est = azimuth_times(fr.scan.points, sensor.period, clockwise=True, start_azimuth=np.pi)
    assert fr.scan.times is not None
    err = np.abs(est - fr.scan.times)
    err = np.minimum(err, sensor.period - err)  # the seam behind the vehicle wraps around
    # raw points keep their firing azimuth, so the estimate is right to a fraction of a column
    assert err.max() < 0.51 * sensor.period / sensor.columns


def test_deskew_of_a_pure_translation_and_of_negative_times(rng: np.random.Generator) -> None:
    """No rotation: each point moves by s v; times either side of the reference (a sweep stamped mid-turn)."""
    P = rng.normal(size=(400, 3)) * 20
    t = rng.uniform(-0.05, 0.05, 400)
    v = np.array([8.0, -1.0, 0.3])
    out = deskew(P, t, np.concatenate([v, np.zeros(3)]), reference=0.0, max_poses=10**6)
    np.testing.assert_allclose(out, P + t[:, None] * v, atol=1e-12)
    xi = np.array([8.0, -1.0, 0.3, 0.1, -0.2, 1.5])
    out = deskew(P, t, xi, reference=0.0, max_poses=10**6)
    np.testing.assert_allclose(out, np.einsum("nij,nj->ni", se3.exp(t[:, None] * xi), np.c_[P, np.ones(400)])[:, :3])
