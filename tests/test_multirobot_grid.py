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


def _write_map_saver(grid: OccupancyGrid, folder: Path, name: str, origin: tuple[float, float], occupied: float,
                     free: float, unknown: int) -> Path:  # fmt: skip
    """``grid`` as another tool's map_saver writes it: trinary PGM with 0 occupied, 254 free, ``unknown`` grey, at a
    given (off-lattice) origin and with that tool's thresholds."""
    from icpslam.mapping.mapfiles import encode_pgm

    img = np.full(grid.shape, unknown, dtype=np.uint8)
    img[grid.free()] = 254
    img[grid.occupied()] = 0
    (folder / f"{name}.pgm").write_bytes(encode_pgm(np.flipud(img)))
    (folder / f"{name}.yaml").write_text(
        f"image: {name}.pgm\nmode: trinary\nresolution: {grid.resolution}\norigin: [{origin[0]}, {origin[1]}, 0.0]\n"
        f"negate: 0\noccupied_thresh: {occupied}\nfree_thresh: {free}\n"
    )
    return folder / f"{name}.yaml"


@pytest.mark.parametrize(
    ("tool", "occupied", "free", "unknown"),
    # map_server's map_saver (used by slam_toolbox and cartographer_ros on ROS 1): 0.65 / 0.196, unknown = 205
    [("slam_toolbox", 0.65, 0.196, 205), ("cartographer", 0.65, 0.196, 205)],
)
def test_another_tools_map_saver_map_merges_with_ours(
    tmp_path: Path, tool: str, occupied: float, free: float, unknown: int
) -> None:
    """Robot a's map is ours (`map2d`-style map_server files); robot b's is written as slam_toolbox / Cartographer
    save it (their thresholds, 205 = unknown, an origin off our 5 cm lattice). `multirobot grid` reads both YAMLs,
    finds T_A_B between the maps' own frames, and writes the merged map."""
    from icpslam.mapping.mapfiles import load_ros_map, save_ros_map

    ga, gb, _, T_true = _robots()
    ours = save_ros_map(ga, tmp_path / "ours.yaml")[0]
    d = (0.0123, -0.0171) if tool == "slam_toolbox" else (-0.0217, 0.0049)
    origin_b = (gb.origin[0] + d[0], gb.origin[1] + d[1])  # the frame of b's file is shifted by this much
    theirs = _write_map_saver(gb, tmp_path, tool, origin_b, occupied, free, unknown)
    m = load_ros_map(theirs)
    assert (m.classes == -1).sum() == (~gb.free() & ~gb.occupied()).sum()  # 205 reads back as unknown
    shift = np.array([d[0], d[1], 0.0])
    # a point p of b's own frame is at p + shift in the file's frame: T_A_Bfile = T_A_B T_B_Bfile
    T_file = se2.compose_one(T_true, -shift)
    guess = ",".join(f"{v:.4f}" for v in T_file + np.array([0.25, -0.2, np.radians(2)]))
    out = tmp_path / "merged"
    assert main(["multirobot", "grid", str(ours), str(theirs), "--init", guess, "-o", str(out)]) == 0
    import json

    got = json.loads((out / "metrics.json").read_text())
    err = np.array([got["t_x_m"], got["t_y_m"], got["theta_rad"]]) - T_file
    assert np.hypot(err[0], err[1]) < 0.05 and abs(err[2]) < np.radians(0.5)
    merged = load_ros_map(out / "merged.yaml")
    # the merged map is on a's lattice and in a's frame: a's occupied cells are occupied in it
    oa = load_ros_map(ours)
    ia = np.round((np.array(oa.origin[:2]) - np.array(merged.origin[:2])) / merged.resolution).astype(int)
    rows, cols = np.nonzero(oa.classes == 100)
    assert (merged.classes[rows + ia[1], cols + ia[0]] == 100).mean() > 0.95
    assert (merged.classes == 100).sum() > max(ga.occupied().sum(), gb.occupied().sum())
