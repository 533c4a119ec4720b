"""Figures of the simulator: the world from above with the route, and one sweep's points by class (matplotlib)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from icpslam.sim.lidar3d.labels import (
    LABEL_BUILDING,
    LABEL_CAR,
    LABEL_FENCE,
    LABEL_POLE,
    LABEL_ROAD,
    LABEL_SIDEWALK,
    LABEL_TERRAIN,
    LABEL_TRUNK,
    LABEL_VEGETATION,
)
from icpslam.sim.lidar3d.presets import Scenario
from icpslam.sim.lidar3d.raycast import SimFrame
from icpslam.viz.figures import pyplot, save_figure


def plot_world(scenario: Scenario, path: str | Path, frame: SimFrame | None = None) -> Path:
    """Top view of the world (terrain height, primitives) and the trajectory; optionally one frame's points."""
    from matplotlib.collections import EllipseCollection, PatchCollection
    from matplotlib.patches import Polygon

    plt = pyplot()

    w = scenario.world
    xy = scenario.trajectory.xy
    pad = 60.0
    xmin, xmax = max(w.bounds[0], xy[:, 0].min() - pad - 60), min(w.bounds[1], xy[:, 0].max() + pad + 60)
    ymin, ymax = max(w.bounds[2], xy[:, 1].min() - pad - 60), min(w.bounds[3], xy[:, 1].max() + pad + 60)
    fig, ax = plt.subplots(figsize=(8, 8 * (ymax - ymin) / (xmax - xmin) + 0.6), dpi=110)
    gx, gy = np.meshgrid(np.linspace(xmin, xmax, 300), np.linspace(ymin, ymax, 300))
    hz = w.terrain.height(gx, gy, smooth=True)
    im = ax.imshow(hz, extent=(xmin, xmax, ymin, ymax), origin="lower", cmap="YlGn", alpha=0.55)
    fig.colorbar(im, ax=ax, fraction=0.035, label="terrain height (m)")
    if w.road_pitch:
        lab = w.ground_label(gx, gy)
        ax.contourf(gx, gy, (lab == LABEL_ROAD).astype(float), levels=[0.5, 1.5], colors=["0.75"], alpha=0.8)
    b = w.boxes
    inb = (b.center[:, 0] > xmin) & (b.center[:, 0] < xmax) & (b.center[:, 1] > ymin) & (b.center[:, 1] < ymax)
    polys = []
    for j in np.flatnonzero(inb):
        c, s = math.cos(b.yaw[j]), math.sin(b.yaw[j])
        Rm = np.array([[c, -s], [s, c]])
        corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * b.half[j, :2]
        polys.append(Polygon(corners @ Rm.T + b.center[j, :2]))
    colors = [
        "tab:brown" if lab == LABEL_BUILDING else "tab:blue" if lab == LABEL_CAR else "0.3" for lab in b.label[inb]
    ]
    ax.add_collection(PatchCollection(polys, facecolors=colors, edgecolors="k", linewidths=0.3))
    e = w.ellipsoids
    ine = (e.center[:, 0] > xmin) & (e.center[:, 0] < xmax) & (e.center[:, 1] > ymin) & (e.center[:, 1] < ymax)
    ax.add_collection(
        EllipseCollection(
            2 * e.semi[ine, 0],
            2 * e.semi[ine, 1],
            np.zeros(int(ine.sum())),
            units="xy",
            offsets=e.center[ine, :2],
            offset_transform=ax.transData,
            facecolors="forestgreen",
            alpha=0.6,
        )
    )
    cyl = w.cylinders
    poles = cyl.label == LABEL_POLE
    inc = (cyl.xy[:, 0] > xmin) & (cyl.xy[:, 0] < xmax) & (cyl.xy[:, 1] > ymin) & (cyl.xy[:, 1] < ymax)
    ax.plot(cyl.xy[inc & poles, 0], cyl.xy[inc & poles, 1], "k.", ms=2.5, label="poles")
    ax.plot(xy[:, 0], xy[:, 1], "r-", lw=0.8, label="trajectory")
    ax.plot(xy[0, 0], xy[0, 1], "ro", ms=5)
    if frame is not None:
        P = frame.points_world[:: max(1, len(frame.points_world) // 20000)]
        ax.plot(P[:, 0], P[:, 1], ",", color="tab:purple", alpha=0.5)
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    cnt = w.counts()
    ax.set_title(
        f"{w.name}: {cnt['boxes']} boxes, {cnt['cylinders']} cylinders, {cnt['ellipsoids']} ellipsoids; "
        f"{scenario.trajectory.length:.0f} m",
        fontsize=9,
    )
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


_LABEL_COLORS = {
    LABEL_CAR: "tab:blue",
    LABEL_ROAD: "0.55",
    LABEL_SIDEWALK: "0.75",
    LABEL_BUILDING: "tab:brown",
    LABEL_FENCE: "tab:orange",
    LABEL_VEGETATION: "forestgreen",
    LABEL_TRUNK: "saddlebrown",
    LABEL_TERRAIN: "yellowgreen",
    LABEL_POLE: "k",
}
_LABEL_NAMES = {
    LABEL_CAR: "car",
    LABEL_ROAD: "road",
    LABEL_SIDEWALK: "sidewalk",
    LABEL_BUILDING: "building",
    LABEL_FENCE: "fence/wall",
    LABEL_VEGETATION: "vegetation",
    LABEL_TRUNK: "trunk",
    LABEL_TERRAIN: "terrain",
    LABEL_POLE: "pole",
}


def plot_scan(frame: SimFrame, path: str | Path, radius: float = 60.0) -> Path:
    """Bird's-eye and side views of one simulated sweep (raw points, sensor frame), coloured by class."""

    plt = pyplot()

    P = frame.scan.points
    assert frame.scan.labels is not None
    lab = (frame.scan.labels & 0xFFFF).astype(int)
    near = np.hypot(P[:, 0], P[:, 1]) < radius
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 10.5), dpi=110, gridspec_kw={"height_ratios": [3, 1]})
    for code, colour in _LABEL_COLORS.items():
        m = near & (lab == code)
        if not np.any(m):
            continue
        a1.scatter(P[m, 0], P[m, 1], s=0.15, c=colour, label=_LABEL_NAMES[code], linewidths=0)
        side = m & (np.abs(P[:, 1]) < 8)
        a2.scatter(P[side, 0], P[side, 2], s=0.3, c=colour, linewidths=0)
    a1.set_aspect("equal")
    a1.set_xlim(-radius, radius)
    a1.set_ylim(-radius, radius)
    a1.set_xlabel("x (m, forward)")
    a1.set_ylabel("y (m, left)")
    a1.legend(loc="upper right", fontsize=7, markerscale=20)
    a1.set_title(f"{frame.scan.source}: frame {frame.scan.index}, {len(frame.scan)} points (raw sweep)", fontsize=9)
    a2.set_xlim(-radius, radius)
    a2.set_ylim(-4, 16)
    a2.set_xlabel("x (m)")
    a2.set_ylabel("z (m)")
    a2.set_title("side view, |y| < 8 m (z stretched x2)", fontsize=9)
    a2.set_aspect(2.0)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)
