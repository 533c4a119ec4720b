"""The multi-robot PLICP paper's Monte Carlo study (Xu, Jiang, Chen, section IV), run on Dask distributed.

One trial: two robots in a landmark world laid out like the paper's Fig. 2 (:mod:`icpslam.multirobot.scenario`:
routes designed for progressive overlap, robot 2's start frame at [74.555 m, -76.090 m, 2.618 rad] in robot 1's),
the ``paper`` preset (section IV: 3 m/s, 4 m wheelbase, 30 deg steer, control at 8 Hz, landmark scans at 1 Hz
within 30 m and 180 deg, 100 particles) with the paper's base noise, control (0.3 m/s, pi/180 rad) and observation
(0.1 m, pi/180 rad) (``sigma_steer_deg``: the preset's steer noise is Bailey's 3 deg), FastSLAM 2.0 per robot.
Rendezvous every 1 / 1.6 s while both robots drive (``always``, the paper's assumption), or only when each robot is
inside the other's range and field of view (``sensor``). At each rendezvous step k the mutual measurement and both
weighted poses (eqs 7-8) give the rendezvous transform (eqs 9-12); every method then refines it from the two
weighted maps at that moment (eqs 5-6): ``plicp`` is the paper's Table I, the others are the variants of
:mod:`icpslam.multirobot.alignment`, the ``fused_*`` ones with the joint covariance calibrated from the particles
(:mod:`icpslam.multirobot.calibration`), and ``oracle`` (a diagnostic, not a method) aligns the maps on the
simulator's true landmark identities; ``fused_mc_plicp`` (diagnostic, from the records) fuses rendezvous and PLICP
with their joint error covariance measured over the other trials.

Trials are seeded from (study seed, trial index) only, so a trial's result does not depend on where or in which
order it runs, nor on the setting (the noise multipliers reuse the same random streams: common random numbers).
The world is one fixed layout (``world_seed``), as the paper's single environment.

Reported, per setting (noise multipliers) and method: the mean absolute error of (t_x, t_y, theta) of the estimate
at the end of each trial (the paper's 200-trial MAE; the primary figure), the same averaged over every rendezvous
step, the standard deviation over trials at every rendezvous step (the paper's Fig. 3), and the first step at
which the map alignment could update the estimate (the paper: step 28).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.errors import ConfigError, IcpSlamError, InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.fastslam.run import run_fastslam
from icpslam.geometry import se2
from icpslam.geometry.alignment import rigid_align
from icpslam.multirobot.alignment import MapAlignment, MapAlignmentConfig, align_maps
from icpslam.multirobot.calibration import (
    ParticleSample,
    calibrated_fusion,
    cross_validated_fusion,
    joint_covariance,
    nees,
)
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.multirobot.rendezvous import mutually_visible, rendezvous_transform, simulate_measurement
from icpslam.multirobot.scenario import Scenario, scenario
from icpslam.sim.landmarks import SimConfig, simulate_fleet

FloatArray = NDArray[np.float64]

# The paper's numbers (section IV; Tables II and III).
PAPER_MAE = {"rendezvous": (1.086, 1.143, 0.023), "plicp": (0.698, 0.733, 0.015)}
PAPER_TABLE2 = {  # observation noise multiple -> (rendezvous MAE, PLICP MAE) per (t_x, t_y, theta)
    2: ((2.051, 2.200, 0.045), (1.496, 1.483, 0.028)),
    4: ((3.930, 4.285, 0.083), (3.482, 3.824, 0.070)),
    8: ((7.868, 8.235, 0.173), (7.706, 8.140, 0.169)),
}
PAPER_TABLE3 = {  # control noise multiple
    2: ((1.686, 1.914, 0.036), (1.476, 1.665, 0.029)),
    4: ((2.679, 2.748, 0.049), (2.416, 2.466, 0.044)),
    8: ((7.371, 7.300, 0.157), (7.283, 7.233, 0.156)),
}
PAPER_TABLE2_C = {2: (27.0, 32.5, 36.1), 4: (11.3, 10.7, 15.7), 8: (2.0, 1.1, 2.3)}  # improvement %, as printed
PAPER_TABLE3_C = {2: (12.4, 13.0, 18.4), 4: (9.7, 10.2, 11.0), 8: (1.2, 0.9, 0.7)}
PAPER_FIRST_UPDATE_STEP = 28  # "the same as the initial guess during the forefront 27 rendezvous steps"

# Method name -> alignment options (None = the rendezvous estimate alone).
METHODS: dict[str, dict[str, Any] | None] = {
    "rendezvous": None,
    "plicp": {"method": "point_to_line"},
    "point_to_point": {"method": "point_to_point"},
    "mahalanobis": {"method": "mahalanobis"},
    "ransac_plicp": {"method": "point_to_line", "ransac": True},
    "fused_plicp": {"method": "point_to_line", "fuse": True},
    "fused_mahalanobis": {"method": "mahalanobis", "fuse": True},
    "oracle": {"method": "point_to_point"},  # diagnostic: the simulator's true landmark identities as pairs
}
DEFAULT_SETTINGS = ("paper", "obs_x2", "obs_x4", "obs_x8", "ctrl_x2", "ctrl_x4", "ctrl_x8")
PARAMS = ("t_x", "t_y", "theta")
_SETTING = re.compile(r"^(paper|obs_x(\d+(?:\.\d+)?)|ctrl_x(\d+(?:\.\d+)?))$")


def setting_multipliers(name: str) -> tuple[float, float]:
    """(observation noise multiple, control noise multiple) of a setting: ``paper``, ``obs_xN``, ``ctrl_xN``."""
    m = _SETTING.match(name)
    if not m:
        raise ConfigError(f"unknown setting {name!r}: use paper, obs_xN or ctrl_xN (e.g. obs_x2, ctrl_x8)")
    if m.group(2):
        return float(m.group(2)), 1.0
    if m.group(3):
        return 1.0, float(m.group(3))
    return 1.0, 1.0


class StudyConfig(Config):
    """Settings of the Monte Carlo study (paper defaults)."""

    trials: int = field(200, "trials per setting (the paper: 200)", "trials", ge=1)
    seed: int = field(2012, "study seed: trial i uses numpy Generator seeded with (seed, i)", ge=0)
    world_seed: int = field(0, "seed of the fixed landmark layout (one world for all trials, as the paper)", ge=0)
    n_landmarks: int = field(60, "landmarks in the world (uniform over the paper's Fig. 2 extent)", "landmarks", ge=0)
    scenario: Scenario = field(
        "progressive",
        "routes: progressive (designed for the paper's progressive overlap, about 100 rendezvous steps) or "
        "crossing (the earlier 270 m routes)",
    )
    sigma_steer_deg: float = field(
        1.0,
        "base control noise std on the steer angle (the paper: pi/180 rad; Bailey's simulator default is 3 deg); "
        "the other base noises are the paper preset's (0.3 m/s, 0.1 m, 1 deg)",
        "deg",
        ge=0.0,
    )
    settings: tuple[str, ...] = field(
        DEFAULT_SETTINGS, "noise settings: paper (base noise), obs_xN (Table II), ctrl_xN (Table III)"
    )
    methods: tuple[str, ...] = field(tuple(METHODS), "alignment methods compared (rendezvous is always included)")
    rendezvous_rate_hz: float = field(1.6, "rendezvous frequency (the paper: 1.6 Hz)", "Hz", gt=0.0)
    rendezvous_mode: Literal["always", "sensor"] = field(
        "always",
        "always: a mutual measurement at every rendezvous step (the paper's assumption); sensor: only when each "
        "robot is inside the other's max range and field of view",
    )
    n_particles: int = field(100, "FastSLAM particles per robot (the paper: 100)", "particles", ge=1)
    max_time_s: float | None = field(None, "stop every run after this much simulated time (None = full routes)", "s")
    alignment: MapAlignmentConfig = field(
        MapAlignmentConfig(), "Table I options (a = max_iterations, b = max_distance_m, c = min_correspondences)"
    )
    store_steps: bool = field(True, "store every rendezvous step's estimates in the trial records (for Fig. 3)")
    decimals: int = field(5, "decimals kept for estimates in the trial records", ge=1, le=17)

    def derived(self) -> dict[str, Any]:
        return {"multipliers": {s: list(setting_multipliers(s)) for s in self.settings}}

    def checked(self) -> StudyConfig:
        for s in self.settings:
            setting_multipliers(s)
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ConfigError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
        if len(set(self.settings)) != len(self.settings):
            raise ConfigError(f"duplicate settings in {self.settings}")
        methods = tuple(dict.fromkeys(("rendezvous", *self.methods)))
        return self if methods == self.methods else self.replace(methods=methods)

    def fingerprint(self) -> str:
        """What the results depend on: everything except the number of trials and the list of settings."""
        doc = self.model_dump(mode="json", exclude={"trials", "settings"})
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------------------------- one trial


def _round(a: Any, decimals: int) -> Any:
    return np.round(np.asarray(a, dtype=float), decimals).tolist()


def run_trial(cfg: StudyConfig, setting: str, trial: int) -> dict[str, Any]:
    """One Monte Carlo trial: a JSON-able record (see module docstring). Never raises an IcpSlamError: a trial
    that cannot align (the robots never meet, empty maps) or fails on bad input is a record with ``aligned``
    False and a message."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        try:
            return _trial(cfg, setting, trial)
        except IcpSlamError as exc:
            return {"setting": setting, "trial": trial, "aligned": False, "message": f"{type(exc).__name__}: {exc}"}


