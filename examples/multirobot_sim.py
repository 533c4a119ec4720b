"""Two-robot map alignment on simulated robots, from Python: FastSLAM 2.0 maps, a rendezvous, PLICP, a merge.

    .venv/bin/python examples/multirobot_sim.py                   # 90 s of the paper's scenario, ~5 s
    .venv/bin/python examples/multirobot_sim.py --time 200 --particles 100

Two robots drive through the landmark world of the multi-robot paper (Xu et al., ISIE 2012, Fig. 2), each mapping
in its own frame (its start pose). At the end they see each other: the mutual range-bearing measurement gives a
first estimate of T_A_B (eqs 9-12), PLICP on the two landmark maps refines it (Table I, eq 14), and B's map is
merged into A's. Errors are against the true transform between the two start frames.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from icpslam.fastslam import run_fastslam
from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.geometry import se2
from icpslam.multirobot.alignment import align_maps
from icpslam.multirobot.merge import MergedMap, merge_maps
from icpslam.multirobot.rendezvous import rendezvous_transform, simulate_measurement
from icpslam.sim.landmarks import paper_scenario, simulate_fleet


def error(x: np.ndarray, truth: np.ndarray) -> str:
    d = np.asarray(x) - truth
    return f"{math.hypot(d[0], d[1]):.3f} m, {abs(math.degrees(se2.wrap_angle(d[2]))):.2f} deg"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--time", type=float, default=90.0, help="simulated seconds of driving")
    ap.add_argument("--particles", type=int, default=30, help="FastSLAM particles per robot")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    sim_cfg, fs_cfg = preset("paper", None, {"n_particles": args.particles})
    rng_world, rng_sim, rng_a, rng_b, rng_meas = np.random.default_rng(args.seed).spawn(5)
    world, vehicles = paper_scenario(rng_world)
    steps = math.floor(args.time / sim_cfg.dt_control_s)
    log_a, log_b = (lg.truncated(steps) for lg in simulate_fleet(world, vehicles, sim_cfg, rng_sim))

    motion = bicycle_model(sim_cfg)
    est_a, est_b = (
        run_fastslam(lg, fs_cfg, motion, sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad, r).final
        for lg, r in ((log_a, rng_a), (log_b, rng_b))
    )
    assert log_a.true_poses is not None and log_b.true_poses is not None
    k = min(log_a.n_steps, log_b.n_steps)  # the rendezvous: both robots measure each other at the last step
    meas = simulate_measurement(
        log_a.true_poses[k], log_b.true_poses[k], sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad, rng_meas
    )
    prior = rendezvous_transform(est_a.pose, est_b.pose, meas, est_a.pose_cov, est_b.pose_cov)
    assert est_a.map is not None and est_b.map is not None
    aligned = align_maps(est_a.map, est_b.map, prior)  # PLICP, the paper's Table I loop
    merged = merge_maps(MergedMap.from_local(est_a.map, 1), est_b.map, aligned.estimate, robot_b=2)

    truth = se2.relative_pose(log_a.start_pose, log_b.start_pose)  # true T_A_B
    print(f"landmarks: robot A {len(est_a.map.ids)}, robot B {len(est_b.map.ids)}, merged {len(merged)}")
    print(f"rendezvous estimate error: {error(prior.x, truth)}")
    print(f"PLICP ({aligned.status}, {aligned.n_correspondences} pairs) error: {error(aligned.estimate.x, truth)}")


if __name__ == "__main__":
    main()
