"""The compiled 3D Gauss-Newton loop (registration.compiled.gauss_newton_loop: point-to-plane and GICP) gives the
registrations of the loop in Python over the same compiled kernels (icp._iterate) and those of the NumPy reference;
the K-D tree built in parallel is the serial one to the bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.geometry import se3
from icpslam.registration import Registration, RegistrationConfig, icp, register
from icpslam.registration import compiled as nb
from icpslam.registration.correspondences import TargetModel
from icpslam.registration.icp import METHODS, _fused

FUSED = ("point_to_plane", "gicp")


def _unfused(monkeypatch: pytest.MonkeyPatch, *args, **kwargs) -> Registration:  # type: ignore[no-untyped-def]
    """The same registration with every level's loop in Python (icp._iterate) over the compiled kernels."""
    with monkeypatch.context() as m:
        m.setattr(icp, "_fused", lambda impl, model: False)
        return register(*args, **kwargs)


def _same(a: Registration, b: Registration, tol: float) -> None:
    assert (a.status, a.iterations, a.message, a.n_correspondences) == (b.status, b.iterations, b.message,
                                                                        b.n_correspondences)  # fmt: skip
    assert a.level_iterations == b.level_iterations
    assert np.abs(a.T_target_source - b.T_target_source).max() < tol
    assert a.degenerate_axes == b.degenerate_axes
    assert a.fitness == b.fitness


