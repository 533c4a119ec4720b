"""Pose graphs in SE(2) and SE(3): nodes, relative-pose edges with information matrices, priors.

This module is pure NumPy (no solver): it holds the data, checks it, evaluates chi^2 and builds initial guesses.
Solvers live in :mod:`icpslam.posegraph.optimizer` (GTSAM behind a small protocol), files in
:mod:`icpslam.posegraph.io`.

Conventions (the same as :mod:`icpslam.geometry`):

- A node's pose is ``T_world_node``. Stored as a vector: SE(2) ``(x, y, theta)``, SE(3)
  ``(x, y, z, qw, qx, qy, qz)`` (quaternion w first, kept exactly as given and normalized only when used). Every
  function that takes a pose also accepts the 3x3 / 4x4 matrix.
- An edge ``i -> j`` measures ``T_i_j`` (the pose of node j in the frame of node i).
- Its error is the logarithm ``e = Log(Z^-1 T_i^-1 T_j)`` in the tangent order of icpslam, translation first:
  SE(2) (v_x, v_y, omega), SE(3) (v, omega), and ``chi^2 = e^T I e``. This is exactly the residual GTSAM
  minimizes (its BetweenFactor uses the full Logmap), so a reported chi^2 is the objective of the solver.
  ``error="g2o"`` gives g2o's definition instead (translation of the delta, and theta in 2D or twice the
  quaternion vector part in 3D), equal to first order, used to compare with g2o.
- Information matrices are the inverse covariances of that error (rotation in rad). g2o's 3D files weight the
  quaternion vector part (half the rotation vector): :mod:`~icpslam.posegraph.io` converts them on reading.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError
from icpslam.geometry import se2, se3

FloatArray = NDArray[np.float64]

POSE_SIZE = {2: 3, 3: 7}
"""Length of a pose vector: SE(2) (x, y, theta), SE(3) (x, y, z, qw, qx, qy, qz)."""
TANGENT_DIM = {2: 3, 3: 6}
"""Size of the error / information matrix: 3 in SE(2), 6 in SE(3)."""


class EdgeKind(StrEnum):
    """What an edge (or prior) is; the optimizer puts robust kernels on loop and inter-robot edges."""

    ODOMETRY = "odometry"
    LOOP = "loop"
    PRIOR = "prior"
    INTER_ROBOT = "inter_robot"


# --------------------------------------------------------------------------------------------------------------
# pose conversions


def _frozen(a: FloatArray) -> FloatArray:
    a.setflags(write=False)
    return a


def pose_dim(pose: ArrayLike) -> int:
    """2 or 3 from the shape of a pose vector or matrix."""
    shape = np.shape(pose)
    if shape in ((3,), (3, 3)):
        return 2
    if shape in ((7,), (4, 4)):
        return 3
    raise InputError(f"a pose is (x, y, theta), (x, y, z, qw, qx, qy, qz), a 3x3 or a 4x4 matrix; got shape {shape}")


def pose_vector(pose: ArrayLike, dim: int | None = None) -> FloatArray:
    """A validated, read-only pose vector from a vector or a homogeneous matrix (see module docstring)."""
    a = np.array(pose, dtype=float)
    d = pose_dim(a) if dim is None else dim
    if d not in (2, 3):
        raise InputError(f"dim must be 2 or 3, got {dim}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"pose contains NaN or inf: {a.tolist()}")
    if a.ndim == 2:
        n = d + 1
        if a.shape != (n, n):
            raise InputError(f"an SE({d}) pose matrix must be {n}x{n}, got {a.shape}")
        R = a[:d, :d]
        if np.abs(R.T @ R - np.eye(d)).max() > 1e-6 or np.linalg.det(R) < 0:
            raise InputError("pose matrix rotation block is not a rotation (R^T R != I or det < 0)")
        if d == 2:
            v = se2.to_xytheta(a)
        else:
            v = np.concatenate([a[:3, 3], se3.matrix_to_quat(R)])
    else:
        if a.shape != (POSE_SIZE[d],):
            raise InputError(f"an SE({d}) pose vector has {POSE_SIZE[d]} components, got shape {a.shape}")
        v = a
        if d == 3 and np.linalg.norm(v[3:]) < 1e-9:
            raise InputError("pose quaternion (qw, qx, qy, qz) is zero")
    return _frozen(v)


def to_matrix(poses: ArrayLike) -> FloatArray:
    """Pose vectors -> homogeneous matrices: (3,) -> 3x3, (7,) -> 4x4, batched over leading dimensions."""
    p = np.asarray(poses, dtype=float)
    if p.shape[-1] == 3:
        return se2.from_xytheta(p)
    if p.shape[-1] == 7:
        return se3.from_rt(se3.quat_to_matrix(p[..., 3:]), p[..., :3])
    raise InputError(f"pose vectors have 3 or 7 components, got shape {p.shape}")


def from_matrix(T: ArrayLike) -> FloatArray:
    """Homogeneous matrices -> pose vectors (batched); inverse of :func:`to_matrix` up to quaternion sign."""
    M = np.asarray(T, dtype=float)
    if M.shape[-2:] == (3, 3):
        return se2.to_xytheta(M)
    if M.shape[-2:] == (4, 4):
        return np.concatenate([M[..., :3, 3], se3.matrix_to_quat(M[..., :3, :3])], -1)
    raise InputError(f"pose matrices are 3x3 or 4x4, got shape {M.shape}")


ErrorKind = Literal["lie", "g2o"]


def relative_error(T_i: ArrayLike, T_j: ArrayLike, Z_i_j: ArrayLike, error: ErrorKind = "lie") -> FloatArray:
    """Error vectors of relative measurements (batched matrices): e = Log(Z^-1 T_i^-1 T_j).

    ``error="lie"``: the SE(2) / SE(3) logarithm (v, omega). ``error="g2o"``: g2o's error, the translation of the
    delta and its angle (2D) or twice its quaternion vector part with qw >= 0 (3D, so that the same information
    matrix applies).
    """
    Ti, Tj, Z = (np.asarray(a, dtype=float) for a in (T_i, T_j, Z_i_j))
    if Ti.shape[-1] == 3:
        E = se2.inverse(Z) @ se2.inverse(Ti) @ Tj
        if error == "lie":
            return se2.log(E)
        return np.stack([E[..., 0, 2], E[..., 1, 2], np.arctan2(E[..., 1, 0], E[..., 0, 0])], -1)
    E = se3.inverse(Z) @ se3.inverse(Ti) @ Tj
    if error == "lie":
        return se3.log(E)
    q = se3.matrix_to_quat(E[..., :3, :3])  # w >= 0
    return np.concatenate([E[..., :3, 3], 2.0 * q[..., 1:]], -1)


# --------------------------------------------------------------------------------------------------------------
# information matrices


def validate_information(information: ArrayLike | None, dim: int, what: str = "information") -> FloatArray:
    """A read-only symmetric information matrix of the right size (identity when None).

    Finite and symmetric are required; positive definiteness is not (see :func:`classify_information` and
    :func:`repair_information`): the optimizer refuses matrices that are not positive definite.
    """
    n = TANGENT_DIM[dim]
    if information is None:
        return _frozen(np.eye(n))
    I = np.array(information, dtype=float)
    if I.shape != (n, n):
        raise InputError(f"{what} must be {n}x{n} in SE({dim}), got shape {I.shape}")
    if not np.all(np.isfinite(I)):
        raise InputError(f"{what} contains NaN or inf")
    scale = max(float(np.abs(I).max()), 1e-300)
    if np.abs(I - I.T).max() > 1e-9 * scale:
        raise InputError(f"{what} is not symmetric (max |I - I^T| = {np.abs(I - I.T).max():.3g})")
    return _frozen(I)


def min_eigenvalue(information: ArrayLike) -> float:
    """Smallest eigenvalue of the symmetric part."""
    I = np.asarray(information, dtype=float)
    return float(np.linalg.eigvalsh(0.5 * (I + I.T))[0])


@dataclass(frozen=True)
class InformationRepair:
    """One information matrix that was not positive definite, and what was done with it."""

    index: int
    """Index in ``graph.edges`` (in ``graph.priors`` when ``is_prior``)."""
    i: int
    j: int
    eigenvalues: tuple[float, ...]
    """Eigenvalues before the repair, ascending."""
    floor: float
    """Eigenvalue floor of the repair rule (0 when the matrix was kept as is)."""
    line: int | None = None
    """Line in the file it came from, when read from a file."""
    is_prior: bool = False

    def describe(self) -> str:
        where = f" (line {self.line})" if self.line is not None else ""
        ev = ", ".join(f"{v:.4g}" for v in self.eigenvalues)
        what = f"prior on {self.i}" if self.is_prior else f"edge {self.i}->{self.j}"
        return f"{what}{where}: eigenvalues [{ev}]"


def repaired_information(information: ArrayLike, rel_floor: float = 1e-6) -> tuple[FloatArray, float]:
    """The repair rule for an information matrix that is not positive definite.

    Eigenvalue clipping: with I = V diag(lambda) V^T (symmetric part), every eigenvalue below
    ``floor = rel_floor * lambda_max`` is raised to the floor. Clipping at 0 is the nearest positive
    semi-definite matrix in the Frobenius norm (Higham 1988); the small positive floor keeps the direction weakly
    constrained instead of free. Returns (repaired matrix, floor). A matrix with no positive eigenvalue carries no
    usable information and raises :class:`InputError`.
    """
    I = np.asarray(information, dtype=float)
    S = 0.5 * (I + I.T)
    lam, V = np.linalg.eigh(S)
    if lam[-1] <= 0.0:
        raise InputError(f"information matrix has no positive eigenvalue ({lam.tolist()}): it cannot be repaired")
    floor = rel_floor * float(lam[-1])
    fixed = (V * np.maximum(lam, floor)) @ V.T
    return 0.5 * (fixed + fixed.T), floor


# --------------------------------------------------------------------------------------------------------------
# graph elements


@dataclass(frozen=True, eq=False)
class Node:
    """A pose in the graph. ``payload`` references the keyframe data (scan id, file name) kept elsewhere."""

    id: int
    pose: FloatArray
    stamp: float | None = None
    payload: str | int | None = None
    fixed: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "id", _node_id(self.id))
        object.__setattr__(self, "pose", pose_vector(self.pose))
        if self.stamp is not None and not np.isfinite(self.stamp):
            raise InputError(f"node {self.id}: stamp must be finite")

    @property
    def dim(self) -> int:
        return 2 if self.pose.shape == (3,) else 3

    @property
    def matrix(self) -> FloatArray:
        """T_world_node as a 3x3 / 4x4 matrix."""
        return to_matrix(self.pose)


@dataclass(frozen=True, eq=False)
class Edge:
    """A relative-pose measurement ``T_i_j`` with its information matrix (see the module docstring)."""

    i: int
    j: int
    measurement: FloatArray
    information: FloatArray
    kind: EdgeKind = EdgeKind.ODOMETRY
    source_format: str | None = field(default=None, repr=False)
    """Set by readers: the file format the edge was read from, with ``source_values`` its numbers as written.
    Writers of the same format reuse them when they still convert to exactly this edge, so that a file read and
    written again is unchanged even where the format needs a conversion (TORO's frame, iSAM's Euler angles)."""
    source_values: tuple[float, ...] | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "i", _node_id(self.i))
        object.__setattr__(self, "j", _node_id(self.j))
        if self.i == self.j:
            raise InputError(f"edge {self.i}->{self.j} connects a node to itself")
        try:
            z = pose_vector(self.measurement)
        except InputError as exc:
            raise InputError(f"edge {self.i}->{self.j}: measurement: {exc}") from None
        object.__setattr__(self, "measurement", z)
        dim = 2 if z.shape == (3,) else 3
        object.__setattr__(
            self, "information", validate_information(self.information, dim, f"edge {self.i}->{self.j} information")
        )
        kind = EdgeKind(self.kind)
        if kind is EdgeKind.PRIOR:
            raise InputError(f"edge {self.i}->{self.j}: a prior is unary, use PoseGraph.add_prior")
        object.__setattr__(self, "kind", kind)

    @property
    def dim(self) -> int:
        return 2 if self.measurement.shape == (3,) else 3

    @property
    def matrix(self) -> FloatArray:
        """The measured T_i_j as a matrix."""
        return to_matrix(self.measurement)


@dataclass(frozen=True, eq=False)
class Prior:
    """A unary measurement of a node's pose T_world_node; one prior (or a fixed node) fixes the gauge."""

    node: int
    pose: FloatArray
    information: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "node", _node_id(self.node))
        z = pose_vector(self.pose)
        object.__setattr__(self, "pose", z)
        dim = 2 if z.shape == (3,) else 3
        object.__setattr__(
            self, "information", validate_information(self.information, dim, f"prior on {self.node} information")
        )

    @property
    def kind(self) -> EdgeKind:
        return EdgeKind.PRIOR


