"""The ``icpslam`` command line (typer).

Each capability adds its subcommands in its own ``commands`` module exposing ``app`` (a ``typer.Typer``), listed
in ``_SUBCOMMANDS`` below. Every ``IcpSlamError`` becomes a one-line message on stderr and exit code 1.
"""

from __future__ import annotations

import importlib
import sys
from typing import Annotated

import typer
from rich.console import Console

from icpslam import __version__
from icpslam.errors import IcpSlamError

# (subcommand name, module with a typer app called ``app``, help)
_SUBCOMMANDS: list[tuple[str, str, str]] = [
    ("register", "icpslam.registration.commands", "Register two point clouds or scans; list the options."),
    ("experiment", "icpslam.experiments.commands", "Reproducible studies (paper tables, dataset evaluations)."),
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
) -> None:
    """ICP-based SLAM toolkit."""


for _name, _module, _help in _SUBCOMMANDS:
    _mod = importlib.import_module(_module)
    app.add_typer(_mod.app, name=_name, help=_help)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point: run the app, mapping IcpSlamError to a one-line message and exit code 1."""
    err = Console(stderr=True)
    try:
        app(args=argv, standalone_mode=False)
    except IcpSlamError as exc:
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return 1
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        err.print("aborted")
        return 130
    except KeyboardInterrupt:
        err.print("interrupted")
        return 130
    except Exception as exc:  # click usage errors arrive here with standalone_mode=False
        import click

        if isinstance(exc, click.exceptions.ClickException):
            exc.show()
            return exc.exit_code
        raise
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
