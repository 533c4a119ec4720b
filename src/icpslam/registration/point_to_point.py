"""Point-to-point ICP (Besl & McKay 1992; lab-robot paper eqs 1-7).

Each iteration pairs every source point with its nearest target point and solves the closed-form SVD alignment of
the pairs (eqs 3-6) from the *original* source points, so the result is the absolute transform for that set.
"""

from __future__ import annotations

import numpy as np

from icpslam.errors import DegenerateGeometryError
from icpslam.geometry.alignment import rigid_align, rigid_from_moments
from icpslam.registration import compiled as nb
from icpslam.registration.base import FloatArray, IcpMethod
from icpslam.registration.correspondences import Matches
from icpslam.registration.linearize import point_jacobians


class PointToPoint(IcpMethod):
    name = "point_to_point"
    closed_form = True

    def residuals(self, m: Matches, src_w: FloatArray) -> FloatArray:
        return m.dist

    def solve(self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray) -> FloatArray:
        # eq 2 minimised in closed form over the pairs (p_i, x_i): T_target_source directly.
        if self.compiled:
            # The moments in one compiled pass over the pairs (no gathered copies, no per-iteration input checks:
            # the loop hands over finite points and at least min_correspondences >= 3 pairs), then the same SVD step.
            mu_p, mu_x, W, total = nb.point_moments(source, m.src, m.q, w)
            if not total > 0:
                raise DegenerateGeometryError("all weights are zero")
            return rigid_from_moments(mu_p, mu_x, W)
        return rigid_align(source[m.src], m.q, w)

    def information(
        self, source: FloatArray, src_w: FloatArray, m: Matches, w: FloatArray, T: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        D = source.shape[1]
        rotated = source[m.src] @ T[:D, :D].T
        J = point_jacobians(rotated)  # (K, D, dof)
        r = (src_w[m.src] - m.q).reshape(-1)
        H = np.einsum("k,kdi,kdj->ij", w, J, J)
        return H, r * np.repeat(np.sqrt(w), D)
