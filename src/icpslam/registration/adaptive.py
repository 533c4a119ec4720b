"""KISS-ICP's adaptive correspondence threshold for sequences of registrations.

KISS-ICP (Vizzo et al., RA-L 2023, Sec. III-C) bounds the correspondence distance by 3 sigma, where sigma is
estimated from the deviation between the motion model's prediction and the registered pose over past frames:
delta(T) = 2 r_max sin(theta / 2) + ||t|| for the correction T. Until enough motion was seen it uses an initial
threshold. Pipelines keep one of these and pass ``threshold()`` as ``max_correspondence_distance``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from icpslam.geometry import se3


@dataclass
class AdaptiveThreshold:
    initial_threshold: float = 2.0
    min_motion: float = 0.1
    max_range: float = 100.0
    _sse: float = field(default=0.0, init=False)
    _n: int = field(default=0, init=False)

    def deviation(self, T_correction: ArrayLike) -> float:
        T = np.asarray(T_correction, dtype=float)
        D = T.shape[0] - 1
        R = T[:D, :D]
        theta = float(se3.rotation_angle(R)) if D == 3 else abs(math.atan2(R[1, 0], R[0, 0]))
        return 2.0 * self.max_range * math.sin(theta / 2.0) + float(np.linalg.norm(T[:D, D]))

    def update(self, T_correction: ArrayLike, T_motion: ArrayLike) -> None:
        """Record one frame: the correction applied to the prediction, and the predicted motion."""
        M = np.asarray(T_motion, dtype=float)
        D = M.shape[0] - 1
        if float(np.linalg.norm(M[:D, D])) >= self.min_motion:
            self._sse += self.deviation(T_correction) ** 2
            self._n += 1

    def threshold(self) -> float:
        if self._n < 1:
            return self.initial_threshold
        return 3.0 * math.sqrt(self._sse / self._n)
