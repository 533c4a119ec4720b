"""Pose-graph optimization behind a small protocol; GTSAM does the work (pipelines never import it).

- :class:`GtsamOptimizer`: batch Levenberg-Marquardt or Gauss-Newton over a :class:`PoseGraph`.
- :class:`IncrementalOptimizer`: ISAM2 (Kaess et al., IJRR 2012) with ``add(...)`` / ``update()``.
- Both take an :class:`OptimizerConfig` and return / expose poses as icpslam pose vectors, chi^2 as defined in
  :mod:`icpslam.posegraph.graph`, and marginal covariances in icpslam's tangent order (translation first).

Robust kernels (Huber, Cauchy, Dynamic Covariance Scaling) act on the whitened residual norm
r = sqrt(e^T I e) of the edges whose kind is listed in ``robust_kinds`` (loop and inter-robot closures by
default), never on odometry or priors. Huber: rho = r^2/2 for r <= k, k r - k^2/2 beyond; Cauchy:
rho = k^2/2 log(1 + r^2/k^2); DCS (Agarwal et al., "Robust map optimization using Dynamic Covariance
Scaling", ICRA 2013): the residual is scaled by s = min(1, 2 Phi / (Phi + r^2)), i.e. weight s^2. The default
widths are the 95 % chi-square quantile of the edge dimension (DCS Phi) and its square root (Huber, Cauchy k): an
inlier edge keeps full weight. (The Phi = 1 of the
DCS paper, with information matrices as tight as real scan matching gives, also down-weights correct loop
closures whose initial residual is large and leaves the map near the odometry.)

Before GTSAM sees a graph it is checked, so that failures are named instead of silently wrong: every connected
component needs a prior or a fixed node (with ``gauge="first"`` the first node is anchored when the graph has
neither), every information matrix must be positive definite. GTSAM's indeterminate-system exception is turned
into an :class:`OptimizationError` that names the node.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from itertools import pairwise
from typing import Any, Literal, Protocol, runtime_checkable

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import InputError, OptimizationError
from icpslam.geometry import se3
from icpslam.posegraph.graph import (
    TANGENT_DIM,
    Edge,
    EdgeKind,
    FloatArray,
    Node,
    PoseGraph,
    Prior,
    chain_initial_guess,
    chi2,
    edge_chi2,
    from_matrix,
    pose_vector,
    to_matrix,
)

RobustKind = Literal["none", "huber", "cauchy", "dcs"]
InitKind = Literal["auto", "file", "odometry", "chordal"]

# 95 % chi-square quantiles for 3 and 6 degrees of freedom: the chi^2 an inlier edge exceeds 5 % of the time.
_CHI2_95 = {2: 7.814727903251178, 3: 12.591587243743977}
# GTSAM's Pose3 tangent is (omega, v); icpslam's is (v, omega).
_P3 = np.array([3, 4, 5, 0, 1, 2])


class OptimizerConfig(Config):
    """Options of the pose-graph optimizers (batch and incremental)."""

    algorithm: Literal["lm", "gn"] = cfield("lm", "batch solver: Levenberg-Marquardt (lm) or Gauss-Newton (gn)")
    max_iterations: int = cfield(100, "maximum batch iterations", ge=1)
    relative_error_tol: float = cfield(1e-6, "stop when the cost decreases by less than this fraction", ge=0)
    absolute_error_tol: float = cfield(1e-9, "stop when the cost decreases by less than this", "chi^2", ge=0)
    robust: RobustKind = cfield("none", "robust kernel on the edges of robust_kinds: none, huber, cauchy, dcs")
    robust_width: float | None = cfield(
        None,
        "kernel width: Huber/Cauchy k on the whitened residual norm, DCS Phi on chi^2; None = the 95 % chi-square "
        "quantile of the edge dimension: Phi = 7.81 (2D) / 12.59 (3D), k = its square root, 2.80 / 3.55",
        "sigma",
        gt=0,
    )
    robust_kinds: tuple[EdgeKind, ...] = cfield(
        (EdgeKind.LOOP, EdgeKind.INTER_ROBOT), "edge kinds that get the robust kernel"
    )
    init: InitKind = cfield(
        "auto",
        "initial guess: file (the graph's poses), odometry (chain odometry edges), chordal (GTSAM InitializePose3 "
        "in 3D, LAGO in 2D); auto = chordal without a robust kernel, file with one (a chordal relaxation trusts "
        "every edge, outliers included)",
    )
    gauge: Literal["first", "priors"] = cfield(
        "first", "first: anchor the first node when the graph has no prior and no fixed node; priors: require them"
    )
    anchor_sigma: float = cfield(
        1e-6, "standard deviation of the anchoring prior on fixed / first nodes", "m, rad", gt=0
    )
    relinearize_threshold: float = cfield(
        0.01, "ISAM2: relinearize a variable whose update exceeds this", "m, rad", gt=0
    )
    relinearize_skip: int = cfield(1, "ISAM2: check relinearization every this many updates", ge=1)
    factorization: Literal["qr", "cholesky"] = cfield(
        "qr",
        "ISAM2 factorization: QR (robust to the badly conditioned information of real files) or Cholesky (faster)",
    )
    wildfire_threshold: float = cfield(
        1e-3,
        "ISAM2: stop back-substitution where the update is smaller than this (0 = always complete); with "
        "relinearize_threshold it limits how closely the incremental solution matches the batch one",
        "m, rad",
        ge=0,
    )

    def width(self, dim: int) -> float:
        """The effective robust-kernel width for SE(dim) edges."""
        if self.robust_width is not None:
            return self.robust_width
        return _CHI2_95[dim] if self.robust == "dcs" else float(np.sqrt(_CHI2_95[dim]))

    def derived(self) -> dict[str, Any]:
        if self.robust == "none":
            return {}
        return {"robust_width_2d": self.width(2), "robust_width_3d": self.width(3)}


@dataclass(frozen=True)
class OptimizationResult:
    """Poses and statistics of one optimization; chi^2 without robust kernel (see pose_graph)."""

    poses: dict[int, FloatArray]
    input_chi2: float
    """At the graph's poses as given."""
    initial_chi2: float
    """At the start of the nonlinear solve (after the initialization)."""
    final_chi2: float
    final_cost: float
    """What the solver minimized at the solution: chi^2 with robust kernels applied (= final_chi2 without)."""
    iterations: int
    converged: bool
    time_s: float
    """Total wall time: checks, graph construction, initialization, solve (not the covariances)."""
    init_time_s: float
    init: str
    algorithm: str
    anchored: tuple[int, ...] = ()
    """Nodes the optimizer anchored to fix the gauge (empty when the graph had priors / fixed nodes)."""
    edge_weights: FloatArray = field(default_factory=lambda: np.zeros(0))
    """Robust-kernel weight of each edge at the solution (1 for edges without kernel)."""
    covariances: dict[int, FloatArray] = field(default_factory=dict)
    """Requested marginal covariances, tangent order (x, y, theta) / (v, omega), right perturbation."""

    def apply(self, graph: PoseGraph) -> PoseGraph:
        """A copy of ``graph`` with the optimized poses."""
        return graph.with_poses(self.poses)

    def metrics(self, prefix: str = "") -> dict[str, float | int | str | bool]:
        """Flat metrics with units in the names, for a run's metrics.json."""
        return {
            f"{prefix}input_chi2": self.input_chi2,
            f"{prefix}initial_chi2": self.initial_chi2,
            f"{prefix}final_chi2": self.final_chi2,
            f"{prefix}final_cost": self.final_cost,
            f"{prefix}iterations": self.iterations,
            f"{prefix}converged": self.converged,
            f"{prefix}time_s": self.time_s,
            f"{prefix}init_time_s": self.init_time_s,
            f"{prefix}init": self.init,
            f"{prefix}algorithm": self.algorithm,
            f"{prefix}downweighted_edges": int(np.sum(self.edge_weights < 0.5)),
        }


