"""``icpslam register ...`` subcommands."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True)


@app.command("methods")
def methods() -> None:
    """List the registration methods and their options (name, default, unit, description)."""
    from rich.console import Console
    from rich.table import Table

    from icpslam.registration.config import RegistrationConfig

    table = Table(title="RegistrationConfig")
    for col in ("name", "default", "unit", "bounds", "description"):
        table.add_column(col)
    for row in RegistrationConfig.reference_table():
        table.add_row(row["name"], row["default"], row["unit"], row["bounds"], row["description"])
    Console().print(table)
