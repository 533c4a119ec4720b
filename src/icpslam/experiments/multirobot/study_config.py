"""The study's configuration: the paper's published numbers, the noise settings, :class:`StudyConfig`.

A setting multiplies the paper's base noise: ``paper`` (section IV), ``obs_xN`` (observation noise times N, Table
II) or ``ctrl_xN`` (control noise times N, Table III); :func:`setting_configs` gives its simulator and filter
configs. :meth:`StudyConfig.fingerprint` is what a trial's result depends on (a study folder resumes only with the
same fingerprint).
"""

from __future__ import annotations

import hashlib
import json
import re
from typing import Any

from icpslam.config import Config, field
from icpslam.errors import ConfigError
from icpslam.fastslam.config import FastSLAMConfig
from icpslam.fastslam.presets import preset
from icpslam.multirobot.alignment import MapAlignmentConfig
from icpslam.multirobot.pipeline import METHODS
from icpslam.multirobot.scenario import RendezvousMode, Scenario
from icpslam.sim.landmarks import SimConfig

# The paper's numbers (section IV; Tables II and III).
PAPER_MAE = {"rendezvous": (1.086, 1.143, 0.023), "plicp": (0.698, 0.733, 0.015)}
PAPER_TABLE2 = {  # observation noise multiple -> (rendezvous MAE, PLICP MAE) per (t_x, t_y, theta)
    2: ((2.051, 2.200, 0.045), (1.496, 1.483, 0.028)),
    4: ((3.930, 4.285, 0.083), (3.482, 3.824, 0.070)),
    8: ((7.868, 8.235, 0.173), (7.706, 8.140, 0.169)),
}
PAPER_TABLE3 = {  # control noise multiple
    2: ((1.686, 1.914, 0.036), (1.476, 1.665, 0.029)),
    4: ((2.679, 2.748, 0.049), (2.416, 2.466, 0.044)),
    8: ((7.371, 7.300, 0.157), (7.283, 7.233, 0.156)),
}
PAPER_TABLE2_C = {2: (27.0, 32.5, 36.1), 4: (11.3, 10.7, 15.7), 8: (2.0, 1.1, 2.3)}  # improvement %, as printed
PAPER_TABLE3_C = {2: (12.4, 13.0, 18.4), 4: (9.7, 10.2, 11.0), 8: (1.2, 0.9, 0.7)}
PAPER_FIRST_UPDATE_STEP = 28  # "the same as the initial guess during the forefront 27 rendezvous steps"


DEFAULT_SETTINGS = ("paper", "obs_x2", "obs_x4", "obs_x8", "ctrl_x2", "ctrl_x4", "ctrl_x8")
PARAMS = ("t_x", "t_y", "theta")
_SETTING = re.compile(r"^(paper|obs_x(\d+(?:\.\d+)?)|ctrl_x(\d+(?:\.\d+)?))$")


def setting_multipliers(name: str) -> tuple[float, float]:
    """(observation noise multiple, control noise multiple) of a setting: ``paper``, ``obs_xN``, ``ctrl_xN``."""
    m = _SETTING.match(name)
    if not m:
        raise ConfigError(f"unknown setting {name!r}: use paper, obs_xN or ctrl_xN (e.g. obs_x2, ctrl_x8)")
    multiple = float(m.group(2) or m.group(3) or 1.0)
    if not multiple > 0:  # zero noise: a singular covariance in every filter update
        raise ConfigError(f"setting {name!r}: the noise multiple N of obs_xN / ctrl_xN must be above 0")
    return (multiple, 1.0) if m.group(2) else (1.0, multiple)


