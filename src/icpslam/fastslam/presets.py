"""Simulated FastSLAM set-ups: Bailey's simulator (:mod:`icpslam.sim.landmarks`) and the filter, configured together.

Presets (:func:`preset`): ``bailey`` = the defaults of Bailey's configfile.m; ``bailey_algorithm`` = the same with
the filter's choices set to those of his fastslam2_sim.m (:data:`BAILEY_ALGORITHM`); ``paper`` = the settings of Xu
et al., section IV (control at 8 Hz, observations at 1 Hz, one pass along each route). Every value can be overridden.
:func:`bicycle_model` is the filter's motion model of a simulated vehicle: the simulator's wheelbase and control
noise.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

from icpslam.errors import ConfigError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.models import BicycleModel
from icpslam.sim.landmarks import SimConfig

# Every choice of Bailey and Nieto's fastslam2_sim.m where our filter offers another: his sample_proposal.m (one
# observation at a time, each linearised once at the proposal mean of the ones before it; the weight p(z|x_s)
# p(x_s|x_prev) / q(x_s) at the drawn pose) and his stratified_resample.m. With these the filter is his step by step
# (same random numbers: same particles to round-off; tests/test_bailey_reference.py).
BAILEY_ALGORITHM: Mapping[str, Any] = MappingProxyType(
    {"proposal": "sequential", "proposal_iterations": 1, "weight_form": "sampled", "resampler": "stratified"}
)

# Overrides of each preset relative to the defaults of SimConfig and FastSLAMConfig.
PRESETS: Mapping[str, tuple[Mapping[str, Any], Mapping[str, Any]]] = MappingProxyType(
    {
        "bailey": (MappingProxyType({}), MappingProxyType({})),
        "bailey_algorithm": (MappingProxyType({}), BAILEY_ALGORITHM),
        "paper": (
            MappingProxyType({"dt_control_s": 0.125, "dt_observe_s": 1.0, "n_loops": 1}),
            MappingProxyType({}),
        ),
    }
)


def preset(
    name: str, sim: Mapping[str, Any] | None = None, fastslam: Mapping[str, Any] | None = None
) -> tuple[SimConfig, FastSLAMConfig]:
    """The configs of a preset (``bailey``, ``bailey_algorithm`` or ``paper``) with any field overridden."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    s, f = PRESETS[name]
    return SimConfig.create(**{**s, **(sim or {})}), FastSLAMConfig.create(**{**f, **(fastslam or {})})


def bicycle_model(sim: SimConfig, inflation: float = 1.0) -> BicycleModel:
    """The bicycle model with the simulator's wheelbase and control noise (std times ``inflation``), for the
    filter."""
    return BicycleModel(sim.wheelbase_m, sim.sigma_speed_mps * inflation, math.radians(sim.sigma_steer_deg) * inflation)
