"""``icpslam register ...`` subcommands."""

from __future__ import annotations

import typer

app = typer.Typer(no_args_is_help=True)


@app.command("methods")
def methods() -> None:
    """List the registration methods and every option (name, default, unit, bounds, description)."""
    from rich.console import Console
    from rich.markup import escape

    from icpslam.registration.config import RegistrationConfig
    from icpslam.registration.icp import METHODS

    console = Console()
    console.print(f"[bold]methods:[/] {', '.join(METHODS)}\n")
    for row in RegistrationConfig.reference_table():
        bounds = f", {row['bounds']}" if row["bounds"] else ""
        unit = f" {row['unit']}" if row["unit"] != "-" else ""
        console.print(f"[bold cyan]{row['name']}[/] = {escape(row['default'])}{unit}{bounds}")
        console.print(f"    {escape(row['description'])}", highlight=False)
