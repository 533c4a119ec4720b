"""Two-robot map alignment on simulated robots, from Python: the multi-robot pipeline stage by stage.

    .venv/bin/python examples/multirobot_sim.py                   # 90 s of the paper's scenario, ~5 s
    .venv/bin/python examples/multirobot_sim.py --time 200 --particles 100

Two robots drive through the landmark world of the multi-robot paper (Xu et al., ISIE 2012, Fig. 2), each mapping
in its own frame (its start pose) with FastSLAM 2.0 (stage 1). At the end they see each other: the mutual
range-bearing measurement gives a first estimate of T_A_B (stage 2, eqs 9-12), PLICP on the two landmark maps
refines it (stage 3, Table I, eq 14), and B's map is merged into A's (stage 4). Errors are against the true
transform between the two start frames. ``run_pipeline`` runs all four stages for any number of robots.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from icpslam.fastslam.presets import preset
from icpslam.geometry import se2
from icpslam.multirobot.merge import MergedMap, merge_maps
from icpslam.multirobot.pipeline import MultiRobotConfig, map_robots, refine, rendezvous_events
from icpslam.multirobot.scenario import robot_inputs, simulate_rendezvous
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
    k = min(log_a.n_steps, log_b.n_steps)  # the rendezvous: both robots measure each other at the last step
    meas, _ = simulate_rendezvous(log_a, log_b, [k], sim_cfg, rng_meas)
    robots = robot_inputs((log_a, log_b), meas, sim_cfg, fs_cfg.noise_inflation, (rng_a, rng_b))

    cfg = MultiRobotConfig()  # the paper's Table I options
    runs = map_robots(robots, fs_cfg, cfg, query_map=True)  # 1. FastSLAM 2.0 per robot, maps read at the rendezvous
    (event,) = rendezvous_events(1, 2, runs, cfg).events  # 2. eqs 9-12 with both weighted poses
    map_a, map_b = event.pose_a.map, event.pose_b.map
    assert map_a is not None and map_b is not None
    plicp = refine(event.estimate, map_a, map_b, ("plicp",), cfg.alignment, np.random.default_rng(0))["plicp"]  # 3.
    merged = merge_maps(MergedMap.from_local(map_a, 1), map_b, plicp.estimate, robot_b=2)  # 4. B's map into A's

    truth = se2.relative_pose(log_a.start_pose, log_b.start_pose)  # true T_A_B
    print(f"landmarks: robot A {len(map_a.ids)}, robot B {len(map_b.ids)}, merged {len(merged)}")
    print(f"rendezvous estimate error: {error(event.estimate.x, truth)}")
    print(f"PLICP ({plicp.status}, {plicp.n_correspondences} pairs) error: {error(plicp.estimate.x, truth)}")


if __name__ == "__main__":
    main()
