"""The lab-robot paper's Table I: ICP on random planar points rotated 10 deg and moved 0.5 m along x.

The paper (Wu et al., Sec. IV-A, Table I) placed 500 and 1000 random points on the plane as data(t-1), rotated
them by 10 deg and translated them 0.5 m along X to get data(t), and matched the two with point-to-point ICP:
31 / 44 iterations, rotation errors 0.9661 / 0.3553 deg, translation errors below 1 mm. The extent of the points
was not given; we draw them uniformly in a square of side ``side_m`` (5 m by default, the scale of a laser frame
of a 10 m-range scanner) and repeat each cell over ``trials`` random clouds.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Annotated

import numpy as np
from pydantic import Field, NonNegativeFloat

from icpslam.config import Config, field
from icpslam.geometry import se2
from icpslam.outputs import markdown_table
from icpslam.registration import RegistrationConfig, register
from icpslam.runs.folder import RunFolder

PAPER_TABLE_I = {
    500: {"iterations": 31, "x_err_m": -0.0006, "y_err_m": 0.0004, "rot_err_deg": 0.9661},
    1000: {"iterations": 44, "x_err_m": -0.0003, "y_err_m": -0.0003, "rot_err_deg": 0.3553},
}
METHODS = ("point_to_point", "point_to_line", "point_to_plane", "gicp")


class Table1Config(Config):
    """Settings of the Table I reproduction."""

    point_counts: tuple[Annotated[int, Field(ge=3)], ...] = field(
        (500, 1000), "Numbers of random points (the paper's 500 and 1000)", "points"
    )
    noise_levels: tuple[NonNegativeFloat, ...] = field(
        (0.0, 0.01), "Gaussian noise added to each coordinate of data(t)", "m"
    )
    rotation_deg: float = field(10.0, "Rotation between data(t-1) and data(t)", "deg")
    translation_x: float = field(0.5, "Translation along x between data(t-1) and data(t)", "m")
    side_m: float = field(5.0, "Side of the square the random points are drawn in", "m", gt=0, le=1e6)
    trials: int = field(20, "Random clouds per cell of the table", "trials", ge=1, le=1_000_000)
    seed: int = field(0, "Seed of the random clouds (numpy Generator)", "-", ge=0)
    methods: tuple[str, ...] = field(METHODS, "Registration methods compared")


@dataclass(frozen=True)
class Table1Row:
    method: str
    n_points: int
    noise_m: float
    iterations_median: float
    converged_fraction: float
    x_err_m: float  # mean signed error
    y_err_m: float
    rot_err_deg: float  # mean signed error
    max_abs_rot_err_deg: float
    max_abs_trans_err_m: float
    ms_median: float


def run_table1(cfg: Table1Config, registration: RegistrationConfig | None = None) -> list[Table1Row]:
    """Run every (method, point count, noise) cell over ``cfg.trials`` clouds; errors are estimate - truth."""
    reg = registration or RegistrationConfig(
        max_correspondence_distance=cfg.side_m,
        max_iterations=500,
        translation_tolerance=1e-10,
        rotation_tolerance=1e-10,
    )
    T_true = se2.from_xytheta([cfg.translation_x, 0.0, np.deg2rad(cfg.rotation_deg)])  # T_t_(t-1)
    rows = []
    for n in cfg.point_counts:
        for noise in cfg.noise_levels:
            rng = np.random.default_rng([cfg.seed, n, round(noise * 1e6)])
            clouds = []
            for _ in range(cfg.trials):
                P = rng.uniform(-cfg.side_m / 2, cfg.side_m / 2, (n, 2))  # data(t-1)
                X = (
                    se2.transform_points(T_true, P) + rng.normal(0.0, noise, (n, 2))
                    if noise > 0
                    else se2.transform_points(T_true, P)
                )  # data(t)
                clouds.append((P, X))
            for method in cfg.methods:
                errs, its, conv, times = [], [], [], []
                for P, X in clouds:
                    t0 = time.perf_counter()
                    res = register(P, X, method=method, config=reg)  # type: ignore[arg-type]
                    times.append(time.perf_counter() - t0)
                    est = se2.to_xytheta(res.T_target_source)
                    errs.append(est - se2.to_xytheta(T_true))
                    its.append(res.iterations)
                    conv.append(res.converged)
                e = np.asarray(errs)
                rows.append(
                    Table1Row(
                        method=method,
                        n_points=n,
                        noise_m=noise,
                        iterations_median=float(np.median(its)),
                        converged_fraction=float(np.mean(conv)),
                        x_err_m=float(e[:, 0].mean()),
                        y_err_m=float(e[:, 1].mean()),
                        rot_err_deg=float(np.degrees(e[:, 2].mean())),
                        max_abs_rot_err_deg=float(np.degrees(np.abs(e[:, 2]).max())),
                        max_abs_trans_err_m=float(np.linalg.norm(e[:, :2], axis=1).max()),
                        ms_median=1e3 * float(np.median(times)),
                    )
                )
    return rows


def table1_markdown(rows: list[Table1Row]) -> str:
    header = (
        "method",
        "points",
        "noise (m)",
        "iterations (median)",
        "converged",
        "x err (m)",
        "y err (m)",
        "rot err (deg)",
        "max abs rot err (deg)",
        "max abs transl err (m)",
        "ms/match (median)",
    )
    paper: list[tuple[object, ...]] = [
        ("paper (point-to-point)", n, 0, ref["iterations"], "-", ref["x_err_m"], ref["y_err_m"], ref["rot_err_deg"])
        + ("-",) * 3
        for n, ref in PAPER_TABLE_I.items()
    ]
    ours: list[tuple[object, ...]] = [
        (
            r.method,
            r.n_points,
            f"{r.noise_m:g}",
            f"{r.iterations_median:g}",
            f"{r.converged_fraction:.0%}",
            f"{r.x_err_m:.2e}",
            f"{r.y_err_m:.2e}",
            f"{r.rot_err_deg:.2e}",
            f"{r.max_abs_rot_err_deg:.2e}",
            f"{r.max_abs_trans_err_m:.2e}",
            f"{r.ms_median:.2f}",
        )
        for r in rows
    ]
    return markdown_table(header, paper + ours)


def table1_metrics(rows: list[Table1Row]) -> dict[str, float]:
    out: dict[str, float] = {}
    for r in rows:
        key = f"{r.method}_{r.n_points}pts_noise{round(r.noise_m * 1000)}mm"
        out[f"{key}_iterations_median"] = r.iterations_median
        out[f"{key}_converged_fraction"] = r.converged_fraction
        out[f"{key}_max_abs_rot_err_deg"] = r.max_abs_rot_err_deg
        out[f"{key}_max_abs_trans_err_m"] = r.max_abs_trans_err_m
        out[f"{key}_ms_median"] = r.ms_median
    return out


def table1_study(cfg: Table1Config, folder: RunFolder) -> list[Table1Row]:
    """``icpslam experiment table1``: the rows, written into the open run folder (table1.md, config, metrics)."""
    folder.save_config(cfg)
    rows = run_table1(cfg)
    folder.write_text("table1.md", table1_markdown(rows))
    folder.save_metrics(table1_metrics(rows))
    folder.log_lines([str(r) for r in rows])
    return rows
