"""Pose-graph files: g2o (2D and 3D), TORO and iSAM, read and written so that a round trip is exact.

Formats (one record per line, ``#`` comments and blank lines ignored, unknown tags counted and skipped):

g2o 2D
    ``VERTEX_SE2 id x y theta``; ``EDGE_SE2 i j x y theta I11 I12 I13 I22 I23 I33`` (upper triangle of the
    information, row by row); ``EDGE_PRIOR_SE2 id x y theta I11 .. I33``; ``FIX id ..``.
g2o 3D
    ``VERTEX_SE3:QUAT id x y z qx qy qz qw``; ``EDGE_SE3:QUAT i j x y z qx qy qz qw`` + 21 upper-triangular
    information values, translation first. g2o's rotation error is the quaternion vector part (half the rotation
    vector), so the rotation block is divided by 4 and the cross block by 2 on reading (exact powers of two)
    to give the information of (v, omega) used here. ``EDGE_SE3_PRIOR id param ..`` with an identity
    ``PARAMS_SE3OFFSET param 0 0 0 0 0 0 1``; ``FIX id ..``.
TORO 2D
    ``VERTEX2 id x y theta``; ``EDGE2 i j dx dy dtheta Ixx Ixy Iyy Itt Ixt Iyt`` (TORO's order). TORO's
    translation error is expressed in the frame of node i, g2o's in the frame of the measurement, so the
    translation rows and columns are rotated by the measured angle: I = J^T I_toro J, J = diag(R(dtheta), 1).
    (SE-Sync's ``csail_sesync.g2o`` is exactly this conversion of ``csail.toro.graph``.)
iSAM
    ``EDGE3 i j x y z roll pitch yaw`` + 21 upper-triangular values of the **square-root** information S
    (I = S^T S) in the order (x, y, z, roll, pitch, yaw), R = Rz(yaw) Ry(pitch) Rx(roll); iSAM 2D
    ``EDGE2``/``ODOMETRY i j x y theta sxx sxy sxt syy syt stt`` likewise. iSAM's error is the difference of
    parameter vectors of the relative pose expressed in frame i, so I = J^T S^T S J with
    J = diag(R_z, W^-1) (W maps Euler-angle rates to body angular velocity). Edges only.

Files with edges and no vertices get their poses by chaining the odometry edges (see
:func:`~icpslam.posegraph.graph.chain_initial_guess`). Edges with ``|i - j| == 1`` are read as odometry, others
as loop closures. Information matrices that are not positive definite are reported per edge in the
:class:`ReadReport` and repaired by :func:`~icpslam.posegraph.graph.repaired_information` (eigenvalue clipping)
unless ``repair="keep"`` or ``"raise"``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from icpslam.errors import DataFormatError, InputError
from icpslam.geometry import se2, se3
from icpslam.inputs import iter_lines, require_file
from icpslam.outputs import atomic_open
from icpslam.posegraph.graph import (
    Edge,
    EdgeKind,
    FloatArray,
    InformationRepair,
    Node,
    PoseGraph,
    chain_initial_guess,
    repair_information,
)

Format = Literal["g2o", "toro", "isam"]
FORMATS: tuple[str, ...] = ("g2o", "toro", "isam")
_SUFFIX_FORMAT = {".g2o": "g2o", ".graph": "toro", ".toro": "toro", ".isam": "isam"}
_FORMAT_SUFFIX = {"g2o": ".g2o", "toro": ".graph", "isam": ".txt"}
_TAG_FORMAT = {
    "VERTEX_SE2": "g2o",
    "EDGE_SE2": "g2o",
    "VERTEX_SE3:QUAT": "g2o",
    "EDGE_SE3:QUAT": "g2o",
    "VERTEX2": "toro",
    "EDGE2": "toro",
    "EDGE3": "isam",
}

# g2o 3D: information of (t, qvec) -> information of (t, omega), qvec ~ omega / 2 (exact powers of two).
_G2O_QUAT_SCALE = np.array([1.0, 1.0, 1.0, 0.5, 0.5, 0.5])


@dataclass
class ReadReport:
    """What a reader found besides the graph: counts, skipped tags, repaired information matrices."""

    path: str
    format: str
    dim: int
    vertices: int = 0
    edges: int = 0
    priors: int = 0
    fixed: int = 0
    skipped: dict[str, int] = field(default_factory=dict)
    """Unknown tag -> number of lines skipped."""
    not_positive_definite: list[InformationRepair] = field(default_factory=list)
    """Every edge whose information was not positive definite (with the repair applied, if any)."""
    repair: str = "clip"
    initialized_from_edges: bool = False
    """True when the file had no vertices and the poses were chained from the odometry edges."""
    duplicate_edges: int = 0
    """Edges joining a pair of nodes that an earlier edge already joins (kept: they are measurements)."""
    duplicate_pairs: int = 0
    """Distinct node pairs joined by more than one edge."""

    def lines(self) -> list[str]:
        """A short human-readable summary."""
        out = [f"{self.path}: {self.format} SE({self.dim}), {self.vertices} vertices, {self.edges} edges"]
        if self.priors or self.fixed:
            out.append(f"  {self.priors} priors, {self.fixed} fixed nodes")
        if self.initialized_from_edges:
            out.append("  no vertices: initial poses chained from the odometry edges")
        if self.duplicate_edges:
            out.append(
                f"  {self.duplicate_pairs} node pairs joined by more than one edge ({self.duplicate_edges} extra "
                "edges, kept)"
            )
        if self.skipped:
            tags = ", ".join(f"{k} x{v}" for k, v in sorted(self.skipped.items()))
            out.append(f"  skipped unknown tags: {tags}")
        if self.not_positive_definite:
            action = {"clip": "repaired by eigenvalue clipping", "keep": "kept as is"}.get(self.repair, self.repair)
            out.append(f"  {len(self.not_positive_definite)} information matrices not positive definite ({action}):")
            out.extend(f"    {r.describe()}" for r in self.not_positive_definite[:10])
            if len(self.not_positive_definite) > 10:
                out.append(f"    ... {len(self.not_positive_definite) - 10} more")
        return out


# --------------------------------------------------------------------------------------------------------------
# conversions between file numbers and the model (each a pure function, used by reader and writer alike)


_TRIU = {n: np.triu_indices(n) for n in (3, 6)}


def _sym_from_upper(values: FloatArray, n: int) -> FloatArray:
    r, c = _TRIU[n]
    M = np.empty((n, n))
    M[r, c] = values
    M[c, r] = values
    return M


def _upper(M: FloatArray) -> FloatArray:
    return M[_TRIU[M.shape[0]]]


def _g2o3d_info_in(values: FloatArray) -> FloatArray:
    return _sym_from_upper(values, 6) * np.outer(_G2O_QUAT_SCALE, _G2O_QUAT_SCALE)


def _g2o3d_info_out(I: FloatArray) -> FloatArray:
    return _upper(I / np.outer(_G2O_QUAT_SCALE, _G2O_QUAT_SCALE))


def _quat_in(xyzw: FloatArray) -> FloatArray:
    return np.array([xyzw[3], xyzw[0], xyzw[1], xyzw[2]])


def _quat_out(wxyz: FloatArray) -> FloatArray:
    return np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])


def _toro_jacobian(theta: float) -> FloatArray:
    J = np.eye(3)
    J[:2, :2] = se2.rot2(theta)
    return J


def _toro_edge_in(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """TORO numbers (dx dy dth Ixx Ixy Iyy Itt Ixt Iyt) -> (measurement, information)."""
    xx, xy, yy, tt, xt, yt = v[3:9]
    A = np.array([[xx, xy, xt], [xy, yy, yt], [xt, yt, tt]])
    J = _toro_jacobian(float(v[2]))
    I = J.T @ A @ J
    return v[:3].copy(), 0.5 * (I + I.T)


def _toro_edge_out(z: FloatArray, I: FloatArray) -> list[float]:
    Jinv = _toro_jacobian(float(z[2])).T
    A = Jinv.T @ I @ Jinv
    return [*z.tolist(), A[0, 0], 0.5 * (A[0, 1] + A[1, 0]), A[1, 1], A[2, 2], A[0, 2], A[1, 2]]


def _euler_rate_matrix(roll: float, pitch: float) -> FloatArray:
    """W with omega_body = W (roll', pitch', yaw') for R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    return np.array([[1.0, 0.0, -sp], [0.0, cr, sr * cp], [0.0, -sr, cr * cp]])


def _isam3_jacobian(rpy: FloatArray, R: FloatArray) -> FloatArray:
    """d(iSAM error: translation in frame i, Euler differences) / d(our error: t in frame z, omega)."""
    J = np.zeros((6, 6))
    J[:3, :3] = R
    J[3:, 3:] = np.linalg.inv(_euler_rate_matrix(float(rpy[0]), float(rpy[1])))
    return J


def _isam3_edge_in(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """iSAM EDGE3 numbers (x y z roll pitch yaw [21 sqrt-information]) -> (measurement, information)."""
    rpy = v[3:6]
    R = se3.rpy_to_matrix(rpy[0], rpy[1], rpy[2])
    z = np.concatenate([v[:3], se3.matrix_to_quat(R)])
    S = np.zeros((6, 6))
    if v.shape[0] == 27:
        S[_TRIU[6]] = v[6:27]
    else:
        S = np.eye(6)
    J = _isam3_jacobian(rpy, R)
    I = J.T @ (S.T @ S) @ J
    return z, 0.5 * (I + I.T)


def _isam3_edge_out(z: FloatArray, I: FloatArray) -> list[float]:
    R = se3.quat_to_matrix(z[3:])
    rpy = se3.matrix_to_rpy(R)
    Jinv = np.linalg.inv(_isam3_jacobian(rpy, R))
    A = Jinv.T @ I @ Jinv
    S = _upper_cholesky(0.5 * (A + A.T))
    return [*z[:3].tolist(), *rpy.tolist(), *_upper(S).tolist()]


def _isam2_edge_in(v: FloatArray) -> tuple[FloatArray, FloatArray]:
    """iSAM 2D EDGE2 numbers (x y theta sxx sxy sxt syy syt stt) -> (measurement, information)."""
    S = np.zeros((3, 3))
    S[_TRIU[3]] = v[3:9]
    J = _toro_jacobian(float(v[2]))
    I = J.T @ (S.T @ S) @ J
    return v[:3].copy(), 0.5 * (I + I.T)


def _isam2_edge_out(z: FloatArray, I: FloatArray) -> list[float]:
    Jinv = _toro_jacobian(float(z[2])).T
    A = Jinv.T @ I @ Jinv
    S = _upper_cholesky(0.5 * (A + A.T))
    return [*z.tolist(), *_upper(S).tolist()]


def _upper_cholesky(A: FloatArray) -> FloatArray:
    try:
        return np.asarray(np.linalg.cholesky(A).T, dtype=float)
    except np.linalg.LinAlgError:
        raise InputError(
            "iSAM stores the square-root information: the information matrix must be positive definite"
        ) from None


# --------------------------------------------------------------------------------------------------------------
# reading


@dataclass
class _Parsed:
    fmt: str
    dim: int | None = None
    vertices: list[tuple[int, FloatArray, int]] = field(default_factory=list)
    edges: list[tuple[int, int, FloatArray, FloatArray, int, tuple[float, ...] | None]] = field(default_factory=list)
    priors: list[tuple[int, FloatArray, FloatArray, int]] = field(default_factory=list)
    fixed: list[tuple[int, int]] = field(default_factory=list)
    offsets: dict[int, FloatArray] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)


class _Line:
    """One tokenized line with helpers that raise DataFormatError naming the file, line and field."""

    def __init__(self, path: str, number: int, tokens: list[str]) -> None:
        self.path, self.number, self.tokens = path, number, tokens
        self.tag = tokens[0]

    def fail(self, what: str) -> DataFormatError:
        return DataFormatError(self.path, self.number, what)

    def expect(self, counts: tuple[int, ...], layout: str) -> None:
        n = len(self.tokens) - 1
        if n not in counts:
            want = " or ".join(str(c) for c in counts)
            raise self.fail(f"{self.tag}: expected {want} fields ({layout}), got {n}")

    def ints(self, start: int, stop: int) -> list[int]:
        out = []
        for k in range(start, stop):
            try:
                v = int(self.tokens[k])
            except ValueError:
                raise self.fail(f"{self.tag}: field {k} {self.tokens[k]!r} is not an integer node id") from None
            if v < 0:
                raise self.fail(f"{self.tag}: node id {v} is negative")
            out.append(v)
        return out

    def floats(self, start: int, stop: int | None = None) -> FloatArray:
        try:
            a = np.array([float(t) for t in self.tokens[start:stop]])
        except ValueError:
            raise self.fail(f"{self.tag}: expected numbers after field {start - 1}") from None
        if not np.all(np.isfinite(a)):
            raise self.fail(f"{self.tag}: non-finite value (NaN or inf)")
        return a

    def set_dim(self, parsed: _Parsed, dim: int) -> None:
        if parsed.dim is None:
            parsed.dim = dim
        elif parsed.dim != dim:
            raise self.fail(f"{self.tag} is SE({dim}) but the file started as SE({parsed.dim})")


def _nonzero_quat(line: _Line, q: FloatArray) -> None:
    if np.linalg.norm(q) < 1e-9:
        raise line.fail(f"{line.tag}: quaternion is zero")


def _parse_g2o(line: _Line, p: _Parsed) -> bool:
    t = line.tag
    if t == "VERTEX_SE2":
        line.expect((4,), "id x y theta")
        line.set_dim(p, 2)
        p.vertices.append((line.ints(1, 2)[0], line.floats(2), line.number))
    elif t == "EDGE_SE2":
        line.expect((11,), "i j x y theta I11 I12 I13 I22 I23 I33")
        line.set_dim(p, 2)
        i, j = line.ints(1, 3)
        v = line.floats(3)
        p.edges.append((i, j, v[:3], _sym_from_upper(v[3:], 3), line.number, None))
    elif t == "EDGE_PRIOR_SE2":
        line.expect((10,), "id x y theta I11 I12 I13 I22 I23 I33")
        line.set_dim(p, 2)
        v = line.floats(2)
        p.priors.append((line.ints(1, 2)[0], v[:3], _sym_from_upper(v[3:], 3), line.number))
    elif t == "VERTEX_SE3:QUAT":
        line.expect((8,), "id x y z qx qy qz qw")
        line.set_dim(p, 3)
        v = line.floats(2)
        _nonzero_quat(line, v[3:])
        p.vertices.append((line.ints(1, 2)[0], np.concatenate([v[:3], _quat_in(v[3:])]), line.number))
    elif t == "EDGE_SE3:QUAT":
        line.expect((30,), "i j x y z qx qy qz qw and 21 information values")
        line.set_dim(p, 3)
        i, j = line.ints(1, 3)
        v = line.floats(3)
        _nonzero_quat(line, v[3:7])
        z = np.concatenate([v[:3], _quat_in(v[3:7])])
        p.edges.append((i, j, z, _g2o3d_info_in(v[7:]), line.number, None))
    elif t == "PARAMS_SE3OFFSET":
        line.expect((8,), "id x y z qx qy qz qw")
        p.offsets[line.ints(1, 2)[0]] = line.floats(2)
    elif t == "EDGE_SE3_PRIOR":
        line.expect((30,), "id param x y z qx qy qz qw and 21 information values")
        line.set_dim(p, 3)
        node, param = line.ints(1, 3)
        off = p.offsets.get(param)
        if off is None:
            raise line.fail(f"EDGE_SE3_PRIOR refers to PARAMS_SE3OFFSET {param}, which is not defined above it")
        if not np.array_equal(off, [0, 0, 0, 0, 0, 0, 1]):
            raise line.fail("EDGE_SE3_PRIOR with a non-identity sensor offset is not supported")
        v = line.floats(3)
        _nonzero_quat(line, v[3:7])
        p.priors.append((node, np.concatenate([v[:3], _quat_in(v[3:7])]), _g2o3d_info_in(v[7:]), line.number))
    elif t == "FIX":
        if len(line.tokens) < 2:
            raise line.fail("FIX: expected at least one node id")
        p.fixed.extend((k, line.number) for k in line.ints(1, len(line.tokens)))
    else:
        return False
    return True


def _parse_toro(line: _Line, p: _Parsed) -> bool:
    if line.tag == "VERTEX2":
        line.expect((4,), "id x y theta")
        line.set_dim(p, 2)
        p.vertices.append((line.ints(1, 2)[0], line.floats(2), line.number))
    elif line.tag == "EDGE2":
        line.expect((11,), "i j dx dy dtheta Ixx Ixy Iyy Itt Ixt Iyt")
        line.set_dim(p, 2)
        i, j = line.ints(1, 3)
        v = line.floats(3)
        z, I = _toro_edge_in(v)
        p.edges.append((i, j, z, I, line.number, tuple(v.tolist())))
    else:
        return False
    return True


def _parse_isam(line: _Line, p: _Parsed) -> bool:
    if line.tag == "EDGE3":
        line.expect((8, 29), "i j x y z roll pitch yaw [21 square-root information values]")
        line.set_dim(p, 3)
        i, j = line.ints(1, 3)
        v = line.floats(3)
        z, I = _isam3_edge_in(v)
        p.edges.append((i, j, z, I, line.number, tuple(v.tolist())))
    elif line.tag in ("EDGE2", "ODOMETRY"):
        line.expect((11,), "i j x y theta sxx sxy sxt syy syt stt")
        line.set_dim(p, 2)
        i, j = line.ints(1, 3)
        v = line.floats(3)
        z, I = _isam2_edge_in(v)
        p.edges.append((i, j, z, I, line.number, tuple(v.tolist())))
    else:
        return False
    return True


_PARSERS: dict[str, Callable[[_Line, _Parsed], bool]] = {"g2o": _parse_g2o, "toro": _parse_toro, "isam": _parse_isam}


def _tokens(path: Path) -> Iterator[tuple[int, list[str]]]:
    for number, raw in iter_lines(path, "a pose-graph file (g2o, TORO or iSAM text)"):
        tokens = raw.split()
        if tokens and not tokens[0].startswith("#"):
            yield number, tokens


def detect_format(path: str | Path) -> str:
    """The format from the suffix (.g2o, .graph), else from the first known tag in the file."""
    p = Path(path)
    name = p.with_suffix("") if p.suffix == ".bz2" else p
    if name.suffix in _SUFFIX_FORMAT:
        return _SUFFIX_FORMAT[name.suffix]
    require_file(p, "a pose-graph file")
    for n, (_, tokens) in enumerate(_tokens(p)):
        if tokens[0] in _TAG_FORMAT:
            return _TAG_FORMAT[tokens[0]]
        if n > 10000:
            break
    raise DataFormatError(p, None, "cannot tell the format (no VERTEX_SE2/EDGE_SE2/EDGE_SE3:QUAT/EDGE2/EDGE3 line)")


def read_graph(
    path: str | Path,
    format: str | None = None,
    *,
    repair: Literal["clip", "keep", "raise"] = "clip",
    rel_floor: float = 1e-6,
) -> tuple[PoseGraph, ReadReport]:
    """Read a pose graph (format from ``format``, the suffix or the content; ``.bz2`` is decompressed).

    Returns the graph and a :class:`ReadReport`. Malformed lines raise :class:`DataFormatError` with the file,
    line and what was expected; duplicate vertex ids and edges to undefined vertices too.
    """
    p = require_file(path, "a pose-graph file")
    fmt = format or detect_format(p)
    if fmt not in _PARSERS:
        raise InputError(f"unknown pose-graph format {fmt!r}; known: {', '.join(FORMATS)}")
    parse = _PARSERS[fmt]
    parsed = _Parsed(fmt)
    for number, tokens in _tokens(p):
        line = _Line(str(p), number, tokens)
        if not parse(line, parsed):
            parsed.skipped[line.tag] = parsed.skipped.get(line.tag, 0) + 1
    if parsed.dim is None or not (parsed.vertices or parsed.edges):
        hint = f"; tags seen: {', '.join(sorted(parsed.skipped))}" if parsed.skipped else ""
        raise DataFormatError(p, None, f"no pose-graph vertices or edges of the {fmt} format{hint}")
    graph, report = _build(p, parsed)
    bad = repair_information(graph, rel_floor=rel_floor, mode="keep" if repair == "raise" else repair)
    lines = {n: e[4] for n, e in enumerate(parsed.edges)}
    prior_lines = {n: e[3] for n, e in enumerate(parsed.priors)}
    report.not_positive_definite = [
        InformationRepair(
            b.index, b.i, b.j, b.eigenvalues, b.floor, (prior_lines if b.is_prior else lines)[b.index], b.is_prior
        )
        for b in bad
    ]
    report.repair = repair
    if repair == "raise" and bad:
        first = report.not_positive_definite[0]
        raise DataFormatError(
            p, first.line, f"{len(bad)} information matrices are not positive definite, first: {first.describe()}"
        )
    return graph, report


def _build(path: Path, parsed: _Parsed) -> tuple[PoseGraph, ReadReport]:
    assert parsed.dim is not None
    dim = parsed.dim
    graph = PoseGraph(dim)
    report = ReadReport(str(path), parsed.fmt, dim, vertices=len(parsed.vertices), skipped=dict(parsed.skipped))
    first_line: dict[int, int] = {}
    for k, pose, number in parsed.vertices:
        if k in first_line:
            raise DataFormatError(path, number, f"duplicate vertex id {k} (first defined on line {first_line[k]})")
        first_line[k] = number
        graph.insert_node(Node(k, pose))
    if not parsed.vertices:
        ids = sorted({k for e in parsed.edges for k in e[:2]} | {q[0] for q in parsed.priors})
        origin = np.zeros(3) if dim == 2 else np.array([0, 0, 0, 1.0, 0, 0, 0])
        for k in ids:
            graph.insert_node(Node(k, origin))
        report.initialized_from_edges = True
    seen: set[tuple[int, int]] = set()
    repeated: set[tuple[int, int]] = set()
    for i, j, z, info, number, values in parsed.edges:
        for k in (i, j):
            if k not in graph:
                raise DataFormatError(path, number, f"edge {i}->{j} refers to node {k}, which has no vertex line")
        kind = EdgeKind.ODOMETRY if abs(i - j) == 1 else EdgeKind.LOOP
        try:
            edge = Edge(i, j, z, info, kind, parsed.fmt if values is not None else None, values)
        except InputError as exc:
            raise DataFormatError(path, number, str(exc)) from None
        graph.insert_edge(edge)
        pair = (min(i, j), max(i, j))
        if pair in seen:
            report.duplicate_edges += 1
            repeated.add(pair)
        seen.add(pair)
    report.duplicate_pairs = len(repeated)
    for k, pose, info, number in parsed.priors:
        if k not in graph:
            raise DataFormatError(path, number, f"prior on node {k}, which has no vertex line")
        try:
            graph.add_prior(k, pose, info)
        except InputError as exc:
            raise DataFormatError(path, number, str(exc)) from None
    for k, number in parsed.fixed:
        if k not in graph:
            raise DataFormatError(path, number, f"FIX {k}: no such vertex")
        graph.set_fixed(k)
    if report.initialized_from_edges and graph.edges:
        # A file of edges only (SE-Sync's) is initialized by chaining its edges from the first node; nodes that no
        # chain of edges reaches cannot be placed, and the graph cannot be solved: an error, not a silent guess.
        parts = graph.components()
        if len(parts) > 1:
            stray = sorted(k for c in parts[1:] for k in c)
            raise DataFormatError(
                path, None, f"no vertex lines, and the edges form {len(parts)} separate pieces ({len(stray)} nodes "
                f"outside the largest, first {stray[:5]}): cannot initialize the graph by chaining its edges",
            )  # fmt: skip
        for k, pose in chain_initial_guess(graph).items():
            graph.set_pose(k, pose)
    report.edges = len(graph.edges)
    report.priors = len(graph.priors)
    report.fixed = sum(1 for n in graph.nodes.values() if n.fixed)
    return graph, report


def read_poses(path: str | Path, format: str | None = None) -> dict[int, FloatArray]:
    """Node poses from a pose-graph file (any format above), or from a plain ``x y theta`` table whose row
    number is the node id (e.g. ``olson3500_nodes_groundtruth.dat``)."""
    p = require_file(path, "a pose file (a pose graph or an x y theta table)")
    if format is None and p.suffix in (".dat", ".csv", ".xyt"):
        rows: dict[int, FloatArray] = {}
        for number, tokens in _tokens(p):
            line = _Line(str(p), number, tokens)
            if len(tokens) != 3:
                raise line.fail(f"expected 3 numbers (x y theta), got {len(tokens)}")
            rows[len(rows)] = line.floats(0)
        return rows
    graph, _ = read_graph(p, format, repair="keep")
    return {k: n.pose for k, n in graph.nodes.items()}


# --------------------------------------------------------------------------------------------------------------
# writing


def _num(x: float) -> str:
    # repr is the shortest string that reads back as the same double.
    return repr(float(x))


def _join(tag: str, ints: list[int], values: list[float] | FloatArray) -> str:
    return " ".join([tag, *(str(k) for k in ints), *(_num(v) for v in values)])


def _reuse_source(edge: Edge, fmt: str) -> list[float] | None:
    """The file numbers an edge was read from, if they still convert to exactly this edge."""
    if edge.source_format != fmt or edge.source_values is None:
        return None
    v = np.array(edge.source_values)
    conv = {"toro": _toro_edge_in, "isam": _isam3_edge_in if edge.dim == 3 else _isam2_edge_in}[fmt]
    z, I = conv(v)
    if np.array_equal(z, edge.measurement) and np.array_equal(I, edge.information):
        return list(edge.source_values)
    return None


def format_lines(graph: PoseGraph, format: str) -> Iterator[str]:
    """The lines of ``graph`` in a format (no trailing newlines)."""
    if format == "g2o":
        yield from _g2o_lines(graph)
    elif format == "toro":
        if graph.dim != 2:
            raise InputError("TORO 2D (VERTEX2/EDGE2) holds SE(2) graphs only; write SE(3) as g2o")
        _no_priors(graph, "TORO")
        for k, n in graph.nodes.items():
            yield _join("VERTEX2", [k], n.pose)
        for e in graph.edges:
            vals = _reuse_source(e, "toro") or _toro_edge_out(e.measurement, e.information)
            yield _join("EDGE2", [e.i, e.j], vals)
    elif format == "isam":
        _no_priors(graph, "iSAM")
        for e in graph.edges:
            if graph.dim == 3:
                vals = _reuse_source(e, "isam") or _isam3_edge_out(e.measurement, e.information)
                yield _join("EDGE3", [e.i, e.j], vals)
            else:
                vals = _reuse_source(e, "isam") or _isam2_edge_out(e.measurement, e.information)
                yield _join("EDGE2", [e.i, e.j], vals)
    else:
        raise InputError(f"unknown pose-graph format {format!r}; known: {', '.join(FORMATS)}")


def _no_priors(graph: PoseGraph, name: str) -> None:
    fixed = [k for k, n in graph.nodes.items() if n.fixed]
    if graph.priors or fixed:
        raise InputError(f"the {name} format has no priors or fixed nodes; write this graph as g2o")


def _g2o_lines(graph: PoseGraph) -> Iterator[str]:
    if graph.dim == 2:
        for k, n in graph.nodes.items():
            yield _join("VERTEX_SE2", [k], n.pose)
    else:
        if graph.priors:
            yield "PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1"
        for k, n in graph.nodes.items():
            yield _join("VERTEX_SE3:QUAT", [k], [*n.pose[:3], *_quat_out(n.pose[3:])])
    fixed = [k for k, n in graph.nodes.items() if n.fixed]
    if fixed:
        yield "FIX " + " ".join(str(k) for k in fixed)
    for e in graph.edges:
        z = e.measurement
        if graph.dim == 2:
            yield _join("EDGE_SE2", [e.i, e.j], [*z, *_upper(e.information)])
        else:
            yield _join("EDGE_SE3:QUAT", [e.i, e.j], [*z[:3], *_quat_out(z[3:]), *_g2o3d_info_out(e.information)])
    for pr in graph.priors:
        z = pr.pose
        if graph.dim == 2:
            yield _join("EDGE_PRIOR_SE2", [pr.node], [*z, *_upper(pr.information)])
        else:
            yield _join("EDGE_SE3_PRIOR", [pr.node, 0], [*z[:3], *_quat_out(z[3:]), *_g2o3d_info_out(pr.information)])


def write_graph(graph: PoseGraph, path: str | Path, format: str | None = None) -> Path:
    """Write a graph atomically; the format from ``format`` or the suffix (``.g2o``, ``.graph``; else g2o)."""
    p = Path(path)
    fmt = format or _SUFFIX_FORMAT.get(p.suffix, "g2o")
    lines = list(format_lines(graph, fmt))
    with atomic_open(p, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return p


def default_suffix(format: str) -> str:
    """The usual file suffix of a format."""
    return _FORMAT_SUFFIX.get(format, ".g2o")
