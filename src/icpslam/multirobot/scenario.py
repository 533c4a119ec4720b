"""The two-robot world of the multi-robot PLICP paper's Fig. 2, with routes designed for progressive overlap.

The paper (Xu, Jiang, Chen, section IV) publishes neither its landmarks nor its routes, only the figure's extent
(x in [-50, 50] m, y in [-40, 40] m), the true alignment [74.555 m, -76.090 m, 2.618 rad], that PLICP could not
update the estimate during the first 27 rendezvous steps (1.6 Hz), and a Fig. 3 whose rendezvous-step axis ends
near 100. ``progressive`` is laid out to match those facts:

- robot 1 starts in the top-left corner heading east, robot 2's start frame is the paper's alignment from it (the
  bottom-right corner, heading 150 deg, towards the centre);
- both routes first cross the world diagonally towards each other, 10-20 m apart, so their sensor footprints
  (30 m, 180 deg) begin to overlap after about 10 s and the maps share more than c = 5 landmarks from about
  rendezvous step 28 (17.5 s); they then pass each other, so each robot enters the region the other mapped first
  and the overlap keeps growing (8 common landmarks at step 28, 19 at step 40, 23 at step 60 in world 0);
- each route then sweeps its own half (robot 1 the right and top, robot 2 the left and bottom) and ends after
  about 190 m, i.e. about 100 rendezvous steps at 3 m/s.

``crossing`` is the earlier layout (:func:`icpslam.sim.landmarks.paper_scenario`: two 270 m routes crossing the
world in opposite senses; first update at step 50), kept for comparison.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from icpslam.errors import ConfigError
from icpslam.geometry.se2 import compose_poses
from icpslam.sim.landmarks import PAPER_BOUNDS, PAPER_T_1_2, LandmarkWorld, VehicleSpec, paper_scenario

Scenario = Literal["progressive", "crossing"]

START_1 = (-40.0, 37.0, 0.0)  # robot 1's start pose in the world (its map frame), top-left corner heading east
ROUTE_1 = ((-20, 34), (0, 18), (15, 0), (32, -20), (44, -5), (40, 22), (18, 34), (0, 32))
ROUTE_2 = ((15, -32), (-3, -16), (-18, 0), (-36, 18), (-46, 0), (-42, -26), (-18, -36), (0, -34))


def scenario(
    name: Scenario, rng: np.random.Generator, n_landmarks: int = 60, min_separation: float = 5.0
) -> tuple[LandmarkWorld, list[VehicleSpec]]:
    """The world (landmarks uniform over the Fig. 2 extent, from ``rng``) and the two robots of a layout."""
    if name == "crossing":
        return paper_scenario(rng, n_landmarks, min_separation)
    if name != "progressive":
        raise ConfigError(f"unknown multi-robot scenario {name!r}: use progressive or crossing")
    world = LandmarkWorld.random(n_landmarks, PAPER_BOUNDS, rng, min_separation=min_separation, name="paper")
    start1 = np.array(START_1)
    start2 = compose_poses(start1, np.array(PAPER_T_1_2))
    route1 = np.array(ROUTE_1, dtype=float)
    route2 = np.array(ROUTE_2, dtype=float)
    return LandmarkWorld(world.landmarks, route1, "paper_progressive"), [
        VehicleSpec(route1, start1, "robot1"),
        VehicleSpec(route2, start2, "robot2"),
    ]