def _node_id(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise InputError(f"node ids are non-negative integers, got {value!r}")
    v = int(value)
    if v < 0:
        raise InputError(f"node ids are non-negative integers, got {v}")
    return v


# --------------------------------------------------------------------------------------------------------------
# the graph


class PoseGraph:
    """An SE(2) (``dim=2``) or SE(3) (``dim=3``) pose graph.

    Nodes keep their insertion order (the first one is the default gauge anchor). Edges must join existing
    nodes. Everything stored is validated and read-only; change a pose with :meth:`set_pose` or
    :meth:`with_poses`.
    """

    def __init__(self, dim: int) -> None:
        if dim not in (2, 3):
            raise InputError(f"a pose graph is 2D or 3D, got dim={dim}")
        self.dim = dim
        self._nodes: dict[int, Node] = {}
        self._edges: list[Edge] = []
        self._priors: list[Prior] = []
        self._edge_cache: tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray] | None = None

    # ---- building
    def add_node(
        self,
        id: int,
        pose: ArrayLike,
        *,
        stamp: float | None = None,
        payload: str | int | None = None,
        fixed: bool = False,
    ) -> Node:
        """Add a node; a duplicate id raises :class:`InputError`."""
        return self.insert_node(Node(id, np.asarray(pose, dtype=float), stamp, payload, fixed))

    def insert_node(self, node: Node) -> Node:
        if node.dim != self.dim:
            raise InputError(f"node {node.id} is SE({node.dim}) but the graph is SE({self.dim})")
        if node.id in self._nodes:
            raise InputError(f"duplicate node id {node.id}: the graph already has a node with this id")
        self._nodes[node.id] = node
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
        """Add the measurement ``T_i_j`` (vector or matrix) with its information (identity when None)."""
        z = np.asarray(measurement, dtype=float)
        if not np.all(np.isfinite(z)):
            raise InputError(f"edge {i}->{j}: measurement contains NaN or inf: {z.tolist()}")
        info = np.eye(TANGENT_DIM[self.dim]) if information is None else information
        return self.insert_edge(Edge(i, j, z, np.asarray(info, dtype=float), EdgeKind(kind)))

    def insert_edge(self, edge: Edge) -> Edge:
        if edge.dim != self.dim:
            raise InputError(f"edge {edge.i}->{edge.j} is SE({edge.dim}) but the graph is SE({self.dim})")
        for n in (edge.i, edge.j):
            if n not in self._nodes:
                raise InputError(f"edge {edge.i}->{edge.j}: node {n} does not exist (add_node first)")
        self._edges.append(edge)
        self._edge_cache = None
        return edge

    def add_prior(self, node: int, pose: ArrayLike | None = None, information: ArrayLike | None = None) -> Prior:
        """Add a prior on a node's pose (its current pose when None; identity information when None).

        One prior anywhere in a connected graph fixes the gauge; its strength does not change the optimum.
        """
        if node not in self._nodes:
            raise InputError(f"prior on node {node}: node does not exist (add_node first)")
        p = self._nodes[node].pose if pose is None else np.asarray(pose, dtype=float)
        info = np.eye(TANGENT_DIM[self.dim]) if information is None else information
        prior = Prior(node, p, np.asarray(info, dtype=float))
        if prior.pose.shape != (POSE_SIZE[self.dim],):
            raise InputError(f"prior on node {node} is not an SE({self.dim}) pose")
        self._priors.append(prior)
        return prior

    def set_pose(self, id: int, pose: ArrayLike) -> None:
        """Replace a node's pose (its other fields are kept)."""
        old = self.node(id)
        self._nodes[id] = Node(id, np.asarray(pose, dtype=float), old.stamp, old.payload, old.fixed)
        if self._nodes[id].dim != self.dim:
            self._nodes[id] = old
            raise InputError(f"node {id}: pose is not SE({self.dim})")

    def set_fixed(self, id: int, fixed: bool = True) -> None:
        old = self.node(id)
        self._nodes[id] = Node(id, old.pose, old.stamp, old.payload, fixed)

    def replace_edges(self, edges: Iterable[Edge]) -> None:
        """Replace all edges at once (same validation as :meth:`insert_edge`)."""
        old = self._edges
        self._edges = []
        self._edge_cache = None
        try:
            for e in edges:
                self.insert_edge(e)
        except InputError:
            self._edges = old
            raise

    # ---- access
    @property
    def nodes(self) -> Mapping[int, Node]:
        return _ReadOnlyDict(self._nodes)

    @property
    def edges(self) -> tuple[Edge, ...]:
        return tuple(self._edges)

    @property
    def priors(self) -> tuple[Prior, ...]:
        return tuple(self._priors)

    @property
    def node_ids(self) -> list[int]:
        """Node ids in insertion order."""
        return list(self._nodes)

    def __len__(self) -> int:
        return len(self._nodes)

    def __contains__(self, id: object) -> bool:
        return id in self._nodes

    def node(self, id: int) -> Node:
        try:
            return self._nodes[id]
        except KeyError:
            raise InputError(f"no node with id {id}") from None

    def pose(self, id: int) -> FloatArray:
        """Pose vector of a node."""
        return self.node(id).pose

    def matrix(self, id: int) -> FloatArray:
        """T_world_node of a node as a matrix."""
        return self.node(id).matrix

    def poses(self, ids: Iterable[int] | None = None) -> FloatArray:
        """(N, 3) or (N, 7) pose vectors in insertion order (or in the order of ``ids``)."""
        order = self.node_ids if ids is None else list(ids)
        if not order:
            return np.zeros((0, POSE_SIZE[self.dim]))
        return np.stack([self.node(i).pose for i in order])

    def positions(self) -> FloatArray:
        """(N, 2) or (N, 3) node positions in insertion order."""
        return self.poses()[:, : self.dim].copy()

    def count_kinds(self) -> dict[str, int]:
        out = {k.value: 0 for k in EdgeKind}
        for e in self._edges:
            out[e.kind.value] += 1
        out[EdgeKind.PRIOR.value] = len(self._priors)
        return out

    def __repr__(self) -> str:
        return (
            f"PoseGraph(dim={self.dim}, nodes={len(self._nodes)}, edges={len(self._edges)}, priors={len(self._priors)})"
        )

    # ---- copies
    def copy(self) -> PoseGraph:
        g = PoseGraph(self.dim)
        g._nodes = dict(self._nodes)
        g._edges = list(self._edges)
        g._edge_cache = self._edge_cache
        g._priors = list(self._priors)
        return g

    def with_poses(self, poses: Mapping[int, ArrayLike]) -> PoseGraph:
        """A copy whose nodes listed in ``poses`` get new poses (others are kept)."""
        g = self.copy()
        for k, p in poses.items():
            g.set_pose(k, p)
        return g

    # ---- analysis
    def edge_arrays(self) -> tuple[NDArray[np.int64], NDArray[np.int64], FloatArray, FloatArray]:
        """(i, j, measurement vectors (M, 3|7), information (M, n, n)) of all edges (cached, read-only)."""
        if self._edge_cache is not None:
            return self._edge_cache
        m, d = len(self._edges), self.dim
        if m == 0:
            n = TANGENT_DIM[d]
            return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, POSE_SIZE[d])), np.zeros((0, n, n)))
        ii = np.fromiter((e.i for e in self._edges), np.int64, m)
        jj = np.fromiter((e.j for e in self._edges), np.int64, m)
        Z = np.stack([e.measurement for e in self._edges])
        I = np.stack([e.information for e in self._edges])
        for a in (ii, jj, Z, I):
            a.setflags(write=False)
        self._edge_cache = (ii, jj, Z, I)
        return self._edge_cache

    def components(self) -> list[list[int]]:
        """Connected components over the edges (priors connect nothing), largest first; ids in insertion order."""
        index = {k: n for n, k in enumerate(self._nodes)}
        parent = list(range(len(index)))

        def find(a: int) -> int:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for e in self._edges:
            ra, rb = find(index[e.i]), find(index[e.j])
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
        groups: dict[int, list[int]] = {}
        for k, n in index.items():
            groups.setdefault(find(n), []).append(k)
        return sorted(groups.values(), key=lambda g: (-len(g), index[g[0]]))

    def non_positive_definite(self) -> list[InformationRepair]:
        """Edges and priors whose information is not positive definite (nothing is changed)."""
        out: list[InformationRepair] = []
        if self._edges:
            lams = np.linalg.eigvalsh(self.edge_arrays()[3])
            for k in np.flatnonzero(lams[:, 0] <= 0.0).tolist():
                e = self._edges[k]
                out.append(InformationRepair(k, e.i, e.j, tuple(float(v) for v in lams[k]), 0.0))
        for k, p in enumerate(self._priors):
            lam = np.linalg.eigvalsh(p.information)
            if lam[0] <= 0.0:
                out.append(InformationRepair(k, p.node, p.node, tuple(float(v) for v in lam), 0.0, is_prior=True))
        return out


