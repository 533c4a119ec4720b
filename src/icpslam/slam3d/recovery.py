"""Recovery from a rejected match: a wide-basin search of the scan's pose against the local map (item 2 of issue 18).

When the judge (:mod:`icpslam.registration.judge`) rejects a frame's final match, the front end does not keep it:
it searches again from many starting points and keeps the best answer that passes the judge's checks:

1. the rejected level-1 and level-2 answers themselves (a match rejected only for its departure from the
   prediction is kept when the search confirms it),
2. the motion model's prediction and the zero-motion guess (a handheld sensor's swing reverses),
3. the prediction turned about the sensor's vertical axis by each of ``yaw_hypotheses_deg``,
4. a global, correspondence-free start: FPFH features and RANSAC (:mod:`icpslam.registration.global_`) of the scan
   against the local map around the predicted position,

each but the first refined coarse to fine over the voxel pyramid ``pyramid_voxel_sizes`` (point-to-plane ICP with
a correspondence distance that shrinks with the voxel). The hypotheses are judged with ``mode="recover"``: the
gates on the prediction (which is what failed) are dropped, the quality gates (overlap, residual, inliers) and the
platform's motion limits stay. The one that fits the map best wins (the lowest truncated least squares cost of its
points' distances from the map's surfaces, :attr:`icpslam.registration.judge.Fit.cost`, over the points above the
ground with ``rank_above_ground``; each hypothesis on the sweep deskewed with its own motion with
``deskew_hypotheses``); hypotheses within ``tie_cost`` of it are a tie, which the motion model decides (the one
closest to the prediction). A level answer that nothing rejected (the search for want of a velocity,
``search_without_velocity``) stands unless another ranks better by more than ``tie_cost``. If none passes, the
frame is lost: the pipeline re-anchors (:class:`icpslam.slam3d.mim_slam.MimSlam`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np
from numpy.typing import NDArray
from pydantic import Field
from scipy.spatial import cKDTree

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.geometry import se3
from icpslam.registration import Registration, RegistrationConfig, TargetCache, register
from icpslam.registration.global_ import Features, GlobalRegistrationConfig, global_register
from icpslam.registration.judge import Verdict
from icpslam.registration.result import USABLE
from icpslam.spatial import voxel_rows
from icpslam.spatial.kdtree import scipy_workers
from icpslam.spatial.preprocess import segment_ground_patches

FloatArray = NDArray[np.float64]
JudgeFn = Callable[[Registration, FloatArray, FloatArray], Verdict]
"""Judges a hypothesis: its registration, its pose T_target_source and the scan points it registered (those the
overlap is measured on: the same for every hypothesis of a search)."""
DeskewFn = Callable[[FloatArray], FloatArray]
"""The scan's points (the rows of ``recover``'s ``points``) deskewed with the motion a pose T_target_source implies."""
CostFn = Callable[[FloatArray, FloatArray], float]
"""The fit cost (:attr:`icpslam.registration.judge.Fit.cost`) of scan points at a pose T_target_source: (T, points)."""
MIN_RANK_POINTS = 100
"""Fewest points above the ground to rank the hypotheses on them alone (``rank_above_ground``)."""


class RecoveryConfig(Config):
    """The wide-basin search after a rejected match (:func:`recover`)."""

    enabled: bool = cfield(True, "Search again after a rejected match (off: the frame is lost at once)")
    yaw_hypotheses_deg: tuple[Annotated[float, Field(ge=-180.0, le=180.0)], ...] = cfield(
        (-30.0, 30.0, -60.0, 60.0, -90.0, 90.0, -120.0, 120.0, -150.0, 150.0, 180.0),
        "Starting points turned about the sensor's vertical axis from the prediction (a 30 deg grid: every turn is "
        "within 15 deg of a start, inside point-to-plane ICP's basin on structured scenes)",
        "deg",
    )
    zero_motion: bool = cfield(True, "Also start from the previous pose (no motion since the last frame)")
    search_without_velocity: bool = cfield(
        True,
        "Also search when the motion model has no measured velocity (the first motion, after a re-anchor) and no "
        "prior is given: the match then started from no motion at all. The level's answer stands unless a "
        "hypothesis ranks better by more than tie_cost (on the sparse 2 Hz preset the blind match locked onto "
        "other trees, 5.7 m off; the search's start from no motion found the 3 m step and fit the points above "
        "the ground at 0.337 against that answer's 0.687)",
    )
    rank_above_ground: bool = cfield(
        True,
        "Rank the hypotheses by their fit cost over the scan's points above the ground (ground split by plane "
        "patches; all points when fewer than MIN_RANK_POINTS are above it); the gates still judge every point. A "
        "spinning sensor's ground rings move with it, so its ground points overlap the previous scan's best where "
        "the sensor did not move, and fix only z, roll and pitch, which every hypothesis shares",
    )
    deskew_hypotheses: bool = cfield(
        True,
        "Register each hypothesis again, and judge and rank it, on the sweep deskewed with the motion it implies "
        "(scans with point times; off: every hypothesis on the sweep deskewed with the prediction's motion)",
    )
    blind_grid: bool = cfield(
        True,
        "In a search for want of a velocity (search_without_velocity): also start from the best pose of an exhaustive "
        "grid over x, y and yaw around the prediction, scored by how close the points above the ground come to the "
        "map (a correlative search, which has no basin to miss). In a sparse view a few hundred points above the "
        "ground constrain x, y and yaw, and ICP from no motion slides along the ground (2 Hz sparse preset, seed 3: "
        "every start ended 1.5 m or more from the 3 m first step)",
    )
    grid_radius: float = cfield(8.0, "Half-width of the blind grid in x and y around the prediction", "m", gt=0, le=100)
    grid_step: float = cfield(
        0.25, "Finest spacing of the blind grid in x and y (coarse to fine: 4 times coarser first)", "m", gt=0, le=10
    )
    grid_yaw: float = cfield(20.0, "Half-width of the blind grid in yaw around the prediction", "deg", ge=0, le=180)
    grid_yaw_step: float = cfield(
        1.0, "Finest spacing of the blind grid in yaw (coarse to fine: 4 times coarser first)", "deg", gt=0, le=90
    )
    grid_ground_voxel: float = cfield(
        4.0,
        "The grid's best pose is refined by ICP on the points above the ground and the ground thinned to this voxel "
        "(enough for z, roll and pitch; the whole ground outweighs the few points that fix x, y and yaw)",
        "m",
        gt=0,
    )
    grid_points: int = cfield(
        400, "Points above the ground the blind grid scores (a seeded random subset of them)", "points", ge=10
    )
    raw_first_motion: bool = cfield(
        True,
        "The first motion's search for want of a velocity matches the first two sweeps as the sensor swept them "
        "(no deskew of either): both are distorted alike by the same velocity, where a sweep deskewed with a "
        "hypothesis' motion against a first scan deskewed with a doubted level's motion (or none) is not. The "
        "winner's motion then deskews both",
    )
    global_registration: bool = cfield(
        True, "Also start from FPFH + RANSAC of the scan against the local map (no initial guess needed)"
    )
    voxel: float = cfield(1.0, "The scan is registered at this voxel in the search", "m", gt=0)
    pyramid_voxel_sizes: tuple[Annotated[float, Field(gt=0.0, le=100.0)], ...] = cfield(
        (2.0,),
        "Coarse-to-fine levels before the search voxel (positive, decreasing; a level's pair gate is 1.5 times its "
        "voxel). Coarser levels let a start near the truth slide away in narrow places",
        "m",
    )
    max_correspondence_distance: float = cfield(2.0, "Pair gate of the finest level", "m", gt=0)
    tie_cost: float = cfield(
        0.03,
        "Hypotheses whose fit cost (truncated least squares, 0 to 1) is within this of the best are a tie, decided "
        "by the motion model: the one closest to the prediction wins (along a corridor the scan cannot tell)",
        "-",
        ge=0,
        le=1,
    )
    far_cost_ratio: float = cfield(
        0.75,
        "A hypothesis from a wide start (a yaw turn, the global start) wins over the passing near ones (the rejected "
        "answers, the prediction, the previous pose) only when its fit cost is below this fraction of theirs: a "
        "sparse or narrow view often fits a wrong turn slightly better, a real turn the near starts missed fits "
        "far better (1 = cost alone decides)",
        "-",
        gt=0,
        le=1,
    )
    max_iterations: int = cfield(20, "ICP iterations per pyramid level", "iterations", ge=1)
    crop_radius: float = cfield(
        80.0, "The local map is cut to this radius around the predicted position for the global start", "m", gt=0
    )
    seed: int = cfield(0, "Seed of the RANSAC draws (one generator per run)", ge=0, le=2**63 - 1)
    global_: GlobalRegistrationConfig = cfield(
        GlobalRegistrationConfig(), "FPFH features and RANSAC of the global start"
    )

    def registration(self, pyramid: bool = True) -> RegistrationConfig:
        """The search's ICP; ``pyramid`` False: its finest level alone (a start already in the right basin)."""
        return RegistrationConfig.create(
            method="point_to_plane",
            max_correspondence_distance=self.max_correspondence_distance,
            max_iterations=self.max_iterations,
            pyramid_voxel_sizes=self.pyramid_voxel_sizes if pyramid else (),
            pyramid_distance_factor=1.5,
            kernel="geman_mcclure",
            kernel_scale=self.max_correspondence_distance / 4.0,
            translation_tolerance=1e-3,
            rotation_tolerance=1e-4,
        )


