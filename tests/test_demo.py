"""``icpslam demo`` end to end (the README's ``make demo``): every system's figures against bounds, the run
folders, the printed table, the report in a real browser."""

from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.trajectory import read_trajectory
from icpslam.eval.ate import absolute_trajectory_error
from icpslam.report.runs import match_stamps

pytestmark = pytest.mark.slow

SYSTEMS = ("slam2d", "localize2d", "multirobot", "slam3d", "registration")


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str, dict[str, float]]:
    """The demo exactly as ``make demo`` runs it (``icpslam demo --out DIR``): (out, stdout, metrics.json)."""
    out = tmp_path_factory.mktemp("demo") / "out"
    buf = io.StringIO()
    columns = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = "160"  # rich wraps the table's cells to the terminal width (80 without a terminal)
    try:
        with contextlib.redirect_stdout(buf):
            code = main(["demo", "--out", str(out)])
    finally:
        if columns is None:
            del os.environ["COLUMNS"]
        else:
            os.environ["COLUMNS"] = columns
    assert code == 0
    return out, buf.getvalue(), json.loads((out / "metrics.json").read_text())


def test_summary_figures_within_bounds(demo: tuple[Path, str, dict[str, float]]) -> None:
    _, _, m = demo
    # 2D SLAM: odometry alone drifts by metres, loop closure brings the trajectory within 5 cm
    assert m["slam2d_ate_odometry_rmse_m"] > 1.0
    assert m["slam2d_ate_rmse_m"] < 0.05
    assert m["slam2d_loop_closures_accepted"] >= 1
    # localization in the saved map, from an initial pose 0.36 m / 5 deg off: every scan tracked, within cm
    assert m["localize2d_tracked_fraction"] == 1.0
    assert m["localize2d_position_error_mean_m"] < 0.05
    assert m["localize2d_position_error_max_m"] < 0.15
    assert m["localize2d_heading_error_max_deg"] < 2.0
    # two robots: PLICP on the landmark maps refines the one-rendezvous estimate (in this seed's trial; the paper's
    # claim is on average, see the Monte Carlo study), and the maps merged with it lie near the true landmarks
    assert m["multirobot_plicp_error_m"] < m["multirobot_rendezvous_error_m"]
    assert m["multirobot_plicp_error_m"] < 1.0 and m["multirobot_plicp_error_deg"] < 2.0
    assert m["multirobot_merged_plicp_landmark_rmse_m"] < 1.0
    run = json.loads((demo[0] / "multirobot" / "metrics.json").read_text())
    assert run["merged_plicp_n_wrong_merges"] == 0 and run["merged_plicp_n_duplicates"] == 0
    # 3D: the lap closes, no false loop, centimetre ATE
    assert m["slam3d_loop_closures"] >= 1 and m["slam3d_loop_closures_false"] == 0
    assert m["slam3d_ate_rmse_m"] < 0.1
    # registration core: PLICP within a centimetre, the corridor reported degenerate
    assert m["registration_room_point_to_line_trans_err_m"] < 0.01
    assert m["registration_corridor_degenerate"] == 1.0
    # (How long the demo takes is measured by benchmarks/demo.py, with the machine's load, not asserted here.)


def test_summary_is_read_from_the_run_folders(demo: tuple[Path, str, dict[str, float]]) -> None:
    out, _, m = demo
    n = 0
    for key, value in m.items():
        system = next((s for s in SYSTEMS if key.startswith(s + "_")), None)
        if system is None or key.endswith("_wall_s"):
            continue
        run = json.loads((out / system / "metrics.json").read_text())
        assert run[key[len(system) + 1 :]] == pytest.approx(value, rel=1e-12), key
        n += 1
    assert n >= 15
    # and the 2D ATE follows from the files the run wrote (trajectory against ground truth)
    run2d = out / "slam2d"
    est, gt = read_trajectory(run2d / "trajectory_tum.txt"), read_trajectory(run2d / "ground_truth_tum.txt")
    i, j = match_stamps(est, gt)
    assert i.size == len(est) == len(gt)
    ate = absolute_trajectory_error(gt.poses[j], est.poses[i]).rmse_m
    assert ate == pytest.approx(m["slam2d_ate_rmse_m"], rel=1e-4)


def test_run_folders(demo: tuple[Path, str, dict[str, float]]) -> None:
    out, _, _ = demo
    products = {
        "slam2d": (
            "trajectory_tum.txt",
            "ground_truth_tum.txt",
            "map.pgm",
            "map.yaml",
            "loop_candidates.csv",
            "pose_graph.g2o",
        ),
        "localize2d": ("trajectory_tum.txt", "ground_truth_tum.txt", "status.txt"),
        "multirobot": (
            "pairs.md",
            "merged_map.csv",
            "merged_map.png",
            "trajectory_tum_robot1.txt",
            "ground_truth_tum_robot2.txt",
        ),
        "slam3d": ("trajectory_tum.txt", "ground_truth_tum.txt", "map.ply", "loop_candidates.csv", "frames.csv"),
        "registration": ("table1.md", "room_point_to_line.png"),
    }
    for system, names in products.items():
        for name in ("config.yaml", "metrics.json", "log.txt", *names):
            assert (out / system / name).is_file(), f"{system}/{name}"
    for name in ("summary.md", "metrics.json", "config.yaml", "log.txt", "report.html"):
        assert (out / name).is_file(), name
    # localization ran in the map the SLAM run saved
    assert str(out / "slam2d" / "map.yaml") in (out / "localize2d" / "config.yaml").read_text()


def test_one_summary_table_is_printed(demo: tuple[Path, str, dict[str, float]]) -> None:
    out, stdout, m = demo
    assert stdout.count("icpslam demo on simulated data") == 1
    for name in ("2D laser SLAM", "2D localization", "two-robot map alignment", "3D multi-level LiDAR SLAM"):
        assert name in stdout
    assert f"{m['slam2d_ate_rmse_m']:.4f}" in stdout and "report.html" in stdout
    # the same rows in summary.md
    md = (out / "summary.md").read_text()
    assert md.count("\n") == 2 + sum(1 for k in m if k.split("_")[0] in SYSTEMS and not k.endswith("_wall_s"))


def test_demo_report_in_chromium(chromium: None, demo: tuple[Path, str, dict[str, float]], tmp_path: Path) -> None:
    from icpslam.report.browser import check_in_browser

    out, _, _ = demo
    check = check_in_browser(out / "report.html", tmp_path / "demo_report.png")
    assert check.broken == [] and check.images >= 15 and np.min(check.image_widths) > 0
    assert check.tables >= 15 and check.external == [] and check.resources == []
    assert len(check.sections) == 6  # the summary and one section per system
    assert check.screenshot is not None and check.screenshot.stat().st_size > 50_000


def test_figures_equal_the_benchmark_results_file(demo: tuple[Path, str, dict[str, float]]) -> None:
    """docs/demo-and-reports.md quotes benchmarks/results/demo.json (tests/test_docs_figures.py); this run, on the
    code being tested, must give the same deterministic figures, so the results file (and the docs) cannot go stale
    unnoticed: regenerate it with `python benchmarks/demo.py` when a change moves them."""
    results = json.loads((Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "demo.json").read_text())
    _, _, m = demo
    timings = {k for k in m if k.endswith("_wall_s")}
    stale = {
        k: (v, m.get(k)) for k, v in results["metrics"].items() if k not in timings and m.get(k) != pytest.approx(v)
    }
    assert not stale, f"benchmarks/results/demo.json is stale (file, this run): {stale}"
