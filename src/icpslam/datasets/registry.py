"""Dataset readers, one module per format, registered by decorator and chosen from the path.

    @register_reader("carmen", suffixes=(".clf", ".log"), kind="laser2d")
    def read_carmen(path, **options): ...

The package (:mod:`icpslam.datasets`) imports every reader module, so every ``@register_reader`` has run before
this registry is used; the registry imports no reader.

``reader_for(path, kind)`` picks the reader whose suffix (compression suffixes .bz2 / .gz ignored) or
``matches(path)`` predicate fits. Readers raise :class:`~icpslam.errors.DataFormatError` naming file and line.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icpslam.errors import DataFormatError

COMPRESSION_SUFFIXES = (".bz2", ".gz")


@dataclass(frozen=True)
class ReaderInfo:
    name: str
    kind: str
    suffixes: tuple[str, ...]
    func: Callable[..., Any]
    matches: Callable[[Path], bool] | None = None
    description: str = ""


_READERS: dict[str, ReaderInfo] = {}


def register_reader(
    name: str,
    *,
    kind: str,
    suffixes: tuple[str, ...] = (),
    matches: Callable[[Path], bool] | None = None,
    description: str = "",
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorator: register ``func`` as the reader called ``name`` for data of ``kind``."""

    def deco(func: Callable[..., Any]) -> Callable[..., Any]:
        if name in _READERS and _READERS[name].func is not func:
            raise ValueError(f"reader {name!r} registered twice")
        _READERS[name] = ReaderInfo(name, kind, tuple(s.lower() for s in suffixes), func, matches, description)
        return func

    return deco


def readers(kind: str | None = None) -> list[ReaderInfo]:
    """Every registered reader (of one kind); importing :mod:`icpslam.datasets` has registered them all."""
    return [r for r in _READERS.values() if kind is None or r.kind == kind]


def strip_compression(path: Path) -> str:
    """The file's format suffix with any .bz2/.gz removed (``intel.clf.bz2`` -> ``.clf``)."""
    suffixes = [s.lower() for s in path.suffixes]
    while suffixes and suffixes[-1] in COMPRESSION_SUFFIXES:
        suffixes.pop()
    return suffixes[-1] if suffixes else ""


def reader_for(path: str | Path, kind: str | None = None, name: str | None = None) -> ReaderInfo:
    """The registered reader for ``path`` (or the one called ``name``)."""
    p = Path(path)
    if name is not None:
        if name not in _READERS:
            raise DataFormatError(p, None, f"unknown reader {name!r}; known: {sorted(_READERS)}")
        return _READERS[name]
    suffix = strip_compression(p)
    for info in readers(kind):
        if info.matches is not None and info.matches(p):
            return info
    for info in readers(kind):
        if suffix and suffix in info.suffixes:
            return info
    known = ", ".join(f"{r.name} ({' '.join(r.suffixes) or 'by content'})" for r in readers(kind))
    raise DataFormatError(p, None, f"no reader for this file type; known readers: {known or 'none'}")