@runtime_checkable
class Optimizer(Protocol):
    """What the pipelines use: optimize a graph, get poses and statistics back."""

    config: OptimizerConfig

    def optimize(self, graph: PoseGraph, *, covariances: bool | Iterable[int] = False) -> OptimizationResult:
        """Optimize ``graph`` (not modified); ``covariances`` = True for all nodes or the ids wanted."""
        ...


# --------------------------------------------------------------------------------------------------------------
# GTSAM conversion (private)


def _to_gtsam(pose: FloatArray) -> Any:
    if pose.shape == (3,):
        return gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2]))
    return gtsam.Pose3(gtsam.Rot3(se3.quat_to_matrix(pose[3:])), np.asarray(pose[:3], dtype=float))


def _gtsam_information(info: FloatArray) -> FloatArray:
    return info if info.shape == (3, 3) else info[np.ix_(_P3, _P3)]


def _from_gtsam_covariance(cov: FloatArray) -> FloatArray:
    if cov.shape == (3, 3):
        return np.array(cov)
    inv = np.argsort(_P3)
    return np.array(cov)[np.ix_(inv, inv)]


def _kernel(config: OptimizerConfig, dim: int) -> Any:
    m = gtsam.noiseModel.mEstimator
    w = config.width(dim)
    if config.robust == "huber":
        return m.Huber.Create(w)
    if config.robust == "cauchy":
        return m.Cauchy.Create(w)
    if config.robust == "dcs":
        return m.DCS.Create(w)
    return None


def _noise(info: FloatArray, kernel: Any = None) -> Any:
    model = gtsam.noiseModel.Gaussian.Information(_gtsam_information(info))
    return model if kernel is None else gtsam.noiseModel.Robust.Create(kernel, model)


