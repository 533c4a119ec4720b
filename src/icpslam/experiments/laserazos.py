"""The laserazos displaced-copy benchmark (Censi, ICRA 2008; Minguez et al., MbICP, T-RO 2006) beside CSM.

Each of the 778 SICK scans of laserazosSM3 is matched against a noisy copy of itself (range noise 1 cm) started
from a random displacement (``first_guess``); the true pose is the identity. A match succeeds when its error is
below 1 cm and 0.1 deg. We run point-to-point ICP and PLICP (``ordered_target``: the second point of each segment
is a neighbouring beam, as in CSM) and report success rate, mean iterations and median milliseconds per match
beside the figures that CSM, the reference C implementation, measured on the same pairs (shared/data/README.md).

CSM's restart heuristic is reproduced here around :func:`register`: when the mean residual of the solution is
above a threshold, the match is run again from six perturbations of the solution (+-dt in x and y, +-dtheta) and
the result with the smallest residual is kept; its time and iterations count towards the match.
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from icpslam.config import Config, field
from icpslam.data import data_path
from icpslam.datasets.laserazos import PairSet, read_laserazos_pairs
from icpslam.geometry import se2
from icpslam.outputs import markdown_table
from icpslam.registration import Registration, RegistrationConfig, Status, register
from icpslam.runs.folder import RunFolder

PairSetName = Literal["xy0.1_th5", "xy0.3_th15"]
PAIR_FILES: dict[str, str] = {
    "xy0.1_th5": "pairs_xy0.1_th5_seed1.jsonl.bz2",
    "xy0.3_th15": "pairs_xy0.3_th15_seed1.jsonl.bz2",
}
METHODS = ("point_to_point", "point_to_line")

# CSM on these exact pairs, on this kind of 2-core machine (shared/data/README.md):
# (median ms, mean iterations, success %).
CSM_REFERENCE: dict[tuple[str, str], tuple[float, float, float]] = {
    ("xy0.1_th5", "point_to_line"): (0.97, 9.9, 97.3),
    ("xy0.1_th5", "point_to_point"): (3.05, 33.9, 94.5),
    ("xy0.3_th15", "point_to_line"): (1.32, 14.6, 90.7),
    ("xy0.3_th15", "point_to_point"): (4.39, 50.1, 85.6),
}


def _registration(method: str) -> RegistrationConfig:
    """The settings used on laserazos, as chosen by :func:`tune` on xy0.1_th5 (docs/registration-results.md).

    * stopping tolerances 1e-4 m / 1e-4 rad: CSM's epsilon_xy / epsilon_theta, so iteration counts compare;
    * trimming, duplicate rejection and the correspondence distance stay at our defaults (keep all pairs, no
      rejection, 1 m): sens is a copy of ref with the same valid rays, so there are no outliers to cut, and
      trimming the worst 15 % (CSM's outliers_maxPerc 0.85) lowers the success rate (PLICP 99.6 -> 98.2 %,
      point-to-point with restarts 97.8 -> 69.8 % on xy0.1_th5); the distance made no difference from 0.3 to 2 m.
    """
    return RegistrationConfig(
        method=method,
        ordered_target=method == "point_to_line",
        translation_tolerance=1e-4,
        rotation_tolerance=1e-4,
        max_iterations=100,
        covariance="none",
    )


class LaserazosConfig(Config):
    """Settings of the laserazos study."""

    pair_sets: tuple[PairSetName, ...] = field(("xy0.1_th5", "xy0.3_th15"), "Pair files to run")
    methods: tuple[Literal["point_to_point", "point_to_line"], ...] = field(METHODS, "ICP variants compared")
    every: int = field(1, "Use every n-th pair (1 = all 778)", "pairs", ge=1)
    repeats: int = field(
        1, "Runs of each match; the fastest is the time reported (other processes may share the machine)", "runs", ge=1,
        le=1000,
    )  # fmt: skip
    success_translation: float = field(0.01, "A match succeeds when its translation error is below this", "m", gt=0)
    success_rotation_deg: float = field(0.1, "... and its rotation error below this", "deg", gt=0)
    restart_methods: tuple[Literal["point_to_point", "point_to_line"], ...] = field(
        ("point_to_point",),
        "Methods run with CSM's restart heuristic (rerun from 6 perturbations when the residual is high); chosen by "
        "tune(): it lifts point-to-point from 90.2 to 97.8 % on xy0.1_th5 and does nothing for PLICP (99.6 %)",
    )
    restart_threshold: float = field(
        0.0125,
        "Restart when the inlier RMS residual exceeds this; CSM restarts above a mean |residual| of 0.01 m, which is "
        "0.0125 m RMS for Gaussian residuals (mean |e| = sqrt(2 / pi) RMS)",
        "m",
        gt=0,
    )
    restart_dt: float = field(0.01, "Restart perturbation in x and y (CSM restart_dt)", "m", gt=0)
    restart_dtheta_deg: float = field(1.5, "Restart perturbation in theta (CSM restart_dtheta)", "deg", gt=0)
    point_to_point: RegistrationConfig = field(_registration("point_to_point"), "Point-to-point ICP settings")
    point_to_line: RegistrationConfig = field(_registration("point_to_line"), "PLICP settings")


@dataclass(frozen=True)
class MatchRecord:
    """One match of one pair: errors against the true pose, effort, and how it ended."""

    pair_set: str
    method: str
    pair_id: int
    translation_error_m: float
    rotation_error_deg: float
    iterations: int
    ms: float
    status: str
    restarted: bool

    def success(self, cfg: LaserazosConfig) -> bool:
        return self.translation_error_m < cfg.success_translation and self.rotation_error_deg < cfg.success_rotation_deg


@dataclass(frozen=True)
class Summary:
    pair_set: str
    method: str
    n_pairs: int
    success_pct: float
    mean_iterations: float
    median_ms: float
    median_translation_error_m: float
    median_rotation_error_deg: float
    restarted_pct: float


def pair_file(name: str) -> Path:
    return data_path("laser2d", "laserazos", PAIR_FILES[name])


def register_with_restarts(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray,
    reg: RegistrationConfig,
    cfg: LaserazosConfig,
    restarts: bool = True,
) -> tuple[Registration, int, bool]:
    """CSM's restart rule around :func:`register`: (best result, total iterations, whether it restarted)."""
    res = register(source, target, init=init, config=reg)
    iterations = res.iterations
    if not restarts or (res.status is Status.CONVERGED and res.inlier_rmse <= cfg.restart_threshold):
        return res, iterations, False
    dt, dth = cfg.restart_dt, math.radians(cfg.restart_dtheta_deg)
    base = se2.to_xytheta(res.T_target_source)
    best = res
    for d in ((dt, 0, 0), (-dt, 0, 0), (0, dt, 0), (0, -dt, 0), (0, 0, dth), (0, 0, -dth)):
        alt = register(source, target, init=se2.from_xytheta(base + np.array(d)), config=reg)
        iterations += alt.iterations
        if _score(alt) < _score(best):
            best = alt
    return best, iterations, True


