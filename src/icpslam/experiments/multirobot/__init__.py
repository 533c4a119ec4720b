"""The multi-robot PLICP paper's Monte Carlo study (Xu, Jiang, Chen, section IV), run on Dask distributed.

One trial: two robots in a landmark world laid out like the paper's Fig. 2 (:mod:`icpslam.multirobot.scenario`:
routes designed for progressive overlap, robot 2's start frame at [74.555 m, -76.090 m, 2.618 rad] in robot 1's),
the ``paper`` preset (section IV: 3 m/s, 4 m wheelbase, 30 deg steer, control at 8 Hz, landmark scans at 1 Hz
within 30 m and 180 deg, 100 particles) with the paper's base noise, control (0.3 m/s, pi/180 rad) and observation
(0.1 m, pi/180 rad) (``sigma_steer_deg``: the preset's steer noise is Bailey's 3 deg), FastSLAM 2.0 per robot.
Rendezvous every 1 / 1.6 s while both robots drive (``always``, the paper's assumption), or only when each robot is
inside the other's range and field of view (``sensor``). At each rendezvous step k the mutual measurement and both
weighted poses (eqs 7-8) give the rendezvous transform (eqs 9-12); every method then refines it from the two
weighted maps at that moment (eqs 5-6): ``plicp`` is the paper's Table I, the others are the variants of
:mod:`icpslam.multirobot.alignment`, the ``fused_*`` ones with the joint covariance calibrated from the particles
(:mod:`icpslam.multirobot.calibration`), and ``oracle`` (a diagnostic, not a method) aligns the maps on the
simulator's true landmark identities; ``fused_mc_plicp`` (diagnostic, from the records) fuses rendezvous and PLICP
with their joint error covariance measured over the other trials. A trial is the multi-robot pipeline
(:mod:`icpslam.multirobot.pipeline`) run at every rendezvous.

Trials are seeded from (study seed, trial index) only, so a trial's result does not depend on where or in which
order it runs, nor on the setting (the noise multipliers reuse the same random streams: common random numbers).
The world is one fixed layout (``world_seed``), as the paper's single environment.

Reported, per setting (noise multipliers) and method: the mean absolute error of (t_x, t_y, theta) of the estimate
at the end of each trial (the paper's 200-trial MAE; the primary figure), the same averaged over every rendezvous
step, the standard deviation over trials at every rendezvous step (the paper's Fig. 3), and the first step at
which the map alignment could update the estimate (the paper: step 28).

Modules: :mod:`~icpslam.experiments.multirobot.study_config` (the paper's numbers, the settings,
:class:`StudyConfig`), :mod:`~icpslam.experiments.multirobot.trial` (one trial and its :class:`TrialRecord`),
:mod:`~icpslam.experiments.multirobot.runner` (in this process or on Dask, resumable),
:mod:`~icpslam.experiments.multirobot.tables` (summaries, Tables II-III, Fig. 3's data),
:mod:`~icpslam.experiments.multirobot.plots` and :mod:`~icpslam.experiments.multirobot.products` (the output
folder).
"""

from icpslam.experiments.multirobot.products import write_products
from icpslam.experiments.multirobot.runner import StudyRun, read_records, run_study
from icpslam.experiments.multirobot.study_config import (
    DEFAULT_SETTINGS,
    PAPER_FIRST_UPDATE_STEP,
    PAPER_MAE,
    PAPER_TABLE2,
    PAPER_TABLE3,
    StudyConfig,
    setting_configs,
    setting_multipliers,
    study_config,
)
from icpslam.experiments.multirobot.tables import (
    MC_FUSION,
    MethodSummary,
    metrics,
    step_std,
    summarize,
    tables_markdown,
)
from icpslam.experiments.multirobot.trial import TIMING_KEYS, MethodRecord, TrialRecord, run_trial
from icpslam.multirobot.pipeline import METHODS

__all__ = [
    "DEFAULT_SETTINGS",
    "MC_FUSION",
    "METHODS",
    "PAPER_FIRST_UPDATE_STEP",
    "PAPER_MAE",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "TIMING_KEYS",
    "MethodRecord",
    "MethodSummary",
    "StudyConfig",
    "StudyRun",
    "TrialRecord",
    "metrics",
    "read_records",
    "run_study",
    "run_trial",
    "setting_configs",
    "setting_multipliers",
    "step_std",
    "study_config",
    "summarize",
    "tables_markdown",
    "write_products",
]