class _ReadOnlyDict(Mapping[int, Node]):
    def __init__(self, d: dict[int, Node]) -> None:
        self._d = d

    def __getitem__(self, k: int) -> Node:
        return self._d[k]

    def __iter__(self) -> Iterator[int]:
        return iter(self._d)

    def __len__(self) -> int:
        return len(self._d)


# --------------------------------------------------------------------------------------------------------------
# chi^2, repair, initial guesses


def edge_errors(graph: PoseGraph, poses: Mapping[int, ArrayLike] | None = None, error: ErrorKind = "lie") -> FloatArray:
    """(M, 3|6) error vectors of all edges at the graph's poses (or at ``poses``, a full id -> pose map)."""
    ii, jj, Z, _ = graph.edge_arrays()
    if len(ii) == 0:
        return np.zeros((0, TANGENT_DIM[graph.dim]))
    T = _pose_matrices(graph, poses)
    return relative_error(T[ii], T[jj], to_matrix(Z), error)


def edge_chi2(graph: PoseGraph, poses: Mapping[int, ArrayLike] | None = None, error: ErrorKind = "lie") -> FloatArray:
    """Per-edge e^T I e (see the module docstring for e)."""
    _, _, _, I = graph.edge_arrays()
    e = edge_errors(graph, poses, error)
    return np.einsum("mi,mij,mj->m", e, I, e)