@dataclass(frozen=True)
class Hypothesis:
    """One starting point of the search and where it ended."""

    label: str
    """``level1``, ``level2``, ``prediction``, ``zero_motion``, ``yaw+45``, ``global``, ..."""
    T_target_source: FloatArray
    registration: Registration
    verdict: Verdict
    rank_cost: float = math.nan
    """The fit cost over the points the search ranks on (``rank_above_ground``); NaN: ranked on :attr:`cost`."""

    @property
    def cost(self) -> float:
        """The fit cost on the target (:attr:`icpslam.registration.judge.Fit.cost`, lower is better)."""
        return self.verdict.evidence.fit_cost

    @property
    def ranking(self) -> float:
        """What the search ranks by (lower is better): :attr:`rank_cost` when measured, else :attr:`cost`."""
        return self.rank_cost if math.isfinite(self.rank_cost) else self.cost

    @property
    def departure(self) -> float:
        """Departure from the prediction in units of its expected spread (the larger of translation and rotation)."""
        ev = self.verdict.evidence
        if not (ev.spread_m > 0 and ev.spread_deg > 0 and math.isfinite(ev.deviation_m)):
            return math.inf
        return max(ev.deviation_m / ev.spread_m, ev.deviation_deg / ev.spread_deg)


@dataclass(frozen=True)
class RecoveryResult:
    """The search for one frame: the winner (None: lost) and every hypothesis tried."""

    best: Hypothesis | None
    tried: tuple[Hypothesis, ...]
    time_ms: float
    note: str = ""
    """What the front end made of the winner (the first motion's level 2 run again from it), for the log."""

    def describe(self) -> str:
        parts = []
        for h in self.tried:
            ev = h.verdict.evidence
            mark = "*" if h is self.best else ""
            verdict = "ok" if h.verdict.accepted else "/".join(h.verdict.reasons)
            parts.append(
                f"{mark}{h.label} ov {ev.overlap:.2f} cons {ev.consensus:.2f} cost {ev.fit_cost:.3f} "
                + (f"above ground {h.rank_cost:.3f} " if math.isfinite(h.rank_cost) else "")
                + f"res {ev.residual_m:.3f} {verdict}"
            )
        return ", ".join(parts) + (f"; {self.note}" if self.note else "")


