"""Registration on real data: laserazos SICK pairs (2D) and KITTI consecutive frames (3D).

The bounds come from the full runs recorded in docs/registration-results.md (``icpslam experiment laserazos`` and
``icpslam experiment kitti-pairs``), with the margin explained at each test.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.laserazos import PairSet, read_laserazos_pairs
from icpslam.experiments import kitti_pairs as kp
from icpslam.experiments import laserazos as lz
from icpslam.registration import register

pytestmark = pytest.mark.data


@lru_cache(maxsize=2)
def pair_set(root: Path, name: str) -> PairSet:
    return read_laserazos_pairs(root / "laser2d" / "laserazos" / lz.PAIR_FILES[name])


@pytest.fixture(scope="module")
def kitti_pairs_1m() -> list[kp.KittiPair]:
    return kp.load_kitti_pairs(1.0)


@pytest.mark.parametrize("name", list(lz.PAIR_FILES))
def test_laserazos_reader_counts(shared_data: Path, name: str) -> None:
    ps = pair_set(shared_data, name)
    assert len(ps) == 778
    assert ps.theta.size == 361
    np.testing.assert_allclose(ps.theta[[0, -1]], [-np.pi / 2, np.pi / 2])
    assert ps.sigma == pytest.approx(0.01)
    assert [p.id for p in ps] == list(range(778))
    p = ps[0]
    # Same rays invalid in ref and sens, true pose identity, first guess within the set's bounds.
    np.testing.assert_array_equal(np.isnan(p.ref), np.isnan(p.sens))
    np.testing.assert_array_equal(p.true, [0.0, 0.0, 0.0])
    bound = float(ps.header["max_xy"])
    assert all(abs(q.first_guess[0]) <= bound and abs(q.first_guess[1]) <= bound for q in ps)


# Full runs (778 pairs, the experiment's settings: PLICP without restarts, point-to-point with CSM's restarts):
# PLICP 99.6 % on both sets (3 failures each), point-to-point 97.8 % (xy0.1_th5) and 97.7 % (xy0.3_th15). On every
# 10th pair (78) that predicts 0.3 PLICP failures and about 2 point-to-point failures (measured: 0 and 1). The
# bounds allow 1 PLICP failure (97.4 %) and 3 point-to-point ones (96.1 %): a regression to CSM's own rates
# (PLICP 97.3 / 90.7 %, point-to-point 94.5 / 85.6 %) would fail them.
@pytest.mark.parametrize(("method", "min_success_pct"), [("point_to_line", 97.4), ("point_to_point", 96.1)])
@pytest.mark.parametrize("name", list(lz.PAIR_FILES))
def test_laserazos_success_rate_on_every_10th_pair(
    shared_data: Path, name: str, method: str, min_success_pct: float
) -> None:
    cfg = lz.LaserazosConfig(every=10)
    ps = pair_set(shared_data, name)
    reg = cfg.point_to_line if method == "point_to_line" else cfg.point_to_point
    records = lz.run_pairs(ps, method, reg, cfg)
    summary = lz.summarize(records, cfg)
    assert summary.n_pairs == 78
    assert summary.success_pct >= min_success_pct, [r for r in records if not r.success(cfg)]
    if method == "point_to_line":
        # PLICP converges in far fewer iterations than point-to-point (full runs: 5.9 / 7.4 vs 16.1 / 20.5).
        assert summary.mean_iterations < 10


def test_plicp_recovers_identity_without_restarts(shared_data: Path) -> None:
    """A single PLICP call (no restart) on a few pairs lands within 1 cm / 0.1 deg and says converged."""
    ps = pair_set(shared_data, "xy0.3_th15")
    reg = lz.LaserazosConfig().point_to_line
    for p in ps.pairs[::97]:
        res = register(p.sens_points(), p.ref_points(), init=p.T_ref_sens_guess, config=reg)
        T = res.T_target_source
        assert res.valid, res.message
        assert np.hypot(T[0, 2], T[1, 2]) < 0.01
        assert abs(np.degrees(np.arctan2(T[1, 0], T[0, 0]))) < 0.1


# Full run (voxel 1 m, identity start, 27 pairs; docs/registration-results.md): median / max translation error
# 10.9 / 33.0 cm (point-to-point), 4.9 / 10.6 cm (point-to-plane), 2.4 / 10.8 cm (GICP); rotation at most 0.21 deg.
# KITTI's ground truth is good to a few cm frame to frame and the scans are not de-skewed (~1 m of motion per
# sweep), so these are the floor of frame-to-frame registration here; the bounds add about 30 % to the medians and
# maxima, and would catch a method that falls into a wrong minimum (errors of decimetres to metres).
@pytest.mark.parametrize(
    ("method", "median_t", "max_t"),
    [("point_to_plane", 0.065, 0.14), ("gicp", 0.035, 0.14)],
)
def test_kitti_pairs_errors(
    shared_data: Path, kitti_pairs_1m: list[kp.KittiPair], method: str, median_t: float, max_t: float
) -> None:
    reg = kp.KittiPairsConfig().registration(method)
    t_err, r_err = [], []
    for p in kitti_pairs_1m:
        res = register(p.source, p.target, init=np.eye(4), config=reg)
        assert res.valid, f"{p.sequence}/{p.index}: {res.message}"
        et, er = kp.pose_error(p.T_target_source_gt, res.T_target_source)
        t_err.append(et)
        r_err.append(er)
    assert len(t_err) == 27
    assert float(np.median(t_err)) < median_t
    assert max(t_err) < max_t
    assert max(r_err) < 0.28


def test_kitti_point_to_point_is_less_accurate_than_point_to_plane(
    shared_data: Path, kitti_pairs_1m: list[kp.KittiPair]
) -> None:
    """Point-to-point on 1 m voxels lands further from the truth (full run: median 10.9 vs 4.9 cm)."""
    cfg = kp.KittiPairsConfig()
    sub = kitti_pairs_1m[::3]
    errs = {}
    for method in ("point_to_point", "point_to_plane"):
        reg = cfg.registration(method)
        errs[method] = np.median(
            [
                kp.pose_error(p.T_target_source_gt, register(p.source, p.target, config=reg).T_target_source)[0]
                for p in sub
            ]
        )
    assert errs["point_to_point"] < 0.15
    assert errs["point_to_plane"] < errs["point_to_point"]
