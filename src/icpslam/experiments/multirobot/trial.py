"""One trial of the study: two simulated robots through the multi-robot pipeline, and its record.

A trial simulates the two robots of the setting (:func:`~icpslam.multirobot.scenario.scenario`, routes and
landmarks fixed by ``world_seed``), their rendezvous on the 1.6 Hz grid (every step, or in ``sensor`` mode only
where each robot sees the other), and runs :func:`~icpslam.multirobot.pipeline.align_at_every_rendezvous`: at
every rendezvous the eqs 9-12 estimate, refined by every method with the two maps of that moment. Its random
streams are children of the Generator seeded with (study seed, trial index): the simulation, robot 1's filter,
robot 2's filter, the rendezvous measurements and RANSAC, in that order.

The record (:class:`TrialRecord`) is one line of the study's ``trials.jsonl``: per method the error of the final
estimate and the mean absolute error over the steps (rounded to ``decimals``), the first step the maps updated
the estimate, the NEES of the final estimate (:func:`icpslam.eval.consistency.nees`; None without a usable
covariance), and with ``store_steps`` every step's error (Fig. 3).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import IcpSlamError, InputError
from icpslam.eval.consistency import nees
from icpslam.experiments.multirobot.study_config import StudyConfig, setting_configs
from icpslam.geometry import se2
from icpslam.multirobot.calibration import ParticleSample
from icpslam.multirobot.pipeline import (
    METHODS,
    MethodEstimate,
    MultiRobotConfig,
    align_at_every_rendezvous,
    map_robots,
    needs_particles,
)
from icpslam.multirobot.scenario import rendezvous_steps, robot_inputs, scenario, simulate_rendezvous
from icpslam.sim.landmarks import simulate_fleet

FloatArray = NDArray[np.float64]
Vec3 = tuple[float, float, float]

TIMING_KEYS = ("time_sim_s", "time_filter_s", "time_align_s", "time_total_s")


def _vec3(v: Any) -> Vec3:
    a, b, c = (float(x) for x in v)
    return (a, b, c)


@dataclass(frozen=True)
class MethodRecord:
    """One method over a trial's rendezvous steps (errors: estimate minus truth, (t_x m, t_y m, theta rad))."""

    final_error: Vec3  # at the last rendezvous step
    mean_abs_error: Vec3  # over every step
    first_update_step: int | None  # 1-based; None if the maps never updated the estimate
    n_updated: int
    nees_final: float | None  # None without a usable covariance
    fused: bool = False  # a fused method: it also records the map alignment's calibrated NEES
    nees_final_map_calibrated: float | None = None
    error: tuple[Vec3, ...] | None = None  # every step (``store_steps``)
    updated: tuple[int, ...] | None = None
    nees: tuple[float | None, ...] | None = None

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "final_error": list(self.final_error),
            "mean_abs_error": list(self.mean_abs_error),
            "first_update_step": self.first_update_step,
            "n_updated": self.n_updated,
            "nees_final": self.nees_final,
        }
        if self.fused:
            d["nees_final_map_calibrated"] = self.nees_final_map_calibrated
        if self.error is not None:
            d["error"] = [list(e) for e in self.error]
            d["updated"] = list(self.updated or ())
            d["nees"] = list(self.nees or ())
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> MethodRecord:
        steps = "error" in d
        return cls(
            _vec3(d["final_error"]),
            _vec3(d["mean_abs_error"]),
            d["first_update_step"],
            int(d["n_updated"]),
            d["nees_final"],
            "nees_final_map_calibrated" in d,
            d.get("nees_final_map_calibrated"),
            tuple(_vec3(e) for e in d["error"]) if steps else None,
            tuple(int(u) for u in d["updated"]) if steps else None,
            tuple(d["nees"]) if steps else None,
        )


