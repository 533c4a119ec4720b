"""The shared ICP loop and the one entry point, :func:`register`.

    T <- init
    repeat:  pair T * source with the target       (method.associate, max correspondence distance)
             reject: duplicates, trimming            (correspondences.reject_duplicates / trim)
             weight: robust kernel on the residuals  (kernels.kernel_weights)
             T <- method.solve(...)                  (closed form or one Gauss-Newton step)
    until the step is below tolerance, the correspondence set repeats (closed-form methods), or max_iterations.

A voxel pyramid (coarse to fine) can run before the full-resolution level. At the end the pairs are formed once
more at the final T to report fitness, covariance and degeneracy.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from threadpoolctl import ThreadpoolController

from icpslam.errors import ConfigError, DegenerateGeometryError, InputError
from icpslam.registration import compiled as nb
from icpslam.registration import degeneracy as degen
from icpslam.registration.base import IcpMethod, SourceSupport
from icpslam.registration.config import Method, RegistrationConfig
from icpslam.registration.correspondences import _SEARCH_SLACK, Matches, TargetModel, reject_duplicates, trim
from icpslam.registration.covariance import censi_covariance, hessian_covariance
from icpslam.registration.gicp import Gicp
from icpslam.registration.kernels import kernel_weights
from icpslam.registration.linearize import pose_delta
from icpslam.registration.point_to_line import PointToLine
from icpslam.registration.point_to_plane import PointToPlane
from icpslam.registration.point_to_point import PointToPoint
from icpslam.registration.result import Registration, Status
from icpslam.spatial.fastkd import MIN_PARALLEL_ROWS, FastKDTree, parallel_rows
from icpslam.spatial.preprocess import finite_mask
from icpslam.spatial.voxel import voxel_downsample

FloatArray = NDArray[np.float64]

METHODS: dict[str, type[IcpMethod]] = {m.name: m for m in (PointToPoint, PointToLine, PointToPlane, Gicp)}

_THREADS = ThreadpoolController()


def _as_cloud(points: ArrayLike, name: str) -> FloatArray:
    try:
        P = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} cloud is not a numeric array: {exc}") from None
    if P.ndim != 2 or P.shape[1] not in (2, 3):
        raise InputError(f"{name} cloud must be an (N, 2) or (N, 3) array, got shape {P.shape}")
    if P.shape[0] == 0:
        raise InputError(f"{name} cloud is empty")
    if not np.isfinite(P).all():
        bad = ~finite_mask(P)
        first = int(np.flatnonzero(bad)[0])
        raise InputError(
            f"{name} cloud has {int(bad.sum())} points with NaN or inf coordinates (first at row {first}); "
            "drop invalid returns before registering"
        )
    return np.ascontiguousarray(P)


def _as_support(support: SourceSupport, src: FloatArray) -> SourceSupport:
    """``support`` checked against the source it says it holds (finite points of the source's dimension, one row
    per source point, ``points[rows] == source``)."""
    P = _as_cloud(support.points, "source support")
    rows = np.asarray(support.rows)
    if P.shape[1] != src.shape[1] or rows.shape != (src.shape[0],) or not np.issubdtype(rows.dtype, np.integer):
        raise InputError(
            f"source support: {src.shape[0]} source rows into ({P.shape[0]}, {src.shape[1]}) points expected, got "
            f"rows of shape {rows.shape} ({rows.dtype}) into points of shape {P.shape}"
        )
    if rows.size and (rows.min() < 0 or rows.max() >= P.shape[0] or not np.array_equal(P[rows], src)):
        raise InputError("source support: points[rows] must be the source points themselves")
    model = support.model
    if model is not None and not (model.compiled and model.points.shape == P.shape and np.array_equal(model.points, P)):
        raise InputError("source support: its model must be a compiled model of its own points")
    return SourceSupport(P, rows.astype(np.intp, copy=False), model)


def _as_init(init: ArrayLike | None, D: int) -> FloatArray:
    if init is None:
        return np.eye(D + 1)
    T = np.asarray(init, dtype=float)
    if T.shape != (D + 1, D + 1):
        raise InputError(f"init must be a {D + 1}x{D + 1} homogeneous transform for {D}D clouds, got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError("init transform contains NaN or inf")
    R = T[:D, :D]
    if D == 2:
        # np.allclose(R R^T, I, atol=1e-6) and det(R) > 0 in scalars (this runs for every scan of a 2D log)
        a, b, c, d = R.ravel().tolist()
        ok = abs(a * a + b * b - 1.0) <= 1.1e-5 and abs(c * c + d * d - 1.0) <= 1.1e-5
        if not (ok and abs(a * c + b * d) <= 1e-6 and a * d - b * c >= 0):
            raise InputError("init transform's rotation block is not a proper rotation (orthonormal, det +1)")
        return T.copy()
    # np.allclose(R R^T, I, atol=1e-6) and det(R) >= 0 without allclose's and det's Python overhead (0.13 ms of a
    # 12 ms KITTI registration): |R R^T - I| within 1e-6 + 1e-5 |I| entry by entry, det as the triple product.
    eye = np.eye(D)
    off = np.abs(R @ R.T - eye) - 1e-5 * eye
    r0, r1, r2 = R.tolist()
    det = (
        r0[0] * (r1[1] * r2[2] - r1[2] * r2[1])
        - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
        + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0])
    )
    if not float(off.max()) <= 1e-6 or det < 0:
        raise InputError("init transform's rotation block is not a proper rotation (orthonormal, det +1)")
    return T.copy()


@dataclass
class _LevelResult:
    T: FloatArray
    iterations: int
    status: Status
    message: str


def _transformed(method: IcpMethod, points: FloatArray, T: FloatArray) -> FloatArray:
    """T applied to the rows of ``points`` (compiled for the numba backend in 3D).

    2D stays on NumPy's product: the compiled pass rounds differently (1e-15), and the 2D pipeline's discrete
    decisions (loop closures, map checks) follow such differences, so its answers would move; a 2D scan's few
    hundred points gain little from it."""
    D = points.shape[1]
    if method.compiled and D == 3:
        return nb.transform_points(points, T)
    return points @ T[:D, :D].T + T[:D, D]


def pairs(method: IcpMethod, model: TargetModel, src_w: FloatArray, max_dist: float) -> tuple[Matches, FloatArray]:
    """The pairs of the transformed source ``src_w`` and their residuals: nearest target within ``max_dist``,
    duplicates rejected and trimmed as the method's config says."""
    cfg = method.config
    m = method.associate(model, src_w, max_dist)
    if cfg.reject_duplicates:
        m = reject_duplicates(m)
    return trim(m, method.residuals(m, src_w), cfg.trim_fraction)


