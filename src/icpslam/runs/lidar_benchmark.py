"""MIM_SLAM on many LiDAR sequences at once, on Dask distributed (``icpslam benchmark lidar DATA... -o DIR``).

Each sequence is one task (:func:`icpslam.runs.slam3d.slam3d`, the same run as ``icpslam slam3d``) whose
products go to ``DIR/<name>/``; ``DIR`` also gets summary.md and summary.csv (one row per sequence: frames,
keyframes, loop closures and false ones, ATE of the optimized and of the odometry trajectory, the KITTI metric,
RPE per frame, frames/s, peak memory), metrics.json (the rows, flattened as ``<name>/<metric>``), config.yaml and
log.txt. A sequence that fails with bad input is a row with its error message, not a failed benchmark. Tasks run
on a ``LocalCluster`` of ``--workers`` processes by default, or on the cluster at ``--scheduler``.
"""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from icpslam.errors import ConfigError, IcpSlamError
from icpslam.outputs import markdown_table
from icpslam.runs.dask_executor import run_tasks
from icpslam.runs.folder import RunFolder
from icpslam.runs.slam3d import slam3d
from icpslam.slam3d.config import MimSlamConfig

# (column header, metrics key, format) of the summary table.
COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("frames", "frames_processed", "{:d}"),
    ("keyframes", "keyframes", "{:d}"),
    ("loops", "loop_closures", "{:d}"),
    ("false loops", "loop_closures_false", "{:d}"),
    ("ATE (m)", "ate_rmse_m", "{:.3f}"),
    ("ATE odometry (m)", "ate_odometry_rmse_m", "{:.3f}"),
    ("KITTI t_err (%)", "kitti_t_err_percent", "{:.3f}"),
    ("KITTI r_err (deg/m)", "kitti_r_err_deg_per_m", "{:.5f}"),
    ("RPE/frame (m)", "rpe_trans_mean_m", "{:.4f}"),
    ("frames/s", "frames_per_s", "{:.1f}"),
    ("peak RSS (MB)", "peak_rss_mb", "{:.0f}"),
)


def sequence_names(paths: Sequence[Path]) -> list[str]:
    """A distinct folder name per input: the last path part, with parents prepended while names collide
    (``a/sequences/00`` and ``b/sequences/00`` become ``a_sequences_00`` and ``b_sequences_00``)."""
    depth = 1
    while True:
        names = ["_".join(Path(p).resolve().parts[-depth:]) for p in paths]
        if len(set(names)) == len(names) or depth > 20:
            return [n.replace(":", "_") for n in names]
        depth += 1


def benchmark_one(data: str, out: str, config: MimSlamConfig, options: dict[str, Any], plots: bool) -> dict:
    """One sequence (a Dask task): its metrics, or ``{"error": message}`` when its input is unusable."""
    t0 = time.perf_counter()
    try:
        m = slam3d(data, config, out, options=options, plots=plots).metrics
    except IcpSlamError as exc:
        return {"error": f"{type(exc).__name__}: {exc}", "task_s": time.perf_counter() - t0}
    return {**m, "task_s": time.perf_counter() - t0}


def _cell(metrics: dict[str, Any], key: str, fmt: str) -> str:
    v = metrics.get(key)
    if v is None or (isinstance(v, float) and v != v):
        return "-"
    return fmt.format(v)


def summary_markdown(results: dict[str, dict[str, Any]]) -> str:
    """One row per sequence (in the order given)."""
    rows = []
    for name, m in results.items():
        if "error" in m:
            rows.append([name, m["error"]] + [""] * (len(COLUMNS) - 1))
        else:
            rows.append([name] + [_cell(m, key, fmt) for _, key, fmt in COLUMNS])
    return markdown_table(["sequence"] + [c[0] for c in COLUMNS], rows)


def summary_csv(results: dict[str, dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["sequence", "error"] + [key for _, key, _ in COLUMNS])
    for name, m in results.items():
        w.writerow([name, m.get("error", "")] + [m.get(key, "") for _, key, _ in COLUMNS])
    return buf.getvalue()


def run_benchmark(
    data: Sequence[Path],
    out: Path,
    config: MimSlamConfig,
    options: dict[str, Any],
    *,
    scheduler: str | None = None,
    workers: int = 2,
    processes: bool = True,
    plots: bool = True,
    overwrite: bool = False,
) -> dict[str, dict[str, Any]]:
    """Every sequence of ``data`` as one Dask task into ``out/<name>/``; the summary files into ``out`` (the whole
    folder appears when every task has finished). Returns name -> metrics (or ``{"error": ...}``), in the order of
    ``data``."""
    if not data:
        raise ConfigError("benchmark lidar: no sequence given")
    names = sequence_names(data)
    with RunFolder(out, overwrite) as run:
        return _run_tasks(run, data, names, config, options, scheduler, workers, processes, plots)


def _run_tasks(
    run: RunFolder,
    data: Sequence[Path],
    names: list[str],
    config: MimSlamConfig,
    options: dict[str, Any],
    scheduler: str | None,
    workers: int,
    processes: bool,
    plots: bool,
) -> dict[str, dict[str, Any]]:
    run.log(f"icpslam benchmark lidar {' '.join(str(p) for p in data)} --out {run.final()}")
    done: dict[str, dict[str, Any]] = {}

    def store(name: str, metrics: dict[str, Any]) -> None:
        done[name] = metrics
        state = metrics.get("error") or f"{metrics.get('frames_processed')} frames in {metrics['task_s']:.1f} s"
        run.log(f"{name}: {state}")

    tasks = [(name, (str(p), str(run.file(name)), config, options, plots)) for name, p in zip(names, data, strict=True)]
    t0 = time.perf_counter()
    used = run_tasks(
        benchmark_one, tasks, store, scheduler=scheduler, workers=workers, processes=processes, log=run.log
    )
    results = {name: done[name] for name in names}
    run.write_text("summary.md", summary_markdown(results))
    run.write_text("summary.csv", summary_csv(results))
    flat: dict[str, Any] = {"sequences": len(names), "wall_s": time.perf_counter() - t0, "workers": str(used)}
    flat["sequences_failed"] = sum(1 for m in results.values() if "error" in m)
    for name, m in results.items():
        flat.update({f"{name}/{k}": v for k, v in m.items() if isinstance(v, (int, float, str))})
    run.save_config(config, extra={"run": {"data": [str(p) for p in data], **options, "scheduler": scheduler}})
    run.save_metrics(flat)
    return results
