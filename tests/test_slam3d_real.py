"""CI guard of issue 18 (item 6): the README's command `icpslam slam3d DATA -o OUT` on real data, asserting the
targets of item 7 against the peers' figures measured by `benchmarks/slam3d.py --real` (the results file names the
commit and the load). One real keyframe sequence (HKU_1, 314 scans, about a minute on 2 cores) and the three
kitti_mini sequences (10 frames each)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import skip_unless_required
from icpslam.cli.main import main
from icpslam.data import data_root

RESULTS = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "slam3d_real.json"


def _peer(key: str, field: str) -> float:
    runs = json.loads(RESULTS.read_text())["runs"]
    return float(runs[key][field])


def _run(data: Path, out: Path, *extra: str) -> dict[str, float]:
    assert main(["slam3d", str(data), "-o", str(out), "--quiet", "--no-plots", *extra]) == 0
    return json.loads((out / "metrics.json").read_text())


@pytest.fixture(scope="module")
def hku1(tmp_path_factory: pytest.TempPathFactory) -> dict[str, float]:
    """One run of HKU_1 through the CLI for the tests below (module scope: about 20-60 s)."""
    root = data_root()
    if not root.is_dir():
        skip_unless_required(f"real datasets not found at {root} (set ICPSLAM_DATA)", "them")
    run = root / "lidar3d" / "fastlio_keyframes" / "HKU_1_bag"
    out = tmp_path_factory.mktemp("hku1") / "run"
    return _run(run / "scans", out, "--ground-truth", str(run / "poses_reference_kitti.txt"))


@pytest.mark.slow
@pytest.mark.data
def test_fastlio_keyframes_hku1_loses_nothing_and_beats_kiss_icp(hku1: dict[str, float]) -> None:
    assert hku1["frames_processed"] == 314 and hku1["frames_lost"] == 0
    assert 60.0 < hku1["kitti_path_length_m"] < 67.0  # the reference's path length (63.5 m)
    assert hku1["ate_rmse_m"] < _peer("HKU_1_bag/kiss", "ate_m")


# The figure is sensitive to small changes: at the merge of the compiled registration core HKU_1 measured 0.765 m
# (1.2 %) and 0.212 m with the NumPy backend (transforms equal to 1e-14 pair by pair; the runs parted at frame 57
# on a tie of identical poses). Since the blind first match and the near-hypothesis preference of the recovery
# ranking it measured 0.171-0.174 m with either change alone or both (scratch runs, HKU_1 only).
@pytest.mark.slow
@pytest.mark.data
def test_fastlio_keyframes_hku1_below_one_percent_of_the_path(hku1: dict[str, float]) -> None:
    assert hku1["ate_rmse_m"] < 0.01 * hku1["kitti_path_length_m"], hku1["ate_rmse_m"]


# Ours above small_gicp's frame-to-frame GICP on 03 and 05 (benchmarks/results/kitti_raw.md): not reached there,
# kept as a strict xfail so that reaching it shows. 01 is met since the KITTI reader marks its scans raw sweeps
# (azimuth times under deskew auto): 0.0250 against 0.0395 m.
_NOT_REACHED = pytest.mark.xfail(strict=True, reason="issue 18 item 7 not reached: error above small_gicp's")


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("seq", ["01", pytest.param("03", marks=_NOT_REACHED), pytest.param("05", marks=_NOT_REACHED)])
def test_kitti_mini_frame_to_frame_at_or_below_small_gicp(shared_data: Path, tmp_path: Path, seq: str) -> None:
    m = _run(shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq, tmp_path / seq)
    assert m["frames_lost"] == 0
    assert m["rpe_trans_mean_m"] <= _peer(f"kitti_mini_{seq}/small_gicp", "rpe_t_mean_m")


# The fine configuration (docs/slam3d.md, "The fine configuration"): a 0.25 m map, and level 2's pose refined by
# GICP of every kept point onto it. It meets item 7 on every kitti_mini sequence, by 0.2-22 mm, at several times the
# default's time per frame on these dense scans (not the default: item 8's 10 frames/s on the 2 km benchmark).
# Every kept point, not a seeded draw of 8000 of them: the draw moves 05 by up to 1 mm, across small_gicp's figure
# (benchmarks/results/slam3d_real.md, the level2_refine_seed rows).
FINE = ("--set", "map_voxel=0.25", "--set", "level2_refine_points=1000000")


@pytest.mark.slow
@pytest.mark.data
@pytest.mark.parametrize("seq", ["01", "03", "05"])
def test_kitti_mini_fine_configuration_at_or_below_small_gicp(shared_data: Path, tmp_path: Path, seq: str) -> None:
    m = _run(shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq, tmp_path / seq, *FINE)
    assert m["frames_lost"] == 0
    assert m["rpe_trans_mean_m"] <= _peer(f"kitti_mini_{seq}/small_gicp", "rpe_t_mean_m")
    # the figure of the benchmark's row for the same configuration (the CLI reads the frames as the benchmark does)
    assert m["rpe_trans_mean_m"] == pytest.approx(_peer(f"kitti_mini_{seq}/mim_fine_all", "rpe_t_mean_m"), abs=1e-9)
