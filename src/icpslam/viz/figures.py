"""The one way the package makes figures: matplotlib imported lazily on the Agg backend, saved atomically.

Plotting is optional (the ``plot`` extra): :func:`pyplot` turns a missing matplotlib into a clear
:class:`~icpslam.errors.IcpSlamError` instead of an ImportError deep inside a pipeline.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from icpslam.errors import IcpSlamError
from icpslam.outputs import write_with


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the non-interactive Agg backend (no display needed)."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # pragma: no cover - depends on the environment
        raise IcpSlamError("plotting needs matplotlib: pip install 'icpslam[plot]'") from None
    return plt


def save_figure(fig: Any, path: str | Path, dpi: int = 120, **savefig: Any) -> Path:
    """Write ``fig`` atomically (format from the suffix, PNG by default) and close it, even on failure."""
    fmt = Path(path).suffix.lstrip(".") or "png"
    try:
        return write_with(path, lambda tmp: fig.savefig(tmp, dpi=dpi, format=fmt, **savefig))
    finally:
        pyplot().close(fig)
