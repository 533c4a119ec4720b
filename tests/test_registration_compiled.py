"""The compiled (numba) registration core against the NumPy / SciPy reference, and its thread invariance."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se3
from icpslam.geometry.se2 import from_xytheta
from icpslam.registration import RegistrationConfig, register
from icpslam.registration import compiled as nb
from icpslam.spatial.fastkd import MIN_PARALLEL_ROWS, FastKDTree, normals_at
from icpslam.spatial.kdtree import KDTree
from icpslam.spatial.normals import estimate_covariances


def _room_scan(rng: np.random.Generator, n: int = 360, noise: float = 0.005) -> np.ndarray:
    """An ordered 2D scan of a 10 x 6 m room from inside (consecutive beams), with range noise."""
    ang = np.linspace(-np.pi, np.pi, n, endpoint=False)
    d = np.column_stack([np.cos(ang), np.sin(ang)])
    with np.errstate(divide="ignore"):
        t = np.minimum(np.abs(5.0 / d[:, 0]), np.abs(3.0 / d[:, 1]))
    return d * (t + rng.normal(scale=noise, size=n))[:, None] + np.array([0.3, -0.2])


def _street(rng: np.random.Generator, n: int = 3000) -> np.ndarray:
    """A 3D street-like cloud: ground plane, two walls, a few poles (enough structure for every axis)."""
    g = np.column_stack([rng.uniform(-20, 20, n // 2), rng.uniform(-6, 6, n // 2), rng.normal(0, 0.01, n // 2)])
    w = n // 6
    left = np.column_stack([rng.uniform(-20, 20, w), np.full(w, 6.0) + rng.normal(0, 0.01, w), rng.uniform(0, 4, w)])
    right = np.column_stack([rng.uniform(-20, 20, w), np.full(w, -6.0) + rng.normal(0, 0.01, w), rng.uniform(0, 4, w)])
    k = n - n // 2 - 2 * w
    poles = np.column_stack([
        np.repeat([-12.0, -3.0, 4.0, 15.0], k // 4 + 1)[:k] + rng.normal(0, 0.05, k),
        np.repeat([3.0, -4.0, 2.5, -1.0], k // 4 + 1)[:k] + rng.normal(0, 0.05, k),
        rng.uniform(0, 5, k),
    ])  # fmt: skip
    return np.vstack([g, left, right, poles])


def _both(source: np.ndarray, target: np.ndarray, init: np.ndarray, cfg: RegistrationConfig):  # type: ignore[no-untyped-def]
    ref = register(source, target, init=init, config=cfg.replace(backend="numpy"))
    fast = register(source, target, init=init, config=cfg.replace(backend="numba", n_threads=1))
    return ref, fast


def _same(ref, fast, tol: float = 1e-9) -> None:  # type: ignore[no-untyped-def]
    assert fast.status == ref.status
    assert fast.iterations == ref.iterations
    assert fast.n_correspondences == ref.n_correspondences
    assert np.abs(fast.T_target_source - ref.T_target_source).max() < tol
    assert fast.degenerate_axes == ref.degenerate_axes
    assert np.allclose(fast.hessian_eigenvalues, ref.hessian_eigenvalues, rtol=0, atol=1e-9)
    if ref.covariance is None:
        assert fast.covariance is None
    else:
        assert np.allclose(fast.covariance, ref.covariance, rtol=1e-6, atol=1e-15)


# --------------------------------------------------------------------------------------------------- the tree


@pytest.mark.parametrize("D, n", [(2, 361), (3, 5000)])
def test_fast_tree_answers_as_scipy(D: int, n: int) -> None:
    rng = np.random.default_rng(D)
    P = rng.uniform(-10, 10, size=(n, D))
    Q = np.vstack([P[:50] + rng.normal(scale=0.2, size=(50, D)), rng.uniform(-12, 12, size=(300, D))])
    fast, ref = FastKDTree(P), KDTree(P)
    for k, bound in ((1, np.inf), (2, 0.5), (10, np.inf), (3, 1.0)):
        d1, i1 = fast.query(Q, k=k, distance_upper_bound=bound)
        d2, i2 = ref.query(Q, k=k, distance_upper_bound=bound)
        assert np.array_equal(i1, i2)
        assert np.array_equal(np.isinf(d1), np.isinf(d2))
        assert np.allclose(d1[np.isfinite(d1)], d2[np.isfinite(d2)], rtol=0, atol=1e-12)
    # A point exactly at the bound is outside (strictly closer, as SciPy).
    d, i = FastKDTree(np.array([[0.0, 0.0], [1.0, 0.0]])).query(np.zeros((1, 2)), k=2, distance_upper_bound=1.0)
    assert i.tolist() == [[0, -1]] and np.isinf(d[0, 1])


def _awkward_clouds(rng: np.random.Generator) -> list[np.ndarray]:
    """Clouds that stress a tree build: tiny ones, all points equal, heavy duplicates, a line, a flat slab."""
    clouds: list[np.ndarray] = []
    for n in (1, 2, 3, 16, 17, 33, 200, 1024, 5000):
        for D in (2, 3):
            clouds.append(rng.normal(size=(n, D)))
            clouds.append(np.full((n, D), 1.5))
            clouds.append(rng.integers(0, 3, size=(n, D)).astype(float))
            line = np.zeros((n, D))
            line[:, 0] = rng.normal(size=n)
            clouds.append(line)
    slab = rng.uniform(-40, 40, (3000, 3))
    slab[:, 2] *= 1e-3
    return [*clouds, slab]


def test_parallel_tree_build_equals_the_serial_one() -> None:
    """The parallel build (subtrees in tasks of their own) gives the serial build's four arrays, bit for bit, on
    awkward clouds and for every depth of its serial top; FastKDTree builds it from MIN_PARALLEL_ROWS points."""
    from icpslam.spatial import fastkd

    rng = np.random.default_rng(21)
    for P in _awkward_clouds(rng):
        for leaf in (1, 4, 16):
            ref = fastkd._build(P, leaf)
            for depth in (1, 2, 5):
                got = fastkd._build_parallel(P, leaf, depth)
                assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(ref, got, strict=True))
    P = _street(rng, 2 * MIN_PARALLEL_ROWS)
    one, two = FastKDTree(P), FastKDTree(P, workers=2)
    assert all(np.array_equal(a, b) for a, b in zip(one.arrays, two.arrays, strict=True))


def test_fast_tree_rejects_bad_input() -> None:
    with pytest.raises(InputError, match="non-empty"):
        FastKDTree(np.zeros((0, 3)))
    with pytest.raises(InputError, match="NaN"):
        FastKDTree(np.array([[0.0, np.nan]]))
    with pytest.raises(InputError, match="query points"):
        FastKDTree(np.zeros((4, 3))).query(np.zeros((2, 2)))
    with pytest.raises(InputError, match="neighbours"):
        FastKDTree(np.zeros((4, 3))).normals(np.arange(4), 5)


@pytest.mark.parametrize("D", [2, 3])
def test_compiled_normals_equal_lapack_ones(D: int) -> None:
    rng = np.random.default_rng(7)
    P = _street(rng, 2000)[:, :D] if D == 3 else _room_scan(rng, 500)
    normals = FastKDTree(P).normals(np.arange(len(P)), 10)
    cov, _ = estimate_covariances(P, k=10)
    ref = np.linalg.eigh(cov)[1][..., :, 0]
    # Eigenvectors up to their sign, to rounding (both are accurate to machine precision).
    assert np.max(1.0 - np.abs(np.sum(normals * ref, axis=1))) < 1e-9
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)


def test_smallest_eigenvector_closed_form_and_jacobi() -> None:
    """Planes take the closed form, near-ties of the two smallest eigenvalues Jacobi's sweeps; both give LAPACK's
    eigenvector (up to its sign) to rounding over the eigenvalue gap."""
    from icpslam.spatial.fastkd import _smallest_eigenvector_closed, smallest_eigenvector

    rng = np.random.default_rng(8)
    A, V, out, closed = np.empty((3, 3)), np.empty((3, 3)), np.empty(3), np.empty(3)
    spectra = {
        (1e-4, 0.3, 1.0): True,
        (0.01, 0.9, 1.0): True,
        (1e-3, 1.0 - 1e-9, 1.0): True,  # a disc: the two largest tie
        (1e-3, 1e-3 + 1e-7, 1.0): False,  # a line: the two smallest tie
        (0.2, 0.21, 1.0): False,
    }
    for (l0, l1, l2), use_closed in spectra.items():
        for _ in range(50):
            Qr, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            scale = 10.0 ** rng.uniform(-3, 3)
            C = (Qr * (scale * np.array([l0, l1, l2]))) @ Qr.T
            C = 0.5 * (C + C.T)
            ref = np.linalg.eigh(C)[1][:, 0]
            assert _smallest_eigenvector_closed(C, closed) is use_closed
            smallest_eigenvector(C, A, V, out)
            assert abs(np.linalg.norm(out) - 1.0) < 1e-14
            assert np.linalg.norm(out - np.sign(out @ ref) * ref) < 1e-13 / (l1 - l0)
            if use_closed:
                assert np.array_equal(out, closed)


def test_lazy_normals_fill_only_the_rows_asked() -> None:
    P = _street(np.random.default_rng(3), 1500)
    tree = FastKDTree(P)
    known, store = np.zeros(len(P), dtype=bool), np.zeros_like(P)
    rows = np.array([5, 9, 5, 700])
    got = normals_at(tree, rows, 10, known, store)
    assert known.sum() == 3 and np.array_equal(got, tree.normals(rows, 10))
    assert np.array_equal(normals_at(tree, np.arange(len(P)), 10, known, store), tree.normals(np.arange(len(P)), 10))


# ------------------------------------------------------------------------------------------ the registrations


@pytest.mark.parametrize(
    "options",
    [
        {"method": "point_to_line", "ordered_target": True, "covariance": "censi"},
        {"method": "point_to_line", "ordered_target": False},
        {"method": "point_to_line", "ordered_target": True, "trim_fraction": 0.9, "reject_duplicates": True},
        {"method": "point_to_point"},
        {"method": "point_to_plane", "kernel": "huber", "kernel_scale": 0.05},
        {"method": "gicp"},
        {"method": "point_to_plane", "pyramid_voxel_sizes": (1.0,)},
    ],
)
def test_compiled_2d_equals_reference(options: dict) -> None:
    rng = np.random.default_rng(11)
    target = _room_scan(rng)
    T_true = from_xytheta([0.12, -0.08, 0.05])
    # The source: the same room seen from the displaced pose, with its own noise.
    source = (_room_scan(rng) - T_true[:2, 2]) @ T_true[:2, :2]
    cfg = RegistrationConfig(max_correspondence_distance=0.5, max_iterations=60, **options)
    ref, fast = _both(source, target, np.eye(3), cfg)
    _same(ref, fast)
    assert ref.valid


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane", "gicp"])
def test_compiled_3d_equals_reference(method: str) -> None:
    rng = np.random.default_rng(5)
    target = _street(rng)
    T_true = se3.exp(np.array([0.4, -0.15, 0.05, 0.01, -0.005, 0.03]))
    source = (_street(rng) - T_true[:3, 3]) @ T_true[:3, :3]
    cfg = RegistrationConfig(method=method, max_correspondence_distance=1.5, max_iterations=60)
    ref, fast = _both(source, target, np.eye(4), cfg)
    _same(ref, fast)
    assert ref.valid
    assert np.linalg.norm(fast.T_target_source[:3, 3] - T_true[:3, 3]) < 0.05


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane", "gicp"])
def test_threads_give_the_single_threaded_result(method: str) -> None:
    """Above MIN_PARALLEL_ROWS every kernel runs on its parallel driver: the answer is the same to the bit."""
    rng = np.random.default_rng(9)
    target = _street(rng, 3 * MIN_PARALLEL_ROWS)
    T_true = se3.exp(np.array([0.3, 0.1, 0.0, 0.0, 0.0, 0.02]))
    source = (_street(rng, 3 * MIN_PARALLEL_ROWS) - T_true[:3, 3]) @ T_true[:3, :3]
    cfg = RegistrationConfig(method=method, max_correspondence_distance=1.5)
    one = register(source, target, config=cfg.replace(n_threads=1))
    two = register(source, target, config=cfg.replace(n_threads=2))
    assert one.iterations == two.iterations and one.n_correspondences == two.n_correspondences
    assert np.array_equal(one.T_target_source, two.T_target_source)
    assert np.array_equal(one.covariance, two.covariance)


@pytest.mark.parametrize("D", [2, 3])
@pytest.mark.parametrize("candidates", [1, 2, 3, 5])
def test_nearest_cache_answers_as_the_tree(D: int, candidates: int) -> None:
    """Rows moving by small and large steps (some out of reach and back): every answer of the cache, kept or searched
    again, is the tree's nearest point within the distance, on one thread and on two."""
    rng = np.random.default_rng(4)
    P = rng.uniform(-10, 10, size=(2 * MIN_PARALLEL_ROWS, D))
    tree = FastKDTree(P)
    Q = P + rng.normal(scale=0.5, size=P.shape)
    caches = {t: nb.NearestCache.empty(tree, Q, 0.4, 1.1, candidates) for t in (1, 2)}
    kept = 0
    for step, scale in enumerate([0.0, 0.001, 0.01, 0.05, 0.3, 0.002, 2.0, 0.0]):
        Q = Q + rng.normal(scale=scale, size=Q.shape)
        d_ref, i_ref = tree.query(Q, k=1, distance_upper_bound=0.4)
        for t, cache in caches.items():
            before = cache.anchor.copy()
            d, i = cache.query(tree, Q, step == 0, t)
            assert np.array_equal(i, i_ref) and np.array_equal(d, d_ref)
            kept += int(np.all(cache.anchor == before, axis=1).sum()) if step else 0
    assert kept > 0  # the cache did answer rows without a search