def _anchor_noise(dim: int, sigma: float) -> Any:
    return gtsam.noiseModel.Isotropic.Sigma(TANGENT_DIM[dim], sigma)


def _between(dim: int, i: int, j: int, z: FloatArray, noise: Any) -> Any:
    cls = gtsam.BetweenFactorPose2 if dim == 2 else gtsam.BetweenFactorPose3
    return cls(i, j, _to_gtsam(z), noise)


def _prior(dim: int, k: int, z: FloatArray, noise: Any) -> Any:
    cls = gtsam.PriorFactorPose2 if dim == 2 else gtsam.PriorFactorPose3
    return cls(k, _to_gtsam(z), noise)


def _values(poses: Mapping[int, FloatArray], ids: Iterable[int]) -> Any:
    v = gtsam.Values()
    for k in ids:
        v.insert(k, _to_gtsam(poses[k]))
    return v


def _extract(values: Any, dim: int, ids: list[int], keys: list[int] | None = None) -> dict[int, FloatArray]:
    """Pose vectors of ``ids`` from GTSAM Values (vectorized via gtsam.utilities, keys sorted); ``keys``, the
    sorted keys of ``values`` when the caller knows them (listing them from GTSAM costs more than the poses)."""
    if keys is None:
        keys = sorted(int(k) for k in values.keys())
    if dim == 2:
        arr = np.array(gtsam.utilities.extractPose2(values), dtype=float)
        arr.setflags(write=False)  # its rows are the (read-only) pose vectors
        table = dict(zip(keys, arr, strict=True))
        return {k: table[k] for k in ids}
    else:
        arr = np.asarray(gtsam.utilities.extractPose3(values))
        R = arr[:, :9].reshape(-1, 3, 3)
        vec = np.concatenate([arr[:, 9:12], se3.matrix_to_quat(R)], 1)
        table = dict(zip(keys, vec, strict=True))
        out = {k: table[k] for k in ids}
    for v in out.values():
        v.setflags(write=False)
    return out


_INDETERMINATE = re.compile(r"[Ii]ndeterminate linear system.*?variable\s+(\d+)", re.S)


def _wrap_gtsam_error(exc: RuntimeError, what: str) -> OptimizationError:
    text = str(exc)
    m = _INDETERMINATE.search(text)
    if m:
        return OptimizationError(
            f"{what}: indeterminate linear system near node {m.group(1)}: the system is singular or too poorly "
            "conditioned there (an unconstrained direction, or an information matrix that is nearly singular)"
        )
    first = text.strip().splitlines()[0] if text.strip() else type(exc).__name__
    return OptimizationError(f"{what}: GTSAM failed: {first}")


# --------------------------------------------------------------------------------------------------------------
# checks shared by both optimizers


def _describe_ids(ids: list[int]) -> str:
    if len(ids) == 1:
        return f"node {ids[0]}"
    shown = ", ".join(str(k) for k in ids[:6])
    more = f", ... ({len(ids)} nodes)" if len(ids) > 6 else ""
    return f"nodes [{shown}{more}]"


def check_graph(graph: PoseGraph, config: OptimizerConfig) -> tuple[int, ...]:
    """Raise :class:`OptimizationError` for a graph GTSAM would mis-solve; return the nodes to anchor.

    Checks: non-empty, positive-definite information everywhere, a prior or fixed node in every connected
    component (``gauge="first"`` anchors the first node when the graph has none at all).
    """
    if len(graph) == 0:
        raise OptimizationError("the pose graph has no nodes")
    bad = graph.non_positive_definite()
    if bad:
        listing = "; ".join(b.describe() for b in bad[:5])
        raise OptimizationError(
            f"{len(bad)} information matrices are not positive definite ({listing}); repair them first "
            "(icpslam.posegraph.graph.repair_information) or fix their source"
        )
    anchored = {p.node for p in graph.priors} | {k for k, n in graph.nodes.items() if n.fixed}
    auto: tuple[int, ...] = ()
    if not anchored:
        if config.gauge == "priors":
            raise OptimizationError(
                "under-constrained graph: no prior and no fixed node, so the whole map can move freely (the "
                "gauge); add a prior (PoseGraph.add_prior) or use gauge='first'"
            )
        auto = (graph.node_ids[0],)
        anchored = set(auto)
    comps = graph.components()
    free = [c for c in comps if not anchored.intersection(c)]
    if free:
        parts = "; ".join(_describe_ids(c) + (" (no edges)" if len(c) == 1 else "") for c in free[:5]) + (
            "; ..." if len(free) > 5 else ""
        )
        raise OptimizationError(
            f"under-constrained graph: {len(free)} of {len(comps)} connected components have no prior or fixed "
            f"node, so they can move freely: {parts}. Connect them with edges or add a prior to each"
        )
    return auto