class StudyConfig(Config):
    """Settings of the Monte Carlo study (paper defaults)."""

    trials: int = field(200, "trials per setting (the paper: 200)", "trials", ge=1, le=1_000_000)
    seed: int = field(2012, "study seed: trial i uses numpy Generator seeded with (seed, i)", ge=0)
    world_seed: int = field(0, "seed of the fixed landmark layout (one world for all trials, as the paper)", ge=0)
    n_landmarks: int = field(60, "landmarks in the world (uniform over the paper's Fig. 2 extent)", "landmarks", ge=0)
    scenario: Scenario = field(
        "progressive",
        "routes: progressive (designed for the paper's progressive overlap, about 100 rendezvous steps) or "
        "crossing (the earlier 270 m routes)",
    )
    sigma_steer_deg: float = field(
        1.0,
        "base control noise std on the steer angle (the paper: pi/180 rad; Bailey's simulator default is 3 deg); "
        "the other base noises are the paper preset's (0.3 m/s, 0.1 m, 1 deg)",
        "deg",
        ge=0.0,
    )
    settings: tuple[str, ...] = field(
        DEFAULT_SETTINGS, "noise settings: paper (base noise), obs_xN (Table II), ctrl_xN (Table III)"
    )
    methods: tuple[str, ...] = field(tuple(METHODS), "alignment methods compared (rendezvous is always included)")
    rendezvous_rate_hz: float = field(1.6, "rendezvous frequency (the paper: 1.6 Hz)", "Hz", gt=0.0)
    rendezvous_mode: RendezvousMode = field(
        "always",
        "always: a mutual measurement at every rendezvous step (the paper's assumption); sensor: only when each "
        "robot is inside the other's max range and field of view",
    )
    n_particles: int = field(100, "FastSLAM particles per robot (the paper: 100)", "particles", ge=1)
    max_time_s: float | None = field(
        None, "stop every run after this much simulated time (None = full routes)", "s", gt=0
    )
    alignment: MapAlignmentConfig = field(
        MapAlignmentConfig(), "Table I options (a = max_iterations, b = max_distance_m, c = min_correspondences)"
    )
    store_steps: bool = field(True, "store every rendezvous step's estimates in the trial records (for Fig. 3)")
    decimals: int = field(5, "decimals kept for estimates in the trial records", ge=1, le=17)

    def derived(self) -> dict[str, Any]:
        return {"multipliers": {s: list(setting_multipliers(s)) for s in self.settings}}

    def checked(self) -> StudyConfig:
        for s in self.settings:
            setting_multipliers(s)
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise ConfigError(f"unknown methods {unknown}; known: {', '.join(METHODS)}")
        if len(set(self.settings)) != len(self.settings):
            raise ConfigError(f"duplicate settings in {self.settings}")
        methods = tuple(dict.fromkeys(("rendezvous", *self.methods)))
        return self if methods == self.methods else self.replace(methods=methods)

    def fingerprint(self) -> str:
        """What the results depend on: everything except the number of trials and the list of settings, and the
        simulator and filter configs the study builds from its presets (a changed library default, e.g. of
        ``FastSLAMConfig``, changes them without changing a field of this config: a study folder must not resume
        and mix trials of the two)."""
        sim, filt = setting_configs(self, "paper")  # the other settings only scale this one's noise
        doc = {
            **self.model_dump(mode="json", exclude={"trials", "settings"}),
            "sim": sim.model_dump(mode="json"),
            "filter": filt.model_dump(mode="json"),
        }
        return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]


def setting_configs(cfg: StudyConfig, setting: str) -> tuple[SimConfig, FastSLAMConfig]:
    """The simulator and filter configs of a setting: the ``paper`` preset with the study's base noise (steer:
    ``sigma_steer_deg``) multiplied as the setting says, and the study's number of particles."""
    obs_m, ctrl_m = setting_multipliers(setting)
    base, _ = preset("paper")
    return preset(
        "paper",
        {"sigma_range_m": base.sigma_range_m * obs_m, "sigma_bearing_deg": base.sigma_bearing_deg * obs_m,
         "sigma_speed_mps": base.sigma_speed_mps * ctrl_m, "sigma_steer_deg": cfg.sigma_steer_deg * ctrl_m},
        {"n_particles": cfg.n_particles},
    )  # fmt: skip


def study_config(**values: Any) -> StudyConfig:
    """A checked :class:`StudyConfig` (nested ``alignment`` given as a dict of fields)."""
    al = values.pop("alignment", None)
    if isinstance(al, dict):
        values["alignment"] = MapAlignmentConfig.create(**al)
    return StudyConfig.create(**values).checked()
