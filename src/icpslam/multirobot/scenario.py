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

The rendezvous of the simulated robots (:func:`simulate_rendezvous`) fall on the paper's grid of 1.6 Hz while both
drive (:func:`rendezvous_steps`); each is a mutual range-bearing measurement from the true poses with the sensor's
noise. :func:`robot_inputs` turns the two logs and their rendezvous into the pipeline's input
(:class:`~icpslam.multirobot.pipeline.RobotInput`), as the study and the demo run it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.errors import ConfigError
from icpslam.fastslam.presets import bicycle_model
from icpslam.geometry.se2 import compose_poses
from icpslam.multirobot.pipeline import RobotInput
from icpslam.multirobot.rendezvous import RendezvousMeasurement, Sighting, mutually_visible, simulate_measurement
from icpslam.sim.landmarks import PAPER_BOUNDS, PAPER_T_1_2, LandmarkWorld, SimConfig, VehicleSpec, paper_scenario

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


RendezvousMode = Literal["always", "sensor"]


def rendezvous_steps(n_steps: int, dt: float, rate_hz: float) -> list[int]:
    """The rendezvous grid: control step round(k / rate / dt) for k = 1, 2, ... up to ``n_steps`` (the steps both
    robots drive)."""
    n_rdv = math.floor(n_steps * dt * rate_hz + 1e-9)
    return [s for s in (round(k / rate_hz / dt) for k in range(1, n_rdv + 1)) if s <= n_steps]


def simulate_rendezvous(
    log_a: LandmarkLog,
    log_b: LandmarkLog,
    steps: Sequence[int],
    config: SimConfig,
    rng: np.random.Generator,
    mode: RendezvousMode = "always",
) -> tuple[list[RendezvousMeasurement], int]:
    """A mutual measurement (true poses plus the sensor's noise, at time step * dt) at every step; in ``sensor``
    mode only where each robot is inside the other's range and field of view. Returns the measurements and the
    number of steps skipped where only one robot could see the other."""
    if log_a.true_poses is None or log_b.true_poses is None:
        raise ConfigError("simulated rendezvous need the logs' true poses")
    dt = config.dt_control_s
    out, one_sided = [], 0
    for s in steps:
        pa, pb = log_a.true_poses[s], log_b.true_poses[s]
        if mode == "sensor" and not mutually_visible(pa, pb, config.max_range_m, math.radians(config.fov_deg)):
            one_sided += int(mutually_visible(pa, pb, config.max_range_m, 2 * math.pi))
            continue
        out.append(simulate_measurement(pa, pb, config.sigma_range_m, config.sigma_bearing_rad, rng, float(s * dt)))
    return out, one_sided


def robot_inputs(
    logs: tuple[LandmarkLog, LandmarkLog],
    measurements: Sequence[RendezvousMeasurement],
    config: SimConfig,
    noise_inflation: float,
    rngs: tuple[np.random.Generator, np.random.Generator],
) -> list[RobotInput]:
    """Robots 1 and 2 as the pipeline takes them: their logs, the bicycle model of ``config`` (noise times
    ``noise_inflation``) and sensor noise, their filters' streams, and each measurement as a's sighting of b and
    b's of a at the same time."""
    ab = [Sighting(m.t, m.r_ab, m.phi_ab) for m in measurements]
    ba = [Sighting(m.t, m.r_ba, m.phi_ba) for m in measurements]
    motion = bicycle_model(config, noise_inflation)
    sig_r, sig_phi = config.sigma_range_m, config.sigma_bearing_rad
    return [
        RobotInput(1, logs[0], motion, sig_r, sig_phi, rngs[0], {2: ab}),
        RobotInput(2, logs[1], motion, sig_r, sig_phi, rngs[1], {1: ba}),
    ]