RECOVERY_KINDS = ("level1", "level2", "prediction", "zero_motion", "yaw", "grid", "global")
"""How a frame can be recovered: its own rejected level-1 or level-2 answer confirmed by the search, or the search
started from the prediction, the previous pose, a yaw turn or the global FPFH + RANSAC start."""


def recovery_kind(label: str) -> str:
    """The kind (one of :data:`RECOVERY_KINDS`) of a hypothesis label (``yaw+45`` is a ``yaw``)."""
    return "yaw" if label.startswith("yaw") else label


def yaw_turn(T: FloatArray, degrees: float) -> FloatArray:
    """``T`` turned by ``degrees`` about its own z axis (the sensor's vertical)."""
    return T @ se3.exp(np.array([0.0, 0.0, 0.0, 0.0, 0.0, math.radians(degrees)]))


@dataclass
class GlobalFeatures:
    """The local map's FPFH, computed once per map version (the map changes with a keyframe)."""

    key: object = None
    features: Features | None = None
    centre: FloatArray = field(default_factory=lambda: np.zeros(3))

    def of(self, target: FloatArray, key: object, centre: FloatArray, config: RecoveryConfig) -> Features:
        """The features of ``target`` (whose version is ``key``) within ``crop_radius`` of ``centre``; recomputed
        when the map changed or the centre moved by more than a quarter of the radius."""
        far = float(np.linalg.norm(centre - self.centre)) > config.crop_radius / 4
        if self.features is None or self.key != key or far:
            near = np.linalg.norm(target - centre, axis=1) <= config.crop_radius
            self.features = Features.of(target[near], config.global_)
            self.key, self.centre = key, centre.copy()
        return self.features


