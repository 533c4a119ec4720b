"""The 2D systems as viewer frames (``--viz``): the pipeline's state after each scan as a
:class:`~icpslam.viz.observer.VizFrame`, for any :class:`~icpslam.viz.observer.Observer`.

SLAM (:func:`slam2d_observer`): the scan at the front end's pose, the trajectory as the map stands now (every
keyframe at its current pose, then the scan), the keyframes, the accepted loop closures, and on request the
occupancy grid of the keyframes at their current poses (:class:`~icpslam.mapping.live.LiveGrid`).
Localization (:func:`localization_observer`): the scan at the localized pose, the trajectory, the saved map.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.laserscan import LaserScan
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig
from icpslam.mapping.live import LiveGrid
from icpslam.slam2d.frontend import FrontendStep
from icpslam.slam2d.localization import MapModel
from icpslam.slam2d.pipeline import Observer2D, Slam2D
from icpslam.viz.observer import GridPicture, MapPicture, Observer, VizFrame, fixed_map, lift

FloatArray = NDArray[np.float64]


def grid_picture(grid: OccupancyGrid) -> GridPicture:
    """An occupancy grid as the viewers draw it."""
    ox, oy = grid.origin
    return GridPicture(grid.classes(), (float(ox), float(oy)), float(grid.resolution))


def keyframe_poses(slam: Slam2D) -> FloatArray:
    """(K, 3) every keyframe's T_map_base as the graph has it now."""
    return np.array([slam.kf_poses[k] for k in range(len(slam.kf_scans))]).reshape(-1, 3)


def accepted_loops(slam: Slam2D, poses: FloatArray) -> FloatArray:
    """(L, 2, 3) the accepted loop closures as segments between their keyframes' positions."""
    pairs = [(c.candidate, c.current) for c in slam.candidates if c.status == "accepted"]
    if not pairs:
        return np.zeros((0, 2, 3))
    ij = np.asarray(pairs)
    return np.stack([lift(poses[ij[:, 0], :2]), lift(poses[ij[:, 1], :2])], axis=1)


class LiveMap2D:
    """The grid of a running :class:`Slam2D` (its keyframe scans at their current poses)."""

    def __init__(self, slam: Slam2D, scans: list[LaserScan], config: OccupancyGridConfig | None = None) -> None:
        self.slam = slam
        self.scans = scans
        """Every scan given to the pipeline so far, by index."""
        self.live = LiveGrid(config or slam.config.grid)

    def grid(self) -> OccupancyGrid:
        kf = self.slam.kf_scans
        return self.live.update([self.scans[i] for i in kf], keyframe_poses(self.slam))

    def picture(self) -> MapPicture:
        return MapPicture(grid=grid_picture(self.grid()))


def slam2d_frame(slam: Slam2D, index: int, scan: LaserScan, step: FrontendStep, live: LiveMap2D) -> VizFrame:
    """The viewer frame of scan ``index`` just processed by ``slam``."""
    pose = slam.current_pose(index)
    kf = keyframe_poses(slam)
    track = np.vstack([kf, pose[None]]) if kf.shape[0] and slam.kf_scans[-1] != index else kf
    return VizFrame(
        system="slam2d",
        index=index,
        stamp=float(scan.stamp),
        T_map_sensor=se2.to_se3(se2.compose_one(pose, scan.T_base_laser))[0],
        scan=lift(scan.points_world(pose)),
        trajectory=lift(track[:, :2]) if track.shape[0] else lift(pose[None, :2]),
        keyframes=lift(kf[:, :2]),
        loops=accepted_loops(slam, kf),
        map=live.picture,
        status=step.outcome,
    )


def slam2d_observer(observer: Observer) -> Observer2D:
    """The pipeline's observer hook (``run_slam2d(..., observer=...)``) that sends each scan's frame to
    ``observer``."""
    scans: list[LaserScan] = []
    state: dict[str, LiveMap2D] = {}

    def hook(slam: Slam2D, index: int, scan: LaserScan, step: FrontendStep) -> None:
        scans.append(scan)
        live = state.get("live")
        if live is None or live.slam is not slam:
            live = state["live"] = LiveMap2D(slam, scans)
        observer.frame(slam2d_frame(slam, index, scan, step, live))

    return hook


LocalizationHook = Callable[[int, LaserScan, FloatArray, str], None]
"""Called by :func:`~icpslam.slam2d.localization.run_localization` after each scan: index, scan, pose (NaN when
unknown), status."""


def localization_observer(observer: Observer, model: MapModel) -> LocalizationHook:
    """The localization's observer hook: each scan at its pose, the trajectory so far, the saved map."""
    track: list[FloatArray] = []
    picture = fixed_map(MapPicture(grid=map_model_picture(model)))

    def hook(index: int, scan: LaserScan, pose: FloatArray, status: str) -> None:
        known = bool(np.all(np.isfinite(pose)))
        if known:
            track.append(pose[:2].copy())
        T = se2.to_se3(se2.compose_one(pose, scan.T_base_laser))[0] if known else np.eye(4)
        observer.frame(
            VizFrame(
                system="localize2d",
                index=index,
                stamp=float(scan.stamp),
                T_map_sensor=T,
                scan=lift(scan.points_world(pose)) if known else np.zeros((0, 3)),
                trajectory=lift(np.asarray(track).reshape(-1, 2)),
                map=picture,
                status=status,
            )
        )

    return hook


def map_model_picture(model: MapModel) -> GridPicture:
    """A loaded map (free mask, occupied points) as the viewers draw it."""
    classes = np.full(model.free.shape, -1, dtype=np.int8)
    classes[model.free] = 0
    ij = np.floor((model.points - model.origin) / model.resolution + 1e-9).astype(np.int64)
    classes[ij[:, 1], ij[:, 0]] = 100
    return GridPicture(classes, (float(model.origin[0]), float(model.origin[1])), model.resolution)