def chi2(
    graph: PoseGraph,
    poses: Mapping[int, ArrayLike] | None = None,
    *,
    priors: bool = True,
    error: ErrorKind = "lie",
) -> float:
    """Sum of e^T I e over the edges (and the priors unless ``priors=False``); no robust kernel."""
    total = float(edge_chi2(graph, poses, error).sum())
    if priors and graph.priors:
        T = _pose_matrices(graph, poses)
        idx = np.array([p.node for p in graph.priors])
        Zp = to_matrix(np.stack([p.pose for p in graph.priors]))
        Ip = np.stack([p.information for p in graph.priors])
        eye = np.broadcast_to(np.eye(graph.dim + 1), Zp.shape)
        e = relative_error(eye, T[idx], Zp, error)
        total += float(np.einsum("mi,mij,mj->", e, Ip, e))
    return total


def _pose_matrices(graph: PoseGraph, poses: Mapping[int, ArrayLike] | None) -> FloatArray:
    """Dense array of pose matrices indexed by node id (ids are small non-negative ints in practice)."""
    ids = graph.node_ids
    size = max(ids) + 1 if ids else 0
    T = np.zeros((size, graph.dim + 1, graph.dim + 1))
    if poses is None:
        vec = graph.poses()
    else:
        missing = [k for k in ids if k not in poses]
        if missing:
            raise InputError(f"poses missing for {len(missing)} nodes, e.g. {missing[:5]}")
        vec = np.stack([np.asarray(poses[k], dtype=float) for k in ids])
        if vec.shape[1:] != (POSE_SIZE[graph.dim],):
            vec = np.stack([pose_vector(poses[k], graph.dim) for k in ids])
    T[np.asarray(ids)] = to_matrix(vec)
    return T


