"""``icpslam config``: the configuration reference page, generated from the config models."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from icpslam.config_reference import REGENERATE, check, generate, iter_config_classes
from icpslam.errors import ConfigError
from icpslam.outputs import check_output_file, write_text

app = typer.Typer(no_args_is_help=True)


@app.command("reference")
def reference(
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the page here (default: print it to stdout).")
    ] = None,
    check_file: Annotated[
        bool,
        typer.Option("--check", help="Exit 1 if the page at --out (default docs/configuration.md) is out of date."),
    ] = False,
) -> None:
    """The configuration reference (every config model's fields: meaning, type, default, unit, bounds)."""
    if check_file:
        path = out or Path("docs/configuration.md")
        if not check(path):
            # an IcpSlamError: main() turns it into a one-line message and exit code 1
            raise ConfigError(f"{path} is out of date with the config models: run `{REGENERATE}`")
        typer.echo(f"{path} is up to date ({len(iter_config_classes())} config models)", err=True)
        return
    if out is not None:
        check_output_file(out)
    text = generate()
    if out is None:
        typer.echo(text, nl=False)
        return
    write_text(out, text)
    typer.echo(f"wrote {out} ({len(iter_config_classes())} config models)", err=True)