def edge_weights(
    graph: PoseGraph, config: OptimizerConfig, poses: Mapping[int, FloatArray] | None = None
) -> FloatArray:
    """Robust-kernel weight of every edge at ``poses`` (1 where no kernel applies)."""
    w = np.ones(len(graph.edges))
    kernel = _kernel(config, graph.dim)
    if kernel is None or not graph.edges:
        return w
    r = np.sqrt(np.maximum(edge_chi2(graph, poses), 0.0))
    for n, e in enumerate(graph.edges):
        if e.kind in config.robust_kinds:
            w[n] = kernel.weight(float(r[n]))
    return w


def robust_cost(graph: PoseGraph, config: OptimizerConfig, poses: Mapping[int, FloatArray] | None = None) -> float:
    """The objective with the robust kernels: sum of 2 rho(r) over kernel edges, r^2 elsewhere (plus priors)."""
    kernel = _kernel(config, graph.dim)
    total = chi2(graph, poses)
    if kernel is None or not graph.edges:
        return total
    c2 = edge_chi2(graph, poses)
    for n, e in enumerate(graph.edges):
        if e.kind in config.robust_kinds:
            total += 2.0 * float(kernel.loss(float(np.sqrt(max(c2[n], 0.0))))) - float(c2[n])
    return total


def _factor_graph(graph: PoseGraph, config: OptimizerConfig, anchors: tuple[int, ...], robust: bool) -> Any:
    dim = graph.dim
    fg = gtsam.NonlinearFactorGraph()
    kernel = _kernel(config, dim) if robust else None
    for e in graph.edges:
        k = kernel if (kernel is not None and e.kind in config.robust_kinds) else None
        fg.add(_between(dim, e.i, e.j, e.measurement, _noise(e.information, k)))
    for p in graph.priors:
        fg.add(_prior(dim, p.node, p.pose, _noise(p.information)))
    anchor_noise = _anchor_noise(dim, config.anchor_sigma)
    for k in [*anchors, *(k for k, n in graph.nodes.items() if n.fixed)]:
        fg.add(_prior(dim, k, graph.pose(k), anchor_noise))
    return fg


def _resolve_init(config: OptimizerConfig) -> str:
    if config.init != "auto":
        return config.init
    return "chordal" if config.robust == "none" else "file"


def initial_guess(graph: PoseGraph, config: OptimizerConfig, method: str | None = None) -> dict[int, FloatArray]:
    """The initial poses ``config.init`` (or ``method``) gives for ``graph`` (checked like optimize)."""
    anchors = check_graph(graph, config)
    return _initial_guess(graph, config, method or _resolve_init(config), anchors)


def _initial_guess(
    graph: PoseGraph, config: OptimizerConfig, method: str, anchors: tuple[int, ...]
) -> dict[int, FloatArray]:
    ids = graph.node_ids
    if method == "file":
        return {k: graph.pose(k) for k in ids}
    if method == "odometry":
        fixed = [k for k, n in graph.nodes.items() if n.fixed]
        start = {k: graph.pose(k) for k in (*anchors, *fixed)} or {ids[0]: graph.pose(ids[0])}
        return chain_initial_guess(graph, start)
    if method != "chordal":
        raise InputError(f"unknown initialization {method!r}: file, odometry or chordal")
    plain = _factor_graph(graph, config, anchors, robust=False)
    try:
        if graph.dim == 3:
            values = gtsam.InitializePose3.initialize(plain)
        else:
            # LAGO's spanning tree: the odometric path when every i -> i+1 edge exists, else its own tree.
            order = sorted(ids)
            pairs = {(min(e.i, e.j), max(e.i, e.j)) for e in graph.edges}
            odometric = all((a, b) in pairs for a, b in pairwise(order))
            values = gtsam.lago.initialize(_diagonal_graph(graph, plain, anchors, config), odometric)
    except (RuntimeError, IndexError) as exc:
        raise OptimizationError(f"chordal initialization failed: {exc}") from None
    return _extract(values, graph.dim, ids)


def _diagonal_graph(graph: PoseGraph, plain: Any, anchors: tuple[int, ...], config: OptimizerConfig) -> Any:
    """LAGO accepts diagonal noise models only: each edge keeps its marginal standard deviations sqrt(diag(I^-1)).

    Only the initialization sees this approximation; the solve uses the full information matrices.
    """
    fg = gtsam.NonlinearFactorGraph()
    for e in graph.edges:
        sigmas = np.sqrt(np.diag(np.linalg.inv(e.information)))
        fg.add(_between(2, e.i, e.j, e.measurement, gtsam.noiseModel.Diagonal.Sigmas(sigmas)))
    for n in range(len(graph.edges), plain.size()):
        fg.add(plain.at(n))  # priors and anchors
    return fg


