"""``icpslam slam2d INPUT --out DIR``: 2D ICP-SLAM on a CARMEN log or a ROS bag (auto-detected).

Also registers ``icpslam eval relations TRAJ RELATIONS`` on the ``eval`` group (see :func:`relations`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(no_args_is_help=True)


@contextmanager
def scan_progress(label: str, total: int, enabled: bool) -> Iterator[Callable[[int], None]]:
    """A rich progress bar showing scans/s; yields the tick(i) callback."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn(f"[bold]{label}[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} scans/s"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=not enabled,
        transient=True,
    ) as bar:
        task = bar.add_task("scans", total=total, rate="-")
        t0 = time.perf_counter()

        def tick(i: int) -> None:
            if i % 25 == 0 or i == total:  # a redraw per scan would cost more than the scan
                dt = time.perf_counter() - t0
                bar.update(task, completed=i, rate=f"{i / dt:.0f}" if dt > 0 else "-")

        yield tick


def load_config(cls: Any, path: Path | None) -> Any:
    """A config from a YAML of its fields, or from a run's config.yaml (which nests it under the class name)."""
    from icpslam.config import read_yaml_mapping

    if path is None:
        return cls()
    doc = read_yaml_mapping(path)
    if isinstance(doc.get(cls.__name__), dict):
        doc = doc[cls.__name__]
    return cls.create(**doc)


def _load_log(path: Path, reader: str | None, range_max: float | None, max_scans: int | None = None) -> Any:
    """The log at ``path`` (its first ``max_scans`` scans when given); no usable scan raises InputError."""
    from icpslam.datasets.laserscan import Laser2DLog, load_laser2d
    from icpslam.errors import InputError

    options: dict[str, Any] = {} if range_max is None else {"range_max": range_max}
    log = load_laser2d(path, reader=reader, **options)
    if len(log.scans) == 0:
        raise InputError(f"{path}: no usable scans.\n{log.report.summary()}")
    if max_scans is not None:
        log = Laser2DLog(
            log.scans[:max_scans],
            log.report,
            log.odometry,
            log.ground_truth,
            log.params,
            None if log.logged_poses is None else log.logged_poses[:max_scans],
        )
    return log


def save_slam_run(out: Path, result: Any, log: Any, metrics: dict[str, Any], input_info: dict[str, Any]) -> Any:
    """Write a finished run into ``out``: its products (:func:`~icpslam.runs.slam2d.write_slam_outputs`),
    config.yaml (with ``input_info``), metrics.json (``metrics`` plus the map's and the reader's figures, added in
    place) and log.txt; returns the RunDir."""
    from icpslam.outputs import RunDir
    from icpslam.runs.slam2d import write_slam_outputs

    run = RunDir(out)
    run.log(log.report.summary())
    files, mres, notes = write_slam_outputs(result, log, out)
    metrics.update(
        {
            f"map_{k}": v
            for k, v in mres.metrics().items()
            if k in ("cells_occupied", "cells_free", "map_width_m", "map_height_m")
        }
    )
    metrics.update(log.report.to_metrics())
    for line in [*notes, *result.log]:
        run.log(line)
    run.log("files: " + ", ".join(str(p) for p in files.values()))
    run.save_config(result.config, extra={"input": input_info})
    run.save_metrics(metrics)
    run.save_log()
    return run


