"""Our FastSLAM on exactly the inputs of a Bailey reference run, and both estimates scored the same way.

A reference run (:mod:`icpslam.datasets.bailey_reference`) records the noisy controls and observations that
Bailey's ``fastslam2_sim.m`` fed its FastSLAM 2.0, with the true path and that filter's own estimate at every
step. :func:`reference_log` turns it into a :class:`~icpslam.datasets.landmark_log.LandmarkLog` (every observation step
a scan, also those that saw nothing; bearings as recorded, unwrapped: the filter wraps innovations), and
:func:`replay` runs our filter on it with the models of Bailey's ``configfile.m`` (the ``bailey`` preset:
bicycle model, control noise sigma_V = 0.3 m/s and sigma_G = 3 deg per control step, observation noise
sigma_r = 0.1 m and sigma_b = 1 deg) and known association, as the reference. :func:`reference_metrics` scores the
reference's estimate with the same functions as ours (:func:`~icpslam.fastslam.evaluate.run_metrics`), so that
both columns of a comparison mean the same thing; the reference's own ``summary.json`` figures are kept beside.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.bailey_reference import BaileyReference
from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import InputError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.estimate import LocalMap
from icpslam.fastslam.evaluate import map_errors, path_errors, run_metrics
from icpslam.fastslam.presets import bicycle_model
from icpslam.fastslam.run import FastSLAMResult, run_fastslam
from icpslam.sim.landmarks import SimConfig

FloatArray = NDArray[np.float64]


def reference_log(ref: BaileyReference) -> LandmarkLog:
    """The reference's inputs as a log: controls at every step, one scan per observation step (world frame = the
    vehicle's start frame, as in the reference)."""
    counts = np.searchsorted(ref.obs_step, ref.observation_steps, side="right") - np.searchsorted(
        ref.obs_step, ref.observation_steps, side="left"
    )
    return LandmarkLog(
        t=ref.t,
        controls=ref.controls,
        scan_step=ref.observation_steps.astype(np.intp),
        scan_offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.intp),
        z=ref.obs_z,
        ids=ref.obs_ids.astype(np.intp),
        n_landmarks=ref.n_landmarks,
        true_poses=ref.true_poses,
        true_landmarks=ref.true_landmarks,
        true_controls=ref.true_controls,
        name=f"bailey_reference_seed{ref.seed}",
    )


def check_configuration(ref: BaileyReference, sim: SimConfig) -> None:
    """The control period of the reference must be the simulator configuration's (the filter's motion model and
    the NEES bands assume it)."""
    if not np.allclose(ref.dt, sim.dt_control_s, rtol=0.0, atol=1e-9):
        raise InputError(
            f"{ref.path}: control period {float(np.median(ref.dt))} s, but the configuration has "
            f"dt_control_s = {sim.dt_control_s} s"
        )


def reference_metrics(
    ref: BaileyReference, log: LandmarkLog, estimate: Literal["best", "wmean"] = "best"
) -> dict[str, float | int]:
    """The reference's estimate scored with our metric functions: ``best`` = its max-weight particle (the pose its
    code shows and the top-level figures of its summary.json), ``wmean`` = the weight-normalised mean of its
    particles (summary.json's ``weighted_mean_estimate``)."""
    path, lms = (
        (ref.estimate_best, ref.landmarks_best) if estimate == "best" else (ref.estimate_wmean, ref.landmarks_wmean)
    )
    pe, he = path_errors(path, ref.true_poses)
    seen = np.flatnonzero(np.all(np.isfinite(lms), axis=1)).astype(np.intp)
    me = map_errors(LocalMap(seen, lms[seen], np.zeros((seen.size, 2, 2))), log.start_pose, ref.true_landmarks)
    return {
        # Over every pose k = 0..K like ours (summary.json averages k = 1..K: the same to 3e-5 relative).
        "pose_rmse_m": float(np.sqrt(np.mean(pe**2))),
        "heading_rmse_deg": float(np.degrees(np.sqrt(np.mean(he**2)))),
        "final_pose_error_m": float(pe[-1]),
        "final_heading_error_deg": float(np.degrees(abs(he[-1]))),
        "landmark_rmse_m": me.rmse_m,
        "landmark_rmse_aligned_m": me.aligned_rmse_m,
        "n_map_landmarks": me.n,
        "n_resamples": int(ref.resampled.sum()),
        "n_eff_min": float(ref.resample_n_eff.min()),
    }


@dataclass(frozen=True)
class ReplayResult:
    """Our run on a reference's inputs: the log, our result and metrics, and the reference scored the same way."""

    reference: BaileyReference
    log: LandmarkLog
    result: FastSLAMResult
    metrics: dict[str, float | int]
    reference_metrics: dict[str, float | int]  # its max-weight particle
    reference_wmean_metrics: dict[str, float | int]  # its weighted mean

    def reference_path(self) -> FloatArray:
        """The reference's estimate (max-weight particle) at every step, (K+1, 3), world frame."""
        return self.reference.estimate_best

    def summary(self) -> dict[str, Any]:
        """Flat metrics: ours as they are, the reference's under ``reference_`` (recomputed) and
        ``reference_summary_`` (its own summary.json numbers), its weighted mean under ``reference_wmean_``."""
        out: dict[str, Any] = dict(self.metrics)
        out.update({f"reference_{k}": v for k, v in self.reference_metrics.items()})
        out.update({f"reference_wmean_{k}": v for k, v in self.reference_wmean_metrics.items()})
        out.update(
            {
                f"reference_summary_{k}": v
                for k, v in self.reference.summary.items()
                if isinstance(v, (int, float)) and not isinstance(v, bool)
            }
        )
        out["reference_seed"] = self.reference.seed
        return out


def replay(
    ref: BaileyReference,
    config: FastSLAMConfig,
    sim: SimConfig,
    rng: np.random.Generator,
    *,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayResult:
    """Run our filter (``config``; known association as the reference) on the reference's controls and
    observations, with the motion and sensor noise of ``sim`` (the ``bailey`` preset of
    :func:`icpslam.fastslam.presets.preset` has the reference's values)."""
    if config.association != "known":
        raise InputError("a replay of Bailey's reference uses known association, as the reference does")
    check_configuration(ref, sim)
    log = reference_log(ref)
    res = run_fastslam(
        log, config, bicycle_model(sim), sim.sigma_range_m, sim.sigma_bearing_rad, rng, progress=progress
    )
    return ReplayResult(
        ref, log, res, run_metrics(log, res), reference_metrics(ref, log), reference_metrics(ref, log, "wmean")
    )
