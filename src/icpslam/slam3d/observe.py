"""MIM_SLAM as viewer frames (``--viz``): each processed frame's cloud at its pose, the trajectory, the keyframes and
the point map of the keyframes (downsampled), from :class:`~icpslam.slam3d.mim_slam.FrameResult` alone (the
pipeline's public output per frame). Loop closures show as the trajectory jumping to the corrected poses only at
the end: a frame does not say which keyframes a loop joined, so no loop segments are drawn in 3D."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.lidar import LidarScan
from icpslam.slam3d.mim_slam import FrameResult
from icpslam.spatial.voxel import voxel_downsample
from icpslam.viz.observer import MapPicture, Observer, VizFrame

FloatArray = NDArray[np.float64]

FrameHook = Callable[[LidarScan, FrameResult], None]


def slam3d_observer(observer: Observer, scan_points: int = 20000, map_voxel: float = 0.5) -> FrameHook:
    """A hook ``(scan, frame_result)`` that sends each processed frame to ``observer`` (the scan thinned to at most
    ``scan_points`` points; the map at ``map_voxel``)."""
    track: list[FloatArray] = []
    keyframes: list[FloatArray] = []
    clouds: list[FloatArray] = []

    def picture() -> MapPicture:
        P = np.vstack(clouds) if clouds else np.zeros((0, 3))
        return MapPicture(points=voxel_downsample(P, map_voxel) if P.shape[0] else P)

    def hook(scan: LidarScan, fr: FrameResult) -> None:
        if fr.skipped is not None:
            return
        T = fr.T_world_lidar
        P = scan.points[:: max(1, len(scan) // scan_points)] @ T[:3, :3].T + T[:3, 3]
        track.append(T[:3, 3].copy())
        if fr.keyframe is not None:
            keyframes.append(T[:3, 3].copy())
            clouds.append(voxel_downsample(P, map_voxel))
        observer.frame(
            VizFrame(
                system="slam3d",
                index=fr.index,
                stamp=fr.stamp,
                T_map_sensor=T,
                scan=P,
                trajectory=np.asarray(track),
                keyframes=np.asarray(keyframes).reshape(-1, 3),
                map=picture,
                status=f"level 1 {fr.level1}, level 2 {fr.level2}" + (f", {fr.loops} loop(s)" if fr.loops else ""),
            )
        )

    return hook
