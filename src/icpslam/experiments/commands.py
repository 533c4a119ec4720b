"""``icpslam experiment ...``: the reproducible studies, each writing its tables and metrics into ``--out``."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True)