@app.callback(invoke_without_command=True, context_settings={"allow_interspersed_args": True})
def slam2d(
    input: Annotated[Path, typer.Argument(help="CARMEN log (.clf/.log, .bz2/.gz) or ROS 1 / ROS 2 bag.")],
    out: Annotated[Path, typer.Option("--out", help="Output folder (trajectory, maps, graph, config, metrics).")],
    config: Annotated[Path | None, typer.Option(help="YAML with Slam2DConfig fields (e.g. a config.yaml).")] = None,
    mode: Annotated[
        str | None, typer.Option(help="full, frontend (no loop closure), scan_to_scan (the paper), odometry.")
    ] = None,
    method: Annotated[str | None, typer.Option(help="Front-end registration: point_to_line or point_to_point.")] = None,
    relations: Annotated[
        Path | None, typer.Option(help="A relations file to score the trajectory with (Kuemmerle et al. 2009).")
    ] = None,
    reader: Annotated[str | None, typer.Option(help="Force a reader: carmen or rosbag2d.")] = None,
    range_max: Annotated[float | None, typer.Option(help="CARMEN: readings at or beyond are no-returns (m).")] = None,
    max_scans: Annotated[int | None, typer.Option(help="Use only the first N scans.", min=1)] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show a progress bar.")] = True,
) -> None:
    """Map a building from a 2D laser log: trajectory (TUM, corrected CARMEN), map (PGM/YAML/PNG), graph (g2o)."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.slam2d.pipeline import Slam2DConfig, run_slam2d

    cfg = load_config(Slam2DConfig, config)
    if mode is not None:
        cfg = cfg.replace(mode=mode)
    if method is not None:
        fe = cfg.frontend
        cfg = cfg.replace(frontend=fe.replace(registration=fe.registration.replace(method=method)))
    rel = None
    if relations is not None:
        from icpslam.datasets.relations import read_relations

        rel = read_relations(relations)
    log = _load_log(input, reader, range_max, max_scans)
    with scan_progress("slam2d", len(log.scans), progress) as tick:
        result = run_slam2d(log, cfg, progress=tick)
    metrics: dict[str, Any] = result.metrics()
    score = None
    if rel is not None:
        from icpslam.eval.relations_metric import evaluate_relations

        if max_scans is not None:
            # a prefix of the log: score the relations it contains, and say how many were left out
            from icpslam.datasets.relations import Relations

            i1, i2 = rel.match(result.stamps)
            inside = (i1 >= 0) & (i2 >= 0)
            result.log.append(f"relations: {int(inside.sum())} of {len(rel)} lie within the first {max_scans} scans")
            rel = Relations(rel.t1[inside], rel.t2[inside], rel.relation6[inside], rel.path)
        score = evaluate_relations(result.stamps, result.poses, rel)
        metrics.update(score.to_metrics())
    # Outputs only now: a run that failed above leaves no folder behind.
    save_slam_run(
        out,
        result,
        log,
        metrics,
        {"path": str(input), "reader": reader, "range_max": range_max, "max_scans": max_scans},
    )
    table = Table(title=f"icpslam slam2d: {input.name} ({cfg.mode})")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    rows = [
        ("scans", metrics["scans"]),
        ("keyframes", metrics["keyframes"]),
        ("loop closures accepted / candidates", f"{metrics['loop_closures_accepted']} / {metrics['loop_candidates']}"),
        ("loop edges removed by the back end", metrics.get("loop_edges_removed", 0)),
        ("front end fell back (scans)", metrics.get("frontend_fallback", 0)),
        ("degenerate matches (scans)", metrics.get("frontend_degenerate", 0)),
        ("wall time (s)", f"{metrics['time_total_s']:.1f}"),
        ("scans/s", f"{metrics['scans_per_s']:.0f}"),
        ("real-time factor", f"{metrics['real_time_factor']:.1f}"),
    ]
    check = result.map_check
    if check is not None:
        rows.append(("map self-check: beams contradicting the map", f"{100 * check.conflict:.1f} %"))
    if score is not None:
        rows += [(f"relations: {q} ({u})", v) for q, u, v in score.summary_rows()]
    for k, v in rows:
        table.add_row(k, str(v))
    Console().print(table)
    if check is not None and not check.consistent:
        worst = check.flagged()[0]
        Console(stderr=True).print(
            f"[bold yellow]warning:[/] the map contradicts itself in {len(check.flagged())} regions / time windows "
            f"(worst {worst.label}: {100 * worst.conflict:.0f} % of its beams cross walls or end in free space); "
            "see log.txt",
            highlight=False,
        )
    Console().print(f"written to {out}/ (trajectory.tum, corrected.clf, map.pgm/.yaml/.png, pose_graph.g2o)")


def relations(
    trajectory: Annotated[Path, typer.Argument(help="TUM trajectory or a corrected CARMEN log.")],
    relations_file: Annotated[Path, typer.Argument(metavar="RELATIONS", help="Relations file (t1 t2 x y z r p y).")],
    out: Annotated[Path | None, typer.Option("--out", help="Write metrics.json here.")] = None,
    tolerance: Annotated[float, typer.Option(help="Stamp matching tolerance (s).")] = 1e-4,
) -> None:
    """Kuemmerle et al. 2009 relations metric: mean +- std of absolute / squared translational and rotational errors."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.datasets.relations import read_relations
    from icpslam.eval.relations_metric import evaluate_relations, load_trajectory_xytheta
    from icpslam.outputs import RunDir

    rel = read_relations(relations_file)
    stamps, poses = load_trajectory_xytheta(trajectory)
    res = evaluate_relations(stamps, poses, rel, tolerance)
    if out is not None:
        run = RunDir(out)
        run.save_metrics(res.to_metrics())
        run.log(f"trajectory {trajectory}, relations {relations_file}: {len(res)} relations")
        run.save_log()
    table = Table(title=f"relations metric: {trajectory.name} vs {relations_file.name} ({len(res)} relations)")
    for col in ("quantity", "unit", "mean +- std"):
        table.add_column(col)
    for row in res.summary_rows():
        table.add_row(*row)
    Console().print(table)


def _register_eval_relations() -> None:
    """Add ``relations`` to the ``eval`` group (owned by the trajectory-metrics module) unless it has one."""
    try:
        from icpslam.cli.eval import app as eval_app
    except ImportError:  # pragma: no cover - the eval group is absent
        return
    names = {c.name for c in eval_app.registered_commands}
    if "relations" not in names:
        eval_app.command("relations")(relations)


_register_eval_relations()
