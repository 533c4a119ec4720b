"""The ``icpslam`` command line (typer).

Each command lives in its own module of :mod:`icpslam.cli` exposing ``app`` (a ``typer.Typer``), listed in
``_SUBCOMMANDS`` below; the options they share are in :mod:`icpslam.cli.options` (docs/cli.md). Every
``IcpSlamError`` becomes a one-line message on stderr and exit code 1.
"""

from __future__ import annotations

import importlib
import lzma
import sys
import warnings
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape

from icpslam import __version__
from icpslam.errors import IcpSlamError

# (subcommand name, module with a typer app called ``app``, help)
_SUBCOMMANDS: list[tuple[str, str, str]] = [
    ("register", "icpslam.cli.register", "Register two point clouds or scans; list the options."),
    ("graph", "icpslam.cli.graph", "Pose graphs: optimize (GTSAM), inspect, convert g2o / TORO / iSAM."),
    ("map2d", "icpslam.cli.map2d", "Occupancy grid from a 2D laser log (CARMEN, ROS bag) at known poses."),
    ("sim", "icpslam.cli.sim", "Simulators with ground truth (2D laser: CARMEN, ROS 2 bag; 3D LiDAR: KITTI)."),
    ("fastslam", "icpslam.cli.fastslam", "FastSLAM 1.0/2.0 on landmark maps: Bailey simulator, MR.CLAM."),
    ("eval", "icpslam.cli.eval", "Score trajectories: KITTI odometry metric, ATE and RPE."),
    ("slam2d", "icpslam.cli.slam2d", "2D ICP-SLAM (scan-to-submap, loop closure) on a CARMEN log or ROS bag."),
    ("localize2d", "icpslam.cli.localize2d", "Localize a 2D laser log in a saved map (map_server YAML)."),
    (
        "slam3d",
        "icpslam.cli.slam3d",
        "MIM_SLAM multi-level ICP LiDAR SLAM on a KITTI sequence, scan folder or bag.",
    ),
    ("benchmark", "icpslam.cli.benchmark", "Benchmarks over many sequences at once on Dask distributed."),
    ("multirobot", "icpslam.cli.multirobot", "Multi-robot map alignment and merging: MR.CLAM pairs, grids."),
    ("ros", "icpslam.cli.ros", "ROS 1 nodes: 2D SLAM, 2D localization, MIM_SLAM on live topics (docs/ros.md)."),
    ("config", "icpslam.cli.config", "The configuration reference (docs/configuration.md), from the models."),
    ("report", "icpslam.cli.report", "A run folder (or the demo's out/) as one self-contained HTML page."),
    (
        "experiment",
        "icpslam.cli.experiment",
        "Reproducible studies (paper tables, dataset evaluations).",
    ),
]

app = typer.Typer(
    name="icpslam",
    help="ICP-based SLAM: 2D laser ICP-SLAM, multi-level 3D LiDAR SLAM, multi-robot map alignment.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"icpslam {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = False,
    debug: Annotated[bool, typer.Option("--debug", help="Show the traceback of an error (for bug reports).")] = False,
) -> None:
    """ICP-based SLAM toolkit."""


for _name, _module, _help in _SUBCOMMANDS:
    _mod = importlib.import_module(_module)
    app.add_typer(_mod.app, name=_name, help=_help)


@app.command("demo")
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder: one run folder per system, report.html.")],
    seed: Annotated[int, typer.Option(min=0, help="Seed of the simulated data.")] = 0,
    plots: Annotated[
        bool, typer.Option("--plots/--no-plots", help="Write figures and report.html (needs matplotlib).")
    ] = True,
    registration: Annotated[
        bool, typer.Option("--registration/--no-registration", help="Also the registration showcase.")
    ] = True,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an existing non-empty --out whole.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress messages.")] = False,
) -> None:
    """All three systems on built-in simulated data: 2D SLAM + localization, two-robot alignment, 3D LiDAR SLAM."""
    # Imported here, not at the top: `icpslam --help` must stay fast.
    from icpslam.cli.progress import messages
    from icpslam.console import print_table
    from icpslam.demo import DemoConfig, run_demo

    result = run_demo(out, DemoConfig(seed=seed, registration=registration), plots, messages(quiet), overwrite)
    rows = [
        (system, quantity, value if unit in ("-", "") else f"{value} {unit}", seconds)
        for system, quantity, value, unit, seconds in result.rows()
    ]
    print_table("icpslam demo on simulated data: errors against ground truth", ("system", "figure", "value",
                "time (s)"), rows)  # fmt: skip
    where = f"; open {result.report}" if result.report is not None else ""
    print(f"total {result.seconds:.0f} s; run folders in {out}/{where}")


# Errors raised while reading input or writing output that are not the package's own: each becomes one line naming
# the file (when Python knows it) and what went wrong. Anything else is a bug: one line asking for --debug.
_INPUT_ERRORS: tuple[type[BaseException], ...] = (OSError, UnicodeDecodeError, MemoryError, EOFError, zlib.error,
                                                  lzma.LZMAError)  # fmt: skip


