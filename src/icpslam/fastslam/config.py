"""FastSLAM options: the filter's own settings (the noise models come with the motion and sensor models)."""

from __future__ import annotations

from typing import Any, Literal

from icpslam.config import Config, field


class FastSLAMConfig(Config):
    """Settings of one FastSLAM filter; the defaults are those of Bailey's ``configfile.m`` where it has them."""

    variant: Literal["fastslam1", "fastslam2"] = field(
        "fastslam2",
        "fastslam1: sample the pose from the motion model, weight by the observation likelihood (Montemerlo 2002); "
        "fastslam2: sample the pose from the proposal that includes the current observations (Montemerlo 2003)",
    )
    n_particles: int = field(100, "number of particles", ge=1, le=1_000_000)
    resample_fraction: float = field(
        0.75, "resample when N_eff = 1 / sum(w^2) falls below this fraction of n_particles", ge=0.0, le=1.0
    )
    resampler: Literal["systematic", "stratified"] = field(
        "systematic",
        "systematic: one uniform offset (low-variance sampler); stratified: one uniform per stratum (Bailey's)",
    )
    association: Literal["known", "unknown"] = field(
        "known",
        "known: landmark identities given with the observations; unknown: per-particle maximum-likelihood "
        "association with gating",
    )
    gate_associate: float = field(
        9.21, "maximum Mahalanobis distance^2 for associating an observation (chi2 2 dof, 99 %)", "-", gt=0.0
    )
    gate_new: float = field(
        25.0,
        "minimum Mahalanobis distance^2 to every landmark for creating a new one (between the gates the "
        "observation is ignored)",
        "-",
        gt=0.0,
    )
    proposal_iterations: int = field(
        3, "relinearisations of the FastSLAM 2.0 proposal (1 = EKF, >1 = iterated EKF)", ge=1, le=10
    )
    proposal: Literal["joint", "sequential"] = field(
        "joint",
        "FastSLAM 2.0 proposal: joint = all observations of a scan linearised at one pose; sequential = one "
        "observation at a time, each at the proposal mean of the ones before it (Bailey's sample_proposal.m)",
    )
    weight_form: Literal["marginal", "sampled"] = field(
        "marginal", "FastSLAM 2.0 weight: marginal likelihood, or p(z|x)p(x|x_prev)/q(x) at the drawn pose (Bailey)"
    )
    sample_pose: bool = field(
        True,
        "draw the pose (2.0: from the proposal; 1.0: from the motion model); False keeps the mean "
        "(a degenerate filter, for noise-free tests)",
    )
    noise_inflation: float = field(
        1.0,
        "factor on the filter's control and observation noise std relative to the models given "
        "(Bailey's SWITCH_INFLATE_NOISE)",
        gt=0.0,
    )
    pose_jitter: float = field(
        1e-12, "added to the proposal covariance diagonal before its Cholesky factor", "m^2, rad^2", ge=0.0
    )

    def derived(self) -> dict[str, Any]:
        return {"resample_below_n_eff": self.resample_fraction * self.n_particles}


class MrclamConfig(Config):
    """Noise models of FastSLAM on MR.CLAM (wheel odometry v, w and a monocular camera's range-bearing)."""

    sigma_v: float = field(
        0.05, "forward-velocity white-noise density (along-track std after T s: sigma_v sqrt(T))", "m/sqrt(s)", gt=0.0
    )
    sigma_w: float = field(0.05, "angular-velocity white-noise density", "rad/sqrt(s)", gt=0.0)
    sigma_range_m: float = field(0.15, "range measurement noise std", "m", gt=0.0)
    sigma_bearing_deg: float = field(3.0, "bearing measurement noise std", "deg", gt=0.0)
    duration_s: float | None = field(None, "use only the first seconds of each robot's log (None = all)", "s", gt=0.0)
