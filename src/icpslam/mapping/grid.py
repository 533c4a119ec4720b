"""Log-odds occupancy grid (the lab service-robot paper, section III.C, eqs 12-15).

Each cell m_i holds the log-odds l = log(p / (1 - p)) of being occupied. Bayes' rule for one cell (eqs 12-13)
becomes an addition in log-odds (eq 14):

    l(m_i | z_1:t, x_1:t) = l(m_i | z_t, x_t) + l(m_i | z_1:t-1, x_1:t-1) - l(m_i),

with l(m_i | z_t, x_t) the inverse sensor model and l(m_i) the prior; cells are independent (eq 15). The
inverse sensor model here: a cell holding a beam's end point gets logit(p_hit), a cell a beam passes through
gets logit(p_miss), each cell once per scan (z_t is the whole scan): with ``scan_rule="majority"`` a cell is a
hit when at least as many of the scan's beams end in it as pass through it (so a dense scanner's beams falling
short by noise do not thicken walls), with ``"hit_wins"`` when any beam ends in it. Beams longer than
``max_range`` and no-return (max-range) readings mark free space up to ``max_range`` / ``miss_range`` and no
hit. Log-odds are clamped to [logit(p_min), logit(p_max)] so the map can still change. A cell is occupied when
p > 0.8 and free when p < 0.2 (the paper's thresholds), unknown otherwise.

The grid grows as the robot explores: cell (i, j) is the square [ (ox + j) r, (ox + j + 1) r ) x [ (oy + i) r,
(oy + i + 1) r ) on a fixed global lattice (integers ox, oy; resolution r), so growing never shifts cells.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import model_validator

from icpslam.config import Config, check_memory, field
from icpslam.datasets.laserscan import LaserScan
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.raytrace import ray_cells_from_origin

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

UNKNOWN, FREE, OCCUPIED = -1, 0, 100  # nav_msgs/OccupancyGrid cell values
_BYTES_PER_CELL = 4 + 8 + 1  # float32 log-odds, int64 scratch index, bool mark


def logit(p: float) -> float:
    return math.log(p / (1.0 - p))


class OccupancyGridConfig(Config):
    """Resolution, inverse sensor model, clamping, thresholds and range caps of the log-odds grid."""

    resolution: float = field(0.05, "Cell size", "m", gt=0)
    p_hit: float = field(0.7, "Inverse sensor model at a beam's end point", "-", gt=0.5, lt=1)
    p_miss: float = field(0.4, "Inverse sensor model along a beam (before its end point)", "-", gt=0, lt=0.5)
    p_prior: float = field(0.5, "Prior occupancy l(m_i) of every cell (eq 14)", "-", gt=0, lt=1)
    p_min: float = field(0.12, "Clamp: lowest probability a cell can reach", "-", gt=0, lt=0.5)
    p_max: float = field(0.97, "Clamp: highest probability a cell can reach", "-", gt=0.5, lt=1)
    occupied_thresh: float = field(0.8, "Cells with p above this are occupied (the paper: 0.8)", "-", gt=0, lt=1)
    free_thresh: float = field(0.2, "Cells with p below this are free (the paper: 0.2)", "-", gt=0, lt=1)
    max_range: float = field(30.0, "Hits farther than this are cut: free space up to it, no hit", "m", gt=0)
    miss_range: float = field(5.0, "No-return (max-range) readings mark free space up to this; 0 = ignore", "m", ge=0)
    grow_margin: float = field(10.0, "Extra space added on each side when the grid grows", "m", ge=0)
    scan_rule: Literal["majority", "hit_wins"] = field(
        "majority",
        "One update per cell per scan: majority = a cell is a hit if at least as many of the scan's beams end in "
        "it as pass through it; hit_wins = a hit if any beam ends in it",
    )

    @model_validator(mode="after")
    def _check(self) -> OccupancyGridConfig:
        if not self.free_thresh < self.occupied_thresh:
            raise ValueError("free_thresh must be below occupied_thresh")
        if not self.p_min < self.p_prior < self.p_max:
            raise ValueError("need p_min < p_prior < p_max")
        return self

    def derived(self) -> dict[str, Any]:
        return {
            "l_hit": logit(self.p_hit),
            "l_miss": logit(self.p_miss),
            "l_prior": logit(self.p_prior),
            "l_min": logit(self.p_min),
            "l_max": logit(self.p_max),
            "l_occupied": logit(self.occupied_thresh),
            "l_free": logit(self.free_thresh),
        }


@dataclass
class IntegrationStats:
    """Counters of what :meth:`OccupancyGrid.integrate` did (summed over calls)."""

    scans: int = 0
    beams_hit: int = 0
    beams_free: int = 0
    beams_cut: int = 0
    beams_ignored: int = 0
    cell_updates: int = 0
    seconds: float = 0.0


def check_grid_extent(positions: ArrayLike, config: OccupancyGridConfig, where: str) -> None:
    """The resource estimate of a map, before any work: the grid that the robot positions (N, 2) and the beams
    around them (up to ``max_range``) would need, against the machine's memory (:func:`check_memory`); ``where``
    names the input in the message."""
    P = np.asarray(positions, dtype=float).reshape(-1, 2)
    P = P[np.all(np.isfinite(P), axis=1)]
    if P.shape[0] == 0:
        return
    reach = config.max_range + config.grow_margin
    width, height = np.ptp(P, axis=0) + 2.0 * reach
    cells = (float(width) / config.resolution + 1.0) * (float(height) / config.resolution + 1.0)
    check_memory(
        cells * _BYTES_PER_CELL,
        f"{where}: the map of the poses' extent ({width:.4g} m x {height:.4g} m at {config.resolution:g} m)",
        "is the resolution too fine, or a pose far off (a jump in the odometry or the trajectory)?",
    )


class OccupancyGrid:
    """A growing log-odds occupancy grid. Rows are y (row 0 at the bottom), columns x."""

    def __init__(self, config: OccupancyGridConfig | None = None, *, shape: tuple[int, int] = (0, 0),
                 offset: tuple[int, int] = (0, 0), log_odds: ArrayLike | None = None) -> None:  # fmt: skip
        self.config = config or OccupancyGridConfig()
        c = self.config
        self.resolution = c.resolution
        self.l_prior = logit(c.p_prior)
        self._d_hit = np.float32(logit(c.p_hit) - self.l_prior)
        self._d_miss = np.float32(logit(c.p_miss) - self.l_prior)
        self._l_min = np.float32(logit(c.p_min))
        self._l_max = np.float32(logit(c.p_max))
        self.offset = (int(offset[0]), int(offset[1]))  # (ox, oy): global index of cell (row 0, col 0)
        if log_odds is not None:
            L = np.array(log_odds, dtype=np.float32)
            if L.ndim != 2:
                raise InputError(f"log_odds must be 2-D, got shape {L.shape}")
        else:
            L = np.full(shape, self.l_prior, dtype=np.float32)
        self.log_odds: NDArray[np.float32] = L
        self._scratch = np.zeros(L.size, dtype=np.int64)
        self._mark = np.zeros(L.size, dtype=bool)
        self.stats = IntegrationStats()

    # ---------------------------------------------------------------- geometry
    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.log_odds.shape[0]), int(self.log_odds.shape[1]))

    @property
    def origin(self) -> tuple[float, float]:
        """World (x, y) of the lower-left corner of cell (0, 0) (the map_server ``origin``)."""
        return (self.offset[0] * self.resolution, self.offset[1] * self.resolution)

    def world_to_cell(self, xy: ArrayLike) -> NDArray[np.int64]:
        """(N, 2) world points -> (N, 2) (col, row) indices in this grid (may lie outside it)."""
        P = np.asarray(xy, dtype=float).reshape(-1, 2)
        g = np.floor(P / self.resolution).astype(np.int64)
        return g - np.array(self.offset, dtype=np.int64)

    def cell_centers(self) -> tuple[FloatArray, FloatArray]:
        """(x of each column centre, y of each row centre)."""
        ny, nx = self.shape
        r = self.resolution
        xs = (self.offset[0] + np.arange(nx, dtype=np.float64) + 0.5) * r
        ys = (self.offset[1] + np.arange(ny, dtype=np.float64) + 0.5) * r
        return np.asarray(xs, dtype=np.float64), np.asarray(ys, dtype=np.float64)

    def _ensure(self, gx_min: int, gy_min: int, gx_max: int, gy_max: int) -> None:
        """Grow so the global cells [gx_min, gx_max] x [gy_min, gy_max] are inside."""
        ox, oy = self.offset
        ny, nx = self.shape
        if nx and ny and gx_min >= ox and gy_min >= oy and gx_max < ox + nx and gy_max < oy + ny:
            return
        pad = math.ceil(self.config.grow_margin / self.resolution)
        if nx and ny:
            nox = min(ox, gx_min - pad) if gx_min < ox else ox
            noy = min(oy, gy_min - pad) if gy_min < oy else oy
            ex = max(ox + nx, gx_max + 1 + pad) if gx_max >= ox + nx else ox + nx
            ey = max(oy + ny, gy_max + 1 + pad) if gy_max >= oy + ny else oy + ny
        else:
            nox, noy, ex, ey = gx_min - pad, gy_min - pad, gx_max + 1 + pad, gy_max + 1 + pad
        r = self.resolution
        check_memory(
            float(ey - noy) * float(ex - nox) * _BYTES_PER_CELL,
            f"an occupancy grid of {ex - nox} x {ey - noy} cells ({(ex - nox) * r:.4g} m x {(ey - noy) * r:.4g} m at "
            f"{r:g} m)",
            "is the resolution too fine, or a pose far off (a jump in the odometry or the trajectory)?",
        )
        L = np.full((ey - noy, ex - nox), self.l_prior, dtype=np.float32)
        if nx and ny:
            L[oy - noy : oy - noy + ny, ox - nox : ox - nox + nx] = self.log_odds
        self.log_odds = L
        self.offset = (nox, noy)
        self._scratch = np.zeros(L.size, dtype=np.int64)
        self._mark = np.zeros(L.size, dtype=bool)

    # ---------------------------------------------------------------- updates
    def integrate_beams(self, origin: ArrayLike, ends: ArrayLike, hit: ArrayLike) -> int:
        """One scan's update (eq 14) from the sensor position (2,) and beam end points (B, 2) in the world.

        ``hit`` (B,) says which ends are obstacles; the others only clear the cells up to and including their
        end. Every cell is updated at most once: a hit wins over a pass. Returns the number of cells updated.
        """
        o = np.asarray(origin, dtype=float).reshape(2)
        E = np.asarray(ends, dtype=float).reshape(-1, 2)
        h = np.asarray(hit, dtype=bool).reshape(-1)
        if E.shape[0] == 0:
            return 0
        if not (np.all(np.isfinite(E)) and np.all(np.isfinite(o))):
            raise InputError("integrate_beams: origin and end points must be finite")
        r = self.resolution
        g0 = np.floor(o / r).astype(np.int64)
        ge = np.floor(E / r).astype(np.int64)
        self._ensure(
            int(min(g0[0], ge[:, 0].min())),
            int(min(g0[1], ge[:, 1].min())),
            int(max(g0[0], ge[:, 0].max())),
            int(max(g0[1], ge[:, 1].max())),
        )
        ox, oy = self.offset
        nx = self.shape[1]
        ex = ge[:, 0] - ox
        ey = ge[:, 1] - oy
        x, y = ray_cells_from_origin(int(g0[0] - ox), int(g0[1] - oy), ex, ey, ~h)
        passes = y * nx + x  # one entry per (beam, traversed cell)
        scratch = self._scratch
        order = np.arange(passes.shape[0])
        scratch[passes] = order
        free = passes[scratch[passes] == order]  # one representative per cell (whichever write landed)
        hits = (ey[h] * nx + ex[h]).astype(np.int64)
        if hits.size:
            hits, n_hit = np.unique(hits, return_counts=True)
            mark = self._mark
            mark[hits] = True
            if self.config.scan_rule == "majority":
                # passes through the hit cells: a hit cell is occupied in this scan if at least as many beams
                # end in it as pass through it, else it counts as traversed (free)
                through = passes[mark[passes]]
                scratch[hits] = 0
                np.add.at(scratch, through, 1)
                win = n_hit >= scratch[hits]
                mark[hits[~win]] = False
                hits = hits[win]
            free = free[~mark[free]]
            mark[hits] = False
        Lf = self.log_odds.reshape(-1)
        Lf[free] = np.maximum(Lf[free] + self._d_miss, self._l_min)
        if hits.size:
            Lf[hits] = np.minimum(Lf[hits] + self._d_hit, self._l_max)
        return int(free.size + hits.size)

    def scan_beams(self, scan: LaserScan, T_world_base: ArrayLike) -> tuple[FloatArray, FloatArray, BoolArray]:
        """(sensor origin (2,), beam ends (K, 2), hit (K,)) of a scan at a base pose, after the range caps."""
        c = self.config
        sensor = se2.compose_poses(np.asarray(T_world_base, dtype=float).reshape(3), scan.T_base_laser)
        r = scan.ranges
        valid = scan.valid
        hit = valid & (r <= c.max_range)
        cut = valid & (r > c.max_range)
        miss = scan.no_return & (c.miss_range > 0)
        use = hit | cut | miss
        length = np.where(hit, r, np.where(cut, c.max_range, min(c.miss_range, c.max_range)))[use]
        ang = sensor[2] + scan.angles[use]
        ends = sensor[:2] + length[:, None] * np.column_stack([np.cos(ang), np.sin(ang)])
        self.stats.beams_hit += int(hit.sum())
        self.stats.beams_cut += int(cut.sum())
        self.stats.beams_free += int(miss.sum())
        self.stats.beams_ignored += int((~use).sum())
        return sensor[:2], ends, hit[use]

    def integrate(self, scan: LaserScan, T_world_base: ArrayLike) -> int:
        """Integrate one scan taken at base pose T_world_base (x, y, theta); returns the cells updated."""
        t0 = time.perf_counter()
        o, ends, hit = self.scan_beams(scan, T_world_base)
        n = self.integrate_beams(o, ends, hit)
        self.stats.scans += 1
        self.stats.cell_updates += n
        self.stats.seconds += time.perf_counter() - t0
        return n

    def integrate_all(
        self,
        scans: Sequence[LaserScan],
        poses: ArrayLike,
        progress: Callable[[int], None] | None = None,
    ) -> int:
        """Integrate scans at their base poses (N, 3) in order; rows with NaN are skipped. Returns scans used."""
        P = np.asarray(poses, dtype=float).reshape(-1, 3)
        if P.shape[0] != len(scans):
            raise InputError(f"{len(scans)} scans but {P.shape[0]} poses")
        used = 0
        for i, (scan, pose) in enumerate(zip(scans, P, strict=True)):
            if np.all(np.isfinite(pose)):
                self.integrate(scan, pose)
                used += 1
            if progress is not None:
                progress(i + 1)
        return used

    # ---------------------------------------------------------------- queries
    def probability(self) -> FloatArray:
        """p(m_i) of every cell: 1 - 1 / (1 + exp(l))."""
        return np.asarray(1.0 - 1.0 / (1.0 + np.exp(self.log_odds.astype(np.float64))), dtype=np.float64)

    def occupied(self) -> BoolArray:
        return np.asarray(self.log_odds > logit(self.config.occupied_thresh))

    def free(self) -> BoolArray:
        return np.asarray(self.log_odds < logit(self.config.free_thresh))

    def known(self) -> BoolArray:
        return self.occupied() | self.free()

    def classes(self) -> NDArray[np.int8]:
        """nav_msgs/OccupancyGrid values: 100 occupied, 0 free, -1 unknown."""
        out = np.full(self.shape, UNKNOWN, dtype=np.int8)
        out[self.free()] = FREE
        out[self.occupied()] = OCCUPIED
        return out

    def crop(self, margin_cells: int = 2) -> OccupancyGrid:
        """A copy cut to the cells that were ever updated (log-odds != prior), with a margin."""
        touched = self.log_odds != np.float32(self.l_prior)
        if not touched.any():
            return self.copy()
        rows = np.flatnonzero(touched.any(axis=1))
        cols = np.flatnonzero(touched.any(axis=0))
        ny, nx = self.shape
        r0, r1 = max(0, rows[0] - margin_cells), min(ny, rows[-1] + 1 + margin_cells)
        c0, c1 = max(0, cols[0] - margin_cells), min(nx, cols[-1] + 1 + margin_cells)
        return OccupancyGrid(
            self.config,
            offset=(self.offset[0] + int(c0), self.offset[1] + int(r0)),
            log_odds=self.log_odds[r0:r1, c0:c1],
        )

    def copy(self) -> OccupancyGrid:
        g = OccupancyGrid(self.config, offset=self.offset, log_odds=self.log_odds)
        g.stats = IntegrationStats(**vars(self.stats))
        return g

    def metadata(self) -> dict[str, Any]:
        return {
            "resolution": self.resolution,
            "offset": list(self.offset),
            "origin": list(self.origin),
            "shape": list(self.shape),
            "config": self.config.model_dump(mode="json"),
        }

    def metadata_json(self) -> str:
        return json.dumps(self.metadata(), sort_keys=True)


def occupancy_iou(occupied: BoolArray, truth: BoolArray, mask: BoolArray | None = None) -> float:
    """Intersection over union of occupied cells, |A and B| / |A or B|, within ``mask`` (all cells if None)."""
    a = np.asarray(occupied, dtype=bool)
    b = np.asarray(truth, dtype=bool)
    if a.shape != b.shape:
        raise InputError(f"occupancy_iou: shapes differ {a.shape} vs {b.shape}")
    if mask is not None:
        a = a & mask
        b = b & mask
    union = int(np.count_nonzero(a | b))
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def build_grid(
    scans: Sequence[LaserScan],
    poses: ArrayLike,
    config: OccupancyGridConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> OccupancyGrid:
    """A grid from scans at known base poses (N, 3) (NaN rows skipped)."""
    grid = OccupancyGrid(config)
    grid.integrate_all(scans, poses, progress)
    return grid
