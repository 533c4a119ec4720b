"""Estimator consistency: the normalised estimation error squared (NEES, Bar-Shalom et al. 2001, section 5.4.2).

For an error e (the estimate minus the truth, angles wrapped) with the estimator's covariance C,

    NEES = e^T C^-1 e,

which is chi-square distributed with dim(e) degrees of freedom when C is the true error covariance (3 dof: mean
3, median 2.37). FastSLAM scores its poses with it (:func:`icpslam.fastslam.evaluate.pose_nees`), the
multi-robot study its alignment estimates (:mod:`icpslam.experiments.multirobot.trial`).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError

FloatArray = NDArray[np.float64]


def nees(errors: ArrayLike, covs: ArrayLike) -> FloatArray:
    """e^T C^-1 e of each row of ``errors`` (n, d) with its covariance ``covs`` (n, d, d): shape (n,).

    Raises :class:`InputError` when a covariance is singular (the NEES is then undefined); a caller for whom a
    missing or singular covariance is an expected outcome turns that into NaN."""
    e = np.asarray(errors, dtype=float)
    C = np.asarray(covs, dtype=float)
    if e.ndim != 2 or C.shape != (*e.shape, e.shape[1]):
        raise InputError(f"nees needs errors (n, d) and covariances (n, d, d), got {e.shape} and {C.shape}")
    try:
        sol = np.linalg.solve(C, e[..., None])[..., 0]
    except np.linalg.LinAlgError:
        raise InputError("a covariance is singular: NEES undefined") from None
    return np.einsum("ni,ni->n", e, sol)
