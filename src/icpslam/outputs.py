"""Atomic file writes: each file is written to a temporary file in the same folder and renamed into place, so an
interrupted run never leaves a half-written file. The run folder built on them is :mod:`icpslam.runs.folder`.

A single-file output (``graph optimize --output``, ``--plot``, ``report --out``) is checked with
:func:`check_output_file` before any work, and every write that fails is an :class:`~icpslam.errors.OutputError`
naming the file (never the temporary one)."""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from icpslam.errors import OutputError


def _umask_mode() -> int:
    """The mode a plain open() would give a new file (0o666 minus the umask); mkstemp alone gives 0o600."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def nearest_existing(path: Path) -> Path:
    """``path`` or its nearest ancestor that exists."""
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def cannot_write_in(folder: Path) -> str | None:
    """Why no file can be created in the existing ``folder`` (None when one can): tried for real, with a temporary
    folder created and removed, because permission bits do not tell (root, a read-only mount, /proc)."""
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".icpslam-check.", dir=folder))
    except OSError as exc:
        return exc.strerror or str(exc)
    return None


def check_output_file(path: str | Path) -> Path:
    """``path`` as an absolute path after checking that a file can be written there (nothing is created): not a
    folder, not under a file, its nearest existing folder writable. Raises :class:`OutputError` naming it."""
    target = Path(path).expanduser().absolute()
    if target.is_dir():
        raise OutputError(f"{path}: is a folder, expected the name of a file to write")
    check_parent(path, target, "file")
    return target


def check_parent(name: str | Path, target: Path, what: str) -> None:
    """The nearest existing ancestor of ``target`` is a folder in which ``what`` (a file, the run folder) can be
    created; otherwise an :class:`OutputError` naming ``name`` (the path as the user gave it)."""
    base = nearest_existing(target.parent)
    if not base.is_dir():
        raise OutputError(f"{name}: {base} is a file, so no {what} can be created under it")
    reason = cannot_write_in(base)
    if reason is not None:
        raise OutputError(f"{name}: cannot create the {what} in {base}: {reason}")


def _write_error(target: Path, exc: OSError) -> OutputError:
    return OutputError(f"{target}: cannot write: {exc.strerror or exc}")


@contextmanager
def atomic_open(path: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file beside ``path``; on success it is fsynced and renamed onto ``path``. An OS error of the
    write (no space, not writable, a folder in the way) is an :class:`OutputError` naming ``path``."""
    if mode not in ("w", "wb"):
        raise ValueError("atomic_open supports modes 'w' and 'wb'")
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder, expected the name of a file to write")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    except OSError as exc:
        raise _write_error(target, exc) from None
    try:
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename not in (None, tmp, str(target)):  # raised by the caller's own code, about another file
            raise
        raise _write_error(target, exc) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: str | Path, text: str) -> Path:
    with atomic_open(path, "w") as fh:
        fh.write(text)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    with atomic_open(path, "wb") as fh:
        fh.write(data)
    return Path(path)


def write_with(path: str | Path, writer: Callable[[Path], None]) -> Path:
    """Let ``writer`` write a temporary path (e.g. matplotlib's savefig), then rename it onto ``path``."""
    target = Path(path)
    if target.is_dir():
        raise OutputError(f"{target}: is a folder, expected the name of a file to write")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.stem}.", suffix=target.suffix, dir=target.parent)
        os.close(fd)
    except OSError as exc:
        raise _write_error(target, exc) from None
    try:
        writer(Path(tmp))
        os.chmod(tmp, _umask_mode())
        os.replace(tmp, target)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename not in (None, tmp, str(target)):
            raise
        raise _write_error(target, exc) from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def jsonable(value: Any) -> Any:
    if hasattr(value, "item"):  # numpy scalar
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def markdown_table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A GitHub-flavoured markdown table (cells already formatted by the caller), ending in a newline."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for row in rows:
        if len(row) != len(header):
            raise ValueError(f"a table row has {len(row)} cells for {len(header)} columns: {row!r}")
        lines.append("| " + " | ".join(str(c) for c in row) + " |")
    return "\n".join(lines) + "\n"