def recover(
    points: FloatArray,
    target: FloatArray,
    *,
    target_key: object,
    answers: Sequence[tuple[str, FloatArray, Registration, FloatArray | None]],
    T_predicted: FloatArray,
    T_previous: FloatArray,
    judge: JudgeFn,
    config: RecoveryConfig,
    cache: TargetCache,
    features: GlobalFeatures,
    rng: np.random.Generator,
    good_cost: float = float("nan"),
    fit_cost: CostFn | None = None,
    deskew: DeskewFn | None = None,
    standing: str | None = None,
    restart_answers: bool = False,
    workers: int = 1,
) -> RecoveryResult:
    """The wide-basin search of ``points`` (the scan, its own frame) against ``target`` (the local map, or the
    previous scan; ``target_key`` its version), all poses T_target_source: ``answers`` are the levels' matches, rejected
    or (``standing``) not (label, pose, registration, and the scan as it registered it, rows of ``points``: None for
    ``deskew``'s),
    judged again as they are; then the prediction, the previous pose, the yaw turns under 60 deg, the global start
    and the wider turns, each refined coarse to fine, the later ones only while no passing hypothesis reaches
    ``good_cost`` (the median fit cost of the recently accepted matches). Returns the best hypothesis that ``judge``
    accepts, or None as ``best`` (lost). With ``fit_cost`` and ``rank_above_ground`` the hypotheses are ranked by
    ``fit_cost`` over the points above the ground. With ``deskew`` (the scan's rows deskewed with the motion a pose
    implies) each hypothesis is registered again, and judged and ranked, on the scan deskewed with its own motion:
    a sweep deskewed with the prediction's motion (none, for the first motion) fits a pose near that motion better
    than the true one (the sparse world's first 0.6 m step at 10 Hz ranked 0.36 m off). ``standing`` names an
    answer that was not rejected (a search for want of a velocity): it stays unless another ranks better by more
    than ``tie_cost``. ``restart_answers``: the answers are registered again from their poses on ``points`` (they
    were made on other clouds, e.g. deskewed ones, which ``points`` are not) and enter with where they end.
    ``workers``: threads of the grid start's nearest-neighbour queries (-1: all cores; the poses do not depend on
    it)."""
    t0 = time.perf_counter()
    rows = voxel_rows(points, config.voxel, "closest") if points.shape[0] else np.zeros(0, dtype=np.intp)
    src = points[rows]
    ground = ground_rows(src, config) if fit_cost is not None else None

    def cloud(T: FloatArray) -> FloatArray:
        return src if deskew is None else deskew(T)[rows]

    def hypothesis(label: str, T: FloatArray, reg: Registration, pts: FloatArray | None = None) -> Hypothesis:
        pts = cloud(T) if pts is None else pts
        rank = math.nan if ground is None or fit_cost is None else fit_cost(T, pts[~ground])
        return Hypothesis(label, T, reg, judge(reg, T, pts), rank)

    tried: list[Hypothesis] = []
    reg_cfg = config.registration()

    def best() -> Hypothesis | None:
        return choose(tried, config.tie_cost, config.far_cost_ratio, standing)

    def start(
        label: str, T0: FloatArray, sub: NDArray[np.intp] | None = None, cfg: RegistrationConfig = reg_cfg
    ) -> None:
        """Register from T0 (on the rows ``sub`` of the search's scan; all by default), again on the sweep deskewed
        with the motion found, and judge and rank the end on every point."""
        pick = slice(None) if sub is None else sub
        r = register(src[pick], target, init=T0, config=cfg, target_cache=cache)
        if deskew is None or r.status not in USABLE:
            tried.append(hypothesis(label, r.T_target_source, r, src))
            return
        moved = cloud(r.T_target_source)
        again = register(moved[pick], target, init=r.T_target_source, config=cfg, target_cache=cache)
        if again.status in USABLE:
            r, moved = again, cloud(again.T_target_source)
        tried.append(hypothesis(label, r.T_target_source, r, moved))

    for label, T, reg, own in answers:
        if restart_answers:
            start(label, T)
        else:
            tried.append(hypothesis(label, T, reg, None if own is None else own[rows]))
    # Nearest guesses first; the wider ones only while no hypothesis fits as well as the accepted matches do.
    start("prediction", T_predicted)
    if config.zero_motion:
        start("zero_motion", T_previous)
    if standing is not None and config.blind_grid and ground is not None:
        above = np.flatnonzero(~ground)
        T_grid = grid_search(src[above], target, T_predicted, config, rng, workers=workers)
        thin = np.flatnonzero(ground)
        thin = thin[voxel_rows(src[thin], config.grid_ground_voxel, "closest")]
        start("grid", T_grid, np.sort(np.concatenate([above, thin])), config.registration(pyramid=False))
    turns = sorted(config.yaw_hypotheses_deg, key=abs)
    near, far = [d for d in turns if abs(d) < 60], [d for d in turns if abs(d) >= 60]
    for d in near:
        if _good(best(), good_cost):
            break
        start(f"yaw{d:+g}", yaw_turn(T_predicted, d))
    if config.global_registration and not _good(best(), good_cost) and src.shape[0] >= config.global_.min_inliers:
        tf = features.of(target, target_key, T_predicted[:3, 3], config)
        g = global_register(Features.of(src, config.global_), tf, config.global_, rng)
        if g.found:
            start("global", g.T_target_source)
    for d in far:
        if _good(best(), good_cost):
            break
        start(f"yaw{d:+g}", yaw_turn(T_predicted, d))
    return RecoveryResult(best(), tuple(tried), (time.perf_counter() - t0) * 1e3)


