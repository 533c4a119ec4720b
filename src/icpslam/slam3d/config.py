"""Every option of the MIM_SLAM pipeline in one nested config, and what ``levels`` switches on.

:class:`MimSlamConfig` holds the front end (levels 1 and 2: preprocessing, deskewing, registration, keyframes) and
the odometry and prior edges of the keyframe graph at its top level, the loop closure of level 3 in ``loop``
(:class:`~icpslam.slam3d.loop_closure.LoopClosure3DConfig`) and the pose-graph solver in ``optimizer``
(:class:`~icpslam.posegraph.optimizer.OptimizerConfig`). A run's ``config.yaml`` has one ``MimSlamConfig``
section with both nested in it; a partial YAML mapping for a nested field keeps the other defaults
(:class:`icpslam.config.Config`).

The voxel sizes, coarse to fine as the clouds flow:

- ``map_voxel``: one point per voxel is kept of every scan (level 1's target, the keyframes' clouds);
- ``source_voxel``: one per voxel of those is registered (KISS-ICP's double downsampling), at levels 1 and 2 and
  as the query submap of a loop search;
- ``local_map_voxel``: the merged local map of level 2 (None: ``map_voxel``; never finer than ``map_voxel``, whose
  points it merges: a validator rejects that, where this used to be a silent ``max()``);
- ``archive_voxel``: keyframes that leave the local map (and a loop query's reach) are thinned to it;
- ``loop.pyramid_voxel_sizes``: the coarse levels of a loop verification (decreasing, validated with the loop
  config), before the query submap's own resolution.

The effective values are written to ``config.yaml`` under ``derived``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationInfo, field_validator

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.posegraph.optimizer import OptimizerConfig
from icpslam.registration import RegistrationConfig
from icpslam.registration.config import Kernel, Method
from icpslam.registration.judge import MatchJudgeConfig
from icpslam.slam3d.loop_closure import LoopClosure3DConfig
from icpslam.slam3d.recovery import RecoveryConfig
from icpslam.spatial.preprocess import PreprocessConfig

SweepMotion = Literal["screw", "decoupled", "auto"]
"""A motion model (:data:`~icpslam.spatial.deskew.MotionModel`) or ``auto``: chosen from the data as it goes."""

DeskewMode = Literal["auto", "off", "azimuth"]
ContinuousTime = Literal["off", "level2", "both"]

# Dynamic Covariance Scaling on loop edges with Phi = 1000 (on the loop's chi^2): a loop whose residual is within
# about sqrt(1000) ~ 32 of its own sigmas keeps most of its weight, so a true closure after meters of drift (the
# 5 cm loop sigma floor makes that tens of sigmas) still pulls the trajectory; a false one tens of metres off is
# scaled down. A Cauchy or DCS kernel at the usual widths (3.55 sigma, Phi = 1) ignores true loops once the drift
# exceeds a few loop sigmas (tests/test_mimslam_units.py::test_loop_edge_removes_heading_drift).
DEFAULT_LOOP_KERNEL = "dcs"
DEFAULT_LOOP_KERNEL_WIDTH = 1000.0


def default_optimizer_config() -> OptimizerConfig:
    """The pose-graph options MIM_SLAM uses unless told otherwise (DCS on loop edges, see above)."""
    return OptimizerConfig(robust=DEFAULT_LOOP_KERNEL, robust_width=DEFAULT_LOOP_KERNEL_WIDTH)


@dataclass(frozen=True)
class Steps:
    """What runs at a given ``levels``: decided here, once (:attr:`MimSlamConfig.steps`)."""

    scan_to_map: bool
    """Level 2: each scan refined against the local map of the recent keyframes."""
    pose_graph: bool
    """Level 3: the keyframe graph is solved incrementally (ISAM2) and takes the prior's edges; without it the
    graph is the odometry chain, written out as it is."""
    loop_search: bool
    """Level 3 with ``loop.enabled``: Algorithm 2 at each new keyframe."""


# The values of `deskew` as the shared preprocessing's `point_times`.
_POINT_TIMES: dict[str, Literal["auto", "azimuth", "none"]] = {"auto": "auto", "off": "none", "azimuth": "azimuth"}


class MimSlamConfig(Config):
    """Every option of the MIM_SLAM pipeline: front end (levels 1 and 2), keyframe graph, loop closure, solver."""

    levels: int = cfield(
        3, "1: scan-to-scan only (standard ICP), 2: + scan-to-keyframe map, 3: + loop closure", ge=1, le=3
    )
    method: Method = cfield(
        "point_to_plane",
        "Registration method of level 1, and of level 2 unless level2_method is set (Algorithm 1: "
        "point_to_plane; gicp: plane-to-plane Generalized ICP)",
    )
    level2_method: Method | None = cfield(None, "Registration method of level 2 (None: method)")
    min_range: float = cfield(1.5, "Drop points closer than this (the vehicle itself)", "m", ge=0)
    max_range: float = cfield(100.0, "Drop points farther than this (above min_range)", "m", gt=0)
    deskew: DeskewMode = cfield(
        "auto",
        "auto: deskew scans that carry per-point times, and estimate them from the azimuth for scans their reader "
        "marks raw spinning sweeps (KITTI's .bin scans; not the simulator's KITTI-layout folders, which carry times, "
        "nor PCD keyframes); azimuth: estimate them for every scan without times; off",
    )
    sweep_period: float = cfield(
        0.1,
        "The sensor's sweep duration (one turn of a spinning LiDAR; 0.1 s at 10 Hz): the span of the azimuth time "
        "estimate (deskew='azimuth') and the unit of ct_max_gap_sweeps (or the span of a sweep's own point times "
        "when that is longer)",
        "s",
        gt=0,
    )
    deskew_tilt_window: int = cfield(
        10,
        "Frames over which the deskew twist's roll and pitch rates (about the sensor's x and y axes) are averaged; "
        "speed and yaw rate always come from the last frame's motion. A ground vehicle's tilt rates follow the "
        "terrain: small and slow, so a one-frame estimate is mostly registration noise, and on hilly ground that "
        "noise builds up into vertical drift. 1 uses the last frame's motion for all six rates (KISS-ICP's deskew): "
        "set it for handheld or aerial sensors, whose tilt changes quickly",
        "frames",
        ge=1,
    )
    continuous_time: ContinuousTime = cfield(
        "level2",
        "Estimate each sweep's twist with its pose (continuous-time ICP, as CT-ICP): every point placed by the pose "
        "at its own time, T_stamp exp(t_i xi), so a sweep is deskewed with its own motion instead of the motion "
        "before it, and the twist is tied to the previous pose by constant velocity. level2: at level 2 (the local "
        "map); both: at levels 1 and 2 (level 1 costs about as much again); off: rigid registrations of sweeps "
        "deskewed with the last motion. Only scans with per-point times",
    )
    ct_max_gap_sweeps: float = cfield(
        2.5,
        "Continuous time only for nearby sweeps: when the time since the previous frame exceeds this many "
        "sweep durations (sweep_period, or the span of the sweep's point times when longer), the frame is "
        "registered rigidly. The twist leans on its constant-velocity tie to the previous pose, which is loose "
        "across a gap; on every third simulated sweep (0.3 s apart) continuous time did worse than the rigid "
        "deskew, on every second one better (urban world, 32 beams: ATE 0.0155 against 0.0123 m, and 0.0105 "
        "against 0.0122 m). The sweep period, not the points' time span, is the unit: a sensor that covers a "
        "sector only (the 70 deg cone preset, points over a fifth of the sweep) or times centred on the stamp "
        "(deskew='azimuth', half a sweep either side) still counts its consecutive sweeps as such",
        "sweeps",
        gt=0,
    )
    ct_point_sigma: float = cfield(
        0.1,
        "Continuous time: standard deviation of a point-to-plane residual, which weighs the points against the "
        "twist's constant-velocity prior",
        "m",
        gt=0,
    )
    ct_acceleration: float = cfield(
        0.5,
        "Continuous time: spread of the linear acceleration in the twist's prior, whose standard deviation is this "
        "times the time from the middle of the gap since the previous frame to the middle of the sweep. Small on "
        "purpose: one sweep's distortion hardly tells its speed (on 2 Hz sparse scans against a perfect map it "
        "pulled the lateral speed 0.5-1 m/s off), so the speed follows the poses",
        "m/s^2",
        gt=0,
    )
    ct_angular_acceleration: float = cfield(
        200.0,
        "Continuous time: spread of the angular acceleration, as ct_acceleration; wide, since a sweep's distortion "
        "fixes its rotation rate well (about 1 deg/s on the 60 deg/s stress preset)",
        "deg/s^2",
        gt=0,
    )
    sweep_motion: SweepMotion = cfield(
        "screw",
        "How the sensor moves over a sweep and from one frame to the next, for the deskew, the continuous-time "
        "twist and its tie to the previous pose. screw: a constant twist in the sensor's frame (a helix: a car's "
        "velocity turns with its heading); decoupled: the translation along a straight line in the world and the "
        "rotation about the sensor (CT-ICP's interpolation: a sensor that swings while its vehicle drives on, whose "
        "velocity stays put in the world as the sensor turns); auto: the one of the two that has extrapolated the "
        "recent frames' poses better (each new pose against the one the model predicts from the two before it, "
        "averaged over about five frames; starts as screw, switches when the other's error is under "
        "sweep_motion_margin times its own)",
    )
    sweep_motion_margin: float = cfield(
        0.7, "auto sweep_motion: the other model's error must be under this fraction of the current one's to switch",
        gt=0, le=1,
    )  # fmt: skip
    ct_twist_rate: bool = cfield(
        False,
        "Continuous time: the twist changes linearly over the sweep, from the previous sweep's twist (at that "
        "sweep's middle) to this one's (at this sweep's middle), instead of staying constant: a sensor whose "
        "turn rate reverses within seconds bends a sweep that one twist cannot unbend",
    )
    map_voxel: float = cfield(0.5, "Voxel of the clouds kept (previous scan, keyframes, local map)", "m", gt=0)
    source_voxel: float = cfield(
        1.5, "Voxel of the scan that is registered (levels 1 and 2) and of a loop search's query submap", "m", gt=0
    )
    level2_refine_points: int = cfield(
        0,
        "After level 2, refine its pose with plane-to-plane GICP of up to this many of the scan's kept points (a "
        "seeded random subset of the map_voxel cloud; all of them when fewer) onto the local map; 0: off. Level 2 "
        "registers one point per source_voxel, cheap but coarse. 8000 points: kitti_mini's frame-to-frame error "
        "12-40 % lower, the FAST-LIO keyframes' ATE 57-70 % lower, at 1.3-1.7 times the time per frame of a dense "
        "(130k-point) scan (benchmarks/results/kitti_fine.md); with map_voxel 0.25 kitti_mini's is at or below "
        "small_gicp GICP's on 01, 03 and 05, at about twice the default's time per frame on dense simulated scans "
        "(docs/slam3d.md, 'The fine configuration'; on 05 by 0.2 mm, which the draw's seed can cross: a number "
        "above the kept points' count registers all of them)",
        "points",
        ge=0,
    )
    level2_refine_seed: int = cfield(0, "Seed of level2_refine_points' random subsets", ge=0)
    initial_threshold: float = cfield(2.0, "Correspondence distance before the adaptive threshold has data", "m", gt=0)
    blind_pyramid_voxel_sizes: tuple[Annotated[float, Field(gt=0.0, le=100.0)], ...] = cfield(
        (2.0,),
        "Coarse-to-fine voxel levels of level 1 when the motion model has no measured velocity and no prior is "
        "given (the first motion, after a re-anchor): the match starts from no motion at all, so its basin must "
        "hold a whole gap's motion (a level of voxel v pairs within 3 v). Empty: the fine level only",
        "m",
    )
    blind_method: Method = cfield(
        "point_to_plane",
        "Registration method of that blind level-1 match (point-to-plane from no motion holds a 3 m / 9 deg first "
        "step of the sparse 2 Hz preset where GICP does not)",
    )
    blind_without_ground: bool = cfield(
        True,
        "In that blind level-1 match, register the scan's points above the ground only (ground split by plane "
        "patches): a spinning sensor's ground rings move with it, so they fit the previous scan best where the "
        "sensor did not move and hold a match started from no motion there",
    )
    degenerate_above_ground: bool = cfield(
        False,
        "When a level-1 or level-2 match is degenerate in x, y or yaw, register the scan's points above the ground "
        "again from its answer; when their x, y and yaw reject the whole scan's (degenerate_split_chi2), take x, y "
        "and yaw from them, z, roll and pitch from the whole scan (LeGO-LOAM's two-step optimization): a spinning "
        "sensor's ground rings move with it and pull a weakly constrained horizontal motion towards none. Off by "
        "default: with it on, the demo's 3D lap (sparse world, every second sweep) closed no loop (its candidates' "
        "fitness 0.180-0.235 m^2 against gates of 0.176-0.182 m^2; off: 2 closures)",
    )
    single_keyframe_above_ground: bool = cfield(
        False,
        "degenerate_above_ground's split for level 2 while the local map is one keyframe's scan (the first "
        "keyframe_distance of a run, or after a re-anchor), whatever degenerate_above_ground says: the ground rings "
        "of a single scan pair with the new scan's at the same ranges and hold the motion short (20 % of the sweeps "
        "dropped, seed 3: steps of 0.45 and 0.40 m for 0.60 m; 0.53 and 0.66 m with it). Off by default: the "
        "demo's 3D lap came out worse with it (ATE 0.043 -> 0.047 m, front end 0.046 -> 0.063 m)",
    )
    degenerate_split_chi2: float = cfield(
        16.27,
        "degenerate_above_ground replaces the whole scan's x, y and yaw only when the answer of the points above the "
        "ground departs from it by more than this squared Mahalanobis distance under that answer's covariance (3 "
        "degrees of freedom; 16.27: 99.9 %, 7.81: 95 %): where the ground does not pull, the whole scan's answer has "
        "more points",
        "-",
        ge=0,
    )
    adaptive_threshold: bool = cfield(
        True,
        "KISS-ICP's adaptive correspondence distance (3 sigma of the past corrections), kept per level: level 1 "
        "against the prediction's errors, level 2 against level 1's",
    )
    min_threshold: float = cfield(0.3, "Lower bound of the adaptive correspondence distance", "m", gt=0)
    max_threshold: float = cfield(
        3.0, "Upper bound of the adaptive correspondence distance (at least min_threshold)", "m", gt=0
    )
    fixed_threshold: float = cfield(1.0, "Correspondence distance when adaptive_threshold is off", "m", gt=0)
    kernel: Kernel = cfield(
        "geman_mcclure", "Robust kernel of levels 1 and 2 (IRLS), scale = kernel_factor x threshold"
    )
    kernel_factor: float = cfield(1.0 / 3.0, "Kernel scale as a fraction of the correspondence distance", "-", gt=0)
    max_iterations: int = cfield(30, "ICP iterations per level", "iterations", ge=1)
    translation_tolerance: float = cfield(1e-3, "ICP convergence: translation step", "m", gt=0)
    rotation_tolerance: float = cfield(1e-4, "ICP convergence: rotation step", "rad", gt=0)
    keyframe_distance: float = cfield(2.0, "New keyframe after this much translation", "m", gt=0)
    keyframe_angle_deg: float = cfield(10.0, "New keyframe after this much rotation", "deg", gt=0)
    local_map_keyframes: int = cfield(20, "Most recent keyframes merged into the level-2 local map", "keyframes", ge=1)
    local_map_voxel: float | None = cfield(
        None,
        "Voxel of the merged level-2 local map; None: map_voxel. Not below map_voxel (the clouds it merges are kept "
        "at map_voxel: a finer voxel keeps nothing more)",
        "m",
        gt=0,
    )
    archive_voxel: float | None = cfield(
        0.75,
        "Keyframes out of the local map keep their cloud at this coarser voxel (loop closure and the global map use "
        "it): memory grows by a fixed amount per keyframe; None keeps full clouds",
        "m",
        gt=0,
    )
    odometry_sigma_translation: float = cfield(
        0.01, "Odometry edge translation std per metre travelled (added to the registration covariance)", "m/m", gt=0
    )
    odometry_sigma_rotation: float = cfield(2e-4, "Odometry edge rotation std per metre travelled", "rad/m", gt=0)
    odometry_sigma_min_translation: float = cfield(0.005, "Smallest odometry edge translation std", "m", gt=0)
    odometry_sigma_min_rotation: float = cfield(5e-4, "Smallest odometry edge rotation std", "rad", gt=0)
    covariance_scale: float = cfield(
        100.0, "Multiplier of the registration (Hessian) covariance in odometry edges", "-", gt=0
    )
    prior_factor: bool = cfield(
        True,
        "With an odometry / IMU prior and level 3: also add the prior's motion between consecutive keyframes as a "
        "pose-graph edge (besides level 1's initial guess), so that the graph fuses it with the LiDAR odometry",
    )
    prior_sigma_translation: float = cfield(
        0.02, "Prior edge translation std per metre travelled between keyframes (wheel odometry: 1-5 %)", "m/m", gt=0
    )
    prior_sigma_rotation: float = cfield(1e-3, "Prior edge rotation std per metre travelled", "rad/m", gt=0)
    prior_sigma_min_translation: float = cfield(0.01, "Smallest prior edge translation std", "m", gt=0)
    prior_sigma_min_rotation: float = cfield(1e-3, "Smallest prior edge rotation std", "rad", gt=0)
    loop_update_iterations: int = cfield(3, "ISAM2 updates after a loop edge is added", "updates", ge=1)
    planar: bool = cfield(
        False, "Ground robot: keep z, roll and pitch of every pose at those of the first (planar motion)"
    )
    workers: int = cfield(1, "Threads for nearest-neighbour queries (-1 = all cores)", "threads", ge=-1)
    judge: MatchJudgeConfig = cfield(
        MatchJudgeConfig(),
        "The judgement of every level-1 and level-2 match (inlier fraction, overlap, residual, deviation from the "
        "prediction, degeneracy, agreement of the levels): a rejected match is never kept",
    )
    recovery: RecoveryConfig = cfield(
        RecoveryConfig(),
        "After a rejected match: the wide-basin search against the local map (yaw hypotheses, the zero-motion "
        "guess, FPFH + RANSAC, coarse to fine); nothing passing marks the frame lost and re-anchors the map",
    )
    loop: LoopClosure3DConfig = cfield(
        LoopClosure3DConfig(), "Level 3: area-neighbour loop closure (Algorithm 2): search, verification, edges"
    )
    optimizer: OptimizerConfig = cfield(
        default_optimizer_config(),
        "Level 3: the keyframe pose graph, solved incrementally (ISAM2); Dynamic Covariance Scaling with Phi = 1000 "
        "on loop edges, wide enough to keep true closures after metres of drift",
    )

    # Rules between fields: each checked on the later field, against the earlier one (already validated).
    @field_validator("max_range")
    @classmethod
    def _above_min_range(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("min_range")
        if low is not None and not value > low:
            raise ValueError(f"must be above min_range ({low} m), got {value} m")
        return value

    @field_validator("max_threshold")
    @classmethod
    def _not_below_min_threshold(cls, value: float, info: ValidationInfo) -> float:
        low = info.data.get("min_threshold")
        if low is not None and value < low:
            raise ValueError(f"must be at least min_threshold ({low} m), got {value} m")
        return value

    @field_validator("local_map_voxel")
    @classmethod
    def _not_finer_than_map_voxel(cls, value: float | None, info: ValidationInfo) -> float | None:
        # This rule used to be a silent max(local_map_voxel, map_voxel).
        low = info.data.get("map_voxel")
        if value is not None and low is not None and value < low:
            raise ValueError(
                f"{value} m is below map_voxel ({low} m): the local map merges clouds kept at map_voxel, so it "
                "cannot be finer (leave local_map_voxel unset to use map_voxel)"
            )
        return value

    @property
    def steps(self) -> Steps:
        """What ``levels`` (and ``loop.enabled``) switch on."""
        return Steps(
            scan_to_map=self.levels >= 2,
            pose_graph=self.levels >= 3,
            loop_search=self.levels >= 3 and self.loop.enabled,
        )

    @property
    def local_map_voxel_m(self) -> float:
        """The local map's voxel in effect (``local_map_voxel``, or ``map_voxel`` when unset)."""
        return self.map_voxel if self.local_map_voxel is None else self.local_map_voxel

    @property
    def archive_after(self) -> int:
        """Keyframes kept at full resolution, newest first: the local map's and the reach of a loop query's submap
        (its keyframe and ``loop.submap_keyframes`` predecessors)."""
        return self.local_map_keyframes + self.loop.submap_keyframes + 1

    def preprocess(self) -> PreprocessConfig:
        """The shared preprocessing (:func:`icpslam.spatial.preprocess.preprocess_scan`) as the front end runs it:
        no ground split, one point per ``map_voxel``, the per-point times kept. It deskews nothing: the front end
        deskews the kept points itself, again with each new estimate of the scan's motion."""
        return PreprocessConfig(
            deskew=False,
            point_times=_POINT_TIMES[self.deskew],
            sweep_period=self.sweep_period,
            min_range=self.min_range,
            max_range=self.max_range,
            ground="none",
            voxel_size=self.map_voxel,
            normals_k=0,
        )

    def registration(self, max_distance: float, level: int = 1, blind: bool = False) -> RegistrationConfig:
        """Level 1's or 2's registration (Algorithm 1) with the correspondence distance ``max_distance`` (m);
        ``blind`` (a level-1 match without a measured velocity) uses ``blind_method`` and adds
        ``blind_pyramid_voxel_sizes``."""
        method = self.level2_method if level == 2 and self.level2_method is not None else self.method
        if blind:
            method = self.blind_method
        return RegistrationConfig.create(
            method=method,
            pyramid_voxel_sizes=self.blind_pyramid_voxel_sizes if blind else (),
            max_correspondence_distance=max_distance,
            kernel=self.kernel,
            kernel_scale=self.kernel_factor * max_distance,
            max_iterations=self.max_iterations,
            translation_tolerance=self.translation_tolerance,
            rotation_tolerance=self.rotation_tolerance,
            workers=self.workers,
        )

    def derived(self) -> dict[str, Any]:
        return {
            "steps": dataclasses.asdict(self.steps),
            "local_map_voxel_m": self.local_map_voxel_m,
            "archive_after_keyframes": self.archive_after,
            "loop_query_voxel_m": self.source_voxel,
            "loop": self.loop.derived(),
            "optimizer": self.optimizer.derived(),
        }
