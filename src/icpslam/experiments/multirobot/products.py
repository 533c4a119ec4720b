"""A study's products in its output folder: config.yaml, metrics.json, tables.md, fig3.csv, figures, log.txt."""

from __future__ import annotations

from typing import Any

from icpslam.experiments.multirobot.plots import plot_fig3, plot_routes
from icpslam.experiments.multirobot.runner import StudyRun
from icpslam.experiments.multirobot.study_config import StudyConfig
from icpslam.experiments.multirobot.tables import fig3_csv, metrics, tables_markdown, unaligned
from icpslam.runs.folder import RunFolder


def write_products(run: StudyRun, cfg: StudyConfig, rd: RunFolder, plots: bool = True) -> dict[str, Any]:
    """config.yaml, metrics.json, tables.md, fig3.csv (with ``plots`` fig3.png and routes.png) and log.txt of a
    study into its open run folder ``rd``; returns the metrics."""
    rd.save_config(cfg, extra={"results": "trials.jsonl", "fingerprint": cfg.fingerprint()})
    m = metrics(run.records, cfg)
    m["wall_time_s"] = run.wall_time_s
    m["trials_computed_now"] = run.computed
    m["trials_resumed"] = run.resumed
    rd.save_metrics(m)
    rd.write_text("tables.md", tables_markdown(run.records, cfg))
    base = "paper" if "paper" in cfg.settings else cfg.settings[0]
    rd.write_text("fig3.csv", fig3_csv(run.records, cfg, base))
    if plots and cfg.store_steps:
        plot_fig3(run.records, cfg, rd.file("fig3.png"), base)
    if plots:
        plot_routes(cfg, rd.file("routes.png"))
    rd.log(f"study {cfg.fingerprint()}: {len(run.records)} trial records, {run.computed} computed now, "
           f"{run.resumed} resumed, workers {run.workers}, wall {run.wall_time_s:.1f} s")  # fmt: skip
    for s, i, msg in unaligned(run.records):
        rd.log(f"no alignment: {s} trial {i}: {msg}")
    return m
