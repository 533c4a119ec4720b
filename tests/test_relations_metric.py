"""The Kuemmerle et al. 2009 relations metric (eval/relations_metric.py) and ``icpslam eval relations``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.poses2d import read_trajectory2d
from icpslam.datasets.relations import Relations, read_relations
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.errors import InputError
from icpslam.eval.relations_metric import evaluate_relations, relation_errors
from icpslam.geometry import se2
from icpslam.geometry.se2 import to_se3 as se2_to_se3


def _trajectory(rng: np.random.Generator, n: int = 60) -> np.ndarray:
    steps = np.column_stack([rng.uniform(0.1, 0.4, n), rng.normal(0, 0.02, n), rng.normal(0, 0.2, n)])
    poses = [np.array([1.0, -2.0, 0.3])]
    for s in steps[:-1]:
        poses.append(se2.compose_poses(poses[-1], s))
    return np.array(poses)


def _relations(poses: np.ndarray, stamps: np.ndarray, pairs: list[tuple[int, int]]) -> Relations:
    d = np.array([se2.relative_pose(poses[a], poses[b]) for a, b in pairs])
    six = np.zeros((len(pairs), 6))
    six[:, [0, 1, 5]] = d
    return Relations(stamps[[a for a, _ in pairs]], stamps[[b for _, b in pairs]], six)


def test_exact_trajectory_scores_zero(rng: np.random.Generator) -> None:
    P = _trajectory(rng)
    t = 1000.0 + 0.1 * np.arange(len(P))
    pairs = [(i, i + 3) for i in range(0, 55, 2)] + [(0, 50), (5, 40)]
    res = evaluate_relations(t, P, _relations(P, t, pairs))
    assert len(res) == len(pairs)
    assert res.abs_translation.mean < 1e-12 and res.abs_rotation_deg.mean < 1e-9


def test_known_perturbations_give_known_errors(rng: np.random.Generator) -> None:
    P = _trajectory(rng)
    t = 0.5 * np.arange(len(P))
    pairs = [(3, 10), (10, 20), (20, 30)]
    rel = _relations(P, t, pairs)
    est = P.copy()
    # translating pose 10 by delta (world) changes every relation that ends or starts there by |delta| in translation
    delta = np.array([0.03, -0.04])
    est[10, :2] += delta
    # turning pose 30 about its own origin by alpha changes relation (20, 30) by alpha in rotation only
    alpha = np.deg2rad(2.0)
    est[30, 2] += alpha
    dt, dr = relation_errors(est, rel.match(t)[0], rel.match(t)[1], rel.delta)
    assert dt[0] == pytest.approx(0.05, abs=1e-12)
    assert dr[0] == pytest.approx(0.0, abs=1e-12)
    assert dt[2] == pytest.approx(0.0, abs=1e-12)
    assert dr[2] == pytest.approx(alpha, abs=1e-12)
    # relation (10, 20): moving the start pose by delta moves the end's position in its frame by |delta| too,
    # the start's heading is unchanged so the rotation error is 0
    assert dt[1] == pytest.approx(0.05, abs=1e-12)
    res = evaluate_relations(t, est, rel)
    assert res.abs_translation.mean == pytest.approx(np.mean([0.05, 0.05, 0.0]))
    assert res.sq_translation.mean == pytest.approx(np.mean([0.0025, 0.0025, 0.0]))
    assert res.abs_rotation_deg.mean == pytest.approx(2.0 / 3.0)
    assert res.abs_translation.std == pytest.approx(np.std([0.05, 0.05, 0.0]))
    m = res.to_metrics()
    assert m["relations_count"] == 3 and m["relations_abs_trans_m_mean"] == pytest.approx(0.1 / 3)


def test_missing_stamps_and_bad_poses_raise(rng: np.random.Generator) -> None:
    P = _trajectory(rng, 20)
    t = np.arange(20.0)
    rel = _relations(P, t, [(0, 5), (3, 9)])
    with pytest.raises(InputError, match="reference stamps the trajectory does not hold"):
        evaluate_relations(t[:8], P[:8], rel)
    bad = P.copy()
    bad[4, 0] = np.nan
    with pytest.raises(InputError, match="NaN"):
        evaluate_relations(t, bad, rel)
    with pytest.raises(InputError, match="one"):
        evaluate_relations(t, P[:5], rel)


def test_tum_round_trip_and_cli(tmp_path: Path, rng: np.random.Generator) -> None:
    P = _trajectory(rng, 30)
    t = 976052857.33753 + 0.0878 * np.arange(30)  # Intel-like stamps: the writer keeps 1e-9 s
    traj = write_tum_trajectory(tmp_path / "traj.tum", se2_to_se3(P), t)
    stamps, back = read_trajectory2d(traj)
    assert np.allclose(back, P, atol=1e-8) and np.allclose(stamps, t, atol=1e-6)
    rel = _relations(P, t, [(0, 4), (4, 9), (9, 20)])
    lines = [
        " ".join(repr(float(v)) for v in (a, b, d[0], d[1], 0, 0, 0, d[5]))
        for a, b, d in zip(rel.t1, rel.t2, rel.relation6, strict=True)
    ]
    rel_path = tmp_path / "x.relations"
    rel_path.write_text("\n".join(lines) + "\n")
    assert len(read_relations(rel_path)) == 3
    out = tmp_path / "eval"
    assert main(["eval", "relations", str(traj), str(rel_path), "--out", str(out)]) == 0
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["relations_count"] == 3 and m["relations_abs_trans_m_mean"] < 1e-6


@pytest.mark.data
def test_intel_relations_all_match_the_log(shared_data: Path) -> None:
    from icpslam.datasets.laserscan import load_laser2d

    log = load_laser2d(shared_data / "laser2d" / "intel" / "intel.clf.bz2")
    rel = read_relations(shared_data / "laser2d" / "intel" / "intel.relations")
    res = evaluate_relations(log.stamps, log.odom_poses(), rel)
    assert len(res) == 2984
    # independent check of one relation: pose of t2 in the frame of t1, by hand
    k = 100
    i, j = int(res.i1[k]), int(res.i2[k])
    a, b = log.odom_poses()[i], log.odom_poses()[j]
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    local = np.array([c * dx + s * dy, -s * dx + c * dy])
    assert res.translation_errors[k] == pytest.approx(np.hypot(*(local - rel.delta[k, :2])), abs=1e-9)
