"""2D laser ICP-SLAM on the simulated laboratory, from Python: simulate a run, map it, compare with the truth.

    .venv/bin/python examples/slam2d_lab.py                      # rooms N1 + S1, about 10 s
    .venv/bin/python examples/slam2d_lab.py --rooms N1 --out out/example2d   # also write map.yaml, trajectory...

The simulated robot's odometry drifts; the SLAM estimate (scan-to-submap PLICP, loop closure, pose graph) should
stay within a few centimetres of the ground truth. The map frame starts at the first odometry pose, which the
simulator puts at the true start pose, so estimates and ground truth are directly comparable.
"""

from __future__ import annotations

import argparse

import numpy as np

from icpslam.runs.folder import RunFolder
from icpslam.runs.slam2d import slam2d_run, write_slam2d_run
from icpslam.sim import laser2d as sim
from icpslam.slam2d.pipeline import Slam2DConfig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", default="N1,S1", help="laboratory rooms to visit (N1..N4, S1..S3)")
    ap.add_argument("--scan-rate", type=float, default=2.0, help="scans per second (the robot drives 0.5 m/s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="write the run folder (map, trajectory, graph, metrics) here")
    args = ap.parse_args()

    world = sim.laboratory_world()
    route = sim.laboratory_route(args.rooms.split(","))  # corridor, the rooms, back to the start: a loop
    log = sim.simulate_run(
        world,
        route,
        sim.laser_preset("sick_lms200"),
        np.random.default_rng(args.seed),
        robot=sim.DiffDriveConfig(scan_rate=args.scan_rate),
    )
    run = slam2d_run(log, Slam2DConfig())  # one default configuration for every dataset; scored against the truth
    result = run.result

    truth = log.true_poses()  # (N, 3) T_world_base; world = map frame here
    slam_err = np.linalg.norm(result.poses[:, :2] - truth[:, :2], axis=1)
    odom_err = np.linalg.norm(log.odom_poses()[:, :2] - truth[:, :2], axis=1)
    m = run.metrics
    print(f"scans: {len(log.scans)}, keyframes: {m['keyframes']}, loop closures: {m['loop_closures_accepted']}")
    print(f"odometry position error: rmse {np.sqrt(np.mean(odom_err**2)):.3f} m, max {odom_err.max():.3f} m")
    print(f"SLAM position error:     rmse {np.sqrt(np.mean(slam_err**2)):.3f} m, max {slam_err.max():.3f} m")
    print(f"ATE (after the rigid alignment): {m['ate_rmse_m']:.3f} m")
    if args.out:
        with RunFolder(args.out, overwrite=True) as folder:  # the folder appears whole, or not at all
            files = write_slam2d_run(folder, run, {"simulated": "laboratory", "rooms": args.rooms, "seed": args.seed})
        print(f"wrote {len(files)} files to {args.out}/")


if __name__ == "__main__":
    main()