def test_parallel_kernels_equal_serial_ones() -> None:
    rng = np.random.default_rng(2)
    P = _street(rng, 2 * MIN_PARALLEL_ROWS)
    Q = P + rng.normal(scale=0.3, size=P.shape)
    tree = FastKDTree(P)
    for k in (1, 2, 10):
        assert all(
            np.array_equal(a, b) for a, b in zip(tree.query(Q, k, 2.0, 1), tree.query(Q, k, 2.0, 2), strict=True)
        )
    rows = np.arange(len(P))
    assert np.array_equal(tree.normals(rows, 10, 1), tree.normals(rows, 10, 2))
    n = tree.normals(rows, 10)
    T = se3.exp(np.array([0.1, 0.2, 0.0, 0.01, 0.0, 0.02]))
    w = rng.uniform(0.5, 1.0, len(P))
    for a, b in zip(nb.plane_system(Q, T, rows, P, n, w, 1), nb.plane_system(Q, T, rows, P, n, w, 2), strict=True):
        assert np.array_equal(a, b)
    one, two = nb.gicp_system(Q, T, rows, P, n, n, w, 1e-3, 1), nb.gicp_system(Q, T, rows, P, n, n, w, 1e-3, 2)
    for a, b in zip(one, two, strict=True):
        assert np.array_equal(a, b)


