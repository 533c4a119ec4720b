"""Judging a registration: accept or reject one match on its evidence, with every reason (2D or 3D).

A registration that converged can still be wrong: a scan that slid along a corridor, swung into a mirror-image
minimum or locked onto the wrong floor converges as happily as a right one. :class:`MatchJudge` looks at what the
match says about itself and about the motion, and rejects it when one of these is out of bounds:

- ``registration``: it stopped without an answer (too few pairs, diverged);
- ``inliers``: the fraction of the source paired within the correspondence distance (:attr:`Registration.fitness`)
  is below ``min_inlier_fraction``;
- ``consensus``: the fraction of the source within ``consensus_distance`` of the target's local planes is below
  ``min_consensus``;
- ``overlap``: the fraction of the source with a target point within ``overlap_distance`` (a fixed, physical
  distance, independent of the correspondence threshold) is below ``min_overlap``, or below ``overlap_drop``
  times the median of the recently accepted matches of the same stream;
- ``residual``: the RMS distance of those overlapping points from the target's local planes (point-to-plane, so
  that a sparse target's spacing is not counted as error) is above ``max_residual_ratio`` times the recent
  median: the match explains the scan worse than the matches before it did;
- ``deviation``: its departure from the motion model's prediction exceeds ``deviation_sigmas`` expected spreads
  (:class:`MotionSpread`: a constant-velocity prediction over a gap dt after a gap dt_prev is off by about
  a dt (dt + dt_prev) / 2 under an acceleration a, which is learned from the accepted matches);
- ``disagreement``: a second registration of the same scan (level 2 of MIM_SLAM against level 1) moved it by more
  than ``deviation_sigmas`` spreads of the past corrections;

Degeneracy (:mod:`~icpslam.registration.degeneracy`: the geometry leaves a direction unconstrained, as an open
field or a corridor does) is evidence about the disagreement gate: two registrations of a degenerate scan slide
apart along the weak direction, so that gate does not apply to it. The deviation gate does: a wrong match held
only by the ground is flagged degenerate too, and a rejection only costs a search in which the rejected answer
competes with the other hypotheses.
- ``motion``: the motion it implies is beyond what the platform can do (``max_speed``, ``max_rotation_rate``); the
  one bound that a search for a lost match (``mode="recover"``) keeps besides the quality gates.

The relative gates (overlap drop, residual ratio) apply once ``warmup`` matches were accepted. The judge learns
only from matches it accepted (:meth:`MatchJudge.learn`), so a run of bad matches cannot drag its baselines.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.registration.correspondences import TargetModel
from icpslam.registration.result import Registration, Status

FloatArray = NDArray[np.float64]
JudgeMode = Literal["track", "recover"]

REASONS = (
    "registration",
    "inliers",
    "consensus",
    "overlap",
    "residual",
    "deviation",
    "disagreement",
    "motion",
)
"""Every reason a match can be rejected for, in the order they are checked (the keys of the rejection counts)."""


class MatchJudgeConfig(Config):
    """The gates a match must pass (:class:`MatchJudge`); each rejection names the gate."""

    enabled: bool = cfield(True, "Judge every match (off: every converged match is kept, as before)")
    min_inlier_fraction: float = cfield(
        0.2, "Smallest fraction of the source paired within the correspondence distance", "-", ge=0, le=1
    )
    overlap_distance: float = cfield(
        1.0,
        "A source point overlaps the target when a target point lies within this distance (about twice the "
        "target's point spacing: an aligned point is never farther from its surface's samples)",
        "m",
        gt=0,
    )
    min_overlap: float = cfield(0.25, "Smallest fraction of the source overlapping the target", "-", ge=0, le=1)
    min_consensus: float = cfield(
        0.3, "Smallest fraction of the source within consensus_distance of the target's surfaces", "-", ge=0, le=1
    )
    consensus_distance: float = cfield(
        0.2,
        "A point agrees with the target when it lies within this distance of the target's local plane (the "
        "consensus that ranks rival hypotheses of one scan)",
        "m",
        gt=0,
    )
    overlap_drop: float = cfield(
        0.6,
        "Reject an overlap below this fraction of the median of the recently accepted matches (0 disables)",
        "-",
        ge=0,
        le=1,
    )
    max_residual_ratio: float = cfield(
        2.0,
        "Reject an RMS distance of the overlapping points above this multiple of the recent median (0 disables)",
        "-",
        ge=0,
    )
    baseline_window: int = cfield(50, "Accepted matches over which the medians are taken", "matches", ge=1)
    warmup: int = cfield(
        5, "Accepted matches before the relative gates (overlap drop, residual) apply", "matches", ge=0
    )
    deviation_sigmas: float = cfield(
        4.0,
        "Reject a departure from the prediction (or from the other level) beyond this many expected spreads "
        "(0 disables)",
        "-",
        ge=0,
    )
    acceleration: float = cfield(
        5.0,
        "Prior linear acceleration of the platform: the spread of a constant-velocity prediction over a gap dt "
        "after a gap dt_prev is a dt (dt + dt_prev) / 2 until the accepted matches have taught the judge its own",
        "m/s^2",
        gt=0,
    )
    angular_acceleration: float = cfield(
        100.0, "Prior angular acceleration of the platform (the same model for the rotation)", "deg/s^2", gt=0
    )
    prior_weight: int = cfield(
        5, "The prior accelerations count as this many matches in the learned spread", "matches", ge=1
    )
    min_spread_translation: float = cfield(
        0.05, "Smallest expected spread of a translation (the registration's own noise)", "m", gt=0
    )
    min_spread_rotation: float = cfield(0.5, "Smallest expected spread of a rotation", "deg", gt=0)
    max_speed: float = cfield(
        40.0, "Fastest the platform moves: a match implying more is rejected in every mode", "m/s", gt=0
    )
    max_rotation_rate: float = cfield(
        360.0, "Fastest the platform turns: a match implying more is rejected in every mode", "deg/s", gt=0
    )


def motion_size(T: FloatArray) -> tuple[float, float]:
    """Translation (m) and rotation angle (deg) of a 2D (3x3) or 3D (4x4) rigid transform."""
    D = T.shape[0] - 1
    R = T[:D, :D]
    if D == 2:
        angle = abs(math.atan2(R[1, 0], R[0, 0]))
    else:
        angle = math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0)))
    return float(np.linalg.norm(T[:D, D])), math.degrees(angle)


@dataclass(frozen=True)
class Fit:
    """How a registered cloud sits on its target: overlap, distance from the surfaces, consensus."""

    overlap: float
    """Fraction of the points with a target point within the overlap distance."""
    residual_m: float
    """RMS distance of those points from the target's local plane (its PCA normal at the nearest point); NaN when
    none overlaps."""
    consensus: float
    """Fraction of the points that overlap and lie within the consensus distance of that plane."""
    cost: float
    """Truncated least squares over all points, mean(min(d, c)^2) / c^2 with d the plane distance (a point that
    does not overlap counts c) and c the consensus distance: 0 for a perfect fit, 1 for none. Lower is better;
    unlike the consensus it also rewards how close the agreeing points are."""


def surface_fit(points: FloatArray, target: TargetModel, distance: float, consensus_distance: float) -> Fit:
    """The :class:`Fit` of ``points`` (in the target's frame) on ``target``: nearest target point within
    ``distance``, point-to-plane distance to it (so that a sparse target's spacing does not count as error)."""
    if points.shape[0] == 0:
        return Fit(0.0, float("nan"), 0.0, 1.0)
    d, idx = target.nearest_within(points, distance)
    near = np.flatnonzero(np.isfinite(d) & (idx >= 0) & (idx < target.points.shape[0]))
    if near.size == 0:
        return Fit(0.0, float("nan"), 0.0, 1.0)
    j = idx[near]
    plane = np.abs(np.einsum("ij,ij->i", points[near] - target.points[j], target.normals_at(j)))
    n = points.shape[0]
    c = consensus_distance
    cost = (float(np.sum(np.minimum(plane, c) ** 2)) / c**2 + (n - near.size)) / n
    return Fit(near.size / n, float(np.sqrt(np.mean(plane**2))), int(np.count_nonzero(plane < c)) / n, cost)


@dataclass
class MotionSpread:
    """The expected spread of a constant-velocity prediction, learned from the deviations of accepted matches.

    Over a gap dt after a gap dt_prev the prediction repeats the last velocity; under an acceleration a the
    velocity changes by about a (dt + dt_prev) / 2 between the two intervals, so the pose is off by
    a dt (dt + dt_prev) / 2. The RMS acceleration (linear and angular) is estimated from the recent accepted
    deviations, with the configured prior counted as ``prior_weight`` observations; the spread is floored by the
    registration's own noise."""

    prior_m: float
    prior_deg: float
    prior_weight: int
    floor_m: float
    floor_deg: float
    max_speed: float
    max_rate_deg: float
    window: int = 50
    _a2: deque[tuple[float, float]] = field(default_factory=deque)

    @staticmethod
    def scale(dt: float, dt_prev: float) -> float:
        """dt (dt + dt_prev) / 2 (s^2): what an acceleration multiplies into a pose error."""
        return max(dt, 0.0) * (max(dt, 0.0) + max(dt_prev, 0.0)) / 2.0

    def acceleration(self) -> tuple[float, float]:
        """The RMS linear (m/s^2) and angular (deg/s^2) accelerations, prior included."""
        w = self.prior_weight
        a_m = w * self.prior_m**2 + sum(a for a, _ in self._a2)
        a_d = w * self.prior_deg**2 + sum(b for _, b in self._a2)
        n = w + len(self._a2)
        return math.sqrt(a_m / n), math.sqrt(a_d / n)

    def spread(self, dt: float, dt_prev: float | None) -> tuple[float, float]:
        """Expected spread (m, deg) of the prediction over this gap; without a measured velocity (``dt_prev``
        None: the first motion, or after the motion model was reset) any motion the platform can make."""
        if dt_prev is None:
            return max(self.max_speed * dt, self.floor_m), max(self.max_rate_deg * dt, self.floor_deg)
        s = self.scale(dt, dt_prev)
        a_m, a_d = self.acceleration()
        return math.hypot(a_m * s, self.floor_m), math.hypot(a_d * s, self.floor_deg)

    def learn(self, deviation_m: float, deviation_deg: float, dt: float, dt_prev: float | None) -> None:
        if dt_prev is None:
            return
        s = self.scale(dt, dt_prev)
        if not s > 0 or not (math.isfinite(deviation_m) and math.isfinite(deviation_deg)):
            return
        self._a2.append(((deviation_m / s) ** 2, (deviation_deg / s) ** 2))
        while len(self._a2) > self.window:
            self._a2.popleft()


@dataclass
class FixedSpread:
    """The spread of a correction that does not grow with time (one registration refining another): the RMS of
    the recent accepted corrections, floored."""

    floor_m: float
    floor_deg: float
    window: int = 50
    _c2: deque[tuple[float, float]] = field(default_factory=deque)

    def spread(self) -> tuple[float, float]:
        if not self._c2:
            return self.floor_m * 4.0, self.floor_deg * 4.0
        m = math.sqrt(sum(a for a, _ in self._c2) / len(self._c2))
        d = math.sqrt(sum(b for _, b in self._c2) / len(self._c2))
        return math.hypot(m, self.floor_m), math.hypot(d, self.floor_deg)

    def learn(self, m: float, d: float) -> None:
        if math.isfinite(m) and math.isfinite(d):
            self._c2.append((m * m, d * d))
            while len(self._c2) > self.window:
                self._c2.popleft()


@dataclass(frozen=True)
class MatchEvidence:
    """What one match says about itself and about the motion."""

    status: Status
    inlier_fraction: float
    overlap: float
    residual_m: float
    """RMS distance of the overlapping points from the target's surfaces (:func:`surface_fit`)."""
    consensus: float
    """Fraction of the points on the target's surfaces (:func:`surface_fit`)."""
    fit_cost: float
    """The truncated least squares cost of the fit (:attr:`Fit.cost`): what ranks rival hypotheses of a scan."""
    degenerate: bool
    dt_s: float
    """Time since the previous frame."""
    dt_prev_s: float | None = None
    """The gap before that (the prediction's velocity was measured over it)."""
    motion_m: float = float("nan")
    motion_deg: float = float("nan")
    """The motion the match implies since the previous frame."""
    deviation_m: float = float("nan")
    deviation_deg: float = float("nan")
    """Departure from the motion model's prediction (T_predicted^-1 T_estimate)."""
    spread_m: float = float("nan")
    spread_deg: float = float("nan")
    """The prediction's expected spread over this gap."""
    disagreement_m: float = float("nan")
    disagreement_deg: float = float("nan")
    """Correction of another registration of the same scan (NaN when there is none)."""
    disagreement_spread_m: float = float("nan")
    disagreement_spread_deg: float = float("nan")


@dataclass(frozen=True)
class Verdict:
    """The judgement: accepted, or the reasons (codes of :data:`REASONS`) with the numbers behind them."""

    evidence: MatchEvidence
    reasons: tuple[str, ...] = ()
    details: tuple[str, ...] = ()

    @property
    def accepted(self) -> bool:
        return not self.reasons

    def describe(self) -> str:
        return "; ".join(self.details) if self.details else "accepted"


class MatchJudge:
    """Judges one stream of matches (e.g. one level of a front end): the gates of :class:`MatchJudgeConfig` with
    their baselines, which learn only from accepted matches."""

    def __init__(self, config: MatchJudgeConfig | None = None) -> None:
        self.config = config or MatchJudgeConfig()
        c = self.config
        self.motion = MotionSpread(
            c.acceleration, c.angular_acceleration, c.prior_weight, c.min_spread_translation,
            c.min_spread_rotation, c.max_speed, c.max_rotation_rate, c.baseline_window,
        )  # fmt: skip
        self.correction = FixedSpread(c.min_spread_translation, c.min_spread_rotation, c.baseline_window)
        self._overlaps: deque[float] = deque(maxlen=c.baseline_window)
        self._residuals: deque[float] = deque(maxlen=c.baseline_window)
        self._costs: deque[float] = deque(maxlen=c.baseline_window)

    @property
    def accepted_count(self) -> int:
        return len(self._overlaps)

    def baselines(self) -> tuple[float, float]:
        """Median overlap and residual (m) of the recently accepted matches (NaN before any)."""
        if not self._overlaps:
            return float("nan"), float("nan")
        res = [r for r in self._residuals if math.isfinite(r)]
        return float(np.median(self._overlaps)), float(np.median(res)) if res else float("nan")

    def typical_cost(self) -> float:
        """Median fit cost (:attr:`Fit.cost`) of the recently accepted matches (NaN before any)."""
        return float(np.median(self._costs)) if self._costs else float("nan")

    def evidence(
        self,
        registration: Registration,
        points_in_target: FloatArray,
        target: TargetModel,
        *,
        dt: float,
        dt_prev: float | None = None,
        T_motion: FloatArray | None = None,
        T_deviation: FloatArray | None = None,
        T_disagreement: FloatArray | None = None,
    ) -> MatchEvidence:
        """The evidence of ``registration``: ``points_in_target`` are its source points moved by its answer,
        ``target`` the target's model (tree and normals); ``T_motion`` the motion it implies since the previous
        frame, ``T_deviation`` its departure from the prediction, ``T_disagreement`` its correction of another
        registration of the scan."""
        fit = surface_fit(points_in_target, target, self.config.overlap_distance, self.config.consensus_distance)
        mm, md = motion_size(T_motion) if T_motion is not None else (float("nan"), float("nan"))
        dm, dd = motion_size(T_deviation) if T_deviation is not None else (float("nan"), float("nan"))
        sm, sd = self.motion.spread(dt, dt_prev)
        cm, cd = motion_size(T_disagreement) if T_disagreement is not None else (float("nan"), float("nan"))
        csm, csd = self.correction.spread() if T_disagreement is not None else (float("nan"), float("nan"))
        return MatchEvidence(
            registration.status, float(registration.fitness), fit.overlap, fit.residual_m, fit.consensus, fit.cost,
            registration.status is Status.DEGENERATE,
            dt, dt_prev, mm, md, dm, dd, sm, sd, cm, cd, csm, csd,
        )  # fmt: skip

    def judge(self, ev: MatchEvidence, mode: JudgeMode = "track") -> Verdict:
        """Accept or reject ``ev``. ``mode="recover"`` (a search for a match the prediction could not give) drops
        the gates on the prediction (deviation, disagreement) and those relative to the recent matches
        (overlap drop, residual ratio), and keeps the absolute ones (registration, inliers, consensus, overlap,
        motion limits)."""
        c = self.config
        if not c.enabled:
            ok = ev.status in (Status.CONVERGED, Status.MAX_ITERATIONS, Status.DEGENERATE)
            return Verdict(ev) if ok else Verdict(ev, ("registration",), (f"registration {ev.status.value}",))
        reasons: list[str] = []
        details: list[str] = []

        def reject(code: str, text: str) -> None:
            reasons.append(code)
            details.append(text)

        if ev.status not in (Status.CONVERGED, Status.MAX_ITERATIONS, Status.DEGENERATE):
            reject("registration", f"registration {ev.status.value}")
        if ev.inlier_fraction < c.min_inlier_fraction:
            reject("inliers", f"inlier fraction {ev.inlier_fraction:.2f} < {c.min_inlier_fraction:g}")
        if ev.consensus < c.min_consensus:
            reject("consensus", f"consensus {ev.consensus:.2f} < {c.min_consensus:g}")
        base_ov, base_res = self.baselines()
        # The gates relative to the recent matches hold while tracking; a search for a lost match ranks its
        # hypotheses itself and keeps only the absolute gates (a new place may look unlike the last one).
        relative = mode == "track" and self.accepted_count >= c.warmup
        low = c.min_overlap
        if relative and c.overlap_drop > 0 and math.isfinite(base_ov):
            low = max(low, c.overlap_drop * base_ov)
        if ev.overlap < low:
            reject("overlap", f"overlap {ev.overlap:.2f} < {low:.2f}")
        if relative and c.max_residual_ratio > 0 and math.isfinite(base_res) and math.isfinite(ev.residual_m):
            if ev.residual_m > c.max_residual_ratio * base_res:
                reject("residual", f"residual {ev.residual_m:.3f} m > {c.max_residual_ratio:g} x {base_res:.3f} m")
        sigmas = self._sigmas(ev.deviation_m, ev.deviation_deg, ev.spread_m, ev.spread_deg)
        # The departure from the prediction is judged for every match, a degenerate one too: a wrong match that
        # only the ground constrains is flagged degenerate as often as a corridor is, and a rejection costs only a
        # search, in which the rejected answer competes (along a corridor the search's tie goes to the prediction).
        gated = mode == "track" and c.deviation_sigmas > 0
        if gated and sigmas > c.deviation_sigmas:
            reject(
                "deviation",
                f"deviation from the prediction {ev.deviation_m:.2f} m / {ev.deviation_deg:.1f} deg = {sigmas:.1f} "
                f"spreads ({ev.spread_m:.2f} m / {ev.spread_deg:.1f} deg) > {c.deviation_sigmas:g}",
            )
        d_sig = self._sigmas(ev.disagreement_m, ev.disagreement_deg, ev.disagreement_spread_m,
                             ev.disagreement_spread_deg)  # fmt: skip
        # Two registrations of a degenerate scan may slide apart along the weak direction: no evidence.
        if gated and not ev.degenerate and d_sig > c.deviation_sigmas:
            reject(
                "disagreement",
                f"moved the other level's estimate by {ev.disagreement_m:.2f} m / {ev.disagreement_deg:.1f} deg = "
                f"{d_sig:.1f} spreads > {c.deviation_sigmas:g}",
            )
        if ev.dt_s > 0 and math.isfinite(ev.motion_m):
            speed, rate = ev.motion_m / ev.dt_s, ev.motion_deg / ev.dt_s
            if speed > c.max_speed or rate > c.max_rotation_rate:
                reject("motion", f"motion {speed:.1f} m/s, {rate:.0f} deg/s beyond {c.max_speed:g} / "
                       f"{c.max_rotation_rate:g}")  # fmt: skip
        return Verdict(ev, tuple(reasons), tuple(details))

    @staticmethod
    def _sigmas(m: float, d: float, spread_m: float, spread_deg: float) -> float:
        """The larger of the translation and rotation departures in units of their spreads (0 when unknown)."""
        if not (math.isfinite(m) and math.isfinite(d) and spread_m > 0 and spread_deg > 0):
            return 0.0
        return max(m / spread_m, d / spread_deg)

    def learn(self, ev: MatchEvidence) -> None:
        """Add an accepted match to the baselines (overlap, residual, the spreads)."""
        self._overlaps.append(ev.overlap)
        self._residuals.append(ev.residual_m)
        self._costs.append(ev.fit_cost)
        self.motion.learn(ev.deviation_m, ev.deviation_deg, ev.dt_s, ev.dt_prev_s)
        self.correction.learn(ev.disagreement_m, ev.disagreement_deg)
