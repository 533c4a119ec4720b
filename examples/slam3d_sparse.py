"""MIM_SLAM (multi-level ICP 3D LiDAR SLAM) on a short simulated sparse sequence with a loop, from Python.

    .venv/bin/python examples/slam3d_sparse.py                    # 100 m figure eight in an open field, ~10 s
    .venv/bin/python examples/slam3d_sparse.py --length 200 --levels 2

The simulator drives a VLP-16 twice around a figure eight in the `sparse` world (scattered trees and poles on
rolling ground: MIM_SLAM's hard case); every sweep carries per-point times, so the pipeline deskews it. The
second lap revisits the first: level 3 closes loops there. Errors are against the simulator's ground truth.
"""

from __future__ import annotations

import argparse

import numpy as np

from icpslam.eval.ate import absolute_trajectory_error
from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset
from icpslam.slam3d.mim_slam import MimSlam, MimSlamConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--length", type=float, default=100.0, help="route length (m), two laps")
    ap.add_argument("--stride", type=int, default=3, help="use every n-th 10 Hz sweep")
    ap.add_argument("--levels", type=int, default=3, help="1 scan-to-scan, 2 + keyframe map, 3 + loop closure")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    scenario = make_scenario(
        WorldConfig(preset="sparse", length=args.length, laps=2, extent=300.0), sensor_preset("vlp16"), args.seed
    )
    sim = scenario.simulator()
    slam = MimSlam(MimSlamConfig(levels=args.levels))  # loop closure and optimizer: MimSlamConfig.loop, .optimizer
    truth = []
    for k in range(0, sim.n_frames, args.stride):
        scan = sim.frame(k).scan  # LidarScan: raw (distorted) points, per-point times, ground-truth pose
        slam.process(scan)
        truth.append(scan.T_world_lidar)
    result = slam.result()

    gt = np.asarray(truth)
    gt = np.linalg.inv(gt[0]) @ gt  # the estimate's world is the LiDAR frame of the first scan
    ate = absolute_trajectory_error(gt, result.poses)
    ate_front = absolute_trajectory_error(gt, result.poses_odometry)
    path = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
    print(
        f"frames: {len(result.poses)}, path: {path:.1f} m, keyframes: {len(result.keyframes)}, loops: {result.n_loops}"
    )
    print(f"front end as estimated: ATE {ate_front.rmse_m:.3f} m")
    print(f"after loop closure:     ATE {ate.rmse_m:.3f} m")


if __name__ == "__main__":
    main()
