"""Occupancy-grid alignment (PLICP on occupied cells from a rendezvous guess) and merging (log-odds fusion)."""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig, build_grid, logit
from icpslam.mapping.mapfiles import load_npz, save_npz
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.multirobot.grid import align_grids, merge_grids, occupied_points
from icpslam.sim import laser2d as sim

CFG = OccupancyGridConfig(resolution=0.05)


@functools.cache
def _robots() -> tuple[OccupancyGrid, OccupancyGrid, OccupancyGrid, np.ndarray]:
    """Two laser robots in the simulated laboratory, each mapping (at its true poses) in its own start frame;
    robot a visits rooms S1 and S2, robot b N1 and S2 driving the other way. Also the map of both from a's frame."""
    w = sim.laboratory_world()
    laser = sim.laser_preset("sick_lms200")
    robot = sim.DiffDriveConfig(scan_rate=2.0, speed=1.0)
    rng = np.random.default_rng(0)
    la = sim.simulate_run(w, sim.laboratory_route(["S1", "S2"], return_to_start=False), laser, rng, robot=robot)
    lb = sim.simulate_run(w, sim.laboratory_route(["N1", "S2"], return_to_start=False)[::-1], laser, rng, robot=robot)
    grids, starts = [], []
    for log in (la, lb):
        P = np.array([s.true_pose for s in log.scans])
        starts.append(P[0])
        grids.append(build_grid(log.scans, np.array([se2.relative_pose(P[0], p) for p in P]), CFG))
    both = np.array([se2.relative_pose(starts[0], s.true_pose) for s in [*la.scans, *lb.scans]])
    full = build_grid([*la.scans, *lb.scans], both, CFG)
    return grids[0], grids[1], full, se2.relative_pose(starts[0], starts[1])


def test_grid_alignment_from_a_rendezvous_guess() -> None:
    ga, gb, _, T_true = _robots()
    for a in np.linspace(0, 2 * np.pi, 4, endpoint=False):
        for s in (-1, 1):
            guess = AlignmentEstimate(T_true + np.array([0.3 * np.cos(a), 0.3 * np.sin(a), s * np.radians(3)]))
            res = align_grids(ga, gb, guess)
            assert res.registration.valid
            err = res.estimate.error(T_true)
            assert np.hypot(err[0], err[1]) < 0.1 and abs(err[2]) < np.radians(0.5)  # two cells, half a degree


def test_merged_grid_matches_the_map_of_both_robots() -> None:
    ga, gb, full, T_true = _robots()
    merged = merge_grids(ga, gb, AlignmentEstimate(T_true))
    # padded and resized: every occupied cell of both maps is inside the merged grid
    for g, T in ((ga, np.eye(3)), (gb, se2.from_xytheta(T_true))):
        cells = merged.world_to_cell(se2.transform_points(T, occupied_points(g)))
        assert (cells >= 0).all() and (cells[:, 0] < merged.shape[1]).all() and (cells[:, 1] < merged.shape[0]).all()
    # compare with the grid built from all scans in a's frame: the occupied cells agree
    pts = occupied_points(full)
    c = merged.world_to_cell(pts)
    inside = (c[:, 0] >= 0) & (c[:, 0] < merged.shape[1]) & (c[:, 1] >= 0) & (c[:, 1] < merged.shape[0])
    assert inside.all()
    agree = merged.occupied()[c[:, 1], c[:, 0]].mean()
    assert agree > 0.9
    assert merged.occupied().sum() > max(ga.occupied().sum(), gb.occupied().sum())


def test_log_odds_fuse_additively_and_unknown_cells_keep_their_value() -> None:
    cfg = OccupancyGridConfig(resolution=1.0)
    lp = logit(cfg.p_prior)
    La = np.full((4, 4), lp, dtype=np.float32)
    Lb = np.full((4, 4), lp, dtype=np.float32)
    La[1, 1], Lb[1, 1] = 0.8, 0.5  # both saw cell (1, 1) occupied
    La[2, 2] = -0.4  # only a saw it free
    Lb[3, 0] = 1.0  # only b saw it
    ga = OccupancyGrid(cfg, offset=(0, 0), log_odds=La)
    gb = OccupancyGrid(cfg, offset=(0, 0), log_odds=Lb)
    m = merge_grids(ga, gb, AlignmentEstimate(np.array([2.0, 0.0, 0.0])))  # b shifted 2 cells along x
    assert m.offset == (0, 0) and m.shape == (4, 6)
    assert m.log_odds[1, 3] == pytest.approx(0.5 + lp)  # b's (1, 1) lands on column 3
    assert m.log_odds[3, 2] == pytest.approx(1.0)
    assert m.log_odds[2, 2] == pytest.approx(-0.4)
    m2 = merge_grids(ga, gb, AlignmentEstimate(np.zeros(3)))
    assert m2.log_odds[1, 1] == pytest.approx(min(0.8 + 0.5 - lp, logit(cfg.p_max)))


def test_grids_without_occupied_cells_raise() -> None:
    empty = OccupancyGrid(CFG, shape=(10, 10))
    ga, _, _, _ = _robots()
    with pytest.raises(InputError, match="occupied cells"):
        align_grids(ga, empty, AlignmentEstimate(np.zeros(3)))


def test_cli_grid_merge(tmp_path: Path) -> None:
    ga, gb, _, T_true = _robots()
    save_npz(ga, tmp_path / "a.npz")
    save_npz(gb, tmp_path / "b.npz")
    guess = T_true + np.array([0.2, -0.1, 0.02])
    out = tmp_path / "out"
    rc = main(["multirobot", "grid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"),
               "--init", ",".join(f"{v:.6f}" for v in guess), "--out", str(out)])  # fmt: skip
    assert rc == 0
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["status"] == "converged"
    assert np.hypot(m["t_x_m"] - T_true[0], m["t_y_m"] - T_true[1]) < 0.1
    merged = load_npz(out / "merged.npz")
    assert merged.occupied().sum() == m["merged_occupied_cells"]
    assert (out / "merged.yaml").is_file() and (out / "merged.pgm").is_file()
    bad = ["multirobot", "grid", str(tmp_path / "a.npz"), str(tmp_path / "b.npz"), "--init", "1,2"]
    assert main([*bad, "--out", str(tmp_path / "bad")]) == 1
    assert not (tmp_path / "bad").exists()
