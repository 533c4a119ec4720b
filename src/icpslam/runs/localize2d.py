"""Localization in a saved map: open the log and the map, track every scan, score against the input's ground truth,
write the run folder (``icpslam localize2d``, the demo, the tests).

| file | content |
|---|---|
| ``trajectory_tum.txt`` | T_map_base of every localized scan |
| ``status.txt`` | per scan: index, stamp, status (initialized, tracking, weak, lost, relocalized, ...), fitness |
| ``ground_truth_tum.txt`` | the input's ground truth at the scans, when it has one |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the options, the figures (errors against the ground truth), the log |
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.console import format_value
from icpslam.datasets.laserscan import Laser2DLog
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.geometry import se2
from icpslam.runs.folder import Progress, RunFolder
from icpslam.runs.slam2d import LaserInput, open_laser_log
from icpslam.slam2d.localization import LocalizationConfig, LocalizationResult, MapModel, run_localization
from icpslam.slam2d.observe import localization_observer
from icpslam.viz.observer import Observer

FloatArray = NDArray[np.float64]


@dataclass
class LocalizationRun:
    result: LocalizationResult
    log: Laser2DLog
    config: LocalizationConfig
    metrics: dict[str, Any]

    def summary(self) -> list[tuple[str, str]]:
        return [(k, format_value(v)) for k, v in self.metrics.items()]


def localize_run(
    log: Laser2DLog,
    map_model: MapModel,
    config: LocalizationConfig | None = None,
    initial: FloatArray | None = None,
    progress: Progress | None = None,
    observer: Observer | None = None,
) -> LocalizationRun:
    """Localize every scan of ``log`` in ``map_model`` (from ``initial``, or globally) and score it against the
    log's ground truth when it carries one; ``observer`` gets a viewer frame after every scan (``--viz``)."""
    cfg = config or LocalizationConfig()
    n = len(log.scans)
    tick = None if progress is None else (lambda i: progress(i, n))
    hook = None if observer is None else localization_observer(observer, map_model)
    res = run_localization(log, map_model, cfg, initial, progress=tick, observer=hook)
    truth = log.true_poses()
    metrics: dict[str, Any] = res.metrics(truth if np.isfinite(truth).any() else None)
    tracked = metrics.get("scans_tracking", 0) + metrics.get("scans_initialized", 0)
    metrics["tracked_fraction"] = tracked / n
    return LocalizationRun(res, log, cfg, metrics)


def localize2d(
    inp: LaserInput,
    map_yaml: str | Path,
    config: LocalizationConfig | None = None,
    out: str | Path | None = None,
    *,
    initial: FloatArray | None = None,
    overwrite: bool = False,
    progress: Progress | None = None,
    observer: Observer | None = None,
) -> LocalizationRun:
    """``icpslam localize2d``: open, localize, score and (with ``out``) write the run folder."""
    folder = None if out is None else RunFolder(out, overwrite)
    model = MapModel.load(map_yaml)
    run = localize_run(open_laser_log(inp), model, config, initial, progress, observer)
    if folder is not None:
        info = {
            **inp.to_dict(),
            "map": str(map_yaml),
            "initial": None if initial is None else list(map(float, initial)),
        }
        with folder:
            write_localization_run(folder, run, info)
    return run


def write_localization_run(folder: RunFolder, run: LocalizationRun, input_info: dict[str, Any]) -> None:
    """The files of the table above into the open ``folder``."""
    res = run.result
    ok = np.all(np.isfinite(res.poses), axis=1)
    if ok.any():
        write_tum_trajectory(folder.file("trajectory_tum.txt"), se2.to_se3(res.poses[ok]), res.stamps[ok])
    truth = run.log.true_poses()
    has = np.all(np.isfinite(truth), axis=1)
    if has.any():
        write_tum_trajectory(folder.file("ground_truth_tum.txt"), se2.to_se3(truth[has]), res.stamps[has])
    status = "\n".join(
        f"{i} {float(t)!r} {s} {f:.4f}"
        for i, (t, s, f) in enumerate(zip(res.stamps, res.status, res.fitness, strict=True))
    )
    folder.write_text("status.txt", "# scan stamp status fitness\n" + status + "\n")
    folder.log_lines(res.log)
    folder.save_config(run.config, extra={"input": input_info})
    folder.save_metrics(run.metrics)