def test_compiled_degeneracy_equals_numpy() -> None:
    """The compiled 3D degeneracy Hessian (pair by pair) gives the NumPy one's eigenvalues and axes: a street
    (every axis held) and a corridor of two walls and a floor (weak along it)."""
    from icpslam.registration import degeneracy as degen

    rng = np.random.default_rng(12)
    street = _street(rng, 2000)
    n = FastKDTree(street).normals(np.arange(len(street)), 10)
    m = 600
    corridor = np.vstack([  # a floor and two walls along x
        np.column_stack([rng.uniform(-20, 20, m), rng.uniform(-2, 2, m), rng.normal(0, 0.005, m)]),
        np.column_stack([rng.uniform(-20, 20, m), np.full(m, 2.0) + rng.normal(0, 0.005, m), rng.uniform(0, 3, m)]),
        np.column_stack([rng.uniform(-20, 20, m), np.full(m, -2.0) + rng.normal(0, 0.005, m), rng.uniform(0, 3, m)]),
    ])  # fmt: skip
    n_c = FastKDTree(corridor).normals(np.arange(len(corridor)), 10)
    rows = rng.permutation(len(street))[:1500]
    for P, nrm, idx in ((street, n, None), (street, n[rows], rows), (corridor, n_c, None)):
        ref = degen.analyse(P if idx is None else P[idx], nrm, 0.008)
        fast = degen.analyse(P, nrm, 0.008, idx, compiled=True)
        assert fast.axes == ref.axes
        np.testing.assert_allclose(fast.eigenvalues, ref.eigenvalues, rtol=0, atol=1e-12)
    assert degen.analyse(corridor, n_c, 0.008, compiled=True).axes  # the corridor's weak direction is found
    assert degen.analyse(street, n, 0.008, compiled=True).axes == ()