def _score(res: Registration) -> float:
    """Lower is better: the RMS residual of a converged match; anything that did not converge ranks last."""
    if not math.isfinite(res.inlier_rmse):
        return math.inf
    return res.inlier_rmse + (0.0 if res.status is Status.CONVERGED else 1e6)


def run_pairs(
    pairs: PairSet, method: str, reg: RegistrationConfig, cfg: LaserazosConfig, restarts: bool | None = None
) -> list[MatchRecord]:
    """Match sens onto ref from first_guess for every ``cfg.every``-th pair (restarts: as ``cfg`` says unless
    given)."""
    use_restarts = method in cfg.restart_methods if restarts is None else restarts
    out = []
    for p in pairs.pairs[:: cfg.every]:
        src, tgt = p.sens_points(), p.ref_points()
        ms = math.inf
        for _ in range(cfg.repeats):  # deterministic: every run gives the same result
            t0 = time.perf_counter()
            res, iterations, restarted = register_with_restarts(src, tgt, p.T_ref_sens_guess, reg, cfg, use_restarts)
            ms = min(ms, (time.perf_counter() - t0) * 1e3)
        err = se2.to_xytheta(se2.inverse(p.T_ref_sens_true) @ res.T_target_source)
        out.append(
            MatchRecord(
                pair_set=pairs.name.removesuffix("_seed1"),
                method=method,
                pair_id=p.id,
                translation_error_m=float(np.hypot(err[0], err[1])),
                rotation_error_deg=float(abs(np.degrees(err[2]))),
                iterations=iterations,
                ms=ms,
                status=res.status.value,
                restarted=restarted,
            )
        )
    return out


