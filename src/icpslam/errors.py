"""The package's one error hierarchy.

Library code raises these and never calls ``sys.exit`` or prints; the CLI turns any ``IcpSlamError`` into a
one-line message and exit code 1.
"""

from __future__ import annotations

from pathlib import Path


class IcpSlamError(Exception):
    """Base class of every error icpslam raises on purpose."""


class InputError(IcpSlamError, ValueError):
    """Input data that cannot be used: empty, NaN/inf, wrong shape, mismatched dimensions."""


class DegenerateGeometryError(InputError):
    """Geometry that cannot constrain the requested estimate (e.g. all points collinear)."""


class ConfigError(IcpSlamError, ValueError):
    """A configuration value out of its bounds, or an unknown option."""


class DataFormatError(IcpSlamError, ValueError):
    """A malformed file: says which file, which line and what was expected."""

    def __init__(self, path: str | Path, line: int | None, message: str) -> None:
        self.path = str(path)
        self.line = line
        self.detail = message
        where = f"{self.path}:{line}" if line is not None else self.path
        super().__init__(f"{where}: {message}")


class DataNotFoundError(IcpSlamError, FileNotFoundError):
    """A dataset or input file that is not where it was looked for."""


class RegistrationError(IcpSlamError):
    """Registration could not run at all (as opposed to running and reporting a non-converged status)."""


class OptimizationError(IcpSlamError):
    """A solver failure: under-constrained system, indeterminant linear system, NaN measurements."""


class OutputError(IcpSlamError):
    """The output location cannot be used: a file where a folder is needed, not writable, not empty, ..."""


def brief(exc: BaseException, limit: int = 160) -> str:
    """A third-party exception as a short phrase for a one-line message: its first line (cut at ``limit``
    characters), or its type's name when it says nothing (a bag reader's empty ``ReaderError()``)."""
    text = " ".join(str(exc).split("\n", 1)[0].split())
    if not text:
        return type(exc).__name__
    return text if len(text) <= limit else text[: limit - 3] + "..."
