"""Figures of a FastSLAM run: true / estimated (/ dead-reckoning) paths with the landmark map and its 2-sigma
ellipses, and the pose error (and NEES) over time. Matplotlib with the Agg backend, written atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from scipy.stats import chi2

from icpslam.fastslam.estimate import LocalMap
from icpslam.geometry.se2 import from_xytheta, rot2, transform_points
from icpslam.viz.figures import pyplot, save_figure

FloatArray = NDArray[np.float64]
_OTHER_COLORS = ("tab:green", "tab:purple", "tab:brown", "tab:gray")


def _ellipse(mean: FloatArray, cov: FloatArray, k: float = 2.0, n: int = 40) -> FloatArray:
    w, V = np.linalg.eigh(0.5 * (cov + cov.T))
    t = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(t), np.sin(t)], -1)
    return mean + k * circle * np.sqrt(np.clip(w, 0, None)) @ V.T


def plot_paths(
    path: str | Path,
    title: str,
    start_pose: FloatArray,
    est_world: FloatArray,
    local_map: LocalMap,
    true_world: FloatArray | None = None,
    true_landmarks: FloatArray | None = None,
    dead_reckoning_world: FloatArray | None = None,
    others: Sequence[tuple[str, FloatArray]] = (),
) -> Path:
    """Paths and landmarks in the world frame; ellipses are the 2-sigma bounds of the weighted map (eq 6).
    ``others``: further (label, world-frame path) pairs, e.g. another filter's estimate."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 7))
    if true_landmarks is not None:
        ax.plot(true_landmarks[:, 0], true_landmarks[:, 1], "k*", ms=8, label="true landmarks")
    if true_world is not None:
        ax.plot(true_world[:, 0], true_world[:, 1], "k-", lw=1.0, label="true path")
    if dead_reckoning_world is not None:
        ax.plot(
            dead_reckoning_world[:, 0],
            dead_reckoning_world[:, 1],
            "-",
            color="tab:orange",
            lw=0.8,
            label="dead reckoning",
        )
    for (label, other), color in zip(others, _OTHER_COLORS, strict=False):
        ax.plot(other[:, 0], other[:, 1], "-", color=color, lw=0.8, label=label)
    ax.plot(est_world[:, 0], est_world[:, 1], "-", color="tab:blue", lw=1.0, label="FastSLAM (weighted mean)")
    if len(local_map):
        T = from_xytheta(start_pose)
        R = rot2(start_pose[2])
        means = transform_points(T, local_map.means)
        ax.plot(means[:, 0], means[:, 1], "r+", ms=8, label="estimated landmarks")
        for m, c in zip(means, R[None] @ local_map.covs @ R.T[None], strict=True):
            e = _ellipse(m, c)
            ax.plot(e[:, 0], e[:, 1], "r-", lw=0.6)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    ax.grid(True, lw=0.3)
    return save_figure(fig, path, bbox_inches="tight")


def plot_errors(
    path: str | Path,
    title: str,
    t: FloatArray,
    pos_err: FloatArray,
    dr_err: FloatArray | None = None,
    scan_t: FloatArray | None = None,
    nees: FloatArray | None = None,
    others: Sequence[tuple[str, FloatArray]] = (),
) -> Path:
    """Position error over time (and dead reckoning's, and ``others``: (label, error at every t) pairs); NEES at
    every scan with the 95 % band of one run."""
    plt = pyplot()
    rows = 2 if nees is not None else 1
    fig, axes = plt.subplots(rows, 1, figsize=(9, 3.2 * rows), squeeze=False)
    ax = axes[0, 0]
    ax.plot(t, pos_err, color="tab:blue", lw=0.8, label="FastSLAM")
    if dr_err is not None:
        ax.plot(t, dr_err, color="tab:orange", lw=0.8, label="dead reckoning")
    for (label, err), color in zip(others, _OTHER_COLORS, strict=False):
        ax.plot(t, err, color=color, lw=0.8, label=label)
    ax.set_ylabel("position error (m)")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    if nees is not None and scan_t is not None:
        ax2 = axes[1, 0]
        ax2.semilogy(scan_t, np.maximum(nees, 1e-6), ".", ms=2, color="tab:blue", label="pose NEES (3 dof)")
        lo, hi = chi2.ppf(0.025, 3), chi2.ppf(0.975, 3)
        ax2.axhline(lo, color="k", lw=0.6, ls="--", label="95 % band, one run")
        ax2.axhline(hi, color="k", lw=0.6, ls="--")
        ax2.set_ylabel("NEES")
        ax2.legend(fontsize=8)
        ax2.grid(True, lw=0.3)
    axes[-1, 0].set_xlabel("time (s)")
    return save_figure(fig, path, bbox_inches="tight")