def _check_finite(poses: Mapping[int, FloatArray], solver: str) -> None:
    bad = [k for k, p in poses.items() if not np.all(np.isfinite(p))]
    if bad:
        raise OptimizationError(f"{solver} diverged: NaN or inf in the solution at {_describe_ids(bad)}")


def _covariances(marginal: Any, ids: Iterable[int]) -> dict[int, FloatArray]:
    return {k: _from_gtsam_covariance(np.asarray(marginal(k))) for k in ids}


# --------------------------------------------------------------------------------------------------------------
# batch


class GtsamOptimizer:
    """Batch pose-graph optimization with GTSAM's Levenberg-Marquardt or Gauss-Newton."""

    def __init__(self, config: OptimizerConfig | None = None) -> None:
        self.config = config or OptimizerConfig()

    def optimize(
        self,
        graph: PoseGraph,
        *,
        covariances: bool | Iterable[int] = False,
        initial: Mapping[int, ArrayLike] | None = None,
    ) -> OptimizationResult:
        """Optimize ``graph`` (left unchanged). ``initial`` overrides ``config.init`` with given poses."""
        cfg = self.config
        t0 = time.perf_counter()
        anchors = check_graph(graph, cfg)
        if initial is not None:
            method = "given"
            missing = [k for k in graph.node_ids if k not in initial]
            if missing:
                raise InputError(f"initial poses missing for {_describe_ids(missing)}")
            start = {k: pose_vector(initial[k], graph.dim) for k in graph.node_ids}
            t_init = 0.0
        else:
            method = _resolve_init(cfg)
            ti = time.perf_counter()
            start = _initial_guess(graph, cfg, method, anchors)
            t_init = time.perf_counter() - ti
        fg = _factor_graph(graph, cfg, anchors, robust=True)
        values = _values(start, graph.node_ids)
        try:
            params: Any
            if cfg.algorithm == "lm":
                params = gtsam.LevenbergMarquardtParams()
                solver_cls: Any = gtsam.LevenbergMarquardtOptimizer
            else:
                params = gtsam.GaussNewtonParams()
                solver_cls = gtsam.GaussNewtonOptimizer
            params.setMaxIterations(cfg.max_iterations)
            params.setRelativeErrorTol(cfg.relative_error_tol)
            params.setAbsoluteErrorTol(cfg.absolute_error_tol)
            solver = solver_cls(fg, values, params)
            result = solver.optimize()
            iterations = int(solver.iterations())
            cost = 2.0 * float(fg.error(result))
        except RuntimeError as exc:
            raise _wrap_gtsam_error(exc, "pose-graph optimization") from None
        poses = _extract(result, graph.dim, graph.node_ids)
        _check_finite(poses, cfg.algorithm)
        elapsed = time.perf_counter() - t0
        cov: dict[int, FloatArray] = {}
        if covariances is not False:
            wanted = graph.node_ids if covariances is True else list(covariances)
            try:
                marginals = gtsam.Marginals(fg, result)
            except RuntimeError as exc:
                raise _wrap_gtsam_error(exc, "marginal covariances") from None
            cov = _covariances(marginals.marginalCovariance, wanted)
        return OptimizationResult(
            poses=poses,
            input_chi2=chi2(graph),
            initial_chi2=chi2(graph, start),
            final_chi2=chi2(graph, poses),
            final_cost=cost,
            iterations=iterations,
            converged=iterations < cfg.max_iterations,
            time_s=elapsed,
            init_time_s=t_init,
            init=method,
            algorithm=cfg.algorithm,
            anchored=anchors,
            edge_weights=edge_weights(graph, cfg, poses),
            covariances=cov,
        )


# --------------------------------------------------------------------------------------------------------------
# incremental


