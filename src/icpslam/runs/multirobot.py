"""Multi-robot runs: every robot pair of an MR.CLAM dataset aligned and merged (``icpslam multirobot mrclam``), and
two occupancy grids aligned by PLICP and merged (``icpslam multirobot grid``).

MR.CLAM run folder:

| file | content |
|---|---|
| ``pairs.md`` | per robot pair: the errors of every alignment method against the ground-truth start frames |
| ``merged_map.csv`` | every merged map's landmarks with covariances and sources |
| ``merged_map.png`` | the merged maps against the true landmarks (with ``plots``) |
| ``config.yaml``, ``metrics.json``, ``log.txt`` | the options, the figures, the log |

Grid run folder: ``merged.npz`` / ``merged.yaml`` + ``.pgm`` / ``merged.png``, config, metrics (the transform), log.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
from icpslam.geometry import se2
from icpslam.mapping.mapfiles import load_grid, save_npz, save_png, save_ros_map
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.multirobot.grid import GridAlignment, align_grids, default_grid_registration, merge_grids
from icpslam.multirobot.mrclam import MrclamAlignConfig, run_mrclam_alignment
from icpslam.multirobot.pipeline import FleetResult
from icpslam.multirobot.report import pairs_markdown, result_metrics
from icpslam.outputs import write_with
from icpslam.runs.folder import RunFolder
from icpslam.viz.observer import MapPicture, Observer, VizFrame, fixed_map, lift


@dataclass
class MrclamRun:
    result: FleetResult
    metrics: dict[str, Any]
    pairs: str
    """The pairs table (markdown)."""


def multirobot_mrclam(
    dataset: str | Path,
    config: MrclamAlignConfig,
    noise: MrclamConfig,
    fastslam: FastSLAMConfig,
    out: str | Path | None = None,
    *,
    plots: bool = True,
    overwrite: bool = False,
    say: Callable[[str], None] | None = None,
    observer: Observer | None = None,
) -> MrclamRun:
    """Every robot pair of the MR.CLAM ``dataset`` aligned by rendezvous and by PLICP, the robots' pose graph, the
    merged maps; scored against the ground-truth start frames and landmarks. ``observer`` (``--viz``) gets each
    robot's filter path and landmarks, then the merged map (:func:`mrclam_frames`)."""
    folder = None if out is None else RunFolder(out, overwrite)
    lines: list[str] = []

    def log(line: str) -> None:
        lines.append(line)
        if say is not None:
            say(line)

    res = run_mrclam_alignment(dataset, config, noise, fastslam, progress=log)
    if observer is not None:
        for frame in mrclam_frames(res):
            observer.frame(frame)
    run = MrclamRun(res, result_metrics(res), pairs_markdown(res))
    if folder is not None:
        with folder:
            folder.log_lines(lines)
            folder.save_config(config, noise, fastslam)
            write_alignment_products(folder, res, run.metrics, plots)
    return run


def mrclam_frames(res: FleetResult, max_steps: int = 400) -> list[VizFrame]:
    """The run as viewer frames: per robot (in robot 1's frame when the fleet's frames place it, else its own), its
    FastSLAM path step by step (at most ``max_steps`` frames) with its landmarks; then the merged landmark map.

    The filters take no observer (they run inside :mod:`icpslam.multirobot.pipeline` before anything is aligned), so
    the frames are sent once they have run: a replay of each robot's estimate, then the fleet's result."""
    out: list[VizFrame] = []
    fleet = next(iter(res.frames.values()), None)
    for r in res.robots:
        rr = res.runs[r]
        est = fleet.frames.get(r) if fleet is not None else None
        T = est.T if est is not None else np.eye(3)
        path = se2.compose_poses(np.repeat(se2.to_xytheta(T)[None], len(rr.queries.path), 0), rr.queries.path)
        L = se2.transform_points(T, rr.final_map.means) if len(rr.final_map) else np.zeros((0, 2))
        pic = fixed_map(MapPicture(points=lift(L)))
        steps = np.unique(np.linspace(0, len(path) - 1, min(max_steps, len(path))).astype(int))
        for k in steps:
            out.append(
                VizFrame(
                    system="multirobot",
                    index=int(k),
                    stamp=float(rr.log_t[k]),
                    T_map_sensor=se2.to_se3(path[k])[0],
                    scan=np.zeros((0, 3)),
                    trajectory=lift(path[: k + 1, :2]),
                    map=pic,
                    robot=f"robot{r}",
                )
            )
    t_end = max(float(res.runs[r].log_t[-1]) for r in res.robots)
    for method, merged in res.merged.items():
        if method.endswith("_mahalanobis_association"):
            continue
        frame = VizFrame(
            system="multirobot",
            index=len(out),
            stamp=t_end,
            T_map_sensor=np.eye(4),
            scan=np.zeros((0, 3)),
            trajectory=np.zeros((0, 3)),
            map=fixed_map(MapPicture(points=lift(merged.means))),
            robot=f"merged_{method}",
        )
        out.append(frame)
    return out


