"""The study's summaries: MAE per (setting, method), Fig. 3's standard deviation per step, Tables II and III.

Over the aligned trials of a setting, per method: the mean absolute error of the final estimate (the paper's MAE,
the primary figure), the same over every rendezvous step, the first step at which the maps updated the estimate
(median; the paper: 28), the fraction of steps they updated it, and the NEES of the final estimate (median; 2.37
when calibrated). ``fused_mc_plicp`` (a diagnostic) fuses rendezvous and PLICP with their joint error covariance
measured over the other trials (:func:`~icpslam.multirobot.calibration.cross_validated_fusion`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.experiments.multirobot.study_config import (
    PAPER_FIRST_UPDATE_STEP,
    PAPER_MAE,
    PAPER_TABLE2,
    PAPER_TABLE2_C,
    PAPER_TABLE3,
    PAPER_TABLE3_C,
    PARAMS,
    StudyConfig,
)
from icpslam.experiments.multirobot.trial import TrialRecord
from icpslam.multirobot.calibration import cross_validated_fusion

FloatArray = NDArray[np.float64]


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


def _steps(r: TrialRecord, method: str) -> tuple[tuple[float, float, float], ...]:
    """A method's error at every rendezvous step of a trial (stored with ``store_steps``)."""
    e = r.methods[method].error
    assert e is not None
    return e


def _stat(values: Iterable[Any], fn: Callable[[FloatArray], Any]) -> float | None:
    v = np.array([x for x in values if x is not None], dtype=float)
    return float(fn(v)) if v.size else None


def _mc_fusion(rs: list[TrialRecord], setting: str) -> MethodSummary | None:
    """The rendezvous and PLICP estimates fused with their joint error covariance estimated over the other
    trials (2-fold cross-validation, per rendezvous step): what a perfectly calibrated fixed fusion gives."""
    rs = [r for r in rs if "rendezvous" in r.methods and "plicp" in r.methods]
    if len(rs) < 16:
        return None
    fin = cross_validated_fusion(
        np.array([r.methods["rendezvous"].final_error for r in rs]),
        np.array([r.methods["plicp"].final_error for r in rs]),
    )
    ok = np.all(np.isfinite(fin), axis=1)
    allst = np.full(3, np.nan)
    if all(r.methods["plicp"].error is not None for r in rs):
        S = max(r.n_steps or 0 for r in rs)
        tot, cnt = np.zeros(3), 0
        for k in range(S):
            have = [r for r in rs if (r.n_steps or 0) > k]
            if len(have) < 16:
                continue
            e = cross_validated_fusion(
                np.array([_steps(r, "rendezvous")[k] for r in have]),
                np.array([_steps(r, "plicp")[k] for r in have]),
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


def summarize(records: Iterable[TrialRecord], cfg: StudyConfig) -> dict[tuple[str, str], MethodSummary]:
    """MAE per (setting, method) over the aligned trials."""
    out: dict[tuple[str, str], MethodSummary] = {}
    recs = [r for r in records if r.aligned]
    for s in cfg.settings:
        rs = [r for r in recs if r.setting == s]
        for m in cfg.methods:
            ms = [r.methods[m] for r in rs if m in r.methods]
            if not ms:
                continue
            fin = np.abs(np.array([e.final_error for e in ms])).mean(axis=0)
            n_steps = np.array([r.n_steps for r in rs if m in r.methods], dtype=float)
            mean_abs = np.array([e.mean_abs_error for e in ms])
            allst = (mean_abs * n_steps[:, None]).sum(axis=0) / n_steps.sum()
            firsts = [e.first_update_step for e in ms if e.first_update_step is not None]
            out[(s, m)] = MethodSummary(
                s,
                m,
                len(ms),
                (float(fin[0]), float(fin[1]), float(fin[2])),
                (float(allst[0]), float(allst[1]), float(allst[2])),
                float(np.median(firsts)) if firsts else None,
                float(sum(e.n_updated for e in ms) / n_steps.sum()),
                _stat((e.nees_final for e in ms), np.median),
                _stat((e.nees_final for e in ms), np.mean),
                _stat((e.nees_final_map_calibrated for e in ms), np.median),
            )
        mc = _mc_fusion(rs, s)
        if mc is not None:
            out[(s, MC_FUSION)] = mc
    return out


def step_std(records: Iterable[TrialRecord], setting: str, method: str) -> tuple[FloatArray, FloatArray]:
    """Fig. 3: the standard deviation over trials of each alignment parameter's error at rendezvous step k
    (1-based; a step counts the trials that reached it). Returns (steps (S,), std (S, 3))."""
    errs = [
        np.asarray(_steps(r, method), dtype=float)
        for r in records
        if r.aligned and r.setting == setting and method in r.methods and r.methods[method].error is not None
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


def unaligned(records: Iterable[TrialRecord]) -> list[tuple[str, int, str]]:
    """(setting, trial, message) of every trial without alignment."""
    return [(r.setting, r.trial, r.message) for r in records if not r.aligned]


def metrics(records: Sequence[TrialRecord], cfg: StudyConfig) -> dict[str, Any]:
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
        rs = [r for r in records if r.setting == s]
        out[f"{s}_trials"] = len(rs)
        out[f"{s}_trials_without_alignment"] = sum(not r.aligned for r in rs)
    base = "paper" if "paper" in cfg.settings else cfg.settings[0]
    for m in ("rendezvous", "plicp"):
        if (base, m) in summ:
            out[f"mae_{m}"] = [round(x, 6) for x in summ[(base, m)].mae_final]
    out["mae_setting"] = base
    times = [r.time_total_s for r in records if r.time_total_s is not None]
    if times:
        out["trial_time_median_s"] = float(np.median(times))
    return out


def _fmt(v: float, unit: str) -> str:
    return f"{v:.3f}" if unit == "m" else f"{v:.4f}"


def tables_markdown(records: Sequence[TrialRecord], cfg: StudyConfig) -> str:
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


def fig3_csv(records: Sequence[TrialRecord], cfg: StudyConfig, setting: str = "paper") -> str:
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
