"""Multi-robot alignment on real data: UTIAS MR.CLAM (Leung et al., IJRR 30(8), 2011), all robot pairs.

Each robot builds its FastSLAM 2.0 map (landmarks by barcode, :func:`icpslam.datasets.mrclam.mrclam_log`; local
frame = its first ground-truth pose). A measurement whose barcode is another robot's is a sighting of that robot.
For every pair (a, b):

- ``rendezvous``: a's sightings of b paired in time with b's sightings of a (within ``pair_tolerance_s``,
  :func:`~icpslam.multirobot.rendezvous.pair_measurements`), each pair giving eqs 9-12 with both weighted poses at
  the pair's mean time; all events fused by their covariances. Pairs of robots that never see each other within
  the tolerance fall back to ``one_way``: every sighting (either direction) is one point known in both frames
  (:func:`~icpslam.multirobot.rendezvous.one_way_alignment`), when those points spread enough;
- map alignment from that estimate with the final maps: PLICP (Table I) and the variants, with the
  correspondences by barcode (``MapAlignmentConfig.associate="id"``): nearest neighbours from the rendezvous
  estimate pair the wrong landmark of a cluster and settle in wrong minima;
- N robots: the pairwise PLICP estimates become a pose graph over robot frames (robot 1 fixed); the frames
  merge the five maps into robot 1's frame, scored against ``Landmark_Groundtruth.dat``.

The stages are those of :mod:`icpslam.multirobot.pipeline`; this module turns a dataset into its inputs
(:func:`mrclam_inputs`) and runs it (:func:`run_mrclam_alignment`). The true transform between two robots' map
frames follows from their ground-truth start poses.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import Field

from icpslam.config import field as cfield
from icpslam.datasets.mrclam import MrclamDataset, mrclam_log, read_mrclam
from icpslam.errors import InputError
from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
from icpslam.fastslam.models import UnicycleModel
from icpslam.multirobot.alignment import MapAlignmentConfig
from icpslam.multirobot.merge import MergeConfig
from icpslam.multirobot.pipeline import FleetResult, MultiRobotConfig, RobotInput, run_pipeline
from icpslam.multirobot.rendezvous import Sighting


class MrclamAlignConfig(MultiRobotConfig):
    """Options of the MR.CLAM multi-robot alignment (FastSLAM noise models: :class:`MrclamConfig`)."""

    robots: tuple[Annotated[int, Field(ge=1, le=5)], ...] = cfield((1, 2, 3, 4, 5), "robots to use (1-5)")
    n_particles: int = cfield(100, "FastSLAM particles per robot", "particles", ge=1)
    seed: int = cfield(1, "seed: robot r's filter uses the Generator seeded with (seed, r)", ge=0)
    alignment: MapAlignmentConfig = cfield(
        MapAlignmentConfig(max_distance_m=1.0, associate="id"),
        "Table I options; MR.CLAM's landmarks carry barcodes, so the correspondences are by id (as the merge's); its "
        "15 landmarks stand in 6 clusters (0.18 m apart within one) in 3 m x 9 m, so the gate b (outliers, and the "
        "nearest neighbours with associate=nearest) is 1 m here instead of the paper's 2 m",
    )
    merge: MergeConfig = cfield(
        MergeConfig(associate="id", max_distance_m=0.5),
        "landmark association when merging maps: by barcode (MR.CLAM's landmarks are identified); the merged maps "
        "are also scored with the Mahalanobis association for comparison",
    )


def _sightings(ds: MrclamDataset, robot: int, t0: float, t1: float) -> dict[int, list[Sighting]]:
    meas = ds.robots[robot].measurements
    meas = meas[np.argsort(meas[:, 0], kind="stable")]
    robot_of_barcode = {ds.barcode_of_subject[r]: r for r in range(1, 6) if r in ds.barcode_of_subject}
    out: dict[int, list[Sighting]] = {}
    for t, bc, r, phi in meas.tolist():
        other = robot_of_barcode.get(int(bc))
        if other is None or other == robot or not (t0 <= t <= t1):
            continue
        out.setdefault(other, []).append(Sighting(float(t), float(r), float(phi)))
    return out


def mrclam_inputs(
    dataset: str | Path, config: MrclamAlignConfig | None = None, noise: MrclamConfig | None = None
) -> list[RobotInput]:
    """The pipeline's input from an MR.CLAM dataset: per robot its landmark log (the first ``noise.duration_s``),
    the unicycle model and camera noise of ``noise``, the Generator seeded with (seed, robot), and its sightings
    of the other robots within its log."""
    cfg = config or MrclamAlignConfig()
    nz = noise or MrclamConfig()
    robots = tuple(int(r) for r in cfg.robots)
    if len(robots) < 2:
        raise InputError(f"multi-robot alignment needs at least two robots, got {list(robots)}")
    ds = read_mrclam(dataset, list(robots))
    logs, spans = {}, {}
    for r in robots:
        log, _ = mrclam_log(ds, r, nz.duration_s)
        t0 = float(np.min(ds.robots[r].odometry[:, 0]))
        logs[r] = log
        spans[r] = (t0, t0 + float(log.t[-1]))
    motion = UnicycleModel(nz.sigma_v, nz.sigma_w)
    sig_r, sig_phi = nz.sigma_range_m, math.radians(nz.sigma_bearing_deg)
    inputs = []
    for r in robots:
        rng = np.random.default_rng([cfg.seed, r])
        sightings = _sightings(ds, r, *spans[r])
        inputs.append(RobotInput(r, logs[r], motion, sig_r, sig_phi, rng, sightings, spans[r][0]))
    return inputs


def run_mrclam_alignment(
    dataset: str | Path,
    config: MrclamAlignConfig | None = None,
    noise: MrclamConfig | None = None,
    fastslam: FastSLAMConfig | None = None,
    progress: Callable[[str], None] | None = None,
) -> FleetResult:
    """FastSLAM per robot, every pair aligned by rendezvous and by map alignment, the pose graph over robot
    frames, the merged map (:func:`~icpslam.multirobot.pipeline.run_pipeline` on :func:`mrclam_inputs`)."""
    cfg = config or MrclamAlignConfig()
    fs_cfg = (fastslam or FastSLAMConfig()).replace(n_particles=cfg.n_particles)
    return run_pipeline(mrclam_inputs(dataset, cfg, noise), cfg, fs_cfg, progress=progress)
