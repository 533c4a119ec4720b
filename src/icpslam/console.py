"""Console output of the CLI: the short summary table every command prints at the end (rich)."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from rich.console import Console
from rich.table import Table


def print_table(
    title: str, header: Sequence[str], rows: Iterable[Sequence[object]], console: Console | None = None
) -> None:
    """Print one rich table: a title, a header row and formatted cells."""
    table = Table(title=title)
    for col in header:
        table.add_column(col)
    for row in rows:
        table.add_row(*(str(c) for c in row))
    (console or Console()).print(table)


def format_value(value: object, spec: str = ".4g") -> str:
    """A table cell: floats with ``spec``, everything else as str."""
    return format(value, spec) if isinstance(value, float) else str(value)
