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

from icpslam.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "slam2d.md"
# Cartographer's published mean absolute translational errors (Hess et al. 2016, Table II)
CARTOGRAPHER = {"intel": 0.0229, "aces": 0.0375}


def _trajectory(run: Path) -> Path:
    for name in ("trajectory.tum", "trajectory_tum.txt"):
        if (run / name).is_file():
            return run / name
    raise AssertionError(f"no trajectory file in {run}: {sorted(p.name for p in run.iterdir())}")


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("name", ["intel", "aces"])
def test_readme_commands_beat_cartographer_on_the_real_logs(shared_data: Path, tmp_path: Path, name: str) -> None:
    log = shared_data / "laser2d" / name / f"{name}.clf.bz2"
    relations = shared_data / "laser2d" / name / f"{name}.relations"
    run = tmp_path / name
    assert main(["slam2d", str(log), "--out", str(run), "--no-progress"]) == 0
    score = tmp_path / f"{name}_relations"
    assert main(["eval", "relations", str(_trajectory(run)), str(relations), "--out", str(score)]) == 0
    metrics = json.loads((score / "metrics.json").read_text())
    mean = metrics["relations_abs_trans_m_mean"]
    assert mean < CARTOGRAPHER[name], f"{name}: {mean:.4f} m, Cartographer {CARTOGRAPHER[name]} m"
    assert metrics["relations_max_trans_m"] < 0.5  # no pass bent against the rest of the map
    run_metrics = json.loads((run / "metrics.json").read_text())
    assert run_metrics["loop_closures_accepted"] > 100
    assert "map_check_conflict_fraction" in run_metrics and "loop_edges_removed" in run_metrics


def _results_figures() -> dict[str, str]:
    """The full pipeline's "mean +- std" absolute translational error per log in the results file."""
    text = RESULTS.read_text(encoding="utf-8")
    out = {}
    for name in CARTOGRAPHER:
        m = re.search(rf"^\| {name} \| full pipeline \(icpslam\) \| ([0-9.]+ \+- [0-9.]+) \|", text, re.M)
        assert m, f"no full-pipeline row for {name} in {RESULTS}"
        out[name] = m.group(1)
    return out


def test_results_file_names_its_commit() -> None:
    text = RESULTS.read_text(encoding="utf-8")
    m = re.search(r"^Commit: ([0-9a-f]{40})(-dirty)?$", text, re.M)
    assert m, "benchmarks/results/slam2d.md does not name the commit it ran on"
    assert m.group(2) is None, "the benchmark ran on uncommitted changes"


@pytest.mark.parametrize("doc", ["README.md", "docs/slam2d.md", "docs/benchmarks.md"])
def test_docs_quote_the_results_file(doc: str) -> None:
    """Every relations figure of the full pipeline the docs quote is the benchmark's, and each doc quotes them."""
    figures = _results_figures()
    text = (ROOT / doc).read_text(encoding="utf-8")
    for name in CARTOGRAPHER:
        assert figures[name] in text, f"{doc} does not quote {name}'s {figures[name]} m from {RESULTS.name}"
    # and no other "0.0xxx +- 0.0xxx m" figure of the full pipeline on these logs lingers in the doc
    quoted = set(re.findall(r"full pipeline[^|\n]*?\| ([0-9.]+ \+- [0-9.]+) \|", text))
    stale = quoted - set(figures.values())
    assert not stale, f"{doc} quotes other full-pipeline figures: {stale}"