def _iterate(method: IcpMethod, source: FloatArray, model: TargetModel, T: FloatArray, max_dist: float) -> _LevelResult:
    cfg = method.config
    use_repeat = method.closed_form and cfg.kernel == "none" and cfg.stop_on_repeated_correspondences
    # Hashes of every correspondence set seen: a repeat means a fixed point (period 1) or a limit cycle between
    # sets (period > 1, as CSM also detects); either way the closed-form iteration can make no more progress.
    seen: dict[int, int] = {}
    for it in range(1, cfg.max_iterations + 1):
        src_w = _transformed(method, source, T)
        m, r = pairs(method, model, src_w, max_dist)
        if len(m) < cfg.min_correspondences:
            return _LevelResult(
                T,
                it - 1,
                Status.TOO_FEW_CORRESPONDENCES,
                f"{len(m)} pairs within {max_dist:g} m at iteration {it}, need {cfg.min_correspondences}",
            )
        if use_repeat:
            key = hash(m.key())
            if key in seen:
                period = it - seen[key]
                what = "repeated" if period == 1 else f"cycled with period {period}"
                return _LevelResult(T, it - 1, Status.CONVERGED, f"correspondence set {what}")
            seen[key] = it
        w = kernel_weights(cfg.kernel, r, cfg.kernel_scale)
        if cfg.kernel != "none" and not np.any(w > 0):
            return _LevelResult(T, it - 1, Status.TOO_FEW_CORRESPONDENCES, "robust kernel gave every pair weight 0")
        try:
            T_new = method.solve(source, src_w, m, w, T)
        except DegenerateGeometryError as exc:
            return _LevelResult(T, it, Status.DEGENERATE, str(exc))
        if not np.all(np.isfinite(T_new)):
            return _LevelResult(T, it, Status.DIVERGED, "the step produced a non-finite transform")
        dt, dr = pose_delta(T_new, T)
        T = T_new
        if dt < cfg.translation_tolerance and dr < cfg.rotation_tolerance:
            return _LevelResult(T, it, Status.CONVERGED, "step below tolerance")
    return _LevelResult(T, cfg.max_iterations, Status.MAX_ITERATIONS, f"no convergence in {cfg.max_iterations}")