def repair_information(
    graph: PoseGraph, *, rel_floor: float = 1e-6, mode: Literal["clip", "raise", "keep"] = "clip"
) -> list[InformationRepair]:
    """Find the edges and priors whose information is not positive definite and apply the repair rule.

    ``mode="clip"`` replaces each with :func:`repaired_information` (in place, returning one record per
    matrix); ``"raise"`` raises :class:`InputError` listing them; ``"keep"`` only reports (the optimizer will
    then refuse the graph).
    """
    bad = graph.non_positive_definite()
    if not bad or mode == "keep":
        return bad
    if mode == "raise":
        listing = "; ".join(b.describe() for b in bad[:5])
        raise InputError(f"{len(bad)} information matrices are not positive definite: {listing}")
    out: list[InformationRepair] = []
    for b in bad:
        if b.is_prior:
            p = graph._priors[b.index]
            info, floor = repaired_information(p.information, rel_floor)
            graph._priors[b.index] = Prior(p.node, p.pose, info)
        else:
            e = graph._edges[b.index]
            info, floor = repaired_information(e.information, rel_floor)
            graph._edges[b.index] = Edge(e.i, e.j, e.measurement, info, e.kind, e.source_format, e.source_values)
            graph._edge_cache = None
        out.append(InformationRepair(b.index, b.i, b.j, b.eigenvalues, floor, b.line, b.is_prior))
    return out


