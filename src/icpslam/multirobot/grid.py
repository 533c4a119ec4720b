"""The same alignment for occupancy-grid maps of 2D laser robots, and merging two grids into one.

Alignment (:func:`align_grids`): the centres of the occupied cells of each grid are a point cloud in its robot's
map frame; PLICP (the registration core's ``point_to_line`` with two nearest neighbours from a K-D tree, Censi
2008) aligns grid B's points onto grid A's from an initial guess of ``T_A_B`` (e.g. a rendezvous). Grids at
different resolutions work (the points are metric).

Merging (:func:`merge_grids`): a new grid on A's lattice and resolution is padded and resized to hold both maps;
every cell centre is mapped into B with ``T_A_B^-1`` and reads B's log-odds there (nearest cell). Cells are
independent evidence, so the log-odds add as in the occupancy-grid update (the lab-robot paper's eq 14):
``l = l_A + l_B - l_prior``, clamped to the grid's [l_min, l_max]; a cell known to only one map keeps that map's
value.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.config import check_memory
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid, logit
from icpslam.multirobot.estimate import AlignmentEstimate
from icpslam.registration import Registration, RegistrationConfig, register

FloatArray = NDArray[np.float64]


def occupied_points(grid: OccupancyGrid) -> FloatArray:
    """Centres (N, 2) of the occupied cells, in the grid's map frame."""
    rows, cols = np.nonzero(grid.occupied())
    xs, ys = grid.cell_centers()
    return np.column_stack([xs[cols], ys[rows]]).astype(np.float64)


def default_grid_registration(resolution: float) -> RegistrationConfig:
    """PLICP on cell centres: gate 0.5 m (or 10 cells), segments up to 3 cells long, Hessian covariance."""
    return RegistrationConfig(
        method="point_to_line",
        max_correspondence_distance=max(0.5, 10 * resolution),
        max_segment_length=3.0 * resolution * math.sqrt(2.0),
        max_iterations=100,
        trim_fraction=1.0,
        pyramid_voxel_sizes=(1.0, 0.4),
    )


@dataclass(frozen=True)
class GridAlignment:
    estimate: AlignmentEstimate
    registration: Registration
    n_points_a: int
    n_points_b: int


def align_grids(
    grid_a: OccupancyGrid,
    grid_b: OccupancyGrid,
    initial: AlignmentEstimate,
    config: RegistrationConfig | None = None,
) -> GridAlignment:
    """``T_A_B`` aligning grid B's occupied cells onto grid A's (PLICP from ``initial``).

    When registration does not converge the returned estimate is ``initial`` (check ``registration.status``)."""
    pa, pb = occupied_points(grid_a), occupied_points(grid_b)
    for name, p in (("A", pa), ("B", pb)):
        if p.shape[0] < 3:
            raise InputError(f"grid {name} has {p.shape[0]} occupied cells: nothing to align")
    cfg = config or default_grid_registration(min(grid_a.resolution, grid_b.resolution))
    reg = register(pb, pa, init=initial.T, config=cfg)
    est = AlignmentEstimate.from_matrix(reg.T_target_source, reg.covariance) if reg.valid else initial
    return GridAlignment(est, reg, int(pa.shape[0]), int(pb.shape[0]))


def merge_grids(grid_a: OccupancyGrid, grid_b: OccupancyGrid, T_a_b: AlignmentEstimate) -> OccupancyGrid:
    """Grid B fused into grid A's frame and lattice (pad and resize, add log-odds)."""
    r = grid_a.resolution
    T = T_a_b.T
    ny_b, nx_b = grid_b.shape
    ox_b, oy_b = grid_b.origin
    corners_b = np.array(
        [[ox_b, oy_b], [ox_b + nx_b * grid_b.resolution, oy_b], [ox_b, oy_b + ny_b * grid_b.resolution],
         [ox_b + nx_b * grid_b.resolution, oy_b + ny_b * grid_b.resolution]]
    )  # fmt: skip
    cb = se2.transform_points(T, corners_b)
    ny_a, nx_a = grid_a.shape
    gx0 = min(grid_a.offset[0], math.floor(cb[:, 0].min() / r))
    gy0 = min(grid_a.offset[1], math.floor(cb[:, 1].min() / r))
    gx1 = max(grid_a.offset[0] + nx_a, math.ceil(cb[:, 0].max() / r))
    gy1 = max(grid_a.offset[1] + ny_a, math.ceil(cb[:, 1].max() / r))
    l_prior = np.float32(grid_a.l_prior)
    # float32 merged grid, float64 cell-centre samples and int64 indices of B: about 40 bytes a cell
    check_memory(float(gy1 - gy0) * float(gx1 - gx0) * 40, f"the merged grid of {gx1 - gx0} x {gy1 - gy0} cells",
                 "is the initial T_A_B (--init) far off?")  # fmt: skip
    L = np.full((gy1 - gy0, gx1 - gx0), l_prior, dtype=np.float32)
    ra, ca = grid_a.offset[1] - gy0, grid_a.offset[0] - gx0
    L[ra : ra + ny_a, ca : ca + nx_a] = grid_a.log_odds
    # Sample B at every output cell centre (nearest cell of B).
    xs = (gx0 + np.arange(L.shape[1]) + 0.5) * r
    ys = (gy0 + np.arange(L.shape[0]) + 0.5) * r
    X, Y = np.meshgrid(xs, ys)
    pts_b = se2.transform_points(se2.inverse(T), np.column_stack([X.ravel(), Y.ravel()]))
    cells = grid_b.world_to_cell(pts_b)  # (col, row) in B
    inside = (cells[:, 0] >= 0) & (cells[:, 0] < nx_b) & (cells[:, 1] >= 0) & (cells[:, 1] < ny_b)
    lb = np.full(X.size, np.float32(grid_b.l_prior), dtype=np.float32)
    lb[inside] = grid_b.log_odds[cells[inside, 1], cells[inside, 0]]
    lb = lb.reshape(L.shape) - np.float32(grid_b.l_prior)
    c = grid_a.config
    fused = np.clip(L + lb, np.float32(logit(c.p_min)), np.float32(logit(c.p_max)))
    # Cells B knows nothing about keep A's value exactly (no clamping of untouched cells).
    out = np.where(lb != 0, fused, L).astype(np.float32)
    return OccupancyGrid(c, offset=(gx0, gy0), log_odds=out)
