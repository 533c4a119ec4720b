"""Multi-robot alignment on the real MR.CLAM Dataset6: rendezvous on real measurements, all pairs, the merged map."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.fastslam.config import MrclamConfig
from icpslam.multirobot.mrclam import MrclamAlignConfig, run_mrclam_alignment

pytestmark = pytest.mark.data


@pytest.fixture
def dataset6(shared_data: Path) -> Path:
    return shared_data / "multirobot" / "mrclam" / "Dataset6"


def test_all_pairs_and_the_merged_map_on_dataset6(dataset6: Path) -> None:
    # the first 200 s of every robot, 15 particles: a few seconds
    res = run_mrclam_alignment(dataset6, MrclamAlignConfig(n_particles=15), MrclamConfig(duration_s=200.0))
    assert [(p.a, p.b) for p in res.pairs] == [(a, b) for a in range(1, 6) for b in range(a + 1, 6)]
    kinds = {(p.a, p.b): p.kind for p in res.pairs}
    # robots 1, 2 and 4 never see each other within 0.25 s of being seen back: no mutual rendezvous
    for pair in ((1, 2), (1, 4), (2, 4)):
        assert kinds[pair] in ("one_way", "none")
    mutual = [p for p in res.pairs if p.kind == "mutual"]
    assert len(mutual) >= 3
    for p in mutual:
        # eqs 9-12 on the real range-bearing measurements with the ground-truth poses: a few cm
        e = p.error("rendezvous_true_poses")
        assert e is not None and np.hypot(e[0], e[1]) < 0.3 and abs(e[2]) < np.radians(3.0)
    for p in res.pairs:
        if p.kind != "none":
            assert {"rendezvous", "plicp", "point_to_point", "mahalanobis", "ransac_plicp"} <= set(p.estimates)
    # PLICP with the correspondences by barcode lands on the maps' consistent transform (the oracle: the two maps
    # aligned on their common ids) on every pair; with nearest neighbours from the rendezvous estimate it flipped by
    # 178-179 deg on pairs 1-2 and 1-4 and by 40 deg on 2-4 in this run (measured: 0.26 m and 4.1 deg at most by id)
    for p in res.pairs:
        if "plicp" in p.estimates and "oracle" in p.estimates:
            e = p.estimates["plicp"].error(p.estimates["oracle"].x)
            assert np.hypot(e[0], e[1]) < 0.5 and abs(e[2]) < np.radians(5.0), (p.a, p.b, e)
    # every robot connected through the pose graph, the merged map holds every landmark seen
    for method in ("rendezvous", "plicp"):
        assert res.frames[method].unconnected == ()
    for key, sc in res.merged_scores.items():
        assert sc["n_distinct_ids"] == 15, key
        assert np.isfinite(sc["landmark_rmse_m"]) and sc["landmark_aligned_rmse_m"] <= sc["landmark_rmse_m"]
        if not key.endswith("_mahalanobis_association"):
            # associated by barcode: one merged landmark per physical landmark, never two fused together
            assert sc["n_landmarks"] == 15 and sc["n_duplicates"] == 0 and sc["n_wrong_merges"] == 0, key
    # with the true frames the merged map is as good as the robots' own maps (FastSLAM errors only)
    assert res.merged_scores["truth"]["landmark_median_error_m"] < 1.5


def test_cli_multirobot_mrclam(dataset6: Path, tmp_path: Path) -> None:
    out = tmp_path / "mr"
    rc = main(["multirobot", "mrclam", str(dataset6), "--out", str(out), "--duration", "120", "--particles", "10",
               "--set", "robots=[1,3,5]", "--set", "alignment.max_distance_m=0.8", "--no-plots"])  # fmt: skip
    assert rc == 0
    m = json.loads((out / "metrics.json").read_text())
    assert {"pair13_kind", "pair15_kind", "pair35_kind"} <= set(m)
    assert "merged_plicp_landmark_rmse_m" in m and "graph_rendezvous_unconnected" in m
    assert "max_distance_m: 0.8" in (out / "config.yaml").read_text()
    assert (out / "pairs.md").read_text().startswith("| pair |")
    assert main(["multirobot", "mrclam", str(tmp_path / "missing"), "--out", str(out)]) == 1
    assert main(["multirobot", "mrclam", str(dataset6), "--out", str(out), "--set", "nope.x=1"]) == 1
