"""A fleet result (:func:`icpslam.multirobot.pipeline.run_pipeline`) as flat metrics and as markdown tables.

Errors are against the ground truth of the input: per pair the transform between the true start poses, for the
merged maps the true landmarks (:func:`~icpslam.multirobot.pipeline.merged_map_scores`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from icpslam.multirobot.pipeline import MAP_METHODS, FleetResult


def result_metrics(res: FleetResult) -> dict[str, Any]:
    """Flat metrics of a fleet result (metrics.json): per pair its kind, events and every method's error
    (translation m, rotation rad) and status; per pose-graph method each pair's error implied by the frames; the
    merged maps' scores."""
    out: dict[str, Any] = {"wall_time_s": res.wall_time_s}
    for p in res.pairs:
        key = f"pair{p.a}{p.b}"
        out[f"{key}_kind"] = p.kind
        out[f"{key}_events"] = p.n_events
        for m in p.estimates:
            e = p.error(m)
            assert e is not None
            out[f"{key}_{m}_error_m"] = float(np.hypot(e[0], e[1]))
            out[f"{key}_{m}_error_rad"] = float(abs(e[2]))
            out[f"{key}_{m}_status"] = p.statuses.get(m, "")
    for method, ff in res.frames.items():
        if method == "truth":
            continue
        for p in res.pairs:
            if p.a in ff.frames and p.b in ff.frames:
                e = ff.relative(p.a, p.b).error(p.truth)
                out[f"graph_{method}_pair{p.a}{p.b}_error_m"] = float(np.hypot(e[0], e[1]))
                out[f"graph_{method}_pair{p.a}{p.b}_error_rad"] = float(abs(e[2]))
        out[f"graph_{method}_unconnected"] = list(ff.unconnected)
    for k, sc in res.merged_scores.items():
        for name, v in sc.items():
            out[f"merged_{k}_{name}"] = v
    return out


def pairs_markdown(res: FleetResult) -> str:
    """pairs.md: per pair the error of every method and of the pose graphs; the merged maps' scores."""
    methods = ["rendezvous", *MAP_METHODS, "oracle", "rendezvous_true_poses"]
    graphs = [g for g in res.frames if g != "truth"]
    lines = [
        "| pair | rendezvous from | events | " + " | ".join(f"{m} (m, deg)" for m in methods)
        + "".join(f" | pose graph: {g}" for g in graphs) + " |",
        "|---|---|---|" + "---|" * (len(methods) + len(graphs)),
    ]  # fmt: skip
    for p in res.pairs:
        cells = []
        for m in methods:
            e = p.error(m)
            cells.append("-" if e is None else f"{math.hypot(e[0], e[1]):.2f}, {math.degrees(abs(e[2])):.1f}")
        for g in graphs:
            ff = res.frames.get(g)
            if ff is None or p.a not in ff.frames or p.b not in ff.frames:
                cells.append("-")
                continue
            e = ff.relative(p.a, p.b).error(p.truth)
            cells.append(f"{math.hypot(e[0], e[1]):.2f}, {math.degrees(abs(e[2])):.1f}")
        lines.append(f"| {p.a}-{p.b} | {p.kind} | {p.n_events} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| merged map (robot 1's frame) | landmark RMSE (m) | median (m) | RMSE after a rigid fit (m) | landmarks "
        "| distinct ids | duplicates | wrong merges |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for k, sc in res.merged_scores.items():
        lines.append(
            f"| frames from {k} | {sc['landmark_rmse_m']:.3f} | {sc['landmark_median_error_m']:.3f} "
            f"| {sc['landmark_aligned_rmse_m']:.3f} "
            f"| {sc['n_landmarks']:.0f} | {sc['n_distinct_ids']:.0f} | {sc['n_duplicates']:.0f} "
            f"| {sc['n_wrong_merges']:.0f} |"
        )
    return "\n".join(lines) + "\n"
