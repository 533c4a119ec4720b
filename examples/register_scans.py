"""Registration of two 2D laser scans with every ICP variant, from Python, and what a corridor does to it.

    .venv/bin/python examples/register_scans.py

Two scans of a simulated room are taken from poses 0.2 m and 5 deg apart; each method starts from the identity
and should recover the true relative pose T_ref_cur. In a featureless corridor the same call reports the
direction it cannot fix (status `degenerate`, `degenerate_axes`) instead of a confident wrong answer.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, register
from icpslam.sim import laser2d as sim


def scans(world: np.ndarray, pose_ref: np.ndarray, pose_cur: np.ndarray, rng: np.random.Generator):
    laser = sim.laser_preset("sick_lms200_0.5deg", range_noise_std=0.01)
    ref = sim.simulate_scan(world, pose_ref, laser, rng).points()  # (N, 2) in the sensor frame, beam order
    cur = sim.simulate_scan(world, pose_cur, laser, rng).points()
    truth = se2.relative_pose(pose_ref, pose_cur)  # (x, y, theta) of the current scan in the reference frame
    return ref, cur, truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)

    ref, cur, truth = scans(sim.room_world(), np.array([3.0, 2.5, 0.3]), np.array([3.15, 2.63, 0.387]), rng)
    print(f"room: true T_ref_cur = ({truth[0]:.3f} m, {truth[1]:.3f} m, {math.degrees(truth[2]):.2f} deg)")
    for method in ("point_to_point", "point_to_line", "point_to_plane", "gicp"):
        cfg = RegistrationConfig(method=method, max_correspondence_distance=0.5, ordered_target=True)
        res = register(cur, ref, init=np.eye(3), config=cfg)
        est = se2.to_xytheta(res.T_target_source)
        err = math.hypot(*(est[:2] - truth[:2]))
        print(f"  {method:15s} {res.status.value:10s} iterations {res.iterations:3d}  error {err * 100:.2f} cm")

    ref, cur, truth = scans(sim.corridor_world(), np.array([50.0, 1.0, 0.0]), np.array([50.3, 1.0, 0.0]), rng)
    res = register(cur, ref, method="point_to_line", config=RegistrationConfig(ordered_target=True))
    print(f"corridor: status {res.status.value}, degenerate axes {res.degenerate_axes}, valid {res.valid}")


if __name__ == "__main__":
    main()
