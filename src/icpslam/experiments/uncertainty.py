"""Uncertainty and degeneracy of 2D registration, measured on simulated scans with ground truth.

* ``covariance_monte_carlo``: scan the same room many times with fresh range noise, register each pair with
  PLICP from a perturbed first guess, and compare the spread of the errors with the predicted covariance.
* ``degeneracy_table``: the relative eigenvalues of the normalized point-to-plane Hessian (see
  :mod:`icpslam.registration.degeneracy`) for a room and a featureless corridor, per method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from icpslam.geometry import se2
from icpslam.registration import RegistrationConfig, register
from icpslam.runs.folder import RunFolder
from icpslam.sim.laser2d import LaserModel, corridor_world, room_world, simulate_scan

POSE_REF = (3.5, 3.0, 0.2)
POSE_CUR = (3.7, 2.9, 0.25)


@dataclass(frozen=True)
class CovarianceCheck:
    covariance: str
    noise_model: str
    beam_spacing_deg: float
    range_noise_m: float
    trials: int
    valid_fraction: float
    mc_std: tuple[float, float, float]  # (x m, y m, theta rad) spread of the errors
    predicted_std: tuple[float, float, float]  # sqrt of the diagonal of the mean predicted covariance

    @property
    def ratio(self) -> tuple[float, float, float]:
        return tuple(float(p / m) for p, m in zip(self.predicted_std, self.mc_std, strict=True))  # type: ignore[return-value]


def covariance_monte_carlo(
    laser: LaserModel,
    trials: int,
    rng: np.random.Generator,
    covariance: str = "censi",
    noise_model: str = "range",
    guess_std: tuple[float, float, float] = (0.02, 0.02, 0.01),
) -> CovarianceCheck:
    """Monte Carlo spread of PLICP errors against the predicted covariance in the simulated room."""
    T_true = se2.inverse(se2.from_xytheta(POSE_REF)) @ se2.from_xytheta(POSE_CUR)  # T_ref_cur
    cfg = RegistrationConfig(
        method="point_to_line",
        ordered_target=True,
        max_correspondence_distance=0.3,
        covariance=covariance,
        noise_model=noise_model,
        measurement_noise_std=laser.range_noise_std if covariance == "censi" else None,
    )
    errors, covs, valid = [], [], 0
    for _ in range(trials):
        ref = simulate_scan(room_world(), POSE_REF, laser, rng).points()
        cur = simulate_scan(room_world(), POSE_CUR, laser, rng).points()
        init = T_true @ se2.from_xytheta(rng.normal(0.0, guess_std))
        res = register(cur, ref, init=init, config=cfg)
        if not res.valid or res.covariance is None:
            continue
        valid += 1
        errors.append(se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source))
        covs.append(res.covariance)
    mc = np.asarray(errors).std(axis=0)
    pred = np.sqrt(np.diag(np.mean(covs, axis=0)))
    return CovarianceCheck(
        covariance=covariance,
        noise_model=noise_model,
        beam_spacing_deg=float(np.degrees(laser.angle_increment)),
        range_noise_m=laser.range_noise_std,
        trials=trials,
        valid_fraction=valid / trials,
        mc_std=(float(mc[0]), float(mc[1]), float(mc[2])),
        predicted_std=(float(pred[0]), float(pred[1]), float(pred[2])),
    )


def sick_like(beam_spacing_deg: float = 1.0, range_noise_m: float = 0.01) -> LaserModel:
    """A 180 deg scanner with the given beam spacing and range noise, 10 m range."""
    return LaserModel(
        angle_min=-np.pi / 2,
        angle_increment=np.deg2rad(beam_spacing_deg),
        beams=round(180 / beam_spacing_deg) + 1,
        range_max=10.0,
        range_noise_std=range_noise_m,
    )


@dataclass(frozen=True)
class DegeneracyRow:
    scene: str
    method: str
    status: str
    degenerate_axes: tuple[str, ...]
    relative_eigenvalues: tuple[float, ...]
    error_along_x_m: float


def degeneracy_table(rng: np.random.Generator) -> list[DegeneracyRow]:
    laser = sick_like(1.0, 0.01)
    scenes = {
        "room": (room_world(), POSE_REF, POSE_CUR),
        "corridor": (corridor_world(), (50.0, 1.0, 0.0), (50.3, 1.05, 0.02)),
    }
    rows = []
    cfg = RegistrationConfig(ordered_target=True, max_correspondence_distance=0.5, max_iterations=100)
    for scene, (world, p_ref, p_cur) in scenes.items():
        ref = simulate_scan(world, p_ref, laser, rng).points()
        cur = simulate_scan(world, p_cur, laser, rng).points()
        T_true = se2.inverse(se2.from_xytheta(p_ref)) @ se2.from_xytheta(p_cur)
        for method in ("point_to_point", "point_to_line", "point_to_plane", "gicp"):
            res = register(cur, ref, method=method, config=cfg)
            err = se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source)
            ev = res.hessian_eigenvalues if res.hessian_eigenvalues is not None else np.full(3, np.nan)
            rows.append(
                DegeneracyRow(
                    scene, method, res.status.value, res.degenerate_axes, tuple(float(v) for v in ev), float(err[0])
                )
            )
    return rows


def uncertainty_study(trials: int, seed: int, folder: RunFolder) -> str:
    """``icpslam experiment uncertainty``: predicted covariance (Censi, Hessian) against the Monte Carlo spread of
    SICK-like scans, and the degeneracy table, into the open run folder (covariance.md, degeneracy.md, config,
    metrics); returns both tables as markdown."""
    lines = [
        "| covariance | noise model | beam spacing (deg) | range noise (m) | MC std x, y (mm), theta (mrad) "
        "| predicted std | predicted / MC |",
        "|---|---|---|---|---|---|---|",
    ]
    metrics: dict[str, float] = {}
    settings = [(1.0, 0.01), (1.0, 0.005), (0.5, 0.01), (0.5, 0.002), (0.25, 0.01)]
    for covariance in ("censi", "hessian"):
        for spacing, noise in settings:
            chk = covariance_monte_carlo(
                sick_like(spacing, noise), trials, np.random.default_rng([seed, round(spacing * 100)]), covariance
            )
            mc = np.asarray(chk.mc_std) * 1e3
            pr = np.asarray(chk.predicted_std) * 1e3
            ratio = ", ".join(f"{r:.2f}" for r in chk.ratio)
            lines.append(
                f"| {covariance} | {chk.noise_model if covariance == 'censi' else '-'} | {spacing:g} | {noise:g} "
                f"| {mc[0]:.2f}, {mc[1]:.2f}, {mc[2]:.2f} | {pr[0]:.2f}, {pr[1]:.2f}, {pr[2]:.2f} | {ratio} |"
            )
            key = f"{covariance}_{spacing:g}deg_{round(noise * 1000)}mm"
            for axis, r in zip(("x", "y", "theta"), chk.ratio, strict=True):
                metrics[f"{key}_ratio_{axis}"] = r
            folder.log(f"{key}: {chk}")
    deg_lines = [
        "| scene | method | status | degenerate axes | relative eigenvalues | error along x (m) |",
        "|---|---|---|---|---|---|",
    ]
    for row in degeneracy_table(np.random.default_rng(seed)):
        ev = ", ".join(f"{v:.4f}" for v in row.relative_eigenvalues)
        deg_lines.append(
            f"| {row.scene} | {row.method} | {row.status} | {','.join(row.degenerate_axes) or '-'} | {ev} "
            f"| {row.error_along_x_m:.3f} |"
        )
        metrics[f"degeneracy_{row.scene}_{row.method}_min_rel_eigenvalue"] = min(row.relative_eigenvalues)
    folder.write_text("covariance.md", "\n".join(lines) + "\n")
    folder.write_text("degeneracy.md", "\n".join(deg_lines) + "\n")
    folder.save_config(extra={"trials": trials, "seed": seed, "settings": [list(s) for s in settings]})
    folder.save_metrics(metrics)
    return "\n".join(lines + [""] + deg_lines)