@dataclass(frozen=True)
class TrialRecord:
    """One (setting, trial) of the study, as written to ``trials.jsonl`` (see the module docstring).

    A trial without alignment has ``aligned`` False and a ``message``; one that failed on an unexpected error (a
    bug, not bad input) is also marked ``retry``, so a resumed study runs it again. The fields from ``seed`` on
    are set when the simulation ran; the per-step ones when the trial aligned; the ``time_*`` fields are wall
    times (s), not results."""

    setting: str
    trial: int
    aligned: bool
    message: str = ""
    retry: bool = False
    seed: tuple[int, int] | None = None
    truth: Vec3 | None = None  # T_1_2: robot 2's start frame in robot 1's
    n_candidate_steps: int | None = None  # steps of the rendezvous grid
    n_unpaired_sightings: int | None = None  # sensor mode: grid steps where only one robot saw the other
    n_steps: int | None = None  # rendezvous (steps with a mutual measurement)
    t_s: tuple[float, ...] = ()  # time of each rendezvous
    n_common_landmarks: tuple[int, ...] = ()  # landmarks both maps hold (true identity) at each rendezvous
    n_correspondences_plicp: tuple[int, ...] = ()  # PLICP's last correspondence count at each rendezvous
    map_sizes: tuple[int, int] | None = None  # landmarks of each final map
    methods: Mapping[str, MethodRecord] = field(default_factory=dict)
    time_sim_s: float | None = None
    time_filter_s: float | None = None
    time_align_s: float | None = None
    time_total_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        """The JSON object of ``trials.jsonl`` (keys in the order the study has always written them)."""
        d: dict[str, Any] = {"setting": self.setting, "trial": self.trial}
        if self.seed is not None:
            d["seed"] = list(self.seed)
            d["truth"] = list(self.truth or ())
            d["n_candidate_steps"] = self.n_candidate_steps
            d["n_unpaired_sightings"] = self.n_unpaired_sightings
        d["aligned"] = self.aligned
        if self.retry:
            d["retry"] = True
        d["message"] = self.message
        if self.n_steps is not None:
            d["n_steps"] = self.n_steps
        if self.aligned:
            d["t_s"] = list(self.t_s)
            d["n_common_landmarks"] = list(self.n_common_landmarks)
            d["n_correspondences_plicp"] = list(self.n_correspondences_plicp)
            d["map_sizes"] = list(self.map_sizes or ())
            d["methods"] = {m: r.to_json() for m, r in self.methods.items()}
        for k in TIMING_KEYS:
            v = getattr(self, k)
            if v is not None:
                d[k] = v
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> TrialRecord:
        """A record from its JSON object; :class:`InputError` if it is not a study trial record."""
        if not isinstance(d, Mapping) or "setting" not in d or "trial" not in d:
            raise InputError("not a multi-robot study trial record: missing setting / trial")
        try:
            return cls._parse(d)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            raise InputError(
                f"malformed study trial record ({d.get('setting')} trial {d.get('trial')}): {type(exc).__name__} {exc}"
            ) from None

    @classmethod
    def _parse(cls, d: Mapping[str, Any]) -> TrialRecord:
        seed = d.get("seed")
        sizes = d.get("map_sizes")
        return cls(
            setting=str(d["setting"]),
            trial=int(d["trial"]),
            aligned=bool(d.get("aligned", False)),
            message=str(d.get("message", "")),
            retry=bool(d.get("retry", False)),
            seed=None if seed is None else (int(seed[0]), int(seed[1])),
            truth=None if d.get("truth") is None else _vec3(d["truth"]),
            n_candidate_steps=d.get("n_candidate_steps"),
            n_unpaired_sightings=d.get("n_unpaired_sightings"),
            n_steps=d.get("n_steps"),
            t_s=tuple(d.get("t_s", ())),
            n_common_landmarks=tuple(d.get("n_common_landmarks", ())),
            n_correspondences_plicp=tuple(d.get("n_correspondences_plicp", ())),
            map_sizes=None if sizes is None else (int(sizes[0]), int(sizes[1])),
            methods={m: MethodRecord.from_json(r) for m, r in d.get("methods", {}).items()},
            **{k: d.get(k) for k in TIMING_KEYS},
        )

    def without_timing(self) -> TrialRecord:
        """The record without its wall times (to compare the results of two runs)."""
        return replace(self, time_sim_s=None, time_filter_s=None, time_align_s=None, time_total_s=None)


def _round(a: Any, decimals: int) -> Any:
    return np.round(np.asarray(a, dtype=float), decimals).tolist()