def chain_initial_guess(graph: PoseGraph, anchors: Mapping[int, ArrayLike] | None = None) -> dict[int, FloatArray]:
    """Initial poses by composing edge measurements outward from anchor nodes along a spanning tree.

    Odometry edges are preferred (0-1 breadth-first search: an odometry edge costs 0, any other edge 1), so a
    sequential graph is initialized by chaining its i -> i+1 edges. ``anchors`` default to the first node at its
    current pose. A component that no anchor reaches starts at its first node's current pose.
    """
    if len(graph) == 0:
        return {}
    first = graph.node_ids[0]
    start = {first: graph.pose(first)} if anchors is None else {k: v for k, v in anchors.items() if k in graph}
    adj: dict[int, list[tuple[int, int, bool]]] = {k: [] for k in graph.node_ids}
    for n, e in enumerate(graph.edges):
        adj[e.i].append((e.j, n, True))
        adj[e.j].append((e.i, n, False))
    Zm = to_matrix(np.stack([e.measurement for e in graph.edges])) if graph.edges else None
    inv = se2.inverse if graph.dim == 2 else se3.inverse
    T: dict[int, FloatArray] = {}
    dist: dict[int, int] = {}
    parent: dict[int, tuple[int, int, bool]] = {}

    def search(sources: Mapping[int, ArrayLike]) -> None:
        queue: deque[int] = deque()
        for k in sources:
            dist[k] = 0
            queue.append(k)
        while queue:
            u = queue.popleft()
            if u in T:
                continue
            if u in parent:
                p, n, forward = parent[u]
                assert Zm is not None
                T[u] = T[p] @ (Zm[n] if forward else inv(Zm[n]))
            else:
                T[u] = to_matrix(pose_vector(sources[u], graph.dim))
            for v, n, forward in adj[u]:
                if v in T or v in sources:
                    continue
                w = 0 if graph.edges[n].kind is EdgeKind.ODOMETRY else 1
                if v not in dist or dist[u] + w < dist[v]:
                    dist[v] = dist[u] + w
                    parent[v] = (u, n, forward)
                    if w == 0:
                        queue.appendleft(v)
                    else:
                        queue.append(v)

    search(start)
    for k in graph.node_ids:
        if k not in T:
            search({k: graph.pose(k)})
    out = {k: _frozen(from_matrix(T[k])) for k in graph.node_ids}
    # Keep the anchors' given vectors exactly (no matrix round trip).
    for k, p in start.items():
        if k in out:
            out[k] = pose_vector(p, graph.dim)
    return out
