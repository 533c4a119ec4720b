"""Figures of registrations (matplotlib is imported here, lazily, only when plotting)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.viz.figures import pyplot, save_figure


def plot_alignment_2d(
    path: str | Path,
    target: NDArray[np.float64],
    source_before: NDArray[np.float64],
    source_after: NDArray[np.float64],
    title: str,
    extra: list[tuple[str, NDArray[np.float64]]] | None = None,
) -> Path:
    """Target, source at the first guess and source after registration, in the target frame; saved atomically."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6, 5))
    ax.plot(target[:, 0], target[:, 1], ".", ms=3, color="tab:blue", label="target")
    ax.plot(source_before[:, 0], source_before[:, 1], ".", ms=3, color="tab:green", label="source, first guess")
    ax.plot(source_after[:, 0], source_after[:, 1], ".", ms=2, color="tab:red", label="source, registered")
    for label, pts in extra or []:
        ax.plot(pts[:, 0], pts[:, 1], "-", lw=1, label=label)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def covariance_ellipse(
    mean: NDArray[np.float64], cov: NDArray[np.float64], n_sigma: float = 3.0
) -> NDArray[np.float64]:
    """Points of the n-sigma ellipse of a 2x2 covariance around ``mean``."""
    evals, evecs = np.linalg.eigh(cov)
    t = np.linspace(0, 2 * np.pi, 64)
    circle = np.stack([np.cos(t), np.sin(t)], 1)
    return np.asarray(mean + n_sigma * (circle * np.sqrt(np.maximum(evals, 0))) @ evecs.T)
