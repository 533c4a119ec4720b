"""The registration core: exact recovery, statuses, robustness options, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se2, se3
from icpslam.registration import RegistrationConfig, Status, register
from icpslam.sim.laser2d import LaserModel, room_world, simulate_scan

METHODS_2D = ["point_to_point", "point_to_line", "point_to_plane", "gicp"]
METHODS_3D = ["point_to_point", "point_to_plane", "gicp"]

# Noise-free scan of the simulated room, in beam order (so PLICP can use the ordered-target search).
_LASER_EXACT = LaserModel(range_noise_std=0.0, range_max=12.0, angle_increment=np.deg2rad(0.5), beams=361)
ROOM_SCAN = simulate_scan(room_world(), [3.6, 2.8, 0.3], _LASER_EXACT).points()


def _box_scene(rng: np.random.Generator, n: int = 2400) -> np.ndarray:
    """Points on the six faces of a 6 m box plus a pillar: constrains all 6 DOF."""
    pts = []
    for ax in range(3):
        for v in (-3.0, 3.0):
            p = rng.uniform(-3, 3, (n // 8, 3))
            p[:, ax] = v
            pts.append(p)
    ang = rng.uniform(0, 2 * np.pi, n // 4)
    pts.append(np.column_stack([1.0 + 0.3 * np.cos(ang), -0.5 + 0.3 * np.sin(ang), rng.uniform(-3, 3, n // 4)]))
    return np.vstack(pts)


@settings(max_examples=15, deadline=None)
@given(
    x=st.floats(-0.3, 0.3),
    y=st.floats(-0.3, 0.3),
    th=st.floats(-0.15, 0.15),
    method=st.sampled_from(METHODS_2D),
)
def test_recovers_random_se2_exactly(x: float, y: float, th: float, method: str) -> None:
    T_true = se2.from_xytheta([x, y, th])  # T_target_source
    target = ROOM_SCAN
    source = se2.transform_points(se2.inverse(T_true), target)
    cfg = RegistrationConfig(
        max_correspondence_distance=1.0,
        ordered_target=True,
        max_iterations=200,
        translation_tolerance=1e-10,
        rotation_tolerance=1e-10,
    )
    res = register(source, target, method=method, config=cfg)  # type: ignore[arg-type]
    assert res.status is Status.CONVERGED, res.message
    assert np.abs(res.T_target_source - T_true).max() < 1e-9
    assert np.linalg.det(res.T_target_source[:2, :2]) > 0
    assert res.fitness == 1.0 and res.inlier_rmse < 1e-9


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31), method=st.sampled_from(METHODS_3D))
def test_recovers_random_se3_exactly(seed: int, method: str) -> None:
    rng = np.random.default_rng(seed)
    xi = np.concatenate([rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.12, 0.12, 3)])
    T_true = se3.exp(xi)
    target = _box_scene(rng)
    source = se3.transform_points(se3.inverse(T_true), target)
    cfg = RegistrationConfig(
        max_correspondence_distance=1.5,
        max_iterations=200,
        translation_tolerance=1e-10,
        rotation_tolerance=1e-10,
    )
    res = register(source, target, method=method, config=cfg)  # type: ignore[arg-type]
    assert res.status is Status.CONVERGED, res.message
    assert np.abs(res.T_target_source - T_true).max() < 1e-9
    assert np.linalg.det(res.T_target_source[:3, :3]) > 0


def test_init_is_used_and_returned_frame_convention() -> None:
    T_true = se2.from_xytheta([2.0, -1.0, 1.0])  # far outside the basin from identity
    source = se2.transform_points(se2.inverse(T_true), ROOM_SCAN)
    init = se2.from_xytheta([1.9, -1.05, 0.95])
    res = register(source, ROOM_SCAN, method="point_to_line", init=init, config=RegistrationConfig(ordered_target=True))
    assert res.valid
    np.testing.assert_allclose(res.T_target_source, T_true, atol=1e-9)


def test_plicp_needs_fewer_iterations_than_point_to_point() -> None:
    """Censi 2008: point-to-line converges in far fewer iterations on structured scans."""
    rng = np.random.default_rng(7)
    laser = LaserModel(range_noise_std=0.01, range_max=10.0)
    its: dict[str, list[int]] = {"point_to_point": [], "point_to_line": []}
    for _ in range(10):
        pose_ref = np.array([3.5, 3.0, 0.0]) + rng.uniform(-0.5, 0.5, 3) * [1, 1, 0.5]
        pose_cur = pose_ref + rng.uniform(-0.15, 0.15, 3)
        ref = simulate_scan(room_world(), pose_ref, laser, rng).points()
        cur = simulate_scan(room_world(), pose_cur, laser, rng).points()
        for m in its:
            r = register(
                cur,
                ref,
                method=m,  # type: ignore[arg-type]
                config=RegistrationConfig(ordered_target=True, max_correspondence_distance=0.5),
            )
            assert r.converged
            its[m].append(r.iterations)
    assert np.mean(its["point_to_line"]) < 0.6 * np.mean(its["point_to_point"]), its


def test_status_max_iterations_and_too_few() -> None:
    T_true = se2.from_xytheta([0.3, 0.2, 0.1])
    source = se2.transform_points(se2.inverse(T_true), ROOM_SCAN)
    res = register(source, ROOM_SCAN, config=RegistrationConfig(max_iterations=1))
    assert res.status is Status.MAX_ITERATIONS and not res.converged and not res.valid
    far = source + 100.0
    res = register(far, ROOM_SCAN, config=RegistrationConfig(max_correspondence_distance=0.5))
    assert res.status is Status.TOO_FEW_CORRESPONDENCES and not res.valid
    np.testing.assert_array_equal(res.T_target_source, np.eye(3))  # the first guess, untouched
    one = register(ROOM_SCAN[:1], ROOM_SCAN)
    assert one.status is Status.TOO_FEW_CORRESPONDENCES


def test_collinear_points_are_degenerate_not_confident() -> None:
    x = np.linspace(0, 10, 200)
    line = np.column_stack([x, 0.5 * x])
    shifted = line + [0.05, 0.025]  # a slide along the line: unobservable
    for method in METHODS_2D:
        res = register(
            shifted,
            line,
            method=method,  # type: ignore[arg-type]
            config=RegistrationConfig(ordered_target=True),
        )
        assert res.status in (Status.DEGENERATE, Status.TOO_FEW_CORRESPONDENCES), (method, res.status)
        assert not res.valid
    line3 = np.column_stack([x, 0 * x, 0 * x])
    res = register(line3 + [0.1, 0, 0], line3, method="point_to_point")
    assert not res.valid and res.status is Status.DEGENERATE


@pytest.mark.parametrize(
    ("source", "target", "match"),
    [
        (np.zeros((0, 2)), ROOM_SCAN, "empty"),
        (np.full((10, 2), np.nan), ROOM_SCAN, "NaN or inf"),
        (np.vstack([ROOM_SCAN[:-1], [np.inf, 0]]), ROOM_SCAN, "NaN or inf"),
        (np.zeros((10, 3)), ROOM_SCAN, "3D but target is 2D"),
        (np.zeros((10, 4)), ROOM_SCAN, r"\(N, 2\) or \(N, 3\)"),
        ("not numbers", ROOM_SCAN, "numeric"),
    ],
)
def test_bad_input_raises_input_error(source: object, target: object, match: str) -> None:
    with pytest.raises(InputError, match=match):
        register(source, target)  # type: ignore[arg-type]


def test_bad_method_init_and_config() -> None:
    with pytest.raises(InputError, match="2D"):
        register(np.zeros((10, 3)), np.zeros((10, 3)), method="point_to_line")
    with pytest.raises(InputError, match="3x3"):
        register(ROOM_SCAN, ROOM_SCAN, init=np.eye(4))
    with pytest.raises(InputError, match="rotation"):
        register(ROOM_SCAN, ROOM_SCAN, init=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ConfigError, match="max_correspondence_distance"):
        RegistrationConfig.create(max_correspondence_distance=-1)
    with pytest.raises(ConfigError):
        RegistrationConfig.create(method="nope")
    with pytest.raises(ConfigError, match="censi"):
        register(ROOM_SCAN, ROOM_SCAN, config=RegistrationConfig(covariance="censi"))


@pytest.mark.parametrize(
    ("R", "ok"),
    [
        (np.eye(3), True),
        (np.diag([1.0, 1.0, 1.000004]), True),  # R R^T within allclose's 1e-6 + 1e-5 of I
        (np.diag([1.0, 1.0, 1.00002]), False),  # not orthonormal
        (np.diag([1.0, 1.0, -1.0]), False),  # a reflection: det -1
        (np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), False),  # a row swap: det -1
        (np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), True),  # 90 deg of yaw
    ],
)
def test_3d_init_must_be_a_proper_rotation(R: np.ndarray, ok: bool) -> None:
    cloud = np.random.default_rng(0).normal(size=(50, 3))
    init = np.eye(4)
    init[:3, :3] = R
    if ok:
        assert register(cloud, cloud, init=init, method="point_to_point").T_target_source.shape == (4, 4)
    else:
        with pytest.raises(InputError, match="proper rotation"):
            register(cloud, cloud, init=init, method="point_to_point")


def _with_outliers(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    T_true = se2.from_xytheta([0.1, -0.05, 0.03])
    source = se2.transform_points(se2.inverse(T_true), ROOM_SCAN)
    source = source + rng.normal(0, 0.005, source.shape)
    idx = rng.choice(len(source), 40, replace=False)
    source[idx] += rng.uniform(-0.4, 0.4, (40, 2))  # gross outliers within the correspondence gate
    return source, ROOM_SCAN, T_true


@pytest.mark.parametrize(
    "option",
    [
        {"kernel": "huber"},
        {"kernel": "cauchy"},
        {"kernel": "geman_mcclure"},
        {"kernel": "tukey", "kernel_scale": 0.05},
        {"trim_fraction": 0.75},
        {"reject_duplicates": True},
    ],
)
def test_robust_options_reduce_outlier_error(option: dict, rng: np.random.Generator) -> None:
    source, target, T_true = _with_outliers(rng)
    # A tracking-like first guess (2 cm, 0.6 deg off): redescending kernels (Tukey) need one.
    init = T_true @ se2.from_xytheta([0.02, -0.01, 0.01])
    base = RegistrationConfig(
        method="point_to_line", ordered_target=True, max_correspondence_distance=0.5, kernel_scale=0.02
    )
    plain = register(source, target, init=init, config=base)
    robust = register(source, target, init=init, config=base.replace(**option))
    err_plain = np.abs(se2.to_xytheta(se2.inverse(T_true) @ plain.T_target_source)).max()
    err_robust = np.abs(se2.to_xytheta(se2.inverse(T_true) @ robust.T_target_source)).max()
    assert robust.converged
    assert err_robust < err_plain


def test_pyramid_widens_the_basin(rng: np.random.Generator) -> None:
    target = _box_scene(rng, 4000)
    T_true = se3.exp([2.0, -1.0, 0.5, 0.0, 0.0, 0.3])
    source = se3.transform_points(se3.inverse(T_true), target)
    cfg = RegistrationConfig(method="point_to_plane", max_correspondence_distance=0.3, max_iterations=100)
    single = register(source, target, config=cfg)
    multi = register(source, target, config=cfg.replace(pyramid_voxel_sizes=(2.0, 1.0, 0.5)))
    assert np.abs(multi.T_target_source - T_true).max() < 1e-9
    assert np.abs(single.T_target_source - T_true).max() > 0.1
    assert len(multi.level_iterations) == 4


def test_config_yaml_roundtrip_and_reference(tmp_path) -> None:  # type: ignore[no-untyped-def]
    cfg = RegistrationConfig(method="gicp", pyramid_voxel_sizes=(1.0, 0.5), kernel="huber")
    path = tmp_path / "config.yaml"
    path.write_text(cfg.to_yaml())
    assert RegistrationConfig.from_yaml(path) == cfg
    assert "derived" in cfg.to_dict() and len(cfg.to_dict()["derived"]["levels"]) == 3
    rows = {r["name"]: r for r in RegistrationConfig.reference_table()}
    assert rows["max_correspondence_distance"]["unit"] == "m"
    assert all(r["description"] for r in rows.values())
