"""Progress bars on stderr (rich), shown unless ``--quiet``: the library takes plain callbacks."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn


@contextmanager
def counter(label: str, quiet: bool, unit: str = "scans") -> Iterator[Callable[[int, int], None]]:
    """A bar with the rate; yields ``tick(done, total)`` (the total is known once the input is open)."""
    with Progress(
        TextColumn(f"[bold]{label}[/]"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]} " + unit + "/s"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=quiet,
        transient=True,
    ) as bar:
        task = bar.add_task(unit, total=None, rate="-")
        t0 = time.perf_counter()

        def tick(done: int, total: int) -> None:
            if done % 25 == 0 or done == total:  # a redraw per item would cost more than some items
                dt = time.perf_counter() - t0
                rate = done / dt if dt > 0 else 0.0
                shown = f"{rate:.1f}" if rate < 100 else f"{rate:.0f}"
                bar.update(task, completed=done, total=total, rate=shown)

        yield tick


@contextmanager
def fraction(label: str, quiet: bool) -> Iterator[Callable[[int, int], None]]:
    """A bar whose total is known only as it goes; yields ``update(done, total)``."""
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("{task.percentage:>5.1f} %"),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=quiet,
        transient=True,
    ) as bar:
        task = bar.add_task(label, total=1)

        def update(done: int, total: int) -> None:
            bar.update(task, completed=done, total=max(total, 1))

        yield update


def messages(quiet: bool) -> Callable[[str], None]:
    """Progress messages on stderr (nothing with ``--quiet``)."""
    if quiet:
        return lambda _line: None
    err = Console(stderr=True)
    return lambda line: err.log(line)


@contextmanager
def live_view(viewers: Sequence[str] | None, save: Path | None, port: int) -> Iterator[Any]:
    """The ``--viz`` observer for the run (None when not asked for), closed when the run ends."""
    if not viewers and save is None:
        yield None
        return
    from icpslam.viz.sinks import open_viz  # the viewers' packages load only when asked for

    observer = open_viz(viewers or (), save, port)
    try:
        yield observer
    finally:
        if observer is not None:
            observer.close()
