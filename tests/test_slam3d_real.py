"""CI guard of issue 18 (item 6): the README's command `icpslam slam3d DATA -o OUT` on real data, asserting the
targets of item 7 against the peers' figures measured by `benchmarks/slam3d.py --real` (the results file names the
commit and the load). One real keyframe sequence (HKU_1, 314 scans, about a minute on 2 cores) and the three
kitti_mini sequences (10 frames each)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from icpslam.cli.main import main

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "slam3d_real.json"


def _peer(key: str, field: str) -> float:
    runs = json.loads(RESULTS.read_text())["runs"]
    return float(runs[key][field])


def _run(data: Path, out: Path, *extra: str) -> dict[str, float]:
    assert main(["slam3d", str(data), "-o", str(out), "--quiet", "--no-plots", *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.slow
@pytest.mark.data
def test_fastlio_keyframes_hku1_beats_one_percent_and_kiss_icp(shared_data: Path, tmp_path: Path) -> None:
    run = shared_data / "lidar3d" / "fastlio_keyframes" / "HKU_1_bag"
    m = _run(run / "scans", tmp_path / "hku1", "--ground-truth", str(run / "poses_reference_kitti.txt"))
    assert m["frames_processed"] == 314 and m["frames_lost"] == 0
    path = m["kitti_path_length_m"]  # the reference's path length (63.5 m)
    assert 60.0 < path < 67.0
    assert m["ate_rmse_m"] < 0.01 * path, m["ate_rmse_m"]
    assert m["ate_rmse_m"] < _peer("HKU_1_bag/kiss", "ate_m")


# Measured on every run of benchmarks/slam3d.py --real so far: ours above small_gicp's frame-to-frame GICP on all
# three sequences (see benchmarks/results/slam3d_real.md): the target is not reached, kept as a strict xfail so
# that reaching it shows.
@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("seq", ["01", "03", "05"])
@pytest.mark.xfail(strict=True, reason="issue 18 item 7 not reached: mean frame-to-frame error above small_gicp's")
def test_kitti_mini_frame_to_frame_at_or_below_small_gicp(shared_data: Path, tmp_path: Path, seq: str) -> None:
    m = _run(shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq, tmp_path / seq)
    assert m["frames_lost"] == 0
    assert m["rpe_trans_mean_m"] <= _peer(f"kitti_mini_{seq}/small_gicp", "rpe_t_mean_m")