def setting_configs(cfg: StudyConfig, setting: str) -> tuple[SimConfig, FastSLAMConfig]:
    """The simulator and filter configs of a setting: the ``paper`` preset with the study's base noise (steer:
    ``sigma_steer_deg``) multiplied as the setting says, and the study's number of particles."""
    obs_m, ctrl_m = setting_multipliers(setting)
    base, _ = preset("paper")
    return preset(
        "paper",
        {"sigma_range_m": base.sigma_range_m * obs_m, "sigma_bearing_deg": base.sigma_bearing_deg * obs_m,
         "sigma_speed_mps": base.sigma_speed_mps * ctrl_m, "sigma_steer_deg": cfg.sigma_steer_deg * ctrl_m},
        {"n_particles": cfg.n_particles},
    )  # fmt: skip


def _trial(cfg: StudyConfig, setting: str, trial: int) -> dict[str, Any]:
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
    assert la.true_poses is not None and lb.true_poses is not None
    K = min(la.n_steps, lb.n_steps)  # rendezvous only while both robots drive
    n_rdv = math.floor(K * dt * cfg.rendezvous_rate_hz + 1e-9)
    cand = np.array([round(k / cfg.rendezvous_rate_hz / dt) for k in range(1, n_rdv + 1)], dtype=np.intp)
    cand = cand[cand <= K]
    sigma_r, sigma_phi = sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad
    steps, meas, one_sided = [], [], 0
    for s in cand.tolist():
        pa, pb = la.true_poses[s], lb.true_poses[s]
        if cfg.rendezvous_mode == "sensor" and not mutually_visible(
            pa, pb, sim_cfg.max_range_m, math.radians(sim_cfg.fov_deg)
        ):
            seen_ab = mutually_visible(pa, pb, sim_cfg.max_range_m, 2 * math.pi)
            one_sided += int(seen_ab)
            continue
        steps.append(s)
        meas.append(simulate_measurement(pa, pb, sigma_r, sigma_phi, meas_rng, float(s * dt)))
    t_sim = time.perf_counter() - t_start
    truth = se2.relative_pose(la.start_pose, lb.start_pose)
    base = {
        "setting": setting,
        "trial": trial,
        "seed": [cfg.seed, trial],
        "truth": truth.tolist(),
        "n_candidate_steps": int(cand.size),
        "n_unpaired_sightings": one_sided,
    }
    if not steps:
        why = "the robots never observed each other" if cfg.rendezvous_mode == "sensor" else "no rendezvous step"
        return {**base, "aligned": False, "message": f"{why} ({cand.size} candidate steps)", "n_steps": 0}
    motion = bicycle_model(sim_cfg, fs_cfg.noise_inflation)
    method_cfgs: dict[str, MapAlignmentConfig | None] = {}
    for m in cfg.methods:
        opts = METHODS[m]
        method_cfgs[m] = None if opts is None else cfg.alignment.replace(**opts)
    # The fused methods need the particles at every rendezvous (the calibrated joint covariance).
    calibrate = any(mc is not None and mc.fuse for mc in method_cfgs.values())
    t0 = time.perf_counter()
    runs = [
        run_fastslam(
            lg, fs_cfg, motion, sigma_r, sigma_phi, r, query_steps=steps, record_path=False,
            query_extra=ParticleSample.of if calibrate else None,
        )
        for lg, r in ((la, fs_rng_a), (lb, fs_rng_b))
    ]  # fmt: skip
    t_filter = time.perf_counter() - t0
    xs: dict[str, list[FloatArray]] = {m: [] for m in cfg.methods}
    covs: dict[str, list[FloatArray | None]] = {m: [] for m in cfg.methods}
    upd: dict[str, list[bool]] = {m: [] for m in cfg.methods}
    map_cal_covs: dict[str, list[FloatArray | None]] = {m: [] for m, mc in method_cfgs.items() if mc and mc.fuse}
    map_cal_xs: dict[str, list[FloatArray]] = {m: [] for m in map_cal_covs}
    n_corr: list[int] = []
    n_common: list[int] = []
    t0 = time.perf_counter()
    for i in range(len(steps)):
        ea, eb = runs[0].queries[i], runs[1].queries[i]
        assert ea.map is not None and eb.map is not None
        prior = rendezvous_transform(ea.pose, eb.pose, meas[i], ea.pose_cov, eb.pose_cov)
        n_common.append(int(np.intersect1d(ea.map.ids, eb.map.ids).size))
        done: dict[MapAlignmentConfig, MapAlignment] = {}  # one alignment per update step, shared by its fusion
        for m, mc in method_cfgs.items():
            if mc is None:
                est, updated = prior, False
            elif m == "oracle":
                x = _oracle(ea.map, eb.map, prior.x, cfg.alignment.min_correspondences)
                est, updated = AlignmentEstimate(x), not np.array_equal(x, prior.x)
            else:
                plain = mc.replace(fuse=False)
                if plain not in done:
                    done[plain] = align_maps(ea.map, eb.map, prior, plain, rng=ransac_rng)
                res = done[plain]
                est, updated = res.estimate, res.updated
                if m == "plicp":
                    n_corr.append(res.n_correspondences)
                if mc.fuse:
                    est = map_cal = prior
                    if updated:
                        C = joint_covariance(prior, meas[i], ea.pose, eb.pose, ea.map, eb.map, res, ea.extra, eb.extra)
                        est, map_cal = calibrated_fusion(prior, res, C)
                    map_cal_xs[m].append(map_cal.x)
                    map_cal_covs[m].append(map_cal.cov if updated else None)
            xs[m].append(est.x)
            covs[m].append(est.cov)
            upd[m].append(updated)
    t_align = time.perf_counter() - t0

    def errors(X: list[FloatArray]) -> FloatArray:
        err = np.array(X) - truth
        err[:, 2] = se2.wrap_angle(err[:, 2])
        return err

    def nees_list(err: FloatArray, cs: list[FloatArray | None]) -> list[float | None]:
        v = [nees(e, c) for e, c in zip(err, cs, strict=True)]
        return [None if not math.isfinite(x) else round(x, 4) for x in v]

    methods_out: dict[str, Any] = {}
    for m in cfg.methods:
        err = errors(xs[m])
        first = next((k + 1 for k, u in enumerate(upd[m]) if u), None)
        ns = nees_list(err, covs[m])
        entry: dict[str, Any] = {
            "final_error": _round(err[-1], cfg.decimals),
            "mean_abs_error": _round(np.abs(err).mean(axis=0), cfg.decimals),
            "first_update_step": first,
            "n_updated": int(sum(upd[m])),
            "nees_final": ns[-1],
        }
        if m in map_cal_covs:
            entry["nees_final_map_calibrated"] = nees_list(errors(map_cal_xs[m]), map_cal_covs[m])[-1]
        if cfg.store_steps:
            entry["error"] = _round(err, cfg.decimals)
            entry["updated"] = [int(u) for u in upd[m]]
            entry["nees"] = ns
        methods_out[m] = entry
    rec = {
        **base,
        "aligned": True,
        "message": "",
        "n_steps": len(steps),
        "t_s": _round(np.array(steps) * dt, 4),
        "n_common_landmarks": n_common,
        "n_correspondences_plicp": n_corr,
        "map_sizes": [len(runs[0].final.map), len(runs[1].final.map)],
        "methods": methods_out,
        "time_sim_s": t_sim,
        "time_filter_s": t_filter,
        "time_align_s": t_align,
        "time_total_s": time.perf_counter() - t_start,
    }
    return rec


