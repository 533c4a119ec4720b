"""``icpslam fastslam ...``: FastSLAM on the landmark simulator and on MR.CLAM.

    icpslam fastslam sim --preset bailey --out runs/bailey
    icpslam fastslam sim --preset paper --variant fastslam1 --set n_particles=300 --out runs/paper
    icpslam fastslam mrclam ../shared/data/multirobot/mrclam/Dataset6 --robot 1 --out runs/mrclam1
    icpslam fastslam replay ../shared/data/multirobot/bailey_reference/seed1 --out runs/replay1
    icpslam fastslam options

Each run writes config.yaml, metrics.json, trajectory_tum.txt (estimate, world frame), trajectory_gt_tum.txt,
landmarks.csv, paths.png, errors.png and log.txt into ``--out`` (files get a ``_<vehicle>`` suffix when a run
has several vehicles or robots) and prints a metrics table.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
import yaml

from icpslam.config import Config
from icpslam.errors import ConfigError

app = typer.Typer(no_args_is_help=True)

SetOpt = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override any config field: KEY=VALUE (KEY may be prefixed sim., fastslam., mrclam.)."),
]


def parse_overrides(items: list[str] | None, configs: dict[str, type[Config]]) -> dict[str, dict[str, Any]]:
    """``["n_particles=50", "sim.speed_mps=2"]`` -> {"fastslam": {...}, "sim": {...}} (values parsed as YAML)."""
    out: dict[str, dict[str, Any]] = {k: {} for k in configs}
    for item in items or []:
        if "=" not in item:
            raise ConfigError(f"--set expects KEY=VALUE, got {item!r}")
        key, raw = item.split("=", 1)
        key = key.strip()
        value = yaml.safe_load(raw)
        if "." in key:
            prefix, name = key.split(".", 1)
            if prefix not in configs:
                raise ConfigError(f"--set {key}: unknown prefix {prefix!r}; use one of {sorted(configs)}")
            owners = [prefix] if name in configs[prefix].model_fields else []
        else:
            name = key
            owners = [p for p, c in configs.items() if name in c.model_fields]
        if not owners:
            known = sorted({f for c in configs.values() for f in c.model_fields})
            raise ConfigError(f"--set {key}: no such option; known: {', '.join(known)}")
        if len(owners) > 1:
            raise ConfigError(f"--set {key}: ambiguous, prefix it with one of {owners}")
        out[owners[0]][name] = value
    return out


@contextmanager
def _progress(label: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    if quiet:
        yield lambda done, total: None
        return
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f} %"),
        TimeElapsedColumn(),
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=1)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=max(total, 1))

        yield update


def _tum(t: np.ndarray, poses: np.ndarray) -> str:
    """TUM trajectory lines: t x y z qx qy qz qw (planar: z = 0, rotation about z)."""
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for ti, (x, y, th) in zip(t, poses, strict=True):
        lines.append(f"{ti:.6f} {x:.6f} {y:.6f} 0 0 0 {math.sin(th / 2):.9f} {math.cos(th / 2):.9f}")
    return "\n".join(lines) + "\n"


def _landmarks_csv(local_map: Any, start_pose: np.ndarray, true_landmarks: np.ndarray | None, known: bool) -> str:
    from icpslam.geometry.se2 import from_xytheta, rot2, transform_points

    means = transform_points(from_xytheta(start_pose), local_map.means) if len(local_map) else np.zeros((0, 2))
    R = rot2(start_pose[2])
    lines = ["# id,x_m,y_m,cov_xx_m2,cov_xy_m2,cov_yy_m2,true_x_m,true_y_m  (world frame)"]
    for i, (lid, m) in enumerate(zip(local_map.ids, means, strict=True)):
        c = R @ local_map.covs[i] @ R.T
        tx, ty = ("", "")
        if known and true_landmarks is not None:
            tx, ty = f"{true_landmarks[lid, 0]:.6f}", f"{true_landmarks[lid, 1]:.6f}"
        lines.append(f"{lid},{m[0]:.6f},{m[1]:.6f},{c[0, 0]:.6g},{c[0, 1]:.6g},{c[1, 1]:.6g},{tx},{ty}")
    return "\n".join(lines) + "\n"


def _write_products(
    run: Any,
    suffix: str,
    log: Any,
    res: Any,
    dr_path: np.ndarray | None,
    figures: bool,
    others: tuple[tuple[str, np.ndarray], ...] = (),
) -> None:
    """Trajectories, landmarks and figures; ``others`` = (label, world-frame path) of further estimators."""
    from icpslam.fastslam.evaluate import nees, path_errors, to_local, to_world
    from icpslam.fastslam.plots import plot_errors, plot_paths
    from icpslam.outputs import write_text

    est_world = to_world(log.start_pose, res.path)
    write_text(run.file(f"trajectory_tum{suffix}.txt"), _tum(log.t, est_world))
    if log.true_poses is not None:
        write_text(run.file(f"trajectory_gt_tum{suffix}.txt"), _tum(log.t, log.true_poses))
    dr_world = None
    if dr_path is not None:
        dr_world = to_world(log.start_pose, dr_path)
        write_text(run.file(f"trajectory_dr_tum{suffix}.txt"), _tum(log.t, dr_world))
    write_text(
        run.file(f"landmarks{suffix}.csv"),
        _landmarks_csv(res.final.map, log.start_pose, log.true_landmarks, res.filter.known),
    )
    if not figures:
        return
    title = f"{log.name}: FastSLAM {res.filter.config.variant[-1]}.0, {res.filter.config.n_particles} particles"
    plot_paths(
        run.file(f"paths{suffix}.png"),
        title,
        log.start_pose,
        est_world,
        res.final.map,
        log.true_poses,
        log.true_landmarks,
        dr_world,
        others,
    )
    if log.true_poses is not None:
        pe, _ = path_errors(est_world, log.true_poses)
        dre = path_errors(dr_world, log.true_poses)[0] if dr_world is not None else None
        ne = None
        if log.n_scans and dr_path is None:
            tru = to_local(log.start_pose, log.true_poses[res.scan_step])
            ne = nees(res.scan_pose, res.scan_pose_cov, tru)
        other_err = tuple((label, path_errors(p, log.true_poses)[0]) for label, p in others)
        plot_errors(run.file(f"errors{suffix}.png"), title, log.t, pe, dre, log.t[res.scan_step], ne, other_err)


def _table(title: str, rows: list[tuple[str, dict[str, Any]]], columns: list[tuple[str, str, str]]) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    table.add_column("run")
    for _, head, _ in columns:
        table.add_column(head, justify="right")
    for name, m in rows:
        cells = []
        for key, _, fmt in columns:
            v = m.get(key)
            cells.append("-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, fmt))
        table.add_row(name, *cells)
    Console().print(table)


_COLUMNS = [
    ("pose_rmse_m", "pose m", ".2f"),
    ("final_pose_error_m", "final m", ".2f"),
    ("heading_rmse_deg", "head deg", ".1f"),
    ("landmark_rmse_m", "map m", ".2f"),
    ("landmark_rmse_aligned_m", "map al. m", ".2f"),
    ("n_map_landmarks", "lm", "d"),
    ("nees_median", "NEES med", ".1f"),
    ("filter_wall_time_s", "time s", ".2f"),
]


@app.command("sim")
def sim_command(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    preset_name: Annotated[str, typer.Option("--preset", help="bailey or paper.")] = "bailey",
    variant: Annotated[str | None, typer.Option(help="fastslam1 or fastslam2 (default: the preset's).")] = None,
    particles: Annotated[int | None, typer.Option(help="Number of particles (default: the preset's).")] = None,
    association: Annotated[str | None, typer.Option(help="known or unknown.")] = None,
    world: Annotated[
        str | None, typer.Option(help="webmap (bailey default), paper (paper default), or a .mat / _lm.csv file.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the simulation and the filter's random streams.")] = 1,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="Write paths.png and errors.png.")] = True,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """Simulate a landmark world (Bailey's simulator) and run FastSLAM on it; metrics against the truth."""
    from icpslam.fastslam.config import FastSLAMConfig
    from icpslam.fastslam.evaluate import run_metrics
    from icpslam.fastslam.run import run_fastslam
    from icpslam.outputs import RunDir
    from icpslam.sim.landmarks import LandmarkWorld, SimConfig, bailey_world, paper_scenario, preset, simulate_fleet

    ov = parse_overrides(set_, {"sim": SimConfig, "fastslam": FastSLAMConfig})
    for key, val in (("variant", variant), ("n_particles", particles), ("association", association)):
        if val is not None:
            ov["fastslam"][key] = val
    sim_cfg, fs_cfg = preset(preset_name, ov["sim"], ov["fastslam"])
    rng = np.random.default_rng(seed)
    world_rng, sim_rng, filt_rng = rng.spawn(3)
    which = world or ("paper" if preset_name == "paper" else "webmap")
    if which == "paper":
        w, vehicles = paper_scenario(world_rng)
    else:
        w = bailey_world() if which == "webmap" else LandmarkWorld.from_file(which)
        from icpslam.sim.landmarks import VehicleSpec

        vehicles = [VehicleSpec(w.waypoints, name=w.name)]
    run = RunDir(out)
    t0 = time.perf_counter()
    logs = simulate_fleet(w, vehicles, sim_cfg, sim_rng)
    sim_time = time.perf_counter() - t0
    run.log(f"preset {preset_name}, world {which} ({w.landmarks.shape[0]} landmarks), seed {seed}")
    run.log(f"simulated {len(logs)} vehicle(s) in {sim_time:.3f} s")
    metrics: dict[str, Any] = {"simulation_wall_time_s": sim_time}
    rows = []
    motion = sim_cfg.motion_model()
    for log, frng in zip(logs, filt_rng.spawn(len(logs)), strict=True):
        with _progress(f"{log.name} {fs_cfg.variant}", quiet) as cb:
            res = run_fastslam(log, fs_cfg, motion, sim_cfg.sigma_range_m, sim_cfg.sigma_bearing_rad, frng, progress=cb)
        m = run_metrics(log, res)
        suffix = "" if len(logs) == 1 else f"_{log.name}"
        _write_products(run, suffix, log, res, None, figures)
        prefix = "" if len(logs) == 1 else f"{log.name}_"
        metrics.update({prefix + k: v for k, v in m.items()})
        run.log(
            f"{log.name}: {log.n_steps} steps, {log.n_scans} scans, {m['n_landmarks_seen']} landmarks seen, "
            f"{m['n_resamples']} resamples, {res.wall_time_s:.2f} s"
        )
        rows.append((log.name, m))
    run.save_config(
        sim_cfg, fs_cfg, extra={"run": {"command": "fastslam sim", "preset": preset_name, "world": which, "seed": seed}}
    )
    run.save_metrics(metrics)
    run.save_log()
    _table(f"FastSLAM on the {preset_name} simulation (world frame)", rows, _COLUMNS)


@app.command("replay")
def replay_command(
    reference: Annotated[Path, typer.Argument(help="A Bailey reference seed folder, e.g. .../bailey_reference/seed1.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    particles: Annotated[int | None, typer.Option(help="Number of particles (default: 100, the reference's).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the filter's random stream.")] = 1,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="Write paths.png and errors.png.")] = True,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """FastSLAM on exactly the controls and observations of Bailey's reference run; both scored the same way."""
    from icpslam.datasets.bailey_reference import read_bailey_reference
    from icpslam.fastslam.config import FastSLAMConfig
    from icpslam.fastslam.replay import replay
    from icpslam.outputs import RunDir
    from icpslam.sim.landmarks import SimConfig, preset

    ov = parse_overrides(set_, {"sim": SimConfig, "fastslam": FastSLAMConfig})
    if particles is not None:
        ov["fastslam"]["n_particles"] = particles
    sim_cfg, fs_cfg = preset("bailey", ov["sim"], ov["fastslam"])
    ref = read_bailey_reference(reference)
    with _progress(f"replay seed {ref.seed}", quiet) as cb:
        rep = replay(ref, fs_cfg, sim_cfg, np.random.default_rng(seed), progress=cb)
    run = RunDir(out)
    run.log(
        f"reference {reference} (seed {ref.seed}): {rep.log.n_steps} steps, {rep.log.n_scans} observation steps, "
        f"{rep.log.z.shape[0]} observations; filter seed {seed}"
    )
    run.log(f"ours: {rep.metrics['n_resamples']} resamples, {rep.result.wall_time_s:.2f} s")
    _write_products(
        run, "", rep.log, rep.result, None, figures, (("Bailey reference (max-weight particle)", ref.estimate_best),)
    )
    run.save_config(
        sim_cfg, fs_cfg, extra={"run": {"command": "fastslam replay", "reference": str(reference), "seed": seed}}
    )
    run.save_metrics(rep.summary())
    run.save_log()
    _table(
        f"FastSLAM on the inputs of Bailey's reference, seed {ref.seed} (world frame)",
        [("ours", rep.metrics), ("reference", rep.reference_metrics)],
        _COLUMNS,
    )


@app.command("mrclam")
def mrclam_command(
    dataset: Annotated[Path, typer.Argument(help="MR.CLAM dataset folder, e.g. .../mrclam/Dataset6.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder.")],
    robot: Annotated[list[int] | None, typer.Option(help="Robot number 1-5 (repeatable; default: all).")] = None,
    variant: Annotated[str | None, typer.Option(help="fastslam1 or fastslam2.")] = None,
    particles: Annotated[int | None, typer.Option(help="Number of particles.")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the filter's random stream.")] = 1,
    set_: SetOpt = None,
    figures: Annotated[bool, typer.Option(help="Write paths.png and errors.png.")] = True,
    quiet: Annotated[bool, typer.Option(help="No progress bar.")] = False,
) -> None:
    """FastSLAM per robot on MR.CLAM (landmarks by barcode), with dead reckoning as the baseline."""
    from icpslam.datasets.mrclam import dead_reckoning, mrclam_log, read_mrclam
    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.fastslam.evaluate import dead_reckoning_map, map_errors, path_errors, run_metrics, to_world
    from icpslam.fastslam.models import UnicycleModel
    from icpslam.fastslam.run import run_fastslam
    from icpslam.outputs import RunDir

    ov = parse_overrides(set_, {"fastslam": FastSLAMConfig, "mrclam": MrclamConfig})
    for key, val in (("variant", variant), ("n_particles", particles)):
        if val is not None:
            ov["fastslam"][key] = val
    fs_cfg = FastSLAMConfig.create(**ov["fastslam"])
    mr_cfg = MrclamConfig.create(**ov["mrclam"])
    robots = robot or [1, 2, 3, 4, 5]
    ds = read_mrclam(dataset, robots)
    run = RunDir(out)
    motion = UnicycleModel(mr_cfg.sigma_v, mr_cfg.sigma_w)
    metrics: dict[str, Any] = {}
    rows = []
    streams = np.random.default_rng(seed).spawn(len(robots))
    for r, frng in zip(robots, streams, strict=True):
        log, st = mrclam_log(ds, r, mr_cfg.duration_s)
        run.log(
            f"robot {r}: {st.n_measurements} measurements: {st.n_landmark_observations} of landmarks, "
            f"{st.n_robot_observations} of robots (excluded), {st.n_unknown_barcodes} unknown barcodes "
            f"{list(st.unknown_barcodes)} (skipped), {st.n_outside_odometry} outside the odometry span; "
            f"{st.n_scans} scans, {st.n_steps} steps, {st.duration_s:.1f} s"
        )
        with _progress(f"robot {r}", quiet) as cb:
            res = run_fastslam(
                log, fs_cfg, motion, mr_cfg.sigma_range_m, math.radians(mr_cfg.sigma_bearing_deg), frng, progress=cb
            )
        m = run_metrics(log, res)
        m.update(n_robot_observations=st.n_robot_observations, n_unknown_barcodes=st.n_unknown_barcodes)
        dr = dead_reckoning(log)
        assert log.true_poses is not None and log.true_landmarks is not None
        pe, he = path_errors(to_world(log.start_pose, dr), log.true_poses)
        dme = map_errors(dead_reckoning_map(log, dr), log.start_pose, log.true_landmarks)
        dm = {
            "pose_rmse_m": float(np.sqrt(np.mean(pe**2))),
            "final_pose_error_m": float(pe[-1]),
            "heading_rmse_deg": float(np.degrees(np.sqrt(np.mean(he**2)))),
            "landmark_rmse_m": dme.rmse_m,
            "landmark_rmse_aligned_m": dme.aligned_rmse_m,
            "n_map_landmarks": dme.n,
        }
        suffix = "" if len(robots) == 1 else f"_robot{r}"
        _write_products(run, suffix, log, res, dr, figures)
        metrics.update({f"robot{r}_{k}": v for k, v in m.items()})
        metrics.update({f"robot{r}_dr_{k}": v for k, v in dm.items()})
        rows.append((f"r{r} FastSLAM", m))
        rows.append((f"r{r} dead reck.", dm))
    run.save_config(
        fs_cfg,
        mr_cfg,
        extra={"run": {"command": "fastslam mrclam", "dataset": str(dataset), "robots": robots, "seed": seed}},
    )
    run.save_metrics(metrics)
    run.save_log()
    _table(
        f"FastSLAM on MR.CLAM {Path(dataset).name} (world frame, start aligned to ground truth)",
        rows,
        [c for c in _COLUMNS if c[0] != "nees_median"],
    )


@app.command("options")
def options_command() -> None:
    """List every option of the simulator, the filter and the MR.CLAM noise model (name, default, unit)."""
    from rich.console import Console

    from icpslam.console import print_table
    from icpslam.fastslam.config import FastSLAMConfig, MrclamConfig
    from icpslam.sim.landmarks import PRESETS, SimConfig

    columns = ("name", "default", "unit", "bounds", "description")
    for prefix, cls in (("sim", SimConfig), ("fastslam", FastSLAMConfig), ("mrclam", MrclamConfig)):
        rows = [[row[c] for c in columns] for row in cls.reference_table()]
        print_table(f"{cls.__name__} (--set {prefix}.NAME=VALUE)", columns, rows)
    Console().print({k: {"sim": dict(v[0]), "fastslam": dict(v[1])} for k, v in PRESETS.items()})
