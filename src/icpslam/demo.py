"""``icpslam demo``: the three systems end to end on built-in simulated data (no dataset needed).

1. **2D laser SLAM** (:mod:`icpslam.slam2d.pipeline`): a robot with poor wheel odometry drives the simulated
   laboratory (corridor, two labs, back along the corridor: a loop) with a SICK LMS200; then a second run through
   the lab is **localized in the saved map** (:mod:`icpslam.slam2d.localization`) from a rough initial pose.
2. **Two-robot map alignment** (:mod:`icpslam.multirobot`): two FastSLAM 2.0 robots in the landmark world of the
   multi-robot paper's Fig. 2 meet and measure each other (rendezvous, eqs 9-12), PLICP refines the alignment
   from their landmark maps, and the maps are merged.
3. **3D multi-level LiDAR SLAM** (:mod:`icpslam.slam3d.mim_slam`): one lap of a figure eight in the simulated
   sparse world (it crosses itself and returns to the start) with a 64-beam spinning LiDAR.
4. The registration showcase (:func:`registration_showcase`): PLICP against point-to-point on a simulated room,
   the degeneracy report in a featureless corridor, the lab-robot paper's Table I.

Each system writes its standard run folder under ``out`` (``slam2d/``, ``localize2d/``, ``multirobot/``,
``slam3d/``, ``registration/``) with the writers its own CLI command uses, plus the ground truth
(``ground_truth*.tum`` / ``ground_truth_tum.txt``) that the HTML report plots the estimates against. The demo
writes ``summary.md``, ``metrics.json`` (flat: ``<system>_<metric>``), ``config.yaml``, ``log.txt`` and
``report.html`` (:mod:`icpslam.report`) into ``out``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.lidar import LidarScan
from icpslam.datasets.trajectory import write_tum_trajectory
from icpslam.experiments.multirobot import StudyConfig, setting_configs
from icpslam.experiments.table1 import Table1Config, run_table1, table1_markdown, table1_metrics
from icpslam.geometry import se2
from icpslam.multirobot.pipeline import MultiRobotConfig, run_pipeline
from icpslam.multirobot.report import result_metrics
from icpslam.multirobot.scenario import rendezvous_steps, robot_inputs, scenario, simulate_rendezvous
from icpslam.outputs import write_text
from icpslam.registration import RegistrationConfig, register
from icpslam.report.html import write_report
from icpslam.runs.folder import RunFolder
from icpslam.runs.localize2d import localize_run, write_localization_run
from icpslam.runs.multirobot import write_alignment_products
from icpslam.runs.slam2d import slam2d_run, write_slam2d_run
from icpslam.runs.slam3d import Slam3DRun, scores, slam3d_run, write_slam3d_run
from icpslam.sim.landmarks import simulate_fleet
from icpslam.sim.laser2d import (
    DiffDriveConfig,
    LaserModel,
    OdometryErrorConfig,
    corridor_world,
    laboratory_route,
    laboratory_world,
    laser_preset,
    room_world,
    simulate_run,
    simulate_scan,
)
from icpslam.sim.lidar3d import WorldConfig, WorldPreset, make_scenario, sensor_preset
from icpslam.slam2d.localization import LocalizationConfig, MapModel
from icpslam.slam2d.pipeline import Slam2DConfig
from icpslam.slam3d.mim_slam import MimSlamConfig
from icpslam.viz.registration import covariance_ellipse, plot_alignment_2d


def _poor_odometry() -> OdometryErrorConfig:
    return OdometryErrorConfig(left_scale_error=0.01, right_scale_error=-0.01, wheelbase_error=0.03, wheel_noise=0.005)


class DemoConfig(Config):
    """What the demo simulates and runs (defaults sized for about a minute on two cores)."""

    seed: int = cfield(0, "Seed of every simulated data set (each system draws its own numpy Generator from it)", ge=0)
    lab_rooms: tuple[str, ...] = cfield(
        ("S1", "N1"), "2D mapping run: laboratory rooms visited before driving back along the corridor (the loop)"
    )
    scan_rate: float = cfield(5.0, "2D: laser scans per second of both runs", "Hz", gt=0)
    odometry_error: OdometryErrorConfig = cfield(
        _poor_odometry(), "2D mapping run: wheel-odometry errors, poor on purpose (odometry alone drifts by metres)"
    )
    localization_rooms: tuple[str, ...] = cfield(("S1",), "2D second run, localized in the saved map: its rooms")
    localization_offset: tuple[float, float, float] = cfield(
        (0.3, -0.2, math.radians(5.0)), "Error of the initial pose given to localization (x m, y m, theta rad)"
    )
    lidar_world: WorldPreset = cfield("sparse", "3D: simulated world preset (urban, sparse, campus)")
    lidar_length: float = cfield(200.0, "3D: route length, one lap of the figure eight", "m", gt=10)
    lidar_rings: int = cfield(64, "3D: LiDAR beams", "beams", ge=1)
    lidar_columns: int = cfield(720, "3D: azimuth columns per sweep", "columns", ge=8)
    lidar_stride: int = cfield(2, "3D: use every n-th sweep (10 Hz sensor)", "sweeps", ge=1)
    mim: MimSlamConfig = cfield(
        MimSlamConfig(local_map_keyframes=10, keyframe_distance=3.0), "3D: MIM_SLAM options (a smaller local map)"
    )
    registration: bool = cfield(True, "Also run the registration showcase")


@dataclass(frozen=True)
class Figure:
    """One row of the summary table: a figure of one system, its unit and its key in that run's metrics.json."""

    quantity: str
    value: float
    unit: str
    key: str