class IncrementalOptimizer:
    """Incremental smoothing with GTSAM's ISAM2: ``add(...)`` nodes, edges and priors, then ``update()``.

    The accumulated graph is kept in ``self.graph`` (node poses there are the initial guesses given to
    ``add``); :attr:`estimate` holds the current solution. The first node is anchored when nothing else fixes
    the gauge (``config.gauge``). Each :meth:`update` runs one ISAM2 step (plus ``iterations - 1`` extra
    relinearization steps).
    """

    def __init__(self, dim: int, config: OptimizerConfig | None = None) -> None:
        self.config = config or OptimizerConfig()
        self.graph = PoseGraph(dim)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.config.relinearize_threshold)
        params.relinearizeSkip = self.config.relinearize_skip
        params.setOptimizationParams(gtsam.ISAM2GaussNewtonParams(self.config.wildfire_threshold))
        params.setFactorization(self.config.factorization.upper())
        self._isam = gtsam.ISAM2(params)
        self._kernel = _kernel(self.config, dim)
        self._new_nodes: list[int] = []
        self._new_edges: list[Edge] = []
        self._new_priors: list[Prior] = []
        self._in_solver: set[int] = set()
        self._solver_keys: list[int] = []  # the same, sorted (the key order of GTSAM's Values)
        self._anchored = False
        self._cache: dict[int, FloatArray] | None = {}
        self._best: Any = None  # Values of a full back-substitution, when the last update asked for one
        self.updates = 0

    @property
    def dim(self) -> int:
        return self.graph.dim

    # ---- adding
    def add(self, *items: Node | Edge | Prior | Iterable[Node | Edge | Prior]) -> None:
        """Queue nodes, edges and priors (or iterables of them) for the next :meth:`update`."""
        for item in items:
            if isinstance(item, Node | Edge | Prior):
                self._add_one(item)
            else:
                for sub in item:
                    self._add_one(sub)

    def _add_one(self, item: Node | Edge | Prior) -> None:
        if isinstance(item, Node):
            self.graph.insert_node(item)
            self._new_nodes.append(item.id)
        elif isinstance(item, Edge):
            self._new_edges.append(self.graph.insert_edge(item))
        elif isinstance(item, Prior):
            self._new_priors.append(self.graph.add_prior(item.node, item.pose, item.information))
        else:
            raise InputError(f"cannot add {type(item).__name__} to a pose graph")

    def add_node(self, id: int, pose: ArrayLike, **kwargs: Any) -> Node:
        """Queue a node with its initial guess (e.g. the previous estimate composed with odometry)."""
        node = self.graph.add_node(id, pose, **kwargs)
        self._new_nodes.append(node.id)
        return node

    def add_edge(
        self,
        i: int,
        j: int,
        measurement: ArrayLike,
        information: ArrayLike | None = None,
        *,
        kind: EdgeKind | str = EdgeKind.ODOMETRY,
    ) -> Edge:
        edge = self.graph.add_edge(i, j, measurement, information, kind=kind)
        self._new_edges.append(edge)
        return edge

    def add_prior(self, node: int, pose: ArrayLike | None = None, information: ArrayLike | None = None) -> Prior:
        prior = self.graph.add_prior(node, pose, information)
        self._new_priors.append(prior)
        return prior

    # ---- solving
    def _check_pending(self) -> list[int]:
        """Anchors to add; raise if a new node would float free (not joined to anything fixed)."""
        for e in self._new_edges:
            lam = np.linalg.eigvalsh(e.information)[0]
            if lam <= 0:
                raise OptimizationError(
                    f"edge {e.i}->{e.j}: information matrix is not positive definite (min eigenvalue {lam:.3g})"
                )
        for p in self._new_priors:
            if np.linalg.eigvalsh(p.information)[0] <= 0:
                raise OptimizationError(f"prior on {p.node}: information matrix is not positive definite")
        anchors: list[int] = []
        fixed_new = {p.node for p in self._new_priors} | {k for k in self._new_nodes if self.graph.node(k).fixed}
        if not self._anchored and not fixed_new and not self._in_solver:
            if self.config.gauge == "priors":
                raise OptimizationError(
                    "under-constrained graph: no prior and no fixed node yet (add_prior, or gauge='first')"
                )
            if self._new_nodes:
                anchors.append(self._new_nodes[0])
        # Union-find over the new nodes only: the solver's nodes, priors, fixed nodes and anchors form one
        # "grounded" class (root -1); a new node is fine when its edges join it to that class.
        grounded = set(fixed_new) | set(anchors)
        parent: dict[int, int] = {}
        root = -1

        def find(a: int) -> int:
            if a in self._in_solver or a in grounded:
                return root
            parent.setdefault(a, a)
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        parent[root] = root
        for e in self._new_edges:
            ra, rb = find(e.i), find(e.j)
            if ra != rb:
                if ra == root:
                    parent[rb] = root
                else:
                    parent[ra] = rb
        free = [k for k in self._new_nodes if find(k) != root]
        if free:
            raise OptimizationError(
                f"under-constrained update: {_describe_ids(free)} are joined by no edge to the rest of the graph "
                "and have no prior; add their edges before update()"
            )
        return anchors

    def update(self, iterations: int = 1, *, full_backsubstitution: bool = False) -> None:
        """Send the queued items to ISAM2 and run ``iterations`` ISAM2 steps.

        Steps after the first relinearize what moved more than ``relinearize_threshold``. Read the result with
        :meth:`pose` (one node, cheap) or :attr:`estimate` (all nodes). ISAM2's estimate skips
        back-substitution where the update is below ``wildfire_threshold``; ``full_backsubstitution`` makes the
        estimates after this update come from a complete one (slower).
        """
        if iterations < 1:
            raise InputError("iterations must be >= 1")
        dim = self.dim
        anchors = self._check_pending()
        fg = gtsam.NonlinearFactorGraph()
        for e in self._new_edges:
            k = self._kernel if e.kind in self.config.robust_kinds else None
            fg.add(_between(dim, e.i, e.j, e.measurement, _noise(e.information, k)))
        for p in self._new_priors:
            fg.add(_prior(dim, p.node, p.pose, _noise(p.information)))
        anchor_noise = _anchor_noise(dim, self.config.anchor_sigma)
        for k in [*anchors, *(k for k in self._new_nodes if self.graph.node(k).fixed)]:
            fg.add(_prior(dim, k, self.graph.pose(k), anchor_noise))
        values = _values({k: self.graph.pose(k) for k in self._new_nodes}, self._new_nodes)
        try:
            self._isam.update(fg, values)
            for _ in range(iterations - 1):
                self._isam.update()
            self._best = self._isam.calculateBestEstimate() if full_backsubstitution else None
        except RuntimeError as exc:
            raise _wrap_gtsam_error(exc, "ISAM2 update") from None
        if self._new_nodes:
            if self._solver_keys and min(self._new_nodes) < self._solver_keys[-1]:
                self._solver_keys = sorted([*self._solver_keys, *self._new_nodes])
            else:
                self._solver_keys += sorted(self._new_nodes)
        self._in_solver.update(self._new_nodes)
        self._anchored = (
            self._anchored
            or bool(anchors)
            or bool(self.graph.priors)
            or any(n.fixed for n in self.graph.nodes.values())
        )
        self._new_nodes, self._new_edges, self._new_priors = [], [], []
        self.updates += 1
        self._cache = None

    @property
    def estimate(self) -> dict[int, FloatArray]:
        """All poses after the last update (nodes queued since are not included)."""
        if self._cache is None:
            try:
                values = self._best if self._best is not None else self._isam.calculateEstimate()
            except RuntimeError as exc:
                raise _wrap_gtsam_error(exc, "ISAM2 estimate") from None
            ids = [k for k in self.graph.node_ids if k in self._in_solver]
            self._cache = _extract(values, self.dim, ids, self._solver_keys)
        return dict(self._cache)

    def pose(self, id: int) -> FloatArray:
        """The current estimate of one node (computed for that node only)."""
        if id not in self._in_solver:
            raise InputError(f"node {id} has no estimate yet (add it, then update())")
        if self._cache is not None:
            return self._cache[id]
        try:
            if self._best is not None:
                value = self._best.atPose2(id) if self.dim == 2 else self._best.atPose3(id)
            elif self.dim == 2:
                value = self._isam.calculateEstimatePose2(id)
            else:
                value = self._isam.calculateEstimatePose3(id)
        except RuntimeError as exc:
            raise _wrap_gtsam_error(exc, "ISAM2 estimate") from None
        if self.dim == 2:
            out = np.array([value.x(), value.y(), value.theta()])
        else:
            out = from_matrix(np.asarray(value.matrix()))
        out.setflags(write=False)
        return out

    def matrix(self, id: int) -> FloatArray:
        return to_matrix(self.pose(id))

    def covariance(self, id: int) -> FloatArray:
        """Marginal covariance of a node at the current estimate (icpslam tangent order)."""
        if id not in self._in_solver:
            raise InputError(f"node {id} has no estimate yet")
        try:
            return _from_gtsam_covariance(np.asarray(self._isam.marginalCovariance(id)))
        except RuntimeError as exc:
            raise _wrap_gtsam_error(exc, "marginal covariance") from None

    def chi2(self) -> float:
        """chi^2 (no kernel) of the graph sent to the solver so far, at the current estimate."""
        return chi2(self.current_graph())

    def current_graph(self) -> PoseGraph:
        """The part of the graph sent to the solver, with the current estimate as its poses."""
        est = self.estimate
        sub = PoseGraph(self.dim)
        for k in self.graph.node_ids:
            if k in est:
                n = self.graph.node(k)
                sub.insert_node(Node(k, est[k], n.stamp, n.payload, n.fixed))
        for e in self.graph.edges:
            if e.i in est and e.j in est:
                sub.insert_edge(e)
        for p in self.graph.priors:
            if p.node in est:
                sub.add_prior(p.node, p.pose, p.information)
        return sub

    def optimize(self, graph: PoseGraph, *, covariances: bool | Iterable[int] = False) -> OptimizationResult:
        """Replay ``graph`` into this (empty) optimizer node by node, as a pipeline would, then converge.

        Each node is initialized from the estimate of an odometry neighbour composed with that edge when there
        is one (otherwise from its pose in ``graph``); edges are added as soon as both ends exist. After the
        last node, extra updates run until chi^2 changes by less than ``relative_error_tol`` (at most
        ``max_iterations``); the returned poses use a full back-substitution. How closely this matches the
        batch optimum is set by ``relinearize_threshold`` and ``wildfire_threshold``.
        """
        if len(self.graph):
            raise InputError("IncrementalOptimizer.optimize needs an empty optimizer (create a new one)")
        if graph.dim != self.dim:
            raise InputError(f"graph is SE({graph.dim}) but the optimizer is SE({self.dim})")
        check_graph(graph, self.config)
        t0 = time.perf_counter()
        by_node: dict[int, list[Edge]] = {}
        order = {k: n for n, k in enumerate(graph.node_ids)}
        for e in graph.edges:
            by_node.setdefault(max(e.i, e.j, key=order.__getitem__), []).append(e)
        priors: dict[int, list[Prior]] = {}
        for p in graph.priors:
            priors.setdefault(p.node, []).append(p)
        start: dict[int, FloatArray] = {}
        for k in graph.node_ids:
            node = graph.node(k)
            guess = node.pose
            for e in by_node.get(k, []):
                other = e.i if e.j == k else e.j
                if e.kind is EdgeKind.ODOMETRY and other in self._in_solver:
                    Z = e.matrix if e.j == k else np.linalg.inv(e.matrix)
                    guess = pose_vector(self.matrix(other) @ Z, self.dim)
                    break
            start[k] = guess
            self.add(Node(k, guess, node.stamp, node.payload, node.fixed))
            self.add(by_node.get(k, []), priors.get(k, []))
            self.update()
        previous = self.chi2()
        extra = 0
        while extra < self.config.max_iterations:
            self.update(full_backsubstitution=True)
            extra += 1
            current = self.chi2()
            if abs(previous - current) <= self.config.relative_error_tol * max(previous, 1e-12):
                break
            previous = current
        poses = self.estimate
        _check_finite(poses, "isam2")
        elapsed = time.perf_counter() - t0
        cov = {}
        if covariances is not False:
            wanted = graph.node_ids if covariances is True else list(covariances)
            cov = {k: self.covariance(k) for k in wanted}
        final = chi2(graph, poses)
        weights = edge_weights(graph, self.config, poses)
        return OptimizationResult(
            poses=poses,
            input_chi2=chi2(graph),
            initial_chi2=chi2(graph, start),
            final_chi2=final,
            final_cost=robust_cost(graph, self.config, poses),
            iterations=self.updates,
            converged=extra < self.config.max_iterations,
            time_s=elapsed,
            init_time_s=0.0,
            init="incremental",
            algorithm="isam2",
            anchored=(graph.node_ids[0],)
            if not graph.priors and not any(n.fixed for n in graph.nodes.values())
            else (),
            edge_weights=weights,
            covariances=cov,
        )


