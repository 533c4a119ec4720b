"""The 2D pipeline on the real Radish logs through the README's commands, and the docs' figures against the
benchmark's results file.

The CLI test is slow (the full Intel and ACES logs, about a minute and a half of CPU together); CI runs it with the
data required (ICPSLAM_REQUIRE_DATA=1).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from docs_figures import figures
from icpslam.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "slam2d.json"
# Cartographer's published mean absolute translational errors (Hess et al. 2016, Table II)
CARTOGRAPHER = {"intel": 0.0229, "aces": 0.0375}


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("name", ["intel", "aces"])
def test_readme_commands_beat_cartographer_on_the_real_logs(shared_data: Path, tmp_path: Path, name: str) -> None:
    log = shared_data / "laser2d" / name / f"{name}.clf.bz2"
    relations = shared_data / "laser2d" / name / f"{name}.relations"
    run = tmp_path / name
    assert main(["slam2d", str(log), "--out", str(run), "--quiet"]) == 0
    score = tmp_path / f"{name}_relations"
    assert main(["eval", "relations", str(run / "trajectory_tum.txt"), str(relations), "--out", str(score)]) == 0
    metrics = json.loads((score / "metrics.json").read_text())
    mean = metrics["relations_abs_trans_m_mean"]
    assert mean < CARTOGRAPHER[name], f"{name}: {mean:.4f} m, Cartographer {CARTOGRAPHER[name]} m"
    assert metrics["relations_max_trans_m"] < 0.5  # no pass bent against the rest of the map
    run_metrics = json.loads((run / "metrics.json").read_text())
    assert run_metrics["loop_closures_accepted"] > 100
    assert "map_check_conflict_fraction" in run_metrics and "loop_edges_removed" in run_metrics


def test_results_file_names_its_commit() -> None:
    meta = json.loads(RESULTS.read_text(encoding="utf-8"))["provenance"]
    assert re.fullmatch(r"[0-9a-f]{7,40}", meta["commit"]), f"{RESULTS.name} names no clean commit: {meta['commit']}"


@pytest.mark.parametrize("doc", ["README.md", "docs/slam2d.md", "docs/benchmarks.md"])
def test_docs_quote_the_results_file(doc: str) -> None:
    """Each doc quotes the full pipeline's relations error on both logs through a figure marker (their values are
    checked against the results file by tests/test_docs_figures.py)."""
    text = (ROOT / doc).read_text(encoding="utf-8")
    found = {(f.source, f.key) for f in figures(text, doc)}
    for name in CARTOGRAPHER:
        key = f"real.{name}.full.abs_trans_m_mean"
        assert ("benchmarks/results/slam2d.json", key) in found, f"{doc} does not quote {key}"
    # and no figure of the full pipeline on these logs without its marker lingers in a table row
    stale = re.findall(r"full pipeline[^|\n]*?\| ([0-9.]+) \+- [0-9.]+ \|", text)
    assert not stale, f"{doc} quotes full-pipeline figures without a marker: {stale}"