def _is_linalg_error(exc: BaseException) -> bool:
    # numpy is not imported at start-up (``icpslam --help`` stays fast): look it up only if it was loaded.
    np = sys.modules.get("numpy")
    return np is not None and isinstance(exc, np.linalg.LinAlgError)


def describe(exc: BaseException) -> str:
    """The one-line message of an error raised while reading input or writing output."""
    if isinstance(exc, OSError):
        where = exc.filename if exc.filename is not None else None
        what = exc.strerror or str(exc) or type(exc).__name__
        if isinstance(exc, IsADirectoryError):
            what = "is a folder, where a file was expected"
        elif isinstance(exc, NotADirectoryError):
            what = "a part of the path is a file, where a folder was expected"
        return f"{where}: {what}" if where else what
    if isinstance(exc, UnicodeDecodeError):
        return f"a text file holds bytes that are not UTF-8 text (binary content?): {exc.reason} at byte {exc.start}"
    if isinstance(exc, MemoryError):
        return "not enough memory for this input (is a resolution, count or size option far too large?)"
    if isinstance(exc, EOFError | zlib.error | lzma.LZMAError):
        return f"a compressed input is truncated or corrupt ({exc or type(exc).__name__})"
    if _is_linalg_error(exc):
        return f"degenerate input: a linear system has no unique solution ({exc})"
    return f"{type(exc).__name__}: {exc}"


def usage_error(exc: Exception, fail: Callable[[str], int]) -> int:
    """A usage error as one line with where to look: a bad value of an option is bad input (exit code 1, like a
    value out of a config's bounds), an unknown option or a missing argument a usage error (exit code 2)."""
    classes = {c.__name__ for c in type(exc).__mro__}
    message = exc.format_message()  # type: ignore[attr-defined]
    if not message:  # `icpslam CMD` without arguments: the help was shown
        return int(exc.exit_code)  # type: ignore[attr-defined]
    ctx = getattr(exc, "ctx", None)
    where = f" (see {ctx.command_path} --help)" if ctx is not None else ""
    fail(message + where)
    return 1 if "BadParameter" in classes and "MissingParameter" not in classes else 2


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point: run the app; every IcpSlamError, and every error raised by bad input or an unusable
    output location, becomes one line on stderr and exit code 1 (a traceback only with ``--debug``)."""
    args = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in args
    err = Console(stderr=True)

    def fail(message: str) -> int:
        err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
        return 1

    def warning(message: Warning | str, category: type[Warning], *_: object, **__: object) -> None:
        # A library warning (NoPointTimeWarning, NumPy's) as one line, like the errors: not Python's two-line form.
        text = " ".join(str(message).split())
        err.print(f"[yellow]warning:[/] {escape(text)}", highlight=False, soft_wrap=True)

    previous = warnings.showwarning
    warnings.showwarning = warning
    try:
        return _run(args, debug, fail, err)
    finally:
        warnings.showwarning = previous


def _interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` stands for a Ctrl-C: a KeyboardInterrupt in its chain. A Ctrl-C while a compiled module
    initializes surfaces as that module's ImportError ("initialization failed", e.g. gtsam's, imported lazily by a
    command), with the KeyboardInterrupt as its cause."""
    seen: set[int] = set()
    e: BaseException | None = exc
    while e is not None and id(e) not in seen:
        if isinstance(e, KeyboardInterrupt):
            return True
        seen.add(id(e))
        e = e.__cause__ or e.__context__
    return False


def _run(args: list[str], debug: bool, fail: Callable[[str], int], err: Console) -> int:
    def interrupted() -> int:
        err.print("interrupted")
        return 130

    try:
        # With standalone_mode=False click returns the code of a `typer.Exit(n)` instead of raising it.
        code = app(args=args, standalone_mode=False, prog_name="icpslam")
    except IcpSlamError as exc:
        if debug:
            raise
        return fail(str(exc))
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort as exc:
        # click turns an EOFError (e.g. a truncated .bz2) into Abort, like Ctrl-C: tell them apart by the cause.
        cause = exc.__context__
        if isinstance(cause, EOFError):
            return fail(describe(cause))
        return interrupted()
    except KeyboardInterrupt:
        return interrupted()
    except _INPUT_ERRORS as exc:
        if debug:
            raise
        return fail(describe(exc))
    except Exception as exc:
        if _interrupted(exc):
            return interrupted()
        # Usage errors (click's, or the copy typer vendors) arrive here with standalone_mode=False.
        if callable(getattr(exc, "format_message", None)) and isinstance(getattr(exc, "exit_code", None), int):
            return usage_error(exc, fail)
        if debug:
            raise
        if _is_linalg_error(exc):
            return fail(describe(exc))
        pydantic = sys.modules.get("pydantic")
        if pydantic is not None and isinstance(exc, pydantic.ValidationError):
            # a config built from option values without Config.create: the same one line as create() gives
            from icpslam.config import describe_validation_error  # lazy: start-up time of `icpslam --help`

            return fail(describe_validation_error(None, exc))
        return fail(f"internal error: {type(exc).__name__}: {exc} (run again with --debug for the traceback)")
    if code == 130:
        # typer (0.2x) turns a KeyboardInterrupt into Exit(130) itself, which standalone_mode=False returns silently
        return interrupted()
    return code if isinstance(code, int) else 0