def _oracle(map_a: LocalMap, map_b: LocalMap, prior: FloatArray, c: int) -> FloatArray:
    """Point-to-point alignment on the landmarks both maps hold by true identity (more than c of them), else
    the prior: the best a map alignment can do with these maps, whatever finds its correspondences."""
    _, ia, ib = np.intersect1d(map_a.ids, map_b.ids, return_indices=True)
    if ia.size <= c:
        return prior
    return se2.to_xytheta(rigid_align(map_b.means[ib], map_a.means[ia]))


# ----------------------------------------------------------------------------------------------- the study

TIMING_KEYS = ("time_sim_s", "time_filter_s", "time_align_s", "time_total_s")


def read_records(path: Path) -> list[dict[str, Any]]:
    """Trial records of a JSON-lines file; a partial last line (an interrupted write) is ignored."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict) and "setting" in rec and "trial" in rec:
            out.append(rec)
    return out


def _repair_tail(path: Path) -> None:
    """Cut a partial last line (no newline) so the next append starts on a fresh line."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        fh.seek(-1, os.SEEK_END)
        if fh.read(1) == b"\n":
            return
        data = path.read_bytes()
        cut = data.rfind(b"\n") + 1
        fh.truncate(cut)


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did: the records of the requested trials (sorted), how many were computed now."""

    records: list[dict[str, Any]]
    computed: int
    resumed: int
    wall_time_s: float
    workers: int | str


def _check_state(out: Path, cfg: StudyConfig) -> None:
    state = out / "study.json"
    fp = cfg.fingerprint()
    if state.is_file():
        try:
            old = json.loads(state.read_text()).get("fingerprint")
        except (json.JSONDecodeError, AttributeError):
            old = None
        if old is not None and old != fp:
            raise ConfigError(
                f"{out}: holds trials of a study with other settings (fingerprint {old}, now {fp}); "
                "use another --out or --restart to discard them"
            )
    from icpslam.outputs import write_text

    write_text(state, json.dumps({"fingerprint": fp, "config": cfg.model_dump(mode="json")}, indent=2) + "\n")


def run_study(
    cfg: StudyConfig,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    restart: bool = False,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> StudyRun:
    """Run every (setting, trial) not yet in ``out/trials.jsonl`` and return all requested records.

    ``scheduler`` = a Dask scheduler address (``tcp://host:8786``) uses that cluster; otherwise a ``LocalCluster``
    of ``workers`` single-threaded worker processes is started; ``workers=0`` runs in this process, no Dask.
    Records are appended (and fsynced) as trials finish, so an interrupted study resumes where it stopped."""
    cfg = cfg.checked()
    if workers < 0:
        raise ConfigError(f"workers must be >= 0, got {workers}")
    say = log or (lambda _line: None)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "trials.jsonl"
    if restart:
        path.unlink(missing_ok=True)
        (folder / "study.json").unlink(missing_ok=True)
    _check_state(folder, cfg)
    _repair_tail(path)
    wanted = {(s, i) for s in cfg.settings for i in range(cfg.trials)}
    done = {(r["setting"], int(r["trial"])) for r in read_records(path) if not r.get("retry")}
    pending = sorted(wanted - done, key=lambda k: (k[1], cfg.settings.index(k[0])))
    total = len(wanted)
    resumed = len(wanted & done)
    say(f"study {cfg.fingerprint()}: {total} trials wanted, {resumed} already in {path}, {len(pending)} to run")
    t0 = time.perf_counter()
    finished = resumed
    if progress is not None:
        progress(finished, total)
    used: int | str = "in-process"
    with open(path, "a") as fh:

        def store(rec: dict[str, Any]) -> None:
            nonlocal finished
            fh.write(json.dumps(rec, allow_nan=False) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            finished += 1
            if progress is not None:
                progress(finished, total)

        if pending and scheduler is None and workers == 0:
            for s, i in pending:
                store(_safe_trial(cfg, s, i))
        elif pending:
            used = _run_dask(cfg, pending, store, scheduler, workers, say)
    records = [r for r in read_records(path) if (r["setting"], int(r["trial"])) in wanted and not r.get("retry")]
    uniq: dict[tuple[str, int], dict[str, Any]] = {}
    for r in records:
        uniq.setdefault((r["setting"], int(r["trial"])), r)
    ordered = [uniq[k] for k in sorted(uniq, key=lambda k: (cfg.settings.index(k[0]), k[1]))]
    return StudyRun(ordered, len(pending), resumed, time.perf_counter() - t0, used)


def _safe_trial(cfg: StudyConfig, setting: str, trial: int) -> dict[str, Any]:
    """A trial whose unexpected failure (a bug, not bad input) becomes a record marked for a retry."""
    try:
        return run_trial(cfg, setting, trial)
    except Exception as exc:
        return {
            "setting": setting,
            "trial": trial,
            "aligned": False,
            "retry": True,
            "message": f"unexpected {type(exc).__name__}: {exc}",
        }


def _run_dask(
    cfg: StudyConfig,
    pending: Sequence[tuple[str, int]],
    store: Callable[[dict[str, Any]], None],
    scheduler: str | None,
    workers: int,
    say: Callable[[str], None],
) -> int | str:
    from icpslam.experiments.dask_executor import run_tasks

    fp = cfg.fingerprint()
    tasks = [(f"icpslam-trial-{fp}-{s}-{i}", (cfg, s, i)) for s, i in pending]
    return run_tasks(_safe_trial, tasks, lambda _key, rec: store(rec), scheduler=scheduler, workers=max(1, workers),
                     log=say)  # fmt: skip


# ----------------------------------------------------------------------------------------------- summaries


@dataclass(frozen=True)
class MethodSummary:
    setting: str
    method: str
    n_trials: int
    mae_final: tuple[float, float, float]
    mae_all_steps: tuple[float, float, float]
    first_update_step_median: float | None
    updated_fraction: float  # of all rendezvous steps
    nees_final_median: float | None = None  # e^T C^-1 e at the end; calibrated: median 2.37, mean 3
    nees_final_mean: float | None = None
    nees_map_calibrated_median: float | None = None  # fused methods: the map alignment's calibrated covariance


MC_FUSION = "fused_mc_plicp"  # PLICP and rendezvous fused with a joint covariance from other trials (diagnostic)


def _stat(values: Iterable[Any], fn: Callable[[FloatArray], Any]) -> float | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    return float(fn(v)) if v.size else None


def _mc_fusion(rs: list[dict[str, Any]], setting: str) -> MethodSummary | None:
    """The rendezvous and PLICP estimates fused with their joint error covariance estimated over the other
    trials (2-fold cross-validation, per rendezvous step): what a perfectly calibrated fixed fusion gives."""
    rs = [r for r in rs if "rendezvous" in r["methods"] and "plicp" in r["methods"]]
    if len(rs) < 16:
        return None
    fin = cross_validated_fusion(
        np.array([r["methods"]["rendezvous"]["final_error"] for r in rs]),
        np.array([r["methods"]["plicp"]["final_error"] for r in rs]),
    )
    ok = np.all(np.isfinite(fin), axis=1)
    allst = np.full(3, np.nan)
    if all("error" in r["methods"]["plicp"] for r in rs):
        S = max(r["n_steps"] for r in rs)
        tot, cnt = np.zeros(3), 0
        for k in range(S):
            have = [r for r in rs if r["n_steps"] > k]
            if len(have) < 16:
                continue
            e = cross_validated_fusion(
                np.array([r["methods"]["rendezvous"]["error"][k] for r in have]),
                np.array([r["methods"]["plicp"]["error"][k] for r in have]),
            )
            e = e[np.all(np.isfinite(e), axis=1)]
            tot += np.abs(e).sum(axis=0)
            cnt += e.shape[0]
        if cnt:
            allst = tot / cnt
    f = np.abs(fin[ok]).mean(axis=0)
    return MethodSummary(
        setting, MC_FUSION, int(ok.sum()), (float(f[0]), float(f[1]), float(f[2])),
        (float(allst[0]), float(allst[1]), float(allst[2])), None, float("nan"),
    )  # fmt: skip


def summarize(records: Iterable[dict[str, Any]], cfg: StudyConfig) -> dict[tuple[str, str], MethodSummary]:
    """MAE per (setting, method) over the aligned trials."""
    out: dict[tuple[str, str], MethodSummary] = {}
    recs = [r for r in records if r.get("aligned")]
    for s in cfg.settings:
        rs = [r for r in recs if r["setting"] == s]
        for m in cfg.methods:
            ms = [r["methods"][m] for r in rs if m in r.get("methods", {})]
            if not ms:
                continue
            fin = np.abs(np.array([e["final_error"] for e in ms])).mean(axis=0)
            n_steps = np.array([r["n_steps"] for r in rs if m in r["methods"]], dtype=float)
            mean_abs = np.array([e["mean_abs_error"] for e in ms])
            allst = (mean_abs * n_steps[:, None]).sum(axis=0) / n_steps.sum()
            firsts = [e["first_update_step"] for e in ms if e["first_update_step"] is not None]
            out[(s, m)] = MethodSummary(
                s,
                m,
                len(ms),
                (float(fin[0]), float(fin[1]), float(fin[2])),
                (float(allst[0]), float(allst[1]), float(allst[2])),
                float(np.median(firsts)) if firsts else None,
                float(sum(e["n_updated"] for e in ms) / n_steps.sum()),
                _stat((e.get("nees_final") for e in ms), np.median),
                _stat((e.get("nees_final") for e in ms), np.mean),
                _stat((e.get("nees_final_map_calibrated") for e in ms), np.median),
            )
        mc = _mc_fusion(rs, s)
        if mc is not None:
            out[(s, MC_FUSION)] = mc
    return out


def step_std(records: Iterable[dict[str, Any]], setting: str, method: str) -> tuple[FloatArray, FloatArray]:
    """Fig. 3: the standard deviation over trials of each alignment parameter's error at rendezvous step k
    (1-based; a step counts the trials that reached it). Returns (steps (S,), std (S, 3))."""
    errs = [
        np.asarray(r["methods"][method]["error"], dtype=float)
        for r in records
        if r.get("aligned") and r["setting"] == setting and "error" in r["methods"].get(method, {})
    ]
    if not errs:
        return np.zeros(0), np.zeros((0, 3))
    S = max(e.shape[0] for e in errs)
    std = np.full((S, 3), np.nan)
    for k in range(S):
        v = np.array([e[k] for e in errs if e.shape[0] > k])
        if v.shape[0] >= 2:
            std[k] = v.std(axis=0, ddof=1)
    return np.arange(1, S + 1, dtype=float), std


def unaligned(records: Iterable[dict[str, Any]]) -> list[tuple[str, int, str]]:
    return [(r["setting"], int(r["trial"]), str(r.get("message", ""))) for r in records if not r.get("aligned")]


def metrics(records: Sequence[dict[str, Any]], cfg: StudyConfig) -> dict[str, Any]:
    """Flat metrics: ``mae_rendezvous`` / ``mae_plicp`` (the ``paper`` setting, final estimates, [t_x_m, t_y_m,
    theta_rad]) and ``<setting>_mae_<method>``, ``<setting>_mae_all_steps_<method>`` for every configuration."""
    summ = summarize(records, cfg)
    out: dict[str, Any] = {}
    for (s, m), v in summ.items():
        out[f"{s}_mae_{m}"] = [round(x, 6) for x in v.mae_final]
        if all(math.isfinite(x) for x in v.mae_all_steps):
            out[f"{s}_mae_all_steps_{m}"] = [round(x, 6) for x in v.mae_all_steps]
        if m == MC_FUSION:
            continue
        out[f"{s}_first_update_step_median_{m}"] = v.first_update_step_median
        out[f"{s}_updated_step_fraction_{m}"] = v.updated_fraction
        out[f"{s}_nees_final_median_{m}"] = v.nees_final_median
        if v.nees_map_calibrated_median is not None:
            out[f"{s}_nees_final_median_{m}_map_calibrated"] = v.nees_map_calibrated_median
    for s in cfg.settings:
        rs = [r for r in records if r["setting"] == s]
        out[f"{s}_trials"] = len(rs)
        out[f"{s}_trials_without_alignment"] = sum(not r.get("aligned") for r in rs)
    base = "paper" if "paper" in cfg.settings else cfg.settings[0]
    for m in ("rendezvous", "plicp"):
        if (base, m) in summ:
            out[f"mae_{m}"] = [round(x, 6) for x in summ[(base, m)].mae_final]
    out["mae_setting"] = base
    times = [r["time_total_s"] for r in records if "time_total_s" in r]
    if times:
        out["trial_time_median_s"] = float(np.median(times))
    return out


def _fmt(v: float, unit: str) -> str:
    return f"{v:.3f}" if unit == "m" else f"{v:.4f}"


def tables_markdown(records: Sequence[dict[str, Any]], cfg: StudyConfig) -> str:
    """The MAE table, Tables II and III laid out as the paper's with its numbers beside ours, and the variants."""
    summ = summarize(records, cfg)
    lines: list[str] = []
    base = "paper" if "paper" in cfg.settings else cfg.settings[0]
    n = summ[(base, "rendezvous")].n_trials if (base, "rendezvous") in summ else 0
    lines += [
        f"### MAE of the alignment, setting `{base}` ({n} trials; final estimate of each trial, and over every "
        "rendezvous step)",
        "",
        "| method | t_x (m) | t_y (m) | theta (rad) | all steps: t_x | t_y | theta | first update step (median) "
        "| NEES final (median; 2.37 if calibrated) | paper |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    listed = [*cfg.methods, MC_FUSION]
    for m in listed:
        if (base, m) not in summ:
            continue
        v = summ[(base, m)]
        nees_cell = "-" if v.nees_final_median is None else f"{v.nees_final_median:.3g}"
        if v.nees_map_calibrated_median is not None:
            nees_cell += f" (map alone {v.nees_map_calibrated_median:.3g})"
        paper = ", ".join(f"{x:g}" for x in PAPER_MAE[m]) if m in PAPER_MAE and base == "paper" else ""
        fu = "-" if v.first_update_step_median is None else f"{v.first_update_step_median:g}"
        if m == "plicp" and base == "paper":
            fu += f" (paper {PAPER_FIRST_UPDATE_STEP})"
        lines.append(
            f"| {m} | {v.mae_final[0]:.3f} | {v.mae_final[1]:.3f} | {v.mae_final[2]:.4f} | {v.mae_all_steps[0]:.3f} "
            f"| {v.mae_all_steps[1]:.3f} | {v.mae_all_steps[2]:.4f} | {fu} | {nees_cell} | {paper} |"
        )
    for title, kind, paper_tab, paper_imp in (
        ("Table II: observation noise multiplied (control noise fixed)", "obs", PAPER_TABLE2, PAPER_TABLE2_C),
        ("Table III: control noise multiplied (observation noise fixed)", "ctrl", PAPER_TABLE3, PAPER_TABLE3_C),
    ):
        mults = [k for k in (2, 4, 8) if f"{kind}_x{k}" in cfg.settings]
        if not mults:
            continue
        head = "| parameter | row | " + " | ".join(f"x{k}" for k in mults) + " |"
        rule = "|---|---|" + "---|" * len(mults)
        for variants in (False, True):
            methods = [m for m in listed if (m not in ("rendezvous", "plicp")) == variants]
            if variants:
                methods = ["rendezvous", *methods]
            if len(methods) < 2:
                continue
            what = "our variants, same trials" if variants else "ours (paper)"
            lines += ["", f"### {title}: {what}", "", head, rule]
            for p, (pname, unit) in enumerate((("t_x", "m"), ("t_y", "m"), ("theta", "rad"))):
                for m in methods:
                    row_a = m == "rendezvous"
                    cells, imp = [], []
                    for k in mults:
                        a = summ.get((f"{kind}_x{k}", "rendezvous"))
                        b = summ.get((f"{kind}_x{k}", m))
                        if a is None or b is None:
                            cells.append("-")
                            imp.append("-")
                            continue
                        ours = b.mae_final[p]
                        ref = ""
                        if not variants:
                            ref = f" ({_fmt(paper_tab[k][0 if row_a else 1][p], unit)})"
                        cells.append(f"{_fmt(ours, unit)}{ref}")
                        ra = a.mae_final[p]
                        c = 100.0 * (ra - ours) / ra if ra > 0 else float("nan")
                        imp.append(f"{c:.1f}" + ("" if variants else f" ({paper_imp[k][p]:.1f})"))
                    label = "a (rendezvous)" if row_a else f"b ({m})"
                    lines.append(f"| {pname} ({unit}) | {label} | " + " | ".join(cells) + " |")
                    if not row_a:
                        lines.append(f"| {pname} | c % ({m}) | " + " | ".join(imp) + " |")
    bad = unaligned(records)
    lines += ["", f"Trials without alignment: {len(bad)}"]
    for s, i, msg in bad[:20]:
        lines.append(f"- {s} trial {i}: {msg}")
    return "\n".join(lines) + "\n"


def fig3_csv(records: Sequence[dict[str, Any]], cfg: StudyConfig, setting: str = "paper") -> str:
    cols = []
    rows = None
    header = ["step"]
    for m in cfg.methods:
        k, std = step_std(records, setting, m)
        if k.size == 0:
            continue
        rows = k
        cols.append(std)
        header += [f"{m}_std_{p}" for p in PARAMS]
    if rows is None:
        return ",".join(header) + "\n"
    S = min(c.shape[0] for c in cols)
    out = [",".join(header)]
    for i in range(S):
        vals = [f"{rows[i]:g}"] + [f"{c[i, j]:.6g}" for c in cols for j in range(3)]
        out.append(",".join(vals))
    return "\n".join(out) + "\n"


def plot_fig3(records: Sequence[dict[str, Any]], cfg: StudyConfig, path: Path, setting: str = "paper") -> None:
    """Fig. 3: std of each alignment parameter per rendezvous step, rendezvous only and with PLICP (and the
    variants, thin lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icpslam.outputs import write_with

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    labels = (r"$\sigma(t_x)$ (m)", r"$\sigma(t_y)$ (m)", r"$\sigma(t_\theta)$ (rad)")
    style = {"rendezvous": ("k", 1.8, "inter-robot observation"), "plicp": ("tab:blue", 1.8, "PLICP updating")}
    for m in cfg.methods:
        k, std = step_std(records, setting, m)
        if k.size == 0:
            continue
        color, lw, label = style.get(m, (None, 0.8, m))
        for j, ax in enumerate(axes):
            ax.plot(k, std[:, j], color=color, lw=lw, label=label, alpha=1.0 if m in style else 0.7)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("rendezvous step")
    axes[0].legend(fontsize=7, ncol=2)
    n = sum(1 for r in records if r.get("aligned") and r["setting"] == setting)
    fig.suptitle(f"Standard deviation of the alignment parameters per rendezvous step ({setting}, {n} trials)")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, dpi=120))
    plt.close(fig)


def plot_routes(cfg: StudyConfig, path: Path) -> None:
    """The world and both robots' true routes (Fig. 2), the robots' positions at the paper's first update step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from icpslam.outputs import write_with
    from icpslam.sim.landmarks import drive

    sim_cfg, _ = setting_configs(cfg, "paper")
    world, vehicles = scenario(cfg.scenario, np.random.default_rng(cfg.world_seed), n_landmarks=cfg.n_landmarks)
    fig, ax = plt.subplots(figsize=(6.5, 5.0))
    ax.plot(world.landmarks[:, 0], world.landmarks[:, 1], "k*", ms=6, label="landmarks")
    k = round(PAPER_FIRST_UPDATE_STEP / cfg.rendezvous_rate_hz / sim_cfg.dt_control_s)
    for v, color in zip(vehicles, ("tab:blue", "tab:red"), strict=False):
        P, _, _ = drive(v.waypoints, sim_cfg, v.start_pose)
        ax.plot(P[:, 0], P[:, 1], color=color, lw=1.4, label=v.name)
        ax.plot(*v.start_pose[:2], "^", color=color, ms=9)
        if k < P.shape[0]:
            ax.plot(P[k, 0], P[k, 1], "o", color=color, mfc="none", ms=9)
    ax.set_title(f"scenario {cfg.scenario}: starts (triangles), rendezvous step {PAPER_FIRST_UPDATE_STEP} (circles)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)


def check_records(records: Sequence[dict[str, Any]]) -> None:
    """Raise :class:`InputError` if the records are not a study's (used when summarising a results file)."""
    for r in records:
        if "setting" not in r or "trial" not in r:
            raise InputError("not a multi-robot study trial record: missing setting / trial")


def strip_timing(rec: dict[str, Any]) -> dict[str, Any]:
    """A record without its wall-time fields (to compare results of two runs)."""
    return {k: v for k, v in rec.items() if k not in TIMING_KEYS}


# ----------------------------------------------------------------------------------------------- products


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``KEY=VALUE`` strings (values parsed as YAML; ``alignment.NAME`` for the Table I options) -> a dict."""
    import yaml

    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        value = yaml.safe_load(raw)
        if key.startswith("alignment."):
            out.setdefault("alignment", {})[key.split(".", 1)[1]] = value
        else:
            out[key] = value
    return out


def study_config(**values: Any) -> StudyConfig:
    """A checked :class:`StudyConfig` (nested ``alignment`` given as a dict of fields)."""
    al = values.pop("alignment", None)
    if isinstance(al, dict):
        values["alignment"] = MapAlignmentConfig.create(**al)
    return StudyConfig.create(**values).checked()


def write_products(run: StudyRun, cfg: StudyConfig, out: str | Path, plots: bool = True) -> dict[str, Any]:
    """config.yaml, metrics.json, tables.md, fig3.csv (and fig3.png) of a study; returns the metrics."""
    from icpslam.outputs import RunDir, write_text

    rd = RunDir(out)
    rd.save_config(cfg, extra={"results": "trials.jsonl", "fingerprint": cfg.fingerprint()})
    m = metrics(run.records, cfg)
    m["wall_time_s"] = run.wall_time_s
    m["trials_computed_now"] = run.computed
    m["trials_resumed"] = run.resumed
    rd.save_metrics(m)
    write_text(rd.file("tables.md"), tables_markdown(run.records, cfg))
    base = "paper" if "paper" in cfg.settings else cfg.settings[0]
    write_text(rd.file("fig3.csv"), fig3_csv(run.records, cfg, base))
    if plots and cfg.store_steps:
        plot_fig3(run.records, cfg, rd.file("fig3.png"), base)
    if plots:
        plot_routes(cfg, rd.file("routes.png"))
    rd.log(f"study {cfg.fingerprint()}: {len(run.records)} trial records, {run.computed} computed now, "
           f"{run.resumed} resumed, workers {run.workers}, wall {run.wall_time_s:.1f} s")  # fmt: skip
    for s, i, msg in unaligned(run.records):
        rd.log(f"no alignment: {s} trial {i}: {msg}")
    rd.save_log()
    return m