def _failed(T: FloatArray, status: Status, message: str, method: str, iterations: int = 0) -> Registration:
    return Registration(
        T_target_source=T,
        covariance=None,
        iterations=iterations,
        n_correspondences=0,
        inlier_rmse=float("nan"),
        fitness=0.0,
        fitness_score=float("nan"),
        converged=False,
        status=status,
        method=method,
        message=message,
    )


def register(
    source: ArrayLike,
    target: ArrayLike,
    method: Method | None = None,
    init: ArrayLike | None = None,
    config: RegistrationConfig | None = None,
    target_cache: TargetCache | None = None,
    source_support: SourceSupport | None = None,
) -> Registration:
    """Register ``source`` onto ``target``: the transform T_target_source with p_target = T p_source.

    ``source`` and ``target`` are (N, 2) or (M, 2) clouds in 2D, (N, 3) / (M, 3) in 3D, finite. ``method``
    overrides ``config.method``; ``init`` is the first guess (identity if omitted). Bad input raises an
    :class:`~icpslam.errors.InputError`; a registration that runs but fails is returned with its ``status``
    (too_few_correspondences, max_iterations, diverged, degenerate) and ``valid`` False. ``target_cache`` keeps
    the target's KD-trees and normals for the next call with the same target (see :class:`TargetCache`).
    ``source_support``: the denser cloud ``source`` was drawn from (``source == support.points[support.rows]``),
    where GICP computes the source's covariances at full resolution (pyramid levels use their own points).
    """
    cfg = config or RegistrationConfig()
    if method is not None and method != cfg.method:
        cfg = cfg.replace(method=method)
    if cfg.method not in METHODS:
        raise ConfigError(f"unknown registration method {cfg.method!r}: expected one of {sorted(METHODS)}")
    src = _as_cloud(source, "source")
    tgt = _as_cloud(target, "target")
    D = src.shape[1]
    if tgt.shape[1] != D:
        raise InputError(f"source is {D}D but target is {tgt.shape[1]}D")
    impl = METHODS[cfg.method](cfg)
    if D not in impl.dims:
        raise InputError(f"method {cfg.method} works in {' or '.join(f'{d}D' for d in impl.dims)}, got {D}D clouds")
    T = _as_init(init, D)
    support = None if source_support is None else _as_support(source_support, src)
    if min(src.shape[0], tgt.shape[0]) < cfg.min_correspondences:
        return _failed(
            T,
            Status.TOO_FEW_CORRESPONDENCES,
            f"source has {src.shape[0]} and target {tgt.shape[0]} points, need {cfg.min_correspondences}",
            cfg.method,
        )
    if _loop_compiled(cfg, D):
        return _register_loop(impl, src, tgt, T)  # no BLAS inside: no thread limit to set
    with _THREADS.limit(limits=cfg.blas_threads, user_api="blas"):
        return _register(impl, src, tgt, T, target_cache or TargetCache(copy_target=False), support)


