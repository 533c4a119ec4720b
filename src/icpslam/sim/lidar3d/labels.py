"""Semantic classes of the simulated points (SemanticKITTI ids) and the ground's reflectivity per class."""

from __future__ import annotations

import numpy as np

# SemanticKITTI class ids, so simulated labels read like SemanticKITTI ``.label`` files.
LABEL_CAR = 10
LABEL_ROAD = 40
LABEL_SIDEWALK = 48
LABEL_BUILDING = 50
LABEL_FENCE = 51
LABEL_VEGETATION = 70
LABEL_TRUNK = 71
LABEL_TERRAIN = 72
LABEL_POLE = 80
GROUND_LABELS = (LABEL_ROAD, LABEL_SIDEWALK, LABEL_TERRAIN)
GROUND_REFLECTIVITY = {LABEL_ROAD: 0.15, LABEL_SIDEWALK: 0.3, LABEL_TERRAIN: 0.4}
GROUND_REFLECTIVITY_LUT = np.zeros(65536)
for _lab, _rho in GROUND_REFLECTIVITY.items():
    GROUND_REFLECTIVITY_LUT[_lab] = _rho