def summarize(records: Sequence[MatchRecord], cfg: LaserazosConfig) -> Summary:
    r = records[0]
    return Summary(
        pair_set=r.pair_set,
        method=r.method,
        n_pairs=len(records),
        success_pct=100.0 * float(np.mean([x.success(cfg) for x in records])),
        mean_iterations=float(np.mean([x.iterations for x in records])),
        median_ms=float(np.median([x.ms for x in records])),
        median_translation_error_m=float(np.median([x.translation_error_m for x in records])),
        median_rotation_error_deg=float(np.median([x.rotation_error_deg for x in records])),
        restarted_pct=100.0 * float(np.mean([x.restarted for x in records])),
    )


def run_laserazos(cfg: LaserazosConfig, log: list[str] | None = None) -> tuple[list[Summary], list[MatchRecord]]:
    """Every (pair set, method) of ``cfg``: summaries and per-match records."""
    summaries: list[Summary] = []
    records: list[MatchRecord] = []
    for name in cfg.pair_sets:
        pairs = read_laserazos_pairs(pair_file(name))
        for method in cfg.methods:
            reg = cfg.point_to_line if method == "point_to_line" else cfg.point_to_point
            recs = run_pairs(pairs, method, reg, cfg)
            s = summarize(recs, cfg)
            summaries.append(s)
            records += recs
            if log is not None:
                log.append(f"{name} {method}: {s}")
    return summaries, records


def results_markdown(summaries: Sequence[Summary]) -> str:
    header = (
        "pairs",
        "method",
        "success (ours)",
        "success (CSM)",
        "mean iterations (ours)",
        "mean iterations (CSM)",
        "median ms/match (ours)",
        "median ms/match (CSM)",
        "restarted",
    )
    rows = []
    for s in summaries:
        csm = CSM_REFERENCE.get((s.pair_set, s.method), (math.nan, math.nan, math.nan))
        name = "PLICP" if s.method == "point_to_line" else "point-to-point ICP"
        rows.append(
            (
                f"{s.pair_set} ({s.n_pairs})",
                name,
                f"{s.success_pct:.1f} %",
                f"{csm[2]:.1f} %",
                f"{s.mean_iterations:.1f}",
                f"{csm[1]:.1f}",
                f"{s.median_ms:.2f}",
                f"{csm[0]:.2f}",
                f"{s.restarted_pct:.1f} %",
            )
        )
    return markdown_table(header, rows)


def metrics(summaries: Sequence[Summary]) -> dict[str, float]:
    out: dict[str, float] = {}
    for s in summaries:
        key = f"{s.pair_set}_{s.method}"
        out[f"{key}_success_pct"] = s.success_pct
        out[f"{key}_mean_iterations"] = s.mean_iterations
        out[f"{key}_median_ms"] = s.median_ms
        out[f"{key}_median_translation_error_m"] = s.median_translation_error_m
        out[f"{key}_median_rotation_error_deg"] = s.median_rotation_error_deg
        out[f"{key}_restarted_pct"] = s.restarted_pct
        out[f"{key}_pairs"] = s.n_pairs
    return out


def records_csv(records: Sequence[MatchRecord]) -> str:
    head = "pair_set,method,pair_id,translation_error_m,rotation_error_deg,iterations,ms,status,restarted"
    rows = [
        f"{r.pair_set},{r.method},{r.pair_id},{r.translation_error_m:.6g},{r.rotation_error_deg:.6g},{r.iterations},"
        f"{r.ms:.4f},{r.status},{int(r.restarted)}"
        for r in records
    ]
    return "\n".join([head, *rows]) + "\n"


# The tuning grid: CSM's options that map onto ours (outliers_maxPerc -> trim_fraction, max_correspondence_dist,
# outliers_remove_doubles -> reject_duplicates, restart). The first value of each is our default.
TUNE_GRID: dict[str, tuple[object, ...]] = {
    "trim_fraction": (1.0, 0.95, 0.85),
    "max_correspondence_distance": (1.0, 0.3, 2.0),
    "reject_duplicates": (False, True),
    "restarts": (False, True),
}
# A grid point replaces the defaults only if it succeeds on at least this many more percent of the tuning pairs
# (4 of 778): differences of 1-3 pairs are within what another draw of first guesses changes.
TUNE_MIN_GAIN_PCT = 0.5