@dataclass
class TargetCache:
    """The target models (KD-tree, covariances, normals) of the last registration, per pyramid level, reused by
    the next registration onto an equal target cloud: a map that has not changed since the last frame then costs
    no new tree or normals. Reuse is decided on the target's coordinates (an exact comparison with a private copy),
    the normal neighbourhood and the pyramid, so the result is the one a fresh model gives. The per-query
    nearest-neighbour cache of each model is dropped on reuse (it belongs to one registration)."""

    copy_target: bool = True  # False only for a cache that dies with its one registration
    _points: FloatArray | None = field(default=None, repr=False)
    _adopted: TargetModel | None = field(default=None, repr=False)
    _key: tuple[int, int, str, int, tuple[float, ...]] | None = None
    _levels: dict[float | None, tuple[FloatArray, TargetModel | None]] = field(default_factory=dict, repr=False)

    @staticmethod
    def _config_key(cfg: RegistrationConfig) -> tuple[int, int, str, int, tuple[float, ...]]:
        """What a model depends on besides the target's coordinates."""
        return cfg.normal_neighbors, cfg.workers, cfg.backend, cfg.n_threads, tuple(cfg.pyramid_voxel_sizes)

    def _holds(self, tgt: FloatArray, cfg: RegistrationConfig) -> bool:
        """Whether the bound target is ``tgt`` under the model settings of ``cfg``."""
        return self._points is not None and self._key == self._config_key(cfg) and np.array_equal(self._points, tgt)

    def bind(self, tgt: FloatArray, cfg: RegistrationConfig) -> FloatArray:
        """Start a registration onto ``tgt``; returns the cloud to use as the target (the cached copy)."""
        key = self._config_key(cfg)
        if not self._holds(tgt, cfg):
            # A copy: the caller may change its array in place after the call.
            self._points = np.array(tgt, dtype=float, copy=True) if self.copy_target else tgt
            self._key = key
            self._levels = {}
        for _, model in self._levels.values():
            if model is not None:
                model.forget_queries()
        assert self._points is not None  # bound above
        return self._points

    def current_model(self, tgt: FloatArray, cfg: RegistrationConfig, impl: IcpMethod) -> TargetModel:
        """The full-resolution model of ``tgt``, keeping the last registration's per-query answers when ``tgt`` is
        the target bound last (a judge measuring that registration's fit asks the same rows again); otherwise
        :meth:`bind` first."""
        if not self._holds(tgt, cfg):
            self.bind(tgt, cfg)
        assert self._points is not None
        return self.model(self._points, None, impl)

    def cloud(self, tgt: FloatArray, voxel: float | None) -> FloatArray:
        """The target at pyramid level ``voxel`` (None: full resolution)."""
        if voxel not in self._levels:
            self._levels[voxel] = (tgt if voxel is None else voxel_downsample(tgt, voxel, "closest"), None)
        return self._levels[voxel][0]

    def adopt(self, model: TargetModel) -> None:
        """Offer ``model`` (a model built elsewhere, e.g. a GICP source's :class:`SourceSupport` model) as the
        full-resolution model of a later target with equal coordinates: its tree and the normals it holds are
        then not computed again. Used only where it is the model that target would get (equal points, normal
        neighbourhood and backend), so the results are those of a fresh model."""
        self._adopted = model

    def model(self, tgt: FloatArray, voxel: float | None, impl: IcpMethod) -> TargetModel:
        cloud = self.cloud(tgt, voxel)
        model = self._levels[voxel][1]
        if model is None:
            offered = None
            if voxel is None:
                offered, self._adopted = self._adopted, None
            fits = (
                offered is not None and offered.compiled == impl.compiled
                and offered.normal_neighbors == impl.config.normal_neighbors
                and offered.points.shape == cloud.shape and np.array_equal(offered.points, cloud)
            )  # fmt: skip
            if fits:
                assert offered is not None
                offered.forget_queries()
                offered.workers = impl.threads
                model = offered
            else:
                model = impl.target_model(cloud)
            self._levels[voxel] = (cloud, model)
        return model


def _loop_compiled(cfg: RegistrationConfig, dim: int) -> bool:
    """Whether the whole iteration runs in :func:`compiled.plicp_loop`: PLICP on an ordered 2D target with the
    numba backend, one level, every pair kept (no duplicate rejection or trimming)."""
    return (
        cfg.backend == "numba"
        and dim == 2
        and cfg.method == "point_to_line"
        and cfg.ordered_target
        and not cfg.pyramid_voxel_sizes
        and not cfg.reject_duplicates
        and cfg.trim_fraction >= 1.0
    )