def grid_search(
    points: FloatArray, target: FloatArray, T_center: FloatArray, config: RecoveryConfig, rng: np.random.Generator,
    workers: int = 1,
) -> FloatArray:  # fmt: skip
    """The pose T_target_source of an exhaustive grid over x, y and yaw about ``T_center`` (in its own frame: the
    sensor's) where ``points`` (the scan's points above the ground, its frame) fit ``target`` best, coarse to fine: a
    grid four times coarser over the whole range, then the fine one around the best three coarse cells. A pose's
    score is the truncated least squares of its points' nearest-neighbour distances, truncated at twice the grid's
    spacing, as in a correlative scan matcher (Olson, "Real-time correlative scan matching", ICRA 2009): no local
    basin to miss, only the grid's resolution. ``workers``: threads of its k-d tree queries (-1: all cores), which
    return the same distances whatever their number."""
    if points.shape[0] > config.grid_points:
        points = points[np.sort(rng.choice(points.shape[0], config.grid_points, replace=False))]
    # The target in the centre's frame: each candidate pose is then a turn about z and a shift in x, y.
    local = se3.transform_points(se3.inverse(T_center), target)
    reach = (
        config.grid_radius + float(np.max(np.linalg.norm(points[:, :2], axis=1), initial=0.0)) + 4 * config.grid_step
    )
    tree = cKDTree(local[np.linalg.norm(local[:, :2], axis=1) <= reach])

    def scores(xs: FloatArray, ys: FloatArray, yaws: FloatArray, step: float) -> tuple[FloatArray, FloatArray]:
        """(poses (x, y, yaw) of the grid, their costs)."""
        c, s = np.cos(yaws)[:, None], np.sin(yaws)[:, None]
        x, y = points[:, 0], points[:, 1]
        z = np.broadcast_to(points[:, 2], (yaws.size, points.shape[0]))
        turned = np.stack([c * x - s * y, s * x + c * y, z], axis=-1)  # (yaw, point, 3): Rz(yaw) p
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        shift = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        q = turned[:, None, :, :] + shift[None, :, None, :]  # (yaw, shift, point, 3)
        cap = 2.0 * step
        d, _ = tree.query(q.reshape(-1, 3), distance_upper_bound=cap, workers=scipy_workers(workers))
        cost = np.mean(np.minimum(d, cap).reshape(yaws.size * shift.shape[0], -1) ** 2, axis=1) / cap**2
        poses = np.column_stack([np.tile(shift[:, :2], (yaws.size, 1)), np.repeat(yaws, shift.shape[0])])
        return poses, cost

    coarse, coarse_yaw = 4 * config.grid_step, math.radians(4 * config.grid_yaw_step)
    yaw_max = math.radians(config.grid_yaw)
    span = np.arange(-config.grid_radius, config.grid_radius + 1e-9, coarse)
    yaws = np.arange(-yaw_max, yaw_max + 1e-12, coarse_yaw) if yaw_max > 0 else np.zeros(1)
    poses, cost = scores(span, span, yaws, coarse)
    best_pose = poses[int(np.argmin(cost))]
    fine = np.arange(-coarse, coarse + 1e-9, config.grid_step)
    fine_yaw = np.arange(-coarse_yaw, coarse_yaw + 1e-12, math.radians(config.grid_yaw_step)) if yaw_max > 0 else yaws
    best_fine = math.inf
    for k in np.argsort(cost, kind="stable")[:3]:
        x, y, yaw = poses[k]
        p, cst = scores(x + fine, y + fine, yaw + fine_yaw, config.grid_step)
        if float(np.min(cst)) < best_fine:
            best_fine, best_pose = float(np.min(cst)), p[int(np.argmin(cst))]
    x, y, yaw = best_pose
    return T_center @ se3.from_rt(se3.so3_exp([0.0, 0.0, yaw]), [x, y, 0.0])