_BOUNDSCHECKED_DRIVERS = """
import numpy as np
from icpslam.geometry import se3
from icpslam.registration import compiled as nb
rng = np.random.default_rng(0)
K = 2 * nb.MIN_PARALLEL_ROWS
for D in (2, 3):
    P = rng.normal(size=(K, D))
    n = np.tile(np.eye(D)[-1], (K, 1))
    T = np.eye(D + 1) if D == 2 else se3.exp(np.array([0.1, 0.2, 0.0, 0.01, 0.0, 0.02]))
    w = np.ones(K)
    rows = np.arange(K)
    for threads in (1, 2):
        nb.plane_system(P, T, rows, P + 0.01, n, w, threads)
        nb.gicp_system(P, T, rows, P + 0.01, n, n, w, 1e-3, threads)
from icpslam.spatial import fastkd
for n in (1, 2, 17, 1000, 3000):
    for P in (rng.normal(size=(n, 3)), np.zeros((n, 2)), rng.integers(0, 2, size=(n, 3)).astype(float)):
        for depth in (1, 3):
            ref, got = fastkd._build(P, 16), fastkd._build_parallel(P, 16, depth)
            assert all(np.array_equal(a, b) for a, b in zip(ref, got))
print("clean")
"""


@pytest.mark.slow
def test_parallel_drivers_stay_in_bounds(tmp_path: Path) -> None:
    """The linear systems' serial and parallel drivers, 2D and 3D, and the parallel tree build, compiled with numba's
    bounds checks (a fresh cache, in a process of its own): no index is out of range. An inlined block in a prange
    body had its loop-invariant reads of the 3D branch (T[0, 3], ...) hoisted before the loop by numba's parfor
    pass, whatever the branch: for a 2D system's 3x3 transform they read past its end."""
    env = {**os.environ, "NUMBA_BOUNDSCHECK": "1", "NUMBA_CACHE_DIR": str(tmp_path), "NUMBA_NUM_THREADS": "2"}
    proc = subprocess.run([sys.executable, "-c", _BOUNDSCHECKED_DRIVERS], capture_output=True, text=True, env=env)
    assert proc.returncode == 0 and proc.stdout.strip() == "clean", proc.stderr[-2000:]