@dataclass
class SystemResult:
    """What one system of the demo produced: its run folder, its summary figures, its wall time."""

    name: str
    folder: Path
    figures: list[Figure]
    seconds: float
    notes: list[str] = field(default_factory=list)


@dataclass
class DemoResult:
    systems: list[SystemResult]
    metrics: dict[str, float]
    report: Path | None
    seconds: float

    def rows(self) -> list[tuple[str, str, str, str, str]]:
        """(system, quantity, value, unit, wall time) per figure; the time on each system's first row."""
        out = []
        for s in self.systems:
            for i, f in enumerate(s.figures):
                out.append(
                    (s.name if i == 0 else "", f.quantity, _fmt(f.value), f.unit, f"{s.seconds:.1f}" if i == 0 else "")
                )
        return out

    def markdown(self) -> str:
        lines = ["| system | figure | value | unit | wall time (s) |", "|---|---|---|---|---|"]
        lines += ["| " + " | ".join(r) + " |" for r in self.rows()]
        return "\n".join(lines) + "\n"


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "-"
    if float(v).is_integer():
        return f"{int(v)}"
    return f"{v:.4f}" if abs(v) < 10 else f"{v:.2f}"


def _figures(metrics: dict[str, Any], spec: list[tuple[str, str, str]]) -> list[Figure]:
    """Summary figures (quantity, unit, key) read from a run's metrics (missing keys are NaN, shown as -)."""
    nan = float("nan")
    return [Figure(q, nan if metrics.get(k) is None else float(metrics[k]), u, k) for q, u, k in spec]


# ------------------------------------------------------------------------------------------------ 2D laser


def _lab_log(rooms: tuple[str, ...], cfg: DemoConfig, rng: np.random.Generator, odometry: OdometryErrorConfig) -> Any:

    return simulate_run(
        laboratory_world(),
        laboratory_route(list(rooms)),
        laser_preset("sick_lms200"),
        rng,
        odometry_error=odometry,
        robot=DiffDriveConfig(scan_rate=cfg.scan_rate),
    )


def demo_slam2d(cfg: DemoConfig, out: Path) -> SystemResult:
    """Map the laboratory loop; the run folder of ``icpslam slam2d`` (with the simulator's ground truth, which the
    run scores itself against) plus odometry_tum.txt."""
    t0 = time.perf_counter()
    log = _lab_log(cfg.lab_rooms, cfg, np.random.default_rng([cfg.seed, 1]), cfg.odometry_error)
    run = slam2d_run(log, Slam2DConfig())
    with RunFolder(out) as folder:
        write_slam2d_run(folder, run, {"simulated": "laboratory", "rooms": list(cfg.lab_rooms), "seed": cfg.seed})
        write_tum_trajectory(folder.file("odometry_tum.txt"), se2.to_se3(log.odom_poses()), log.stamps)
    spec = [
        ("ATE after loop closure", "m", "ate_rmse_m"),
        ("ATE of the odometry alone", "m", "ate_odometry_rmse_m"),
        ("loop closures accepted", "-", "loop_closures_accepted"),
        ("scans", "-", "scans"),
    ]
    return SystemResult("2D laser SLAM", out, _figures(run.metrics, spec), time.perf_counter() - t0)


