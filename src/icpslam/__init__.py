"""icpslam: ICP-based SLAM for 2D laser, 3D LiDAR and multi-robot map alignment."""

from importlib.metadata import PackageNotFoundError, version

from icpslam.errors import IcpSlamError

try:
    __version__ = version("icpslam")
except PackageNotFoundError:  # pragma: no cover - running from a source tree without install
    __version__ = "0.0.0+unknown"

__all__ = ["IcpSlamError", "__version__"]