@dataclass(frozen=True)
class TuneRow:
    method: str
    settings: dict[str, object]
    tune: Summary
    check: Summary | None


def tune(
    cfg: LaserazosConfig, tune_set: str = "xy0.1_th5", check_set: str = "xy0.3_th15", log: list[str] | None = None
) -> list[TuneRow]:
    """Every grid point on ``tune_set``; the chosen one of each method is run on ``check_set``.

    Chosen: the highest success rate (ties: fewest mean iterations, then grid order), unless it beats the defaults
    (first grid values) by less than ``TUNE_MIN_GAIN_PCT``, in which case the defaults stay. Time plays no part:
    it depends on the load of the machine.
    """
    tune_pairs = read_laserazos_pairs(pair_file(tune_set))
    check_pairs = read_laserazos_pairs(pair_file(check_set))
    rows: list[TuneRow] = []
    keys = list(TUNE_GRID)
    for method in cfg.methods:
        base_reg = cfg.point_to_line if method == "point_to_line" else cfg.point_to_point
        method_rows: list[TuneRow] = []
        for values in itertools.product(*(TUNE_GRID[k] for k in keys)):
            settings = dict(zip(keys, values, strict=True))
            reg = base_reg.replace(**{k: v for k, v in settings.items() if k != "restarts"})
            s = summarize(run_pairs(tune_pairs, method, reg, cfg, bool(settings["restarts"])), cfg)
            method_rows.append(TuneRow(method, settings, s, None))
            if log is not None:
                log.append(f"tune {method} {settings}: {s}")
        default = method_rows[0]
        best = min(method_rows, key=lambda r: (-round(r.tune.success_pct, 6), r.tune.mean_iterations))
        if best.tune.success_pct < default.tune.success_pct + TUNE_MIN_GAIN_PCT:
            best = default
        settings = best.settings
        reg = base_reg.replace(**{k: v for k, v in settings.items() if k != "restarts"})
        chk = summarize(run_pairs(check_pairs, method, reg, cfg, bool(settings["restarts"])), cfg)
        method_rows[method_rows.index(best)] = TuneRow(method, settings, best.tune, chk)
        rows += method_rows
    return rows


def tune_markdown(rows: Sequence[TuneRow], tune_set: str, check_set: str) -> str:
    keys = list(TUNE_GRID)
    lines = [
        f"| method | {' | '.join(keys)} | success {tune_set} | mean it. | median ms "
        f"| success {check_set} (best only) |",
        "|---" * (len(keys) + 5) + "|",
    ]
    for r in rows:
        vals = " | ".join(str(r.settings[k]) for k in keys)
        chk = f"{r.check.success_pct:.1f} %" if r.check is not None else ""
        lines.append(
            f"| {r.method} | {vals} | {r.tune.success_pct:.1f} % | {r.tune.mean_iterations:.1f} "
            f"| {r.tune.median_ms:.2f} | {chk} |"
        )
    return "\n".join(lines) + "\n"


def laserazos_study(cfg: LaserazosConfig, folder: RunFolder, tune_settings: bool = False) -> list[Summary]:
    """``icpslam experiment laserazos``: every pair set and method, written into the open run folder (results.md,
    matches.csv, with ``tune_settings`` tuning.md; config, metrics)."""
    folder.save_config(cfg)
    log: list[str] = []
    summaries, records = run_laserazos(cfg, log)
    folder.write_text("results.md", results_markdown(summaries))
    folder.write_text("matches.csv", records_csv(records))
    m = metrics(summaries)
    if tune_settings:
        rows = tune(cfg, log=log)
        folder.write_text("tuning.md", tune_markdown(rows, "xy0.1_th5", "xy0.3_th15"))
        for r in rows:
            if r.check is not None:
                m[f"tuned_{r.method}_xy0.1_th5_success_pct"] = r.tune.success_pct
                m[f"tuned_{r.method}_xy0.3_th15_success_pct"] = r.check.success_pct
    folder.save_metrics(m)
    folder.log_lines(log)
    return summaries