def _street(rng: np.random.Generator, n: int, length: float = 20.0, walls: bool = True, poles: bool = True):  # type: ignore[no-untyped-def]
    """Ground plane of half-length ``length``, optional walls at y = +-6 m and poles (a street, or a corridor
    without poles: unconstrained along x, or bare ground: unconstrained in x, y and yaw)."""
    g = np.column_stack([rng.uniform(-length, length, n), rng.uniform(-6, 6, n), rng.normal(0, 0.01, n)])
    parts = [g]
    if walls:
        for y in (6.0, -6.0):
            parts.append(np.column_stack([rng.uniform(-length, length, n // 3), np.full(n // 3, y)
                                          + rng.normal(0, 0.01, n // 3), rng.uniform(0, 4, n // 3)]))  # fmt: skip
    if poles:
        k = n // 4
        parts.append(np.column_stack([
            np.repeat([-12.0, -3.0, 4.0, 15.0], k // 4 + 1)[:k] + rng.normal(0, 0.05, k),
            np.repeat([3.0, -4.0, 2.5, -1.0], k // 4 + 1)[:k] + rng.normal(0, 0.05, k),
            rng.uniform(0, 5, k),
        ]))  # fmt: skip
    return np.vstack(parts)


@pytest.mark.data
@pytest.mark.parametrize("method", FUSED)
def test_fused_loop_on_kitti_pairs_equals_the_python_loop_and_numpy(
    shared_data: Path, monkeypatch: pytest.MonkeyPatch, method: str
) -> None:
    from icpslam.experiments import kitti_pairs as kp

    pairs = kp.load_kitti_pairs(1.0, sequences=("01", "05"), frames=4)
    cfg = kp.KittiPairsConfig().registration(method)
    for pyramid in ((), (2.0,)):
        c = cfg.replace(pyramid_voxel_sizes=pyramid)
        for p in pairs:
            one = register(p.source, p.target, config=c)
            assert one.valid
            _same(one, _unfused(monkeypatch, p.source, p.target, config=c), 1e-9)
            two = register(p.source, p.target, config=c.replace(n_threads=2))
            assert np.array_equal(one.T_target_source, two.T_target_source)  # threads: the same bits
            assert (one.iterations, one.message) == (two.iterations, two.message)
            _same(one, register(p.source, p.target, config=c.replace(backend="numpy")), 1e-9)


@pytest.mark.parametrize("method", FUSED)
@pytest.mark.parametrize(
    ("case", "options"),
    [
        ("street", {}),
        ("street", {"kernel": "huber", "kernel_scale": 0.05}),
        ("street", {"kernel": "cauchy", "kernel_scale": 0.05, "max_iterations": 3}),  # max_iterations
        ("street", {"kernel": "tukey", "kernel_scale": 1e-9}),  # every weight 0
        ("corridor", {}),  # degenerate along x
        ("ground", {}),  # degenerate along x, y, yaw
        ("far", {}),  # too few pairs at the first iteration
        ("street", {"min_correspondences": 2500}),  # too few pairs within the distance
    ],
)
def test_fused_loop_stops_as_the_python_loop(
    monkeypatch: pytest.MonkeyPatch, method: str, case: str, options: dict
) -> None:
    rng = np.random.default_rng(3)
    kind = {"corridor": {"poles": False}, "ground": {"walls": False, "poles": False}}.get(case, {})
    target = _street(rng, 1500, **kind)
    T_true = se3.exp(np.array([0.4, -0.2, 0.05, 0.01, -0.01, 0.04]))
    source = (_street(rng, 1500, **kind) - T_true[:3, 3]) @ T_true[:3, :3]
    init = se3.exp(np.array([60.0, 0.0, 0.0, 0.0, 0.0, 0.0])) if case == "far" else np.eye(4)
    cfg = RegistrationConfig(method=method, max_correspondence_distance=1.0, **options)
    assert _fused(METHODS[method](cfg), TargetModel(target, compiled=True)) is False  # no normals yet
    a = register(source, target, init=init, config=cfg)
    _same(a, _unfused(monkeypatch, source, target, init=init, config=cfg), 1e-9)
    _same(a, register(source, target, init=init, config=cfg.replace(backend="numpy")), 1e-9)
    expected = {"corridor": ("x",), "ground": ("x", "y", "yaw")}
    if case in expected:
        assert a.status.value == "degenerate" and a.degenerate_axes == expected[case]
    if case == "far":
        assert a.status.value == "too_few_correspondences" and a.message.startswith("0 pairs within 1 m")
    if options.get("kernel") == "tukey":
        assert a.message == "robust kernel gave every pair weight 0"
    if options.get("max_iterations") == 3:
        assert a.message == "no convergence in 3" and a.iterations == 3


def test_fused_loop_applies_only_where_it_covers_the_config() -> None:
    rng = np.random.default_rng(1)
    P = _street(rng, 300)
    cfg = RegistrationConfig(method="point_to_plane")
    model = TargetModel(P, compiled=True)
    model.normals_at(np.empty(0, dtype=np.intp))
    assert _fused(METHODS["gicp"](cfg.replace(method="gicp")), model)
    assert _fused(METHODS["point_to_plane"](cfg), model)
    for other in (
        cfg.replace(trim_fraction=0.9),
        cfg.replace(reject_duplicates=True),
        cfg.replace(method="point_to_point"),
    ):
        assert not _fused(METHODS[other.method](other), model)
    numpy_model = TargetModel(P, compiled=False)
    numpy_model.normals_at(np.empty(0, dtype=np.intp))
    assert not _fused(METHODS["point_to_plane"](cfg.replace(backend="numpy")), numpy_model)
    flat = TargetModel(P[:, :2].copy(), compiled=True)
    flat.normals_at(np.empty(0, dtype=np.intp))
    assert not _fused(METHODS["point_to_plane"](cfg), flat)


def test_gauss_newton_step_and_pose_delta_equal_numpy() -> None:
    from icpslam.registration.linearize import apply_increment, pose_delta, solve_normal_equations

    rng = np.random.default_rng(8)
    for rank in (6, 5, 3):
        J = rng.normal(size=(40, 6))
        J[:, rank:] = 0.0  # rank-deficient systems: the weak directions are left unchanged
        H, g = J.T @ J, rng.normal(size=6)
        T = se3.exp(rng.normal(0.0, 0.5, 6))
        np.testing.assert_allclose(nb.gauss_newton_step(H, g, T), apply_increment(T, solve_normal_equations(H, g)),
                                   rtol=0, atol=1e-13)  # fmt: skip
        T2 = se3.exp(rng.normal(0.0, 0.1, 6)) @ T
        np.testing.assert_allclose(nb.pose_delta_3d(T2, T), pose_delta(T2, T), rtol=1e-12, atol=1e-15)
    T = np.eye(4)
    assert np.array_equal(nb.gauss_newton_step(np.zeros((6, 6)), np.zeros(6), T), T)  # zero system: no step
