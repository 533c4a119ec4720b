"""Every figure writer: a real PNG lands at the path, nothing temporary is left beside it, no figure stays open."""

from __future__ import annotations

from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.plots import plot_errors, plot_paths
from icpslam.posegraph.graph import EdgeKind, PoseGraph
from icpslam.posegraph.plot import plot_graphs
from icpslam.sim.lidar3d import WorldConfig, make_scenario, plot_scan, plot_world, sensor_preset
from icpslam.viz.figures import pyplot, save_figure
from icpslam.viz.registration import plot_alignment_2d


def _check_png(path: Path) -> None:
    img = mpimg.imread(path)
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    # Not a blank canvas: something was drawn.
    assert float(np.ptp(img[..., :3])) > 0.1
    assert [p.name for p in path.parent.iterdir() if p.name.startswith(".")] == []
    assert pyplot().get_fignums() == []


def test_save_figure_closes_the_figure_even_when_saving_fails(tmp_path: Path) -> None:
    plt = pyplot()
    fig, _ = plt.subplots()
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "x.notaformat")
    assert plt.get_fignums() == []
    assert list(tmp_path.iterdir()) == []


def test_registration_and_fastslam_figures(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(-5, 5, (50, 2))
    _check_png(plot_alignment_2d(tmp_path / "a" / "reg.png", pts, pts + 0.3, pts + 0.01, "registration"))
    t = np.linspace(0, 10, 40)
    path = np.c_[np.cos(t), np.sin(t)] * 5
    local = LocalMap(np.arange(3), rng.uniform(-5, 5, (3, 2)), np.tile(np.eye(2) * 0.1, (3, 1, 1)))
    out = plot_paths(tmp_path / "b" / "paths.png", "paths", np.array([1.0, 2.0, 0.3]), path, local, path + 0.1)
    _check_png(out)
    err = np.abs(np.sin(t))
    _check_png(plot_errors(tmp_path / "c" / "err.png", "errors", t, err, err * 2, t, err + 1.0))


def test_pose_graph_figure(tmp_path: Path) -> None:
    g = PoseGraph(2)
    for k in range(6):
        g.add_node(k, np.array([k * 1.0, 0.5 * k, 0.0]))
    for k in range(5):
        g.add_edge(k, k + 1, np.array([1.0, 0.5, 0.0]), np.eye(3))
    g.add_edge(0, 5, np.array([5.0, 2.5, 0.0]), np.eye(3), kind=EdgeKind.LOOP)
    _check_png(plot_graphs([("before", g), ("after", g)], tmp_path / "d" / "graph.png", title="graphs"))


def test_simulated_world_figures(tmp_path: Path) -> None:
    sc = make_scenario(WorldConfig(preset="sparse", length=400, extent=500), sensor_preset("vlp16", columns=360), 0)
    frame = sc.simulator().frame(2)
    _check_png(plot_world(sc, tmp_path / "e" / "world.png", frame))
    _check_png(plot_scan(frame, tmp_path / "f" / "scan.png"))
