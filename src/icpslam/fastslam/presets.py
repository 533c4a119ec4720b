"""Simulated FastSLAM set-ups: Bailey's simulator (:mod:`icpslam.sim.landmarks`) and the filter, configured together.

Presets (:func:`preset`): ``bailey`` = the defaults of Bailey's configfile.m; ``paper`` = the settings of Xu et
al., section IV (control at 8 Hz, observations at 1 Hz, one pass along each route). Every value can be overridden.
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

# Overrides of each preset relative to the defaults of SimConfig and FastSLAMConfig.
PRESETS: Mapping[str, tuple[Mapping[str, Any], Mapping[str, Any]]] = MappingProxyType(
    {
        "bailey": (MappingProxyType({}), MappingProxyType({})),
        "paper": (
            MappingProxyType({"dt_control_s": 0.125, "dt_observe_s": 1.0, "n_loops": 1}),
            MappingProxyType({}),
        ),
    }
)


def preset(
    name: str, sim: Mapping[str, Any] | None = None, fastslam: Mapping[str, Any] | None = None
) -> tuple[SimConfig, FastSLAMConfig]:
    """The configs of a preset (``bailey`` or ``paper``) with any field overridden."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; known: {sorted(PRESETS)}")
    s, f = PRESETS[name]
    return SimConfig.create(**{**s, **(sim or {})}), FastSLAMConfig.create(**{**f, **(fastslam or {})})


def bicycle_model(sim: SimConfig, inflation: float = 1.0) -> BicycleModel:
    """The bicycle model with the simulator's wheelbase and control noise (std times ``inflation``), for the
    filter."""
    return BicycleModel(sim.wheelbase_m, sim.sigma_speed_mps * inflation, math.radians(sim.sigma_steer_deg) * inflation)
