"""SE(2) and SE(3) rigid-motion algebra and the closed-form rigid alignment."""

from icpslam.geometry import se2, se3
from icpslam.geometry.alignment import rigid_align

__all__ = ["rigid_align", "se2", "se3"]
