"""``icpslam graph ...`` commands on small synthetic files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.posegraph.graph import EdgeKind, chi2
from icpslam.posegraph.io import read_graph, write_graph
from test_posegraph_helpers import graph_from_truth, square_truth


@pytest.fixture
def noisy_g2o(tmp_path: Path, rng: np.random.Generator) -> Path:
    truth = square_truth(5, laps=2)
    g = graph_from_truth(truth, rng, np.array([0.02, 0.02, 0.01]), loop_lag=20, init="chain")
    g.add_edge(3, 13, [0.0, 0.0, 0.0], np.diag([2500.0, 2500.0, 1e4]), kind=EdgeKind.LOOP)  # a false closure
    return write_graph(g, tmp_path / "square.g2o")


def test_optimize_writes_graph_run_folder_and_plot(
    noisy_g2o: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out_graph = tmp_path / "opt.g2o"
    run = tmp_path / "run"
    plot = tmp_path / "before_after.png"
    code = main(
        [
            "graph",
            "optimize",
            str(noisy_g2o),
            "--output",
            str(out_graph),
            "--robust",
            "dcs",
            "--plot",
            str(plot),
            "--out",
            str(run),
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "chi^2 initial -> final" in text and "iterations" in text and "edges down-weighted" in text
    before, _ = read_graph(noisy_g2o)
    after, _ = read_graph(out_graph)
    assert chi2(after) < chi2(before)
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["final_chi2"] < metrics["input_chi2"] and metrics["downweighted_edges"] >= 1
    assert metrics["iterations"] >= 1 and metrics["time_s"] > 0
    for name in ("config.yaml", "log.txt", "optimized.g2o", "graph.png"):
        assert (run / name).stat().st_size > 0
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "robust: dcs" in (run / "config.yaml").read_text()


def test_optimize_reports_sesync_objective_and_ground_truth(
    noisy_g2o: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(
        [
            "graph",
            "optimize",
            str(noisy_g2o),
            "--reweight",
            "sesync",
            "--init",
            "chordal",
            "--f-star",
            "1.0",
            "--ground-truth",
            str(noisy_g2o),
            "--algorithm",
            "isam2",
        ]
    )
    assert code == 0
    text = capsys.readouterr().out
    assert "SE-Sync objective" in text and "f* 1" in text and "vs ground truth" in text and "isam2" in text


def test_malformed_file_exits_with_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nEDGE_SE2 0 1 1 0\n")
    assert main(["graph", "optimize", str(bad)]) == 1
    err = capsys.readouterr().err
    assert f"{bad}:2" in err and "EDGE_SE2: expected 11 fields" in err


def test_under_constrained_file_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "split.g2o"
    bad.write_text("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nVERTEX_SE2 2 5 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n")
    assert main(["graph", "optimize", str(bad)]) == 1
    assert "node 2 (no edges)" in capsys.readouterr().err


def test_info_and_convert(noisy_g2o: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["graph", "info", str(noisy_g2o)]) == 0
    assert "connected components: 1" in capsys.readouterr().out
    toro = tmp_path / "square.graph"
    assert main(["graph", "convert", str(noisy_g2o), str(toro)]) == 0
    a, _ = read_graph(noisy_g2o)
    b, report = read_graph(toro)
    assert report.format == "toro" and len(b.edges) == len(a.edges)
    assert np.allclose(b.edges[5].information, a.edges[5].information, rtol=1e-12)
