"""The live grid of a running SLAM: new keyframes integrated as they come, a rebuild when old ones moved."""

from __future__ import annotations

import numpy as np

from icpslam.mapping.grid import OccupancyGridConfig, build_grid
from icpslam.mapping.live import LiveGrid
from icpslam.sim import laser2d as sim


def test_live_grid_follows_the_keyframes_and_their_corrections() -> None:
    log = sim.simulate_run(sim.laboratory_world(), sim.laboratory_route(["S1"], return_to_start=False),
                           sim.laser_preset("sick_lms200"), np.random.default_rng(2),
                           robot=sim.DiffDriveConfig(scan_rate=1.0))  # fmt: skip
    scans, P = log.scans[:40], log.true_poses()[:40]
    cfg = OccupancyGridConfig(resolution=0.05)
    live = LiveGrid(cfg)
    for k in (10, 25, 40):  # keyframes arrive: integrated incrementally, same cells as a grid built at once
        g = live.update(scans[:k], P[:k])
    assert live.rebuilds == 0
    assert np.array_equal(g.log_odds, build_grid(scans, P, cfg).log_odds)
    moved = P.copy()
    moved[:, 0] += 0.01  # a sub-cell correction: kept, no rebuild
    live.update(scans, moved)
    assert live.rebuilds == 0
    moved[:20, 1] += 0.5  # a loop closure moves the first half: rebuilt at the corrected poses
    g = live.update(scans, moved)
    assert live.rebuilds == 1
    assert np.array_equal(g.log_odds, build_grid(scans, moved, cfg).log_odds)