def _register_loop(impl: IcpMethod, src: FloatArray, tgt: FloatArray, T: FloatArray) -> Registration:
    """:func:`_iterate` in compiled code (:func:`compiled.plicp_loop`: the same kernels, steps, stopping rules and
    messages), then :func:`_finish`."""
    cfg = impl.config
    model = impl.target_model(tgt)
    assert isinstance(model.tree, FastKDTree)
    fwd_normal, fwd_length = model.forward_segments
    T_end, iters, code, reason, period, pairs = nb.plicp_loop(
        *model.tree.arrays, model.points, fwd_normal, fwd_length, src, np.ascontiguousarray(T),
        cfg.max_correspondence_distance, _SEARCH_SLACK, cfg.max_segment_length, nb.KERNEL_CODES[cfg.kernel],
        cfg.kernel_scale, cfg.max_iterations, cfg.translation_tolerance, cfg.rotation_tolerance,
        cfg.min_correspondences, cfg.kernel == "none" and cfg.stop_on_repeated_correspondences,
    )  # fmt: skip
    res = _loop_result(cfg, T_end, iters, code, reason, period, pairs, cfg.max_correspondence_distance)
    return _finish(impl, src, model, res, (iters,))


def _loop_result(
    cfg: RegistrationConfig, T: FloatArray, iters: int, code: int, reason: int, period: int, pairs: int,
    max_dist: float,
) -> _LevelResult:  # fmt: skip
    """The :class:`_LevelResult` of a compiled loop (``plicp_loop``, ``gauss_newton_loop``): its status code and
    reason as :func:`_iterate`'s status and message."""
    status = Status(nb.PLICP_LOOP_STATUS[code])
    message = {
        0: "step below tolerance" if status is Status.CONVERGED else f"no convergence in {cfg.max_iterations}",
        1: "correspondence set " + ("repeated" if period == 1 else f"cycled with period {period}"),
        2: f"{pairs} pairs within {max_dist:g} m at iteration {iters + 1}, need {cfg.min_correspondences}",
        3: "robust kernel gave every pair weight 0",
        4: "the step produced a non-finite transform",
    }[reason]
    return _LevelResult(T, iters, status, message)


def _fused(impl: IcpMethod, model: TargetModel) -> bool:
    """Whether a level's :func:`_iterate` runs in :func:`compiled.gauss_newton_loop`: point-to-plane or GICP on 3D
    clouds with the numba backend, every pair kept (no duplicate rejection or trimming), the target's normals in the
    compiled store."""
    cfg = impl.config
    return (
        impl.compiled
        and model.dim == 3
        and cfg.method in nb.LOOP_METHODS
        and not cfg.reject_duplicates
        and cfg.trim_fraction >= 1.0
        and model.normal_store() is not None
    )


def _iterate_fused(
    impl: IcpMethod, source: FloatArray, model: TargetModel, T: FloatArray, max_dist: float
) -> _LevelResult:
    """:func:`_iterate` in compiled code (:func:`compiled.gauss_newton_loop`); the loop's nearest cache stays the
    model's, so :func:`_finish` answers most rows from it."""
    cfg = impl.config
    store = model.normal_store()
    assert store is not None and isinstance(model.tree, FastKDTree)
    known, normals = store
    cc = model.compiled_nearest_cache(_transformed(impl, source, T), max_dist)
    n_src = impl.source_normals if isinstance(impl, Gicp) else np.empty((0, 3))
    T_end, iters, code, reason, pairs = nb.gauss_newton_loop(
        *model.tree.arrays, model.points, known, normals, min(cfg.normal_neighbors, model.points.shape[0]), source,
        n_src, np.ascontiguousarray(T), nb.LOOP_METHODS[cfg.method], cfg.gicp_epsilon, max_dist, cc.bound, cc.margin,
        cc.anchor, cc.idx, cc.limits, nb.KERNEL_CODES[cfg.kernel], cfg.kernel_scale, cfg.max_iterations,
        cfg.translation_tolerance, cfg.rotation_tolerance, cfg.min_correspondences,
        parallel_rows(MIN_PARALLEL_ROWS, impl.threads),
    )  # fmt: skip
    return _loop_result(cfg, T_end, iters, code, reason, 0, pairs, max_dist)


def _level(impl: IcpMethod, source: FloatArray, model: TargetModel, T: FloatArray, max_dist: float) -> _LevelResult:
    """One level's iteration: compiled whole where :func:`_fused` allows, else :func:`_iterate`."""
    if _fused(impl, model):
        return _iterate_fused(impl, source, model, T, max_dist)
    return _iterate(impl, source, model, T, max_dist)


