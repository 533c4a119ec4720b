"""Pose graphs drawn side by side (e.g. before / after optimization). Matplotlib is imported only here, lazily.

3D graphs are drawn in their x-y projection. Odometry edges are the trajectory line, loop and inter-robot edges
thin grey segments, priors and fixed nodes red dots.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from icpslam.posegraph.graph import EdgeKind, PoseGraph
from icpslam.viz.figures import save_figure


def plot_graphs(
    panels: Sequence[tuple[str, PoseGraph]],
    path: str | Path,
    *,
    title: str | None = None,
    ground_truth: Mapping[int, ArrayLike] | None = None,
    max_loop_edges: int = 20000,
) -> Path:
    """Write a PNG (or any suffix matplotlib knows) with one panel per (label, graph)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.collections import LineCollection
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.0 * len(panels), 6.0), layout="constrained")
    FigureCanvasAgg(fig)
    gt = None
    if ground_truth is not None:
        gt = np.array([np.asarray(ground_truth[k], dtype=float)[:2] for k in sorted(ground_truth)])
    for n, (label, graph) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), n + 1)
        ids = graph.node_ids
        xy = graph.positions()[:, :2]
        index = {k: m for m, k in enumerate(ids)}
        loops = [e for e in graph.edges if e.kind is not EdgeKind.ODOMETRY][:max_loop_edges]
        if loops:
            seg = np.array([[xy[index[e.i]], xy[index[e.j]]] for e in loops])
            ax.add_collection(LineCollection(list(seg), colors="0.6", linewidths=0.3, alpha=0.6, label="loop edges"))
        ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:blue", lw=0.8, label="nodes (id order)")
        fixed = [index[p.node] for p in graph.priors] + [index[k] for k, v in graph.nodes.items() if v.fixed]
        if fixed:
            ax.plot(xy[fixed, 0], xy[fixed, 1], "o", color="tab:red", ms=4, label="prior / fixed")
        if gt is not None:
            ax.plot(gt[:, 0], gt[:, 1], "--", color="tab:green", lw=0.6, label="ground truth")
        ax.set_title(f"{label} ({len(ids)} nodes, {len(graph.edges)} edges)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(loc="best", fontsize="small")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