def write_alignment_products(folder: RunFolder, res: FleetResult, metrics: dict[str, Any], plots: bool) -> str:
    """pairs.md, metrics.json (``metrics``), merged_map.csv and, with ``plots``, merged_map.png into the open
    ``folder``; returns the pairs markdown."""
    md = pairs_markdown(res)
    folder.write_text("pairs.md", md)
    folder.save_metrics(metrics)
    lines = ["frames,x_m,y_m,cov_xx_m2,cov_xy_m2,cov_yy_m2,sources"]
    for k, mm in res.merged.items():
        for mu, C, src in zip(mm.means, mm.covs, mm.sources, strict=True):
            s = " ".join(f"{r}:{i}" for r, i in src)
            lines.append(f"{k},{mu[0]:.4f},{mu[1]:.4f},{C[0, 0]:.6g},{C[0, 1]:.6g},{C[1, 1]:.6g},{s}")
    folder.write_text("merged_map.csv", "\n".join(lines) + "\n")
    if plots:
        plot_merged(res, folder.file("merged_map.png"))
    return md


def plot_merged(res: FleetResult, path: Path) -> None:
    """The merged map of every choice of frames against the true landmarks, side by side."""
    import matplotlib  # lazy: matplotlib is the plot extra, and slow to import

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ref = res.robots[0]
    T = se2.from_xytheta(res.runs[ref].start_pose)
    truth = res.runs[ref].true_landmarks
    keys = [k for k in res.merged if not k.endswith("_mahalanobis_association")]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 5.5), sharex=True, sharey=True)
    for ax, k in zip(np.atleast_1d(axes), keys, strict=True):
        P = se2.transform_points(T, res.merged[k].means)
        ax.scatter(truth[:, 0], truth[:, 1], marker="*", s=90, c="k", label="true landmarks")
        ax.scatter(P[:, 0], P[:, 1], s=14, c="tab:red", label="merged map")
        sc = res.merged_scores[k]
        ax.set_title(
            f"frames from {k}\nRMSE {sc['landmark_rmse_m']:.2f} m, {sc['n_landmarks']:.0f} landmarks", fontsize=9
        )
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 0.96))
    write_with(path, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)


# ---------------------------------------------------------------------------------------------------- grids


@dataclass
class GridRun:
    alignment: GridAlignment
    merged_shape: tuple[int, int]
    metrics: dict[str, Any]


def _shift(d: tuple[float, float]) -> np.ndarray:
    return se2.from_xytheta([d[0], d[1], 0.0])


def multirobot_grid(
    map_a: str | Path, map_b: str | Path, init: np.ndarray, out: str | Path | None = None, *, overwrite: bool = False
) -> GridRun:
    """Align grid b to grid a by PLICP over their occupied cells from ``init`` = T_A_B (x, y, theta), merge them.

    The grids are icpslam ``.npz`` files or map_server YAML maps (ours, slam_toolbox's, Cartographer's). A map whose
    origin is off our cell lattice is held shifted by under half a cell (:func:`load_grid`); the transforms are
    converted so that ``T_A_B`` is between the maps' own frames, and the merged map is written at A's origin."""
    folder = None if out is None else RunFolder(out, overwrite)
    (ga, da), (gb, db) = load_grid(map_a), load_grid(map_b)
    # grid frames a', b' = the maps' frames shifted by -d: T_a'_b' = S(-d_a) T_A_B S(d_b)
    S_a, S_b = _shift(da), _shift(db)
    init_grid = se2.inverse(S_a) @ se2.from_xytheta(np.asarray(init, dtype=float)) @ S_b
    reg_cfg = default_grid_registration(min(ga.resolution, gb.resolution))
    res = align_grids(ga, gb, AlignmentEstimate.from_matrix(init_grid), reg_cfg)
    merged = merge_grids(ga, gb, res.estimate)
    reg = res.registration
    x = se2.to_xytheta(S_a @ res.estimate.T @ se2.inverse(S_b))
    metrics = {
        "t_x_m": x[0],
        "t_y_m": x[1],
        "theta_rad": x[2],
        "status": reg.status.value,
        "iterations": reg.iterations,
        "n_correspondences": reg.n_correspondences,
        "inlier_rmse_m": reg.inlier_rmse,
        "occupied_cells_a": res.n_points_a,
        "occupied_cells_b": res.n_points_b,
        "merged_occupied_cells": int(merged.occupied().sum()),
    }
    if folder is not None:
        with folder:
            save_npz(merged, folder.file("merged.npz"))
            save_ros_map(merged, folder.file("merged.yaml"), origin_shift=da)
            save_png(merged, folder.file("merged.png"))
            info = {"init": [float(v) for v in init], "map_a": str(map_a), "map_b": str(map_b),
                    "origin_shift_a_m": list(da), "origin_shift_b_m": list(db)}  # fmt: skip
            folder.save_config(reg_cfg, extra=info)
            folder.save_metrics(metrics)
            folder.log(reg.message)
    return GridRun(res, merged.shape, metrics)
