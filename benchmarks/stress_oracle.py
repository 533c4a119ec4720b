"""How well the stress presets' scans fix the motion at all: each sweep registered from its *true* pose onto the
*true* map, with perfectly deskewed points, so that neither the prediction, the deskew nor the map's own error
plays a part. What is left is the scene's and the matcher's: how far from the truth the point-to-plane optimum lies.

For each preset of ``icpslam.sim.lidar3d.STRESS_PRESETS`` (10 s of the sparse world, HDL-64E with 720 columns, as
tests/test_slam3d_judge.py runs them) and scenario seeds 0-5: every sweep after the first, its points without
deskew error (the simulator's ``points_undistorted``), kept at ``map_voxel`` and registered at ``source_voxel``
(the defaults, 0.5 and 1.5 m) with level 2's registration (point-to-plane, 1 m correspondence distance), started
from the true pose, onto the union of the previous 20 sweeps placed at their true poses (the local map a perfect
pipeline would hold). Reported: the median and largest distance (m) of the optimum from the truth, and how many of
the matches the registration calls degenerate. A preset whose optimum lies several times further from the truth
than the regular preset's cannot have an ATE within twice the regular preset's from scan matching alone: that
takes a motion prior along the weak directions.

    nice -n 5 .venv/bin/python benchmarks/stress_oracle.py [--seeds 0,1,2,3,4,5]
        [--out benchmarks/results/stress_oracle.md]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from _machine import load_average, provenance
from icpslam.geometry import se3
from icpslam.outputs import write_text
from icpslam.registration import register
from icpslam.slam3d.config import MimSlamConfig
from icpslam.spatial import voxel_downsample

SWEEPS = 100
"""10 s of 0.1 s sweeps, as the stress tests."""
MAP_SWEEPS = 20
"""The true local map: this many sweeps before the registered one (the default local map's keyframe count)."""


def optimum_errors(name: str, seed: int, config: MimSlamConfig, sweeps: int = SWEEPS) -> dict[str, Any]:
    """The distance (m) of each sweep's registration optimum from its true pose, over the first ``sweeps`` sweeps
    (see the module docstring)."""
    from icpslam.sim.lidar3d import WorldConfig, sensor_preset, stress_scenario

    world = WorldConfig(preset="sparse", length=300.0, laps=1)
    sc, kept = stress_scenario(name, sensor_preset("hdl64e", columns=720), length=300.0, seed=seed, world=world)
    sim = sc.simulator()
    frames = [sim.frame(k) for k in kept if k < sweeps]
    reg = config.registration(1.0, level=2)
    sources: list[np.ndarray] = []
    T_world: list[np.ndarray] = []
    placed: list[np.ndarray] = []  # each sweep's kept points at its true pose (world frame), the true map's parts
    for f in frames:
        P = f.points_undistorted
        P = voxel_downsample(P[np.linalg.norm(P, axis=1) > config.min_range], config.map_voxel)
        sources.append(voxel_downsample(P, config.source_voxel))
        T = f.scan.T_world_lidar
        assert T is not None  # the simulator's scans carry their true pose
        T_world.append(T)
        placed.append(se3.transform_points(T, P))
    errors, degenerate = [], 0
    for k in range(1, len(frames)):
        local = voxel_downsample(np.vstack(placed[max(0, k - MAP_SWEEPS) : k]), config.map_voxel)
        r = register(sources[k], local, init=T_world[k], config=reg)
        E = se3.inverse(T_world[k]) @ r.T_target_source
        errors.append(float(np.linalg.norm(E[:3, 3])))
        degenerate += bool(r.degenerate_axes)
    e = np.array(errors)
    return {"median_m": float(np.median(e)), "max_m": float(e.max()), "degenerate": degenerate, "matches": e.size}


def main(argv: list[str]) -> int:
    from icpslam.sim.lidar3d import STRESS_PRESETS

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", default="0,1,2,3,4,5")
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/stress_oracle.md"))
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    start, load0, t0 = provenance(), load_average(), time.perf_counter()
    config = MimSlamConfig()
    runs: dict[str, Any] = {}
    for name in STRESS_PRESETS:
        per = [optimum_errors(name, seed, config) for seed in seeds]
        runs[name] = {
            "median_m": [p["median_m"] for p in per],
            "max_m": [p["max_m"] for p in per],
            "degenerate": [p["degenerate"] for p in per],
            "matches": [p["matches"] for p in per],
        }
        print(name, runs[name], flush=True)
    ratio = {
        name: float(np.median(np.array(r["median_m"]) / np.array(runs["regular"]["median_m"])))
        for name, r in runs.items()
    }
    for name in runs:
        runs[name]["median_over_regular"] = ratio[name]
    cmd = "nice -n 5 .venv/bin/python benchmarks/stress_oracle.py" + (
        f" --seeds {args.seeds}" if args.seeds != "0,1,2,3,4,5" else ""
    )
    lines = [
        "# The stress presets from the truth: how far the registration's optimum lies from the true pose",
        "",
        f"`{cmd}` on commit {start['commit']}, {start['date']}, {start['cpu']} ({start['cores']} cores), load "
        f"{load0:.1f} at the start and {load_average():.1f} at the end, {(time.perf_counter() - t0) / 60:.1f} min.",
        "",
        f"Each sweep (perfectly deskewed, {config.map_voxel} m kept, {config.source_voxel} m registered) from its "
        f"true pose onto the true map of the {MAP_SWEEPS} sweeps before it, level 2's registration. Per seed: the "
        "median and (in brackets) the largest distance of the optimum from the truth (m), and the matches called "
        "degenerate.",
        "",
        "| preset | " + " | ".join(f"seed {s}" for s in seeds) + " | median over the regular preset's |",
        "|---|" + "---|" * (len(seeds) + 1),
    ]
    for name, r in runs.items():
        cells = [
            f"{m:.3f} ({x:.3f}), {d} of {n}"
            for m, x, d, n in zip(r["median_m"], r["max_m"], r["degenerate"], r["matches"], strict=True)
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {ratio[name]:.1f} |")
    lines.append("")
    write_text(args.out, "\n".join(lines))
    raw = {"provenance": {**start, "load_start": load0, "load_end": load_average()}, "command": cmd, "runs": runs}
    write_text(args.out.with_suffix(".json"), json.dumps(raw, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