@dataclass(frozen=True)
class PrunedOptimization:
    """The outcome of :func:`optimize_pruned`: the last solve, the graph it solved (optimized poses, without the
    removed edges) and the edges removed along the way with their chi^2 when they were removed."""

    result: OptimizationResult
    graph: PoseGraph
    removed: tuple[Edge, ...]
    removed_chi2: tuple[float, ...]
    rounds: int


def optimize_pruned(
    optimizer: GtsamOptimizer,
    graph: PoseGraph,
    max_chi2: float,
    *,
    kinds: tuple[EdgeKind, ...] = (EdgeKind.LOOP,),
    rounds: int = 3,
    initial: Mapping[int, ArrayLike] | None = None,
) -> PrunedOptimization:
    """Optimize ``graph``, then remove the edges of ``kinds`` whose chi^2 at the solution exceeds ``max_chi2`` (a
    measurement the solution disagrees with beyond its covariance: a robust kernel only lowers its weight, and a
    down-weighted outlier still pulls) and solve again from the solution; up to ``rounds`` removals.

    With a chi-square quantile as ``max_chi2`` (e.g. 16.27, 99.9 % for 3 degrees of freedom) an edge that agrees
    with the others within its covariance stays.
    """
    if rounds < 0:
        raise InputError("rounds must be >= 0")
    res = optimizer.optimize(graph, initial=initial)
    current = res.apply(graph)
    removed: list[Edge] = []
    removed_chi2: list[float] = []
    done = 0
    for _ in range(rounds):
        c2 = edge_chi2(current)
        bad = [n for n, e in enumerate(current.edges) if e.kind in kinds and c2[n] > max_chi2]
        if not bad:
            break
        drop = set(bad)
        removed += [current.edges[n] for n in bad]
        removed_chi2 += [float(c2[n]) for n in bad]
        pruned = current.copy()
        pruned.replace_edges(e for n, e in enumerate(current.edges) if n not in drop)
        res = optimizer.optimize(pruned, initial={k: pruned.pose(k) for k in pruned.node_ids})
        current = res.apply(pruned)
        done += 1
    return PrunedOptimization(res, current, tuple(removed), tuple(removed_chi2), done)


def make_optimizer(config: OptimizerConfig | None = None) -> Optimizer:
    """The default batch optimizer for ``config``."""
    return GtsamOptimizer(config)
