"""FastSLAM 1.0 / 2.0 on landmark maps, vectorised over particles (see docs/fastslam.md).

from icpslam.fastslam.presets import bicycle_model, preset
from icpslam.sim.landmarks import bailey_world, simulate
from icpslam.fastslam import run_fastslam

sim_cfg, fs_cfg = preset("bailey")
log = simulate(bailey_world(), sim_cfg, np.random.default_rng(1))
res = run_fastslam(log, fs_cfg, bicycle_model(sim_cfg), sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad,
                   np.random.default_rng(2))
res.final.map.means, res.final.map.covs      # weighted local map (paper eqs 5-6), local frame
res.final.pose, res.final.pose_cov           # weighted pose (eqs 7-8)
"""

from icpslam.datasets.landmark_log import LandmarkLog, Scan
from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
from icpslam.fastslam.estimate import FastSLAMEstimate, LocalMap, estimate, weighted_map, weighted_pose
from icpslam.fastslam.filter import FastSLAM, UpdateInfo
from icpslam.fastslam.models import BicycleModel, MotionModel, UnicycleModel
from icpslam.fastslam.particles import ParticleSet, stratified_resample, systematic_resample
from icpslam.fastslam.run import FastSLAMResult, run_fastslam

__all__ = [
    "BicycleModel",
    "FastSLAM",
    "FastSLAMConfig",
    "FastSLAMEstimate",
    "FastSLAMResult",
    "LandmarkLog",
    "LocalMap",
    "MotionModel",
    "MrclamConfig",
    "ParticleSet",
    "Scan",
    "UnicycleModel",
    "UpdateInfo",
    "estimate",
    "run_fastslam",
    "stratified_resample",
    "systematic_resample",
    "weighted_map",
    "weighted_pose",
]
