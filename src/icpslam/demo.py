"""``icpslam demo``: the showcase on built-in simulated data (no dataset needed).

For now it shows the registration core: the lab-robot paper's Table I, PLICP against point-to-point on scans of a
simulated room (with Censi's covariance), and the degeneracy report in a featureless corridor. It prints one
summary table and writes figures, tables and metrics into ``out``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from icpslam.experiments.table1 import Table1Config, run_table1, table1_markdown, table1_metrics
from icpslam.geometry import se2
from icpslam.outputs import RunDir, write_text
from icpslam.registration import RegistrationConfig, register
from icpslam.sim.laser2d import LaserModel, corridor_world, room_world, simulate_scan


def run_demo(out: str | Path, seed: int = 0, plots: bool = True) -> dict[str, Any]:
    """Run the showcase; returns the summary rows and metrics (also written to ``out``)."""
    run = RunDir(out)
    rng = np.random.default_rng(seed)
    summary: list[dict[str, Any]] = []
    metrics: dict[str, float] = {}

    # 1. Table I of the lab-robot paper.
    t1cfg = Table1Config(trials=5, seed=seed)
    rows = run_table1(t1cfg)
    write_text(run.file("table1.md"), table1_markdown(rows))
    metrics.update({f"table1_{k}": v for k, v in table1_metrics(rows).items()})
    for r in rows:
        if r.noise_m == 0:
            summary.append(
                {
                    "case": f"Table I {r.n_points} pts",
                    "method": r.method,
                    "iterations": r.iterations_median,
                    "error": f"{r.max_abs_rot_err_deg:.1e} deg",
                    "status": f"{r.converged_fraction:.0%} conv.",
                }
            )

    # 2. A simulated room scanned by a SICK-like laser from two poses; first guess off by (0.2 m, -0.1 m, 5 deg).
    laser = LaserModel(angle_increment=np.deg2rad(0.5), beams=361, range_max=10.0, range_noise_std=0.01)
    pose_ref, pose_cur = np.array([3.5, 3.0, 0.2]), np.array([3.8, 2.8, 0.35])
    ref = simulate_scan(room_world(), pose_ref, laser, rng).points()
    cur = simulate_scan(room_world(), pose_cur, laser, rng).points()
    T_true = se2.inverse(se2.from_xytheta(pose_ref)) @ se2.from_xytheta(pose_cur)  # T_ref_cur
    init = T_true @ se2.from_xytheta([0.2, -0.1, np.deg2rad(5)])
    room_cfg = RegistrationConfig(
        ordered_target=True,
        max_correspondence_distance=0.5,
        max_iterations=100,
        noise_model="range",
        measurement_noise_std=laser.range_noise_std,
    )
    registered = {}
    for method in ("point_to_point", "point_to_line"):
        cfg = room_cfg.replace(method=method, covariance="censi" if method == "point_to_line" else "hessian")
        t0 = time.perf_counter()
        res = register(cur, ref, init=init, config=cfg)
        ms = 1e3 * (time.perf_counter() - t0)
        err = se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source)
        registered[method] = res
        key = f"room_{method}"
        metrics[f"{key}_iterations"] = res.iterations
        metrics[f"{key}_trans_err_m"] = float(np.hypot(err[0], err[1]))
        metrics[f"{key}_rot_err_deg"] = float(np.degrees(abs(err[2])))
        metrics[f"{key}_ms"] = ms
        sd = np.sqrt(np.diag(res.covariance)) if res.covariance is not None else np.full(3, np.nan)
        metrics[f"{key}_sigma_x_m"], metrics[f"{key}_sigma_y_m"] = float(sd[0]), float(sd[1])
        summary.append(
            {
                "case": "room, guess 0.2 m/5 deg off",
                "method": method,
                "iterations": res.iterations,
                "error": f"{1e3 * np.hypot(err[0], err[1]):.1f} mm, {np.degrees(abs(err[2])):.3f} deg",
                "status": res.status.value,
            }
        )

    # 3. A featureless corridor: the registration must say it cannot fix the along-corridor axis.
    c_ref = simulate_scan(corridor_world(), [50.0, 1.0, 0.0], laser, rng).points()
    c_cur = simulate_scan(corridor_world(), [50.4, 1.05, 0.03], laser, rng).points()
    cres = register(c_cur, c_ref, config=room_cfg.replace(method="point_to_line"))
    metrics["corridor_degenerate"] = float(bool(cres.degenerate_axes))
    summary.append(
        {
            "case": "corridor",
            "method": "point_to_line",
            "iterations": cres.iterations,
            "error": "-",
            "status": f"{cres.status.value} along {','.join(cres.degenerate_axes) or '-'}",
        }
    )

    run.save_config(t1cfg, room_cfg, extra={"seed": seed, "laser": laser.to_dict()})
    run.save_metrics(metrics)
    lines = [f"{s['case']} | {s['method']} | {s['iterations']} | {s['error']} | {s['status']}" for s in summary]
    for line in lines:
        run.log(line)
    run.save_log()
    write_text(
        run.file("summary.md"),
        "| case | method | iterations | error | status |\n|---|---|---|---|---|\n"
        + "\n".join(f"| {line} |" for line in lines)
        + "\n",
    )

    if plots:
        from icpslam.viz.registration import covariance_ellipse, plot_alignment_2d

        before = se2.transform_points(init, cur)
        for method, res in registered.items():
            extra = []
            if res.covariance is not None:
                ell = covariance_ellipse(res.T_target_source[:2, 2], 1e4 * res.covariance[:2, :2], 3.0)
                extra.append(("3-sigma position ellipse (x100)", ell))
            plot_alignment_2d(
                run.file(f"room_{method}.png"),
                ref,
                before,
                se2.transform_points(res.T_target_source, cur),
                f"{method}: {res.iterations} iterations, {res.status.value}",
                extra,
            )
        plot_alignment_2d(
            run.file("corridor.png"),
            c_ref,
            c_cur,
            se2.transform_points(cres.T_target_source, c_cur),
            f"corridor: {cres.status.value} along {','.join(cres.degenerate_axes)}",
        )
    return {"summary": summary, "metrics": metrics}
