"""Pose-graph files: exact round trips, the meaning of each format's information, malformed input."""

from __future__ import annotations

import bz2
from pathlib import Path

import numpy as np
import pytest

from icpslam.errors import DataFormatError, InputError, OptimizationError
from icpslam.geometry import se2, se3
from icpslam.posegraph.graph import EdgeKind, PoseGraph, chi2, from_matrix, to_matrix
from icpslam.posegraph.io import detect_format, format_lines, read_graph, read_poses, write_graph
from icpslam.posegraph.optimizer import GtsamOptimizer
from test_posegraph_helpers import graph_from_truth, helix_truth, square_truth


def _random_info(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


def _assert_same_graph(a: PoseGraph, b: PoseGraph) -> None:
    """Bit-for-bit equality of everything a file can hold."""
    assert a.dim == b.dim and a.node_ids == b.node_ids
    for k in a.node_ids:
        assert np.array_equal(a.pose(k), b.pose(k)), k
        assert a.node(k).fixed == b.node(k).fixed
    assert len(a.edges) == len(b.edges)
    for e, f in zip(a.edges, b.edges, strict=True):
        assert (e.i, e.j, e.kind) == (f.i, f.j, f.kind)
        assert np.array_equal(e.measurement, f.measurement)
        assert np.array_equal(e.information, f.information)
    assert len(a.priors) == len(b.priors)
    for p, q in zip(a.priors, b.priors, strict=True):
        assert p.node == q.node and np.array_equal(p.pose, q.pose) and np.array_equal(p.information, q.information)


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("dim", [2, 3])
def test_g2o_round_trip_is_exact(dim: int, tmp_path: Path, rng: np.random.Generator) -> None:
    truth = square_truth(4) if dim == 2 else helix_truth(20)
    n = 3 if dim == 2 else 6
    g = graph_from_truth(truth, rng, np.full(n, 0.05), loop_lag=9)
    g.replace_edges([type(e)(e.i, e.j, e.measurement, _random_info(rng, n), e.kind) for e in g.edges])
    g.add_prior(2, g.pose(2), _random_info(rng, n))
    g.set_fixed(0)
    if dim == 3:  # g2o quaternions are kept exactly as written, even slightly off unit length
        g.set_pose(5, np.r_[g.pose(5)[:3], g.pose(5)[3:] * 1.0000003])
    path = write_graph(g, tmp_path / "g.g2o")
    back, report = read_graph(path)
    _assert_same_graph(g, back)
    assert report.format == "g2o" and report.fixed == 1 and report.priors == 1 and not report.skipped
    assert list(format_lines(back, "g2o")) == path.read_text().splitlines()


def test_g2o_text_numbers_survive_read_write(tmp_path: Path) -> None:
    text = (
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0.144012 -0.004462 -0.017453\n"
        "EDGE_SE2 0 1 0.144012 -0.004462 -0.017453 115.187 -9.86523 -7.085 347.418 185.36 224.616\n"
    )
    g, _ = read_graph(_write(tmp_path, "a.g2o", text))
    out = write_graph(g, tmp_path / "b.g2o").read_text().splitlines()
    for src, dst in zip(text.splitlines(), out, strict=True):
        a, b = src.split(), dst.split()
        assert a[0] == b[0] and [float(x) for x in a[1:]] == [float(x) for x in b[1:]]


def test_g2o_3d_information_is_converted_from_quaternion_units(tmp_path: Path) -> None:
    # g2o weights the quaternion vector part (~ omega / 2): information 400 there is 100 per rad^2.
    info = "10 0 0 0 0 0 10 0 0 0 0 10 0 0 0 400 0 0 400 0 100"
    text = f"VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nVERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 1 1 0 0 0 0 0 1 {info}\n"
    g, _ = read_graph(_write(tmp_path, "q.g2o", text))
    assert np.array_equal(np.diag(g.edges[0].information), [10, 10, 10, 100, 100, 25])
    assert write_graph(g, tmp_path / "r.g2o").read_text().split()[-21:] == [repr(float(v)) for v in info.split()]


def _toro_text(rng: np.random.Generator) -> str:
    lines = ["VERTEX2 0 0.0 0.0 0.0", "VERTEX2 1 1.0 0.1 0.3", "VERTEX2 2 1.8 0.9 1.1"]
    for i, j in ((0, 1), (1, 2), (0, 2)):
        z = rng.normal(size=3).round(6)
        A = _random_info(rng, 3).round(6)
        vals = [*z, A[0, 0], A[0, 1], A[1, 1], A[2, 2], A[0, 2], A[1, 2]]
        lines.append(f"EDGE2 {i} {j} " + " ".join(f"{v:.6f}" for v in vals))
    return "\n".join(lines) + "\n"


def _isam_text(rng: np.random.Generator, with_info: bool = True) -> str:
    lines = []
    for i, j in ((0, 1), (1, 2), (2, 3), (0, 3)):
        z = np.r_[rng.normal(size=3), rng.uniform(-0.5, 0.5, 3)].round(6)
        S = np.triu(rng.normal(size=(6, 6))) + 5 * np.eye(6)
        vals = [*z, *S[np.triu_indices(6)].round(5)] if with_info else list(z)
        lines.append(f"EDGE3 {i} {j} " + " ".join(f"{v:.6g}" for v in vals))
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("fmt", ["toro", "isam3", "isam2", "isam3_noinfo"])
def test_toro_and_isam_files_round_trip_exactly(fmt: str, tmp_path: Path, rng: np.random.Generator) -> None:
    if fmt == "toro":
        text, name = _toro_text(rng), "a.graph"
    elif fmt == "isam2":
        rows = []
        for i, j in ((0, 1), (1, 2), (0, 2)):
            S = np.triu(rng.normal(size=(3, 3))) + 4 * np.eye(3)
            vals = [*rng.normal(size=3).round(6), *S[np.triu_indices(3)].round(6)]
            rows.append(f"EDGE2 {i} {j} " + " ".join(f"{v:.6f}" for v in vals))
        text, name = "\n".join(rows) + "\n", "a.isam"
    else:
        text, name = _isam_text(rng, with_info=fmt == "isam3"), "a.isam"
    g, report = read_graph(_write(tmp_path, name, text))
    out = write_graph(g, tmp_path / ("b" + Path(name).suffix))
    # Every number written equals the number read, although the model holds converted values.
    for src, dst in zip(text.splitlines(), out.read_text().splitlines(), strict=True):
        a, b = src.split(), dst.split()
        assert a[:3] == b[:3] and [float(x) for x in a[3:]] == [float(x) for x in b[3:]]
    again, _ = read_graph(out)
    _assert_same_graph(g, again)
    if report.format == "isam":
        assert report.initialized_from_edges


@pytest.mark.parametrize("fmt", ["toro", "isam"])
def test_conversions_are_inverse_for_graphs_built_in_memory(fmt: str, tmp_path: Path, rng: np.random.Generator) -> None:
    dim = 2 if fmt == "toro" else 3
    truth = square_truth(3) if dim == 2 else helix_truth(12)
    n = 3 if dim == 2 else 6
    g = graph_from_truth(truth, rng, np.full(n, 0.05), loop_lag=5)
    g.replace_edges([type(e)(e.i, e.j, e.measurement, _random_info(rng, n), e.kind) for e in g.edges])
    back, _ = read_graph(write_graph(g, tmp_path / "m.txt", fmt), fmt)
    for e, f in zip(g.edges, back.edges, strict=True):
        assert np.allclose(to_matrix(e.measurement), to_matrix(f.measurement), rtol=0, atol=1e-14)
        assert np.allclose(e.information, f.information, rtol=1e-12, atol=1e-12)


def _perturbed(T: np.ndarray, lib: object, rng: np.random.Generator, scale: float) -> np.ndarray:
    n = 3 if T.shape[0] == 3 else 6
    return T @ lib.exp(rng.normal(0, scale, n))  # type: ignore[attr-defined]


def test_toro_information_means_error_in_frame_of_node_i(tmp_path: Path, rng: np.random.Generator) -> None:
    """chi^2 with the converted matrix equals TORO's own (translation error in frame i) to first order."""
    text = _toro_text(rng)
    g, _ = read_graph(_write(tmp_path, "t.graph", text))
    e = g.edges[0]
    a = [float(v) for v in text.splitlines()[3].split()[3:]]
    A = np.array([[a[3], a[4], a[7]], [a[4], a[5], a[8]], [a[7], a[8], a[6]]])
    Ti = np.eye(3)
    for scale in (1e-3, 1e-4):
        Tj = _perturbed(Ti @ e.matrix, se2, rng, scale)
        pi, pj = se2.to_xytheta(Ti), se2.to_xytheta(Tj)
        r = np.r_[
            se2.rot2(pi[2]).T @ (pj[:2] - pi[:2]) - e.measurement[:2], se2.wrap_angle(pj[2] - pi[2] - e.measurement[2])
        ]
        toro = float(r @ A @ r)
        sub = PoseGraph(2)
        sub.add_node(e.i, from_matrix(Ti))
        sub.add_node(e.j, from_matrix(Tj))
        sub.insert_edge(e)
        assert chi2(sub) == pytest.approx(toro, rel=30 * scale)


def test_isam_information_means_euler_parameter_differences(tmp_path: Path, rng: np.random.Generator) -> None:
    """chi^2 with the converted matrix equals iSAM's (frame-i translation, Euler-angle differences, S^T S)."""
    text = _isam_text(rng)
    g, _ = read_graph(_write(tmp_path, "s.isam", text))
    vals = np.array([float(v) for v in text.splitlines()[0].split()[3:]])
    S = np.zeros((6, 6))
    S[np.triu_indices(6)] = vals[6:]
    e = g.edges[0]
    Ti = se3.exp(rng.normal(size=6))
    for scale in (1e-3, 1e-4):
        Tj = _perturbed(Ti @ e.matrix, se3, rng, scale)
        rel = se3.inverse(Ti) @ Tj
        r = np.r_[rel[:3, 3] - vals[:3], se3.matrix_to_rpy(rel[:3, :3]) - vals[3:6]]
        isam = float(r @ S.T @ S @ r)
        sub = PoseGraph(3)
        sub.add_node(e.i, from_matrix(Ti))
        sub.add_node(e.j, from_matrix(Tj))
        sub.insert_edge(e)
        assert chi2(sub) == pytest.approx(isam, rel=30 * scale)


def test_edges_only_file_is_initialized_by_chaining_odometry(tmp_path: Path, rng: np.random.Generator) -> None:
    truth = square_truth(4)
    g = graph_from_truth(truth, None, np.full(3, 0.1), loop_lag=16)
    lines = [ln for ln in format_lines(g, "g2o") if ln.startswith("EDGE")]
    back, report = read_graph(_write(tmp_path, "e.g2o", "\n".join(lines) + "\n"))
    assert report.initialized_from_edges and report.vertices == 0
    assert max(np.linalg.norm(back.pose(k)[:2] - T[:2, 2]) for k, T in enumerate(truth)) < 1e-9
    assert [e.kind for e in back.edges].count(EdgeKind.LOOP) == len(truth) - 16


def test_unknown_tags_are_counted_and_skipped(tmp_path: Path) -> None:
    text = (
        "# a comment\nVERTEX_SE2 0 0 0 0\nVERTEX_XY 7 1.0 2.0\nVERTEX_SE2 1 1 0 0\n\n"
        "EDGE_SE2_XY 0 7 1 2 1 0 1\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nVERTEX_XY 8 1.0 2.0\n"
    )
    g, report = read_graph(_write(tmp_path, "u.g2o", text))
    assert report.skipped == {"VERTEX_XY": 2, "EDGE_SE2_XY": 1}
    assert len(g) == 2 and len(g.edges) == 1
    assert any("VERTEX_XY x2" in line for line in report.lines())


@pytest.mark.parametrize(
    ("text", "line", "match"),
    [
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0\n", 2, r"VERTEX_SE2: expected 4 fields \(id x y theta\), got 3"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 x 0 0 0\n", 2, "not an integer node id"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 abc 0\n", 2, "expected numbers"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 nan 0\n", 2, "non-finite"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 -1 0 0 0\n", 2, "negative"),
        ("VERTEX_SE2 0 0 0 0\n\nVERTEX_SE2 0 1 0 0\n", 3, "duplicate vertex id 0 .first defined on line 1"),
        ("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 5 1 0 0 1 0 0 1 0 1\n", 2, "refers to node 5, which has no vertex"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE3:QUAT 1 0 0 0 0 0 0 1\n", 2, "SE.3. but the file started as SE.2."),
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 0\n", 1, "quaternion is zero"),
        ("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 0 0 0\nEDGE_SE2 0 0 1 0 0 1 0 0 1 0 1\n", 3, "itself"),
    ],
)
def test_malformed_lines_name_file_line_and_expectation(tmp_path: Path, text: str, line: int, match: str) -> None:
    path = _write(tmp_path, "bad.g2o", text)
    with pytest.raises(DataFormatError, match=match) as info:
        read_graph(path)
    assert info.value.line == line and info.value.path == str(path)


def test_file_without_known_tags_is_an_error(tmp_path: Path) -> None:
    with pytest.raises(DataFormatError, match=r"no pose-graph vertices or edges of the g2o format; tags seen: EDGE2"):
        read_graph(_write(tmp_path, "toro_named.g2o", "EDGE2 0 1 1 0 0 1 0 1 1 0 0\n"))


def test_non_positive_definite_information_is_reported_per_edge(tmp_path: Path) -> None:
    text = (
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 2 0 0\n"
        "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 1 2 1 0 0 1 2 0 1 0 1\n"
    )
    path = _write(tmp_path, "npd.g2o", text)
    g, report = read_graph(path)
    [bad] = report.not_positive_definite
    assert (bad.i, bad.j, bad.line) == (1, 2, 5) and bad.eigenvalues[0] == pytest.approx(-1.0)
    assert np.linalg.eigvalsh(g.edges[1].information)[0] == pytest.approx(bad.floor)
    assert any("1->2 (line 5)" in ln for ln in report.lines())
    kept, _ = read_graph(path, repair="keep")
    with pytest.raises(OptimizationError, match=r"not positive definite.*1->2"):
        GtsamOptimizer().optimize(kept)
    with pytest.raises(DataFormatError, match="not positive definite") as info:
        read_graph(path, repair="raise")
    assert info.value.line == 5


def test_bz2_and_format_detection(tmp_path: Path, rng: np.random.Generator) -> None:
    text = _isam_text(rng)
    packed = tmp_path / "sphere_edges.txt.bz2"
    packed.write_bytes(bz2.compress(text.encode()))
    assert detect_format(packed) == "isam"
    g, report = read_graph(packed)
    assert report.format == "isam" and len(g.edges) == 4
    assert detect_format(tmp_path / "x.graph") == "toro"
    poses = read_poses(packed)
    assert set(poses) == {0, 1, 2, 3}


def test_ground_truth_table(tmp_path: Path) -> None:
    poses = read_poses(_write(tmp_path, "gt.dat", "0 0 0\n1.0 0.0 0.0\n1.0 1.0 1.5708\n"))
    assert np.array_equal(poses[2], [1.0, 1.0, 1.5708])
    with pytest.raises(DataFormatError, match="expected 3 numbers"):
        read_poses(_write(tmp_path, "bad.dat", "0 0\n"))


def test_writers_refuse_what_their_format_cannot_hold(tmp_path: Path) -> None:
    g = PoseGraph(2)
    g.add_node(0, [0, 0, 0])
    g.add_node(1, [1, 0, 0])
    g.add_edge(0, 1, [1, 0, 0])
    g.add_prior(0)
    with pytest.raises(InputError, match="no priors"):
        write_graph(g, tmp_path / "x.graph")
    h = PoseGraph(3)
    with pytest.raises(InputError, match=r"SE\(2\) graphs only"):
        write_graph(h, tmp_path / "y.graph")