def _register(
    impl: IcpMethod, src: FloatArray, tgt: FloatArray, T: FloatArray, cache: TargetCache,
    support: SourceSupport | None = None,
) -> Registration:  # fmt: skip
    cfg = impl.config
    tgt = cache.bind(tgt, cfg)
    level_iters: list[int] = []
    for voxel in cfg.pyramid_voxel_sizes:
        s_l = voxel_downsample(src, voxel, "closest")
        t_l = cache.cloud(tgt, voxel)
        if min(s_l.shape[0], t_l.shape[0]) < cfg.min_correspondences:
            level_iters.append(0)
            continue
        model_l = cache.model(tgt, voxel, impl)
        impl.prepare(model_l, s_l)
        dist = max(cfg.max_correspondence_distance, cfg.pyramid_distance_factor * voxel)
        res_l = _level(impl, s_l, model_l, T, dist)
        level_iters.append(res_l.iterations)
        if res_l.status in (Status.CONVERGED, Status.MAX_ITERATIONS):
            T = res_l.T
    model = cache.model(tgt, None, impl)
    try:
        impl.prepare(model, src, support)
    except InputError as exc:
        return _failed(T, Status.DEGENERATE, str(exc), cfg.method)
    res = _level(impl, src, model, T, cfg.max_correspondence_distance)
    level_iters.append(res.iterations)
    return _finish(impl, src, model, res, tuple(level_iters))


def _finish(
    impl: IcpMethod, src: FloatArray, model: TargetModel, res: _LevelResult, level_iters: tuple[int, ...]
) -> Registration:
    cfg = impl.config
    T = res.T
    D = src.shape[1]
    iterations = sum(level_iters)
    src_w = _transformed(impl, src, T)
    m, r = pairs(impl, model, src_w, cfg.max_correspondence_distance)
    if len(m) < max(cfg.min_correspondences, 3 if D == 2 else 6) or res.status is Status.TOO_FEW_CORRESPONDENCES:
        return _failed(
            T,
            Status.TOO_FEW_CORRESPONDENCES if res.status is not Status.DEGENERATE else res.status,
            res.message or "too few pairs at the solution",
            cfg.method,
            iterations,
        )
    fitness = len(m) / src.shape[0]
    fitness_score = float(np.mean(m.dist**2))
    dof = 3 if D == 2 else 6
    w = kernel_weights(cfg.kernel, r, cfg.kernel_scale)
    inlier_rmse = float(np.sqrt(np.sum(w * r**2) / max(np.sum(w), 1e-300)))
    # Degeneracy through the target's PCA normals (see degeneracy.py), whatever the method.
    dg = degen.analyse(src_w, model.normals_at(m.tgt), cfg.degeneracy_threshold, m.src, impl.compiled)
    covariance = None
    if cfg.covariance != "none":
        if cfg.covariance == "censi":
            if m.tgt2 is None:
                raise ConfigError("covariance='censi' is Censi's point-to-line formula: use method='point_to_line'")
            covariance = censi_covariance(T, src, model.points, m, cfg.measurement_noise_std, cfg.noise_model)
        else:
            H, rw = impl.information(src, src_w, m, w, T)
            covariance = hessian_covariance(H, rw, dof)
    status = res.status
    message = res.message
    if status in (Status.CONVERGED, Status.MAX_ITERATIONS) and dg.degenerate:
        # The geometry cannot fix these axes: say so, whatever stopped the iteration (GN methods often slide
        # along the weak axis until max_iterations).
        status = Status.DEGENERATE
        message = (
            f"degenerate along {', '.join(dg.axes)} (relative eigenvalues {np.round(dg.eigenvalues, 5).tolist()}); "
            f"iteration: {message}"
        )
    return Registration(
        T_target_source=T,
        covariance=covariance,
        iterations=iterations,
        n_correspondences=len(m),
        inlier_rmse=inlier_rmse,
        fitness=fitness,
        fitness_score=fitness_score,
        converged=res.status is Status.CONVERGED,
        status=status,
        degenerate_axes=dg.axes,
        degenerate_directions=dg.directions,
        hessian_eigenvalues=dg.eigenvalues,
        method=cfg.method,
        message=message,
        level_iterations=level_iters,
    )
