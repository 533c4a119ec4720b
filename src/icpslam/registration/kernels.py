"""Robust kernels as IRLS weights w(r) = rho'(r) / r, for a residual r and scale k."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import ConfigError


def kernel_weights(name: str, residuals: NDArray[np.float64], k: float) -> NDArray[np.float64]:
    """Weights of each residual under the named kernel (none, huber, cauchy, geman_mcclure, tukey)."""
    if name == "none":
        return np.ones(residuals.shape)
    r = np.abs(residuals)
    if name == "huber":
        return np.where(r <= k, 1.0, k / np.maximum(r, 1e-300))
    if name == "cauchy":
        return 1.0 / (1.0 + (r / k) ** 2)
    if name == "geman_mcclure":
        return 1.0 / (1.0 + (r / k) ** 2) ** 2
    if name == "tukey":
        return np.where(r < k, (1.0 - (r / k) ** 2) ** 2, 0.0)
    raise ConfigError(f"unknown robust kernel {name!r}: expected none, huber, cauchy, geman_mcclure or tukey")
