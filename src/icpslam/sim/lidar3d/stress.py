"""Stress presets of the sparse world: the ways real LiDAR streams differ from a steady 10 Hz sweep, each alone.

| preset | what changes against ``regular`` (the sparse world, every 10 Hz sweep) |
|---|---|
| ``2hz`` | one sweep in five is kept: scans 0.5 s apart (a keyframe stream, a slow logger) |
| ``drop20`` | 20 % of the sweeps are dropped at random (seeded): gaps of 0.2 s, 0.3 s, ... between scans |
| ``turns60`` | the sensor turns back and forth about its vertical axis at up to 60 deg/s (period 2 s) |
| ``cone70`` | a forward-looking sensor with a 70 deg circular field of view (Livox-like), beams over +-35 deg |

:func:`stress_scenario` builds the scenario and the sweeps it keeps, reproducibly from a seed: ``regular``,
``2hz`` and ``drop20`` share their world, trajectory and sweeps (only the selection differs), so they can be
simulated once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from icpslam.errors import ConfigError
from icpslam.sim.lidar3d.presets import Scenario, WorldConfig, make_scenario
from icpslam.sim.lidar3d.sensor import SensorModel


@dataclass(frozen=True)
class StressPreset:
    """A change of the sparse world's regular sequence: world and sensor fields, and which sweeps are kept."""

    name: str
    description: str
    world: dict[str, Any] = field(default_factory=dict)
    sensor: dict[str, Any] = field(default_factory=dict)
    stride: int = 1
    drop_fraction: float = 0.0

    def frames(self, n_sweeps: int, seed: int) -> list[int]:
        """The sweeps kept: every ``stride``-th, then ``drop_fraction`` of them dropped at random (the first is
        always kept), drawn from a generator seeded with ``seed``."""
        kept = np.arange(0, n_sweeps, self.stride)
        if self.drop_fraction > 0 and kept.size > 1:
            rng = np.random.default_rng([seed, 2])
            drop = rng.random(kept.size) < self.drop_fraction
            drop[0] = False
            kept = kept[~drop]
        return [int(k) for k in kept]


STRESS_PRESETS: dict[str, StressPreset] = {
    p.name: p
    for p in (
        StressPreset("regular", "every 10 Hz sweep"),
        StressPreset("2hz", "one sweep in five: scans 0.5 s apart", stride=5),
        StressPreset("drop20", "20 % of the sweeps dropped at random", drop_fraction=0.2),
        StressPreset("turns60", "the sensor turns back and forth at up to 60 deg/s", world={"sway_rate": 60.0}),
        StressPreset(
            "cone70",
            "a forward cone of 70 deg (beams over +-35 deg)",
            sensor={
                "cone_deg": 70.0,
                "elevation_min_deg": -35.0,
                "elevation_max_deg": 35.0,
                "elevation_split_deg": None,
            },
        ),
    )
}


def stress_scenario(
    name: str, sensor: SensorModel, *, length: float, seed: int = 0, world: WorldConfig | None = None
) -> tuple[Scenario, list[int]]:
    """The scenario of stress preset ``name`` on the sparse world (``world``: its base config, default two laps of
    ``length`` m) with ``sensor`` changed as the preset says, and the sweeps it keeps."""
    if name not in STRESS_PRESETS:
        raise ConfigError(f"unknown stress preset {name!r}; known: {', '.join(STRESS_PRESETS)}")
    p = STRESS_PRESETS[name]
    base = world or WorldConfig(preset="sparse", length=length, laps=2)
    scenario = make_scenario(base.replace(**p.world), sensor.replace(**p.sensor), seed=seed)
    return scenario, p.frames(scenario.simulator().n_frames, seed)