def test_compiled_bad_input_and_config() -> None:
    from icpslam.registration.correspondences import TargetModel

    for compiled in (False, True):
        with pytest.raises(InputError, match="at least 3 points"):
            TargetModel(np.ones((2, 3)), compiled=compiled).normals_at(np.empty(0, dtype=np.intp))
    # Too small a target: both backends stop the same way.
    tiny = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    for method in ("point_to_plane", "gicp"):
        cfg = RegistrationConfig(method=method, min_correspondences=3)
        ref, fast = _both(tiny, tiny, np.eye(4), cfg)
        assert (fast.status, fast.iterations) == (ref.status, ref.iterations)
    with pytest.raises(ConfigError):
        RegistrationConfig.create(backend="cuda")
    with pytest.raises(ConfigError):
        RegistrationConfig.create(n_threads=-1)


def test_warm_up_compiles_every_kernel() -> None:
    nb.warm_up()
    for fn in (nb._nearest_serial, nb._nearest_parallel, nb._system_serial, nb._system_parallel, nb.plicp_associate,
               nb.gauss_newton_loop, nb.gauss_newton_step, nb.pose_delta_3d):  # fmt: skip
        assert fn.signatures, fn


def test_transformed_points_compiled_in_3d_and_numpy_bits_in_2d() -> None:
    """The compiled transform agrees with NumPy's product in 3D; 2D keeps NumPy's product to the bit (the 2D
    pipeline's discrete decisions follow 1e-15 differences, so its answers must not move with the backend)."""
    from icpslam.registration.base import IcpMethod
    from icpslam.registration.icp import _transformed

    rng = np.random.default_rng(5)
    method = IcpMethod(RegistrationConfig(backend="numba"))
    P3 = rng.normal(0.0, 20.0, (500, 3))
    T3 = se3.exp(rng.normal(0.0, 0.5, 6))
    np.testing.assert_allclose(_transformed(method, P3, T3), P3 @ T3[:3, :3].T + T3[:3, 3], rtol=0, atol=1e-12)
    P2 = rng.normal(0.0, 20.0, (361, 2))
    T2 = from_xytheta([1.3, -0.7, 0.4])
    assert np.array_equal(_transformed(method, P2, T2), P2 @ T2[:2, :2].T + T2[:2, 2])
