"""Where the real datasets live: ``$ICPSLAM_DATA``, else ``../shared/data`` beside the project."""

from __future__ import annotations

import os
from pathlib import Path

from icpslam.errors import DataNotFoundError


def data_root() -> Path:
    """The shared data folder (not checked for existence)."""
    env = os.environ.get("ICPSLAM_DATA")
    if env:
        return Path(env)
    project = Path(__file__).resolve().parents[2]
    return project.parent / "shared" / "data"


def data_path(*parts: str) -> Path:
    """A path inside the shared data folder; raises :class:`DataNotFoundError` if absent."""
    path = data_root().joinpath(*parts)
    if not path.exists():
        raise DataNotFoundError(
            f"dataset file {path} not found (set ICPSLAM_DATA to the folder that holds laser2d/, lidar3d/, ...)"
        )
    return path