def run_trial(cfg: StudyConfig, setting: str, trial: int) -> TrialRecord:
    """One Monte Carlo trial (see the module docstring). Never raises an IcpSlamError: a trial that cannot align
    (the robots never meet, empty maps) or fails on bad input is a record with ``aligned`` False and a
    message."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        try:
            return _trial(cfg, setting, trial)
        except IcpSlamError as exc:
            return TrialRecord(setting, trial, False, f"{type(exc).__name__}: {exc}")


def _nees_or_none(err: FloatArray, cov: FloatArray | None) -> float | None:
    """The NEES of one estimate rounded to 4 decimals; None without a finite, invertible covariance."""
    if cov is None or not np.all(np.isfinite(cov)):
        return None
    try:
        v = float(nees(err[None], cov[None])[0])
    except InputError:
        return None
    return round(v, 4) if math.isfinite(v) else None


def _method_record(steps: Sequence[MethodEstimate], truth: FloatArray, cfg: StudyConfig, method: str) -> MethodRecord:
    def errors(X: list[FloatArray]) -> FloatArray:
        err = np.array(X) - truth
        err[:, 2] = se2.wrap_angle(err[:, 2])
        return err

    err = errors([s.estimate.x for s in steps])
    upd = [s.updated for s in steps]
    ns = [_nees_or_none(e, s.estimate.cov) for e, s in zip(err, steps, strict=True)]
    fused = bool((METHODS[method] or {}).get("fuse", False))
    cal = steps[-1].map_calibrated  # fused methods: the map alignment alone, with its calibrated covariance
    return MethodRecord(
        final_error=_vec3(_round(err[-1], cfg.decimals)),
        mean_abs_error=_vec3(_round(np.abs(err).mean(axis=0), cfg.decimals)),
        first_update_step=next((k + 1 for k, u in enumerate(upd) if u), None),
        n_updated=int(sum(upd)),
        nees_final=ns[-1],
        fused=fused,
        nees_final_map_calibrated=None if cal is None else _nees_or_none(errors([cal.x])[0], cal.cov),
        error=tuple(_vec3(e) for e in _round(err, cfg.decimals)) if cfg.store_steps else None,
        updated=tuple(int(u) for u in upd) if cfg.store_steps else None,
        nees=tuple(ns) if cfg.store_steps else None,
    )


def _trial(cfg: StudyConfig, setting: str, trial: int) -> TrialRecord:
    t_start = time.perf_counter()
    sim_cfg, fs_cfg = setting_configs(cfg, setting)
    world, vehicles = scenario(cfg.scenario, np.random.default_rng(cfg.world_seed), n_landmarks=cfg.n_landmarks)
    rng = np.random.default_rng([cfg.seed, trial])
    sim_rng, fs_rng_a, fs_rng_b, meas_rng, ransac_rng = rng.spawn(5)
    logs = simulate_fleet(world, vehicles, sim_cfg, sim_rng)
    dt = sim_cfg.dt_control_s
    if cfg.max_time_s is not None:
        logs = [lg.truncated(math.floor(cfg.max_time_s / dt + 1e-9)) for lg in logs]
    la, lb = logs
    cand = rendezvous_steps(min(la.n_steps, lb.n_steps), dt, cfg.rendezvous_rate_hz)  # while both robots drive
    meas, one_sided = simulate_rendezvous(la, lb, cand, sim_cfg, meas_rng, cfg.rendezvous_mode)
    t_sim = time.perf_counter() - t_start
    truth = se2.relative_pose(la.start_pose, lb.start_pose)
    base = TrialRecord(
        setting, trial, False, seed=(cfg.seed, trial), truth=_vec3(truth), n_candidate_steps=len(cand),
        n_unpaired_sightings=one_sided,
    )  # fmt: skip
    if not meas:
        why = "the robots never observed each other" if cfg.rendezvous_mode == "sensor" else "no rendezvous step"
        return replace(base, message=f"{why} ({len(cand)} candidate steps)", n_steps=0)
    robots = robot_inputs((la, lb), meas, sim_cfg, fs_cfg.noise_inflation, (fs_rng_a, fs_rng_b))
    pipeline = MultiRobotConfig(alignment=cfg.alignment)
    t0 = time.perf_counter()
    particles = ParticleSample.of if needs_particles(cfg.methods) else None
    runs = map_robots(robots, fs_cfg, pipeline, query_map=True, query_extra=particles)
    t_filter = time.perf_counter() - t0
    t0 = time.perf_counter()
    steps = align_at_every_rendezvous(runs, 1, 2, pipeline, cfg.methods, ransac_rng)
    t_align = time.perf_counter() - t0
    methods = {m: _method_record([s.estimates[m] for s in steps], truth, cfg, m) for m in cfg.methods}
    common = [int(np.intersect1d(s.maps[0].ids, s.maps[1].ids).size) for s in steps]
    return replace(
        base,
        aligned=True,
        n_steps=len(steps),
        t_s=tuple(_round(np.array([s.event.pose_a.step for s in steps]) * dt, 4)),
        n_common_landmarks=tuple(common),
        n_correspondences_plicp=tuple(s.estimates["plicp"].n_correspondences for s in steps)
        if "plicp" in cfg.methods
        else (),
        map_sizes=(len(runs[1].final_map), len(runs[2].final_map)),
        methods=methods,
        time_sim_s=t_sim,
        time_filter_s=t_filter,
        time_align_s=t_align,
        time_total_s=time.perf_counter() - t_start,
    )
