"""The study's figures: Fig. 3 (standard deviation per rendezvous step) and the routes of Fig. 2 (matplotlib)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from icpslam.experiments.multirobot.study_config import PAPER_FIRST_UPDATE_STEP, StudyConfig, setting_configs
from icpslam.experiments.multirobot.tables import step_std
from icpslam.experiments.multirobot.trial import TrialRecord
from icpslam.multirobot.scenario import scenario
from icpslam.outputs import write_with
from icpslam.sim.landmarks import drive


def plot_fig3(records: Sequence[TrialRecord], cfg: StudyConfig, path: Path, setting: str = "paper") -> None:
    """Fig. 3: std of each alignment parameter per rendezvous step, rendezvous only and with PLICP (and the
    variants, thin lines)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    labels = (r"$\sigma(t_x)$ (m)", r"$\sigma(t_y)$ (m)", r"$\sigma(t_\theta)$ (rad)")
    style = {"rendezvous": ("k", 1.8, "inter-robot observation"), "plicp": ("tab:blue", 1.8, "PLICP updating")}
    for m in cfg.methods:
        k, std = step_std(records, setting, m)
        if k.size == 0:
            continue
        color, lw, label = style.get(m, (None, 0.8, m))
        for j, ax in enumerate(axes):
            ax.plot(k, std[:, j], color=color, lw=lw, label=label, alpha=1.0 if m in style else 0.7)
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("rendezvous step")
    axes[0].legend(fontsize=7, ncol=2)
    n = sum(1 for r in records if r.aligned and r.setting == setting)
    fig.suptitle(f"Standard deviation of the alignment parameters per rendezvous step ({setting}, {n} trials)")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, dpi=120))
    plt.close(fig)


def plot_routes(cfg: StudyConfig, path: Path) -> None:
    """The world and both robots' true routes (Fig. 2), the robots' positions at the paper's first update step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sim_cfg, _ = setting_configs(cfg, "paper")
    world, vehicles = scenario(cfg.scenario, np.random.default_rng(cfg.world_seed), n_landmarks=cfg.n_landmarks)
    fig, ax = plt.subplots(figsize=(6.5, 5.0))
    ax.plot(world.landmarks[:, 0], world.landmarks[:, 1], "k*", ms=6, label="landmarks")
    k = round(PAPER_FIRST_UPDATE_STEP / cfg.rendezvous_rate_hz / sim_cfg.dt_control_s)
    for v, color in zip(vehicles, ("tab:blue", "tab:red"), strict=False):
        P, _, _ = drive(v.waypoints, sim_cfg, v.start_pose)
        ax.plot(P[:, 0], P[:, 1], color=color, lw=1.4, label=v.name)
        ax.plot(*v.start_pose[:2], "^", color=color, ms=9)
        if k < P.shape[0]:
            ax.plot(P[k, 0], P[k, 1], "o", color=color, mfc="none", ms=9)
    ax.set_title(f"scenario {cfg.scenario}: starts (triangles), rendezvous step {PAPER_FIRST_UPDATE_STEP} (circles)")
    ax.set_aspect("equal")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    write_with(path, lambda p: fig.savefig(p, dpi=110))
    plt.close(fig)