def ground_rows(src: FloatArray, config: RecoveryConfig) -> NDArray[np.bool_] | None:
    """Which points of the search's scan (its own frame) lie on the ground, when ``rank_above_ground`` ranks the
    hypotheses on the others: at least MIN_RANK_POINTS of them and a ground that is not empty; None: rank on all."""
    if not config.rank_above_ground or src.shape[0] == 0:
        return None
    ground = segment_ground_patches(src)
    n_above = src.shape[0] - int(np.count_nonzero(ground))
    return ground if MIN_RANK_POINTS <= n_above < src.shape[0] else None


NEAR_KINDS = ("level1", "level2", "prediction", "zero_motion")
"""Hypotheses started where the motion model put the frame (the others start from wide turns or no guess)."""


def choose(
    hypotheses: Sequence[Hypothesis], tie: float, far_ratio: float = 1.0, standing: str | None = None
) -> Hypothesis | None:
    """The passing hypothesis with the lowest :attr:`Hypothesis.ranking` cost; among those within ``tie`` of it, the
    one closest to the prediction (None when none passes). With passing near hypotheses (:data:`NEAR_KINDS`), a wide
    start's one competes only when its cost is below ``far_ratio`` times the best near cost. A passing hypothesis
    labelled ``standing`` (an answer nothing rejected) wins unless another is better by more than ``tie``: a
    blind search checks the level's answer, and its coarser hypotheses in the same basin are no better estimates."""
    passing = [h for h in hypotheses if h.verdict.accepted]
    if not passing:
        return None
    kept = next((h for h in passing if h.label == standing), None)
    if kept is not None and all(h.ranking >= kept.ranking - tie for h in passing):
        return kept
    near = [h for h in passing if recovery_kind(h.label) in NEAR_KINDS]
    if near and far_ratio < 1.0:
        bar = far_ratio * min(h.ranking for h in near)
        passing = near + [h for h in passing if recovery_kind(h.label) not in NEAR_KINDS and h.ranking < bar]
    low = min(h.ranking for h in passing)
    return min((h for h in passing if h.ranking <= low + tie), key=lambda h: h.departure)


def _good(h: Hypothesis | None, cost: float) -> bool:
    """A passing hypothesis that fits as well as the recently accepted matches: the search can stop."""
    return h is not None and math.isfinite(cost) and h.cost <= cost
