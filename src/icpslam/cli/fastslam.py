"""``icpslam fastslam ...``: FastSLAM on the landmark simulator and on MR.CLAM.

    icpslam fastslam sim --preset bailey -o runs/bailey
    icpslam fastslam sim --preset paper --variant fastslam1 --set n_particles=300 -o runs/paper
    icpslam fastslam mrclam ../shared/data/multirobot/mrclam/Dataset6 --robot 1 -o runs/mrclam1
    icpslam fastslam replay ../shared/data/multirobot/bailey_reference/seed1 -o runs/replay1
    icpslam fastslam options

The run folder is described in :mod:`icpslam.runs.fastslam`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from icpslam.cli import options as o

app = typer.Typer(no_args_is_help=True)

SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override any config field: KEY=VALUE (KEY may be prefixed sim., fastslam., mrclam.)."),
]


def _preset_configs(name: str, set_: list[str] | None, fastslam: dict[str, Any]) -> tuple[Any, Any]:
    """The preset's simulator and filter configs with ``--set`` applied, then the command's own filter options
    (those given: None means the preset's)."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.config import parse_overrides
    from icpslam.fastslam.config import FastSLAMConfig
    from icpslam.fastslam.presets import preset
    from icpslam.sim.landmarks import SimConfig

    ov = parse_overrides(set_, {"sim": SimConfig, "fastslam": FastSLAMConfig})
    ov["fastslam"].update({key: val for key, val in fastslam.items() if val is not None})
    return preset(name, ov["sim"], ov["fastslam"])


@app.command("sim")
def sim_command(
    out: o.Out,
    preset_name: Annotated[str, typer.Option("--preset", help="bailey, bailey_algorithm or paper.")] = "bailey",
    variant: Annotated[str | None, typer.Option(help="fastslam1 or fastslam2 (default: the preset's).")] = None,
    particles: Annotated[int | None, typer.Option(min=1, help="Number of particles (default: the preset's).")] = None,
    association: Annotated[str | None, typer.Option(help="known or unknown (default: the preset's).")] = None,
    world: Annotated[
        str | None, typer.Option(help="webmap (bailey default), paper (paper default), or a .mat / _lm.csv file.")
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulation and the filter's random streams.")] = 1,
    set_: SetOpt = None,
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
) -> None:
    """Simulate a landmark world (Bailey's simulator) and run FastSLAM on it; metrics against the truth."""
    # Imported here, not at the top: `icpslam --help` imports every command module and must stay fast.
    from icpslam.cli.progress import fraction
    from icpslam.console import print_table
    from icpslam.runs.fastslam import fastslam_sim

    options = {"variant": variant, "n_particles": particles, "association": association}
    sim_cfg, fs_cfg = _preset_configs(preset_name, set_, options)
    which = world or ("paper" if preset_name == "paper" else "webmap")
    with fraction(f"FastSLAM {fs_cfg.variant}", quiet) as cb:
        run = fastslam_sim(
            sim_cfg, fs_cfg, out, world=which, seed=seed, info={"preset": preset_name}, plots=plots,
            overwrite=overwrite, progress=cb,
        )  # fmt: skip
    print_table(f"FastSLAM on the {preset_name} simulation (world frame)", *run.table())


@app.command("mrclam")
def mrclam_command(
    dataset: Annotated[Path, typer.Argument(help="MR.CLAM dataset folder, e.g. .../mrclam/Dataset6.")],
    out: o.Out,
    robot: Annotated[list[int] | None, typer.Option(help="Robot number 1-5 (repeatable; default: all).")] = None,
    variant: Annotated[str | None, typer.Option(help="fastslam1 or fastslam2. [default: fastslam2]")] = None,
    particles: Annotated[int | None, typer.Option(min=1, help="Number of particles. [default: 100]")] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the filter's random stream.")] = 1,
    set_: SetOpt = None,
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
) -> None:
    """FastSLAM per robot on MR.CLAM (landmarks by barcode), with dead reckoning as the baseline."""
    from icpslam.cli.progress import fraction
    from icpslam.config import parse_overrides
    from icpslam.console import print_table
    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.runs.fastslam import COLUMNS, fastslam_mrclam

    ov = parse_overrides(set_, {"fastslam": FastSLAMConfig, "mrclam": MrclamConfig})
    for key, val in (("variant", variant), ("n_particles", particles)):
        if val is not None:
            ov["fastslam"][key] = val
    fs_cfg = FastSLAMConfig.create(**ov["fastslam"])
    mr_cfg = MrclamConfig.create(**ov["mrclam"])
    with fraction("FastSLAM on MR.CLAM", quiet) as cb:
        run = fastslam_mrclam(
            dataset, fs_cfg, mr_cfg, out, robots=robot, seed=seed, plots=plots, overwrite=overwrite, progress=cb
        )
    columns = [c for c in COLUMNS if c[0] != "nees_median"]
    title = f"FastSLAM on MR.CLAM {Path(dataset).name} (world frame, start aligned to ground truth)"
    print_table(title, *run.table(columns))


@app.command("replay")
def replay_command(
    reference: Annotated[Path, typer.Argument(help="A Bailey reference seed folder, e.g. .../bailey_reference/seed1.")],
    out: o.Out,
    particles: Annotated[
        int | None,
        typer.Option(min=1, help="Number of particles (default: the bailey preset's, as in the reference runs)."),
    ] = None,
    seed: Annotated[int, typer.Option(min=0, help="Seed of the filter's random stream.")] = 1,
    preset_name: Annotated[
        str,
        typer.Option(
            "--preset", help="bailey (configfile.m's values) or bailey_algorithm (also his filter's choices)."
        ),
    ] = "bailey",
    set_: SetOpt = None,
    plots: o.Plots = True,
    overwrite: o.Overwrite = False,
    quiet: o.Quiet = False,
) -> None:
    """FastSLAM on exactly the controls and observations of Bailey's reference run; both scored the same way."""
    from icpslam.cli.progress import fraction
    from icpslam.console import print_table
    from icpslam.runs.fastslam import fastslam_replay

    sim_cfg, fs_cfg = _preset_configs(preset_name, set_, {"n_particles": particles})
    with fraction("FastSLAM on Bailey's inputs", quiet) as cb:
        run = fastslam_replay(reference, sim_cfg, fs_cfg, out, seed=seed, plots=plots, overwrite=overwrite, progress=cb)
    print_table("FastSLAM on the inputs of Bailey's reference run (world frame)", *run.table())


@app.command("options")
def options_command() -> None:
    """List every option of the simulator, the filter and the MR.CLAM noise model (name, default, unit)."""
    from rich.console import Console

    from icpslam.console import print_table
    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.fastslam.presets import PRESETS
    from icpslam.sim.landmarks import SimConfig

    columns = ("name", "default", "unit", "bounds", "description")
    for prefix, cls in (("sim", SimConfig), ("fastslam", FastSLAMConfig), ("mrclam", MrclamConfig)):
        rows = [[row[c] for c in columns] for row in cls.reference_table()]
        print_table(f"{cls.__name__} (--set {prefix}.NAME=VALUE)", columns, rows)
    Console().print({k: {"sim": dict(v[0]), "fastslam": dict(v[1])} for k, v in PRESETS.items()})