def demo_localize2d(cfg: DemoConfig, out: Path, map_yaml: Path, map_name: Path | None = None) -> SystemResult:
    """A second run through the lab localized in the map the SLAM run saved (from a rough initial pose);
    ``map_name`` is where the map will be once the demo is complete (config.yaml names it)."""
    t0 = time.perf_counter()
    log = _lab_log(cfg.localization_rooms, cfg, np.random.default_rng([cfg.seed, 2]), OdometryErrorConfig())
    initial = se2.compose_poses(log.true_poses()[0], np.asarray(cfg.localization_offset, dtype=float))
    run = localize_run(log, MapModel.load(map_yaml), LocalizationConfig(), initial)
    rooms = list(cfg.localization_rooms)
    info: dict[str, Any] = {
        "simulated": "laboratory",
        "rooms": rooms,
        "map": str(map_name or map_yaml),
        "seed": cfg.seed,
    }
    with RunFolder(out) as folder:
        write_localization_run(folder, run, {**info, "initial": [float(v) for v in initial]})
    spec = [
        ("position error, mean", "m", "position_error_mean_m"),
        ("position error, max", "m", "position_error_max_m"),
        ("heading error, max", "deg", "heading_error_max_deg"),
        ("fraction of the scans tracked", "-", "tracked_fraction"),
    ]
    return SystemResult("2D localization in the saved map", out, _figures(run.metrics, spec), time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------ two robots


def simulated_fleet(cfg: DemoConfig) -> tuple[list[Any], Any, Any]:
    """Two FastSLAM 2.0 robots in the multi-robot study's world (:class:`~icpslam.experiments.multirobot.StudyConfig`
    defaults: scenario, noise, particles, rendezvous rate) that measure each other once, at the last rendezvous
    step while both drive (the paper's final estimate: one mutual measurement, eqs 9-12, then PLICP), as the
    pipeline's input (:class:`~icpslam.multirobot.pipeline.RobotInput`). Fusing every rendezvous step's
    measurement instead would average the measurement noise down to where the maps' own errors, not the initial
    guess, limit PLICP. Returns (robots, simulator config, FastSLAM config)."""

    study = StudyConfig()
    sim_cfg, fs_cfg = setting_configs(study, "paper")
    world, vehicles = scenario(study.scenario, np.random.default_rng([cfg.seed, 3]), n_landmarks=study.n_landmarks)
    sim_rng, meas_rng, *filter_rngs = np.random.default_rng([cfg.seed, 4]).spawn(4)
    la, lb = simulate_fleet(world, vehicles, sim_cfg, sim_rng)
    K = min(la.n_steps, lb.n_steps)  # the robots meet only while both drive
    last = rendezvous_steps(K, sim_cfg.dt_control_s, study.rendezvous_rate_hz)[-1:]
    meas, _ = simulate_rendezvous(la, lb, last, sim_cfg, meas_rng)
    robots = robot_inputs((la, lb), meas, sim_cfg, fs_cfg.noise_inflation, (filter_rngs[0], filter_rngs[1]))
    return robots, sim_cfg, fs_cfg


def demo_multirobot(cfg: DemoConfig, out: Path, plots: bool) -> SystemResult:
    """Rendezvous + PLICP alignment and merge of two simulated robots' maps; the run folder of ``icpslam
    multirobot mrclam`` plus each robot's estimated path at the rendezvous steps and its ground truth."""
    t0 = time.perf_counter()
    robots, sim_cfg, fs_cfg = simulated_fleet(cfg)
    # The paper's Table I options and a 2 m merge gate (the defaults): this world's landmarks stand at least 5 m
    # apart.
    align_cfg = MultiRobotConfig(pose_graph_methods=("rendezvous", "plicp"))
    lines: list[str] = []
    res = run_pipeline(robots, align_cfg, fs_cfg, record_path=True, progress=lines.append)
    metrics = result_metrics(res)
    for method in ("rendezvous", "plicp"):
        e = res.pairs[0].error(method)
        if e is not None:
            metrics[f"{method}_error_m"] = float(np.hypot(e[0], e[1]))
            metrics[f"{method}_error_deg"] = float(np.degrees(abs(e[2])))
    metrics["rendezvous_events"] = res.pairs[0].n_events
    with RunFolder(out) as run:
        run.log_lines(lines)
        run.save_config(align_cfg, sim_cfg, fs_cfg, extra={"simulated": "paper_scenario", "seed": cfg.seed})
        write_alignment_products(run, res, metrics, plots)
        for r, rr in res.runs.items():  # each robot's weighted mean path (eq 7) in its own map frame
            write_tum_trajectory(run.file(f"trajectory_tum_robot{r}.txt"), se2.to_se3(rr.queries.path), rr.log_t)
            ok = np.all(np.isfinite(rr.true_local), axis=1)
            write_tum_trajectory(
                run.file(f"ground_truth_tum_robot{r}.txt"), se2.to_se3(rr.true_local[ok]), rr.log_t[ok]
            )
    spec = [
        ("alignment error, one rendezvous", "m", "rendezvous_error_m"),
        ("alignment error, rendezvous + PLICP", "m", "plicp_error_m"),
        ("heading error, one rendezvous", "deg", "rendezvous_error_deg"),
        ("heading error, rendezvous + PLICP", "deg", "plicp_error_deg"),
        ("merged map: landmark RMSE", "m", "merged_plicp_landmark_rmse_m"),
        ("merged map: landmarks", "-", "merged_plicp_n_landmarks"),
    ]
    return SystemResult("two-robot map alignment + merge", out, _figures(metrics, spec), time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------ 3D LiDAR


def demo_slam3d(cfg: DemoConfig, out: Path, plots: bool) -> SystemResult:
    """MIM_SLAM on one lap of a simulated figure eight; the run folder of ``icpslam slam3d`` plus
    ground_truth_tum.txt."""
    t0 = time.perf_counter()
    sensor = sensor_preset("hdl64e", columns=cfg.lidar_columns, rings=cfg.lidar_rings, elevation_split_deg=None)
    world_cfg = WorldConfig.create(preset=cfg.lidar_world, length=cfg.lidar_length, laps=1, extent=100.0)
    sim = make_scenario(world_cfg, sensor, seed=cfg.seed).simulator()
    lines: list[str] = [f"simulated {cfg.lidar_world} lap of {cfg.lidar_length:.0f} m, every {cfg.lidar_stride} sweeps"]
    truth, stamps = [], []
    t_sim = [0.0]

    def scans() -> Iterator[LidarScan]:
        for k in range(0, sim.n_frames, cfg.lidar_stride):
            ts = time.perf_counter()
            scan = sim.frame(k).scan
            t_sim[0] += time.perf_counter() - ts
            truth.append(scan.T_world_lidar)
            stamps.append(scan.stamp)
            yield scan

    result, frames, _ = slam3d_run(scans(), cfg.mim, log=lines)
    G = np.asarray(truth)
    gt = np.linalg.inv(G[0]) @ G  # the estimate's world frame is the first frame's
    metrics: dict[str, Any] = {"input": f"simulated {cfg.lidar_world}", "simulation_s": t_sim[0]}
    metrics.update(scores(result, gt))
    metrics["wall_s"] = time.perf_counter() - t0
    run = Slam3DRun(result, frames, metrics, lines)
    info = {"simulated": world_cfg.to_dict(), "sensor": sensor.to_dict()}
    with RunFolder(out) as folder:
        write_slam3d_run(folder, run, cfg.mim, info, gt=gt, plots=plots)
        write_tum_trajectory(folder.file("ground_truth_tum.txt"), gt, np.asarray(stamps))
    spec = [
        ("ATE after loop closure", "m", "ate_rmse_m"),
        ("ATE of the front end alone", "m", "ate_odometry_rmse_m"),
        ("loop closures accepted", "-", "loop_closures"),
        ("false loop closures (> 1 m)", "-", "loop_closures_false"),
        ("frames", "-", "frames_processed"),
    ]
    return SystemResult("3D multi-level LiDAR SLAM", out, _figures(metrics, spec), time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------ registration


def registration_showcase(out: str | Path, seed: int = 0, plots: bool = True) -> dict[str, Any]:
    """The registration core: Table I of the lab-robot paper, PLICP against point-to-point on scans of a simulated
    room (with Censi's covariance), the degeneracy report in a featureless corridor. Returns the summary rows and
    metrics (also written to ``out``)."""
    with RunFolder(out) as run:
        return _registration_showcase(run, seed, plots)


def _registration_showcase(run: RunFolder, seed: int, plots: bool) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    summary: list[dict[str, Any]] = []
    metrics: dict[str, float] = {}

    # 1. Table I of the lab-robot paper.
    t1cfg = Table1Config(trials=5, seed=seed)
    rows = run_table1(t1cfg)
    write_text(run.file("table1.md"), table1_markdown(rows))
    metrics.update({f"table1_{k}": v for k, v in table1_metrics(rows).items()})
    for r in rows:
        if r.noise_m == 0:
            summary.append(
                {
                    "case": f"Table I {r.n_points} pts",
                    "method": r.method,
                    "iterations": r.iterations_median,
                    "error": f"{r.max_abs_rot_err_deg:.1e} deg",
                    "status": f"{r.converged_fraction:.0%} conv.",
                }
            )

    # 2. A simulated room scanned by a SICK-like laser from two poses; first guess off by (0.2 m, -0.1 m, 5 deg).
    laser = LaserModel(angle_increment=np.deg2rad(0.5), beams=361, range_max=10.0, range_noise_std=0.01)
    pose_ref, pose_cur = np.array([3.5, 3.0, 0.2]), np.array([3.8, 2.8, 0.35])
    ref = simulate_scan(room_world(), pose_ref, laser, rng).points()
    cur = simulate_scan(room_world(), pose_cur, laser, rng).points()
    T_true = se2.inverse(se2.from_xytheta(pose_ref)) @ se2.from_xytheta(pose_cur)  # T_ref_cur
    init = T_true @ se2.from_xytheta([0.2, -0.1, np.deg2rad(5)])
    room_cfg = RegistrationConfig(
        ordered_target=True,
        max_correspondence_distance=0.5,
        max_iterations=100,
        noise_model="range",
        measurement_noise_std=laser.range_noise_std,
    )
    registered = {}
    for method in ("point_to_point", "point_to_line"):
        cfg = room_cfg.replace(method=method, covariance="censi" if method == "point_to_line" else "hessian")
        t0 = time.perf_counter()
        res = register(cur, ref, init=init, config=cfg)
        ms = 1e3 * (time.perf_counter() - t0)
        err = se2.to_xytheta(se2.inverse(T_true) @ res.T_target_source)
        registered[method] = res
        key = f"room_{method}"
        metrics[f"{key}_iterations"] = res.iterations
        metrics[f"{key}_trans_err_m"] = float(np.hypot(err[0], err[1]))
        metrics[f"{key}_rot_err_deg"] = float(np.degrees(abs(err[2])))
        metrics[f"{key}_ms"] = ms
        sd = np.sqrt(np.diag(res.covariance)) if res.covariance is not None else np.full(3, np.nan)
        metrics[f"{key}_sigma_x_m"], metrics[f"{key}_sigma_y_m"] = float(sd[0]), float(sd[1])
        summary.append(
            {
                "case": "room, guess 0.2 m/5 deg off",
                "method": method,
                "iterations": res.iterations,
                "error": f"{1e3 * np.hypot(err[0], err[1]):.1f} mm, {np.degrees(abs(err[2])):.3f} deg",
                "status": res.status.value,
            }
        )

    # 3. A featureless corridor: the registration must say it cannot fix the along-corridor axis.
    c_ref = simulate_scan(corridor_world(), [50.0, 1.0, 0.0], laser, rng).points()
    c_cur = simulate_scan(corridor_world(), [50.4, 1.05, 0.03], laser, rng).points()
    cres = register(c_cur, c_ref, config=room_cfg.replace(method="point_to_line"))
    metrics["corridor_degenerate"] = float(bool(cres.degenerate_axes))
    summary.append(
        {
            "case": "corridor",
            "method": "point_to_line",
            "iterations": cres.iterations,
            "error": "-",
            "status": f"{cres.status.value} along {','.join(cres.degenerate_axes) or '-'}",
        }
    )

    run.save_config(t1cfg, room_cfg, extra={"seed": seed, "laser": laser.to_dict()})
    run.save_metrics(metrics)
    lines = [f"{s['case']} | {s['method']} | {s['iterations']} | {s['error']} | {s['status']}" for s in summary]
    for line in lines:
        run.log(line)
    write_text(
        run.file("summary.md"),
        "| case | method | iterations | error | status |\n|---|---|---|---|---|\n"
        + "\n".join(f"| {line} |" for line in lines)
        + "\n",
    )

    if plots:
        before = se2.transform_points(init, cur)
        for method, res in registered.items():
            extra = []
            if res.covariance is not None:
                ell = covariance_ellipse(res.T_target_source[:2, 2], 1e4 * res.covariance[:2, :2], 3.0)
                extra.append(("3-sigma position ellipse (x100)", ell))
            plot_alignment_2d(
                run.file(f"room_{method}.png"),
                ref,
                before,
                se2.transform_points(res.T_target_source, cur),
                f"{method}: {res.iterations} iterations, {res.status.value}",
                extra,
            )
        plot_alignment_2d(
            run.file("corridor.png"),
            c_ref,
            c_cur,
            se2.transform_points(cres.T_target_source, c_cur),
            f"corridor: {cres.status.value} along {','.join(cres.degenerate_axes)}",
        )
    return {"summary": summary, "metrics": metrics}


def demo_registration(cfg: DemoConfig, out: Path, plots: bool) -> SystemResult:
    t0 = time.perf_counter()
    m = registration_showcase(out, cfg.seed, plots)["metrics"]
    spec = [
        ("PLICP error, guess 0.2 m/5 deg off", "m", "room_point_to_line_trans_err_m"),
        ("point-to-point error, same", "m", "room_point_to_point_trans_err_m"),
        ("corridor found degenerate (1 = yes)", "-", "corridor_degenerate"),
    ]
    return SystemResult("registration core", out, _figures(m, spec), time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------------ the demo


def run_demo(
    out: str | Path,
    config: DemoConfig | None = None,
    plots: bool = True,
    progress: Callable[[str], None] | None = None,
    overwrite: bool = False,
) -> DemoResult:
    """Run every system of the demo into ``out`` (one run folder per system; the whole of ``out`` appears only when
    every system has finished); with ``plots`` also the figures and ``out/report.html``."""
    cfg = config or DemoConfig()
    say = progress or (lambda _m: None)
    t0 = time.perf_counter()
    systems: list[SystemResult] = []
    with RunFolder(out, overwrite) as root:

        def step(label: str, fn: Callable[[], SystemResult]) -> None:
            say(f"{label} ...")
            s = fn()
            systems.append(s)
            root.log(f"{s.name}: {s.seconds:.1f} s, outputs in {s.folder.name}/")
            say(f"{label}: {s.seconds:.1f} s")

        p = root.staging
        step("2D laser SLAM of the simulated laboratory", lambda: demo_slam2d(cfg, p / "slam2d"))
        saved_map = (p / "slam2d/map.yaml", root.final("slam2d/map.yaml"))
        step("2D localization in the saved map", lambda: demo_localize2d(cfg, p / "localize2d", *saved_map))
        step("two-robot map alignment and merge", lambda: demo_multirobot(cfg, p / "multirobot", plots))
        step("3D multi-level LiDAR SLAM", lambda: demo_slam3d(cfg, p / "slam3d", plots))
        if cfg.registration:
            step("registration showcase", lambda: demo_registration(cfg, p / "registration", plots))
        metrics: dict[str, float] = {}
        for s in systems:
            prefix = s.folder.name
            metrics.update({f"{prefix}_{f.key}": f.value for f in s.figures})
            metrics[f"{prefix}_wall_s"] = s.seconds
        result = DemoResult(systems, metrics, None, 0.0)
        root.write_text("summary.md", result.markdown())
        root.save_config(cfg)
        metrics["systems_wall_s"] = time.perf_counter() - t0
        root.save_metrics(metrics)  # before the report, which shows it
        if plots:
            say("HTML report ...")
            tr = time.perf_counter()
            write_report(p, root.file("report.html"))
            result.report = root.final("report.html")
            metrics["report_wall_s"] = time.perf_counter() - tr
        result.seconds = metrics["total_wall_s"] = time.perf_counter() - t0
        root.save_metrics(metrics)
        root.log(f"total: {result.seconds:.1f} s")
    for s in systems:  # the folders as they are now that the run is in place
        s.folder = root.final(s.folder.name)
    return result
