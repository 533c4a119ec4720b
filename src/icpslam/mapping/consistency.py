"""Negative evidence: laser beams checked against an occupancy map they should agree with.

A beam from the sensor to its end point says two things: the cells it passes are free, and its end cell holds an
obstacle. A map contradicts it in two ways:

- **through**: the beam crosses a cell the map holds occupied, more than ``margin`` before its end point (it saw
  through a wall);
- **in free space**: its end point lies in a cell the map holds free and farther than ``margin`` from every occupied
  cell (it saw a wall in open space).

Loop closure uses this to reject a candidate pose whose scan contradicts the candidate's submap (a look-alike room
places the scan so that it fits the submap's walls in part, but its other beams run through walls the submap has,
or end in the submap's open floor); the pipeline's self-check uses it on the final grid, keyframe by keyframe:
a map built from misplaced poses holds walls where other keyframes saw free space.

The maps here are :class:`EvidenceMap` masks on a regular lattice (rows = y): occupied cells and the "deep" free
cells (free and farther than the margin from every occupied cell, so that the quantization of a wall and a few
centimetres of pose error never count as a contradiction). Beams are traversed with Bresenham's line
(:mod:`icpslam.mapping.raytrace`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config, field
from icpslam.datasets.laserscan import LaserScan
from icpslam.errors import InputError
from icpslam.geometry import se2
from icpslam.mapping.fields import offsets_distance, stamp_max
from icpslam.mapping.grid import OccupancyGrid
from icpslam.mapping.raytrace import count_passes, first_marked

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class EvidenceMap:
    """Occupied and deep-free cells of a map on one lattice: cell (row i, col j) is the square whose lower-left
    corner is ``origin + (j, i) * resolution``."""

    occupied: BoolArray
    free: BoolArray
    """Free cells farther than the margin from every occupied cell."""
    origin: FloatArray
    resolution: float

    @property
    def shape(self) -> tuple[int, int]:
        ny, nx = self.occupied.shape
        return int(ny), int(nx)

    def cells(self, xy: FloatArray) -> NDArray[np.int64]:
        """(N, 2) world points -> (N, 2) (col, row) lattice indices (may lie outside the map)."""
        return np.floor((np.asarray(xy, dtype=float).reshape(-1, 2) - self.origin) / self.resolution).astype(np.int64)


def evidence_map(
    occupied: BoolArray, free: BoolArray, origin: FloatArray, resolution: float, margin: float
) -> EvidenceMap:
    """An :class:`EvidenceMap` from occupied / free masks: free cells within ``margin`` of an occupied one are
    dropped from the free mask."""
    occ = np.asarray(occupied, dtype=bool)
    fr = np.asarray(free, dtype=bool) & ~occ
    if occ.shape != fr.shape or occ.ndim != 2:
        raise InputError(f"occupied and free masks must be 2-D of one shape, got {occ.shape} and {fr.shape}")
    if occ.any() and margin > 0:
        # cells within the margin of an occupied one: a disk stamped around each (icpslam.mapping.fields)
        R = int(np.ceil(margin / resolution))
        disk = (offsets_distance(R, resolution) <= margin).astype(np.float32)
        fr &= stamp_max(np.ascontiguousarray(occ), disk) == 0
    return EvidenceMap(occ, fr, np.asarray(origin, dtype=float).reshape(2), float(resolution))


def evidence_from_grid(grid: OccupancyGrid, margin: float) -> EvidenceMap:
    """The occupied and free cells of a log-odds grid (the paper's thresholds) as an :class:`EvidenceMap`."""
    return evidence_map(grid.occupied(), grid.free(), np.asarray(grid.origin), grid.resolution, margin)


def evidence_from_scans(
    sensors: FloatArray, hits: Sequence[FloatArray], resolution: float, margin: float, pad: float = 1.0
) -> EvidenceMap:
    """An :class:`EvidenceMap` from scans: ``hits[k]`` (N_k, 2) end points of scan k seen from ``sensors[k]`` (2,),
    all in one frame.

    A cell is occupied when at least as many beams end in it as cross it (the majority rule of
    :mod:`icpslam.mapping.grid` over all the scans at once: a stray return, or a person the other scans see
    through, is not a wall), free when beams cross it and it is not occupied (and farther than ``margin`` from
    every occupied cell, see :func:`evidence_map`).
    """
    S = np.asarray(sensors, dtype=float).reshape(-1, 2)
    if S.shape[0] != len(hits) or S.shape[0] == 0:
        raise InputError(f"evidence_from_scans: {S.shape[0]} sensors for {len(hits)} scans")
    allp = np.vstack([S, *[np.asarray(h, dtype=float).reshape(-1, 2) for h in hits]])
    lo = np.floor((allp.min(0) - pad) / resolution) * resolution
    hi = allp.max(0) + pad
    nx, ny = (np.ceil((hi - lo) / resolution).astype(np.int64) + 1).tolist()
    E = allp[S.shape[0] :]
    O = np.repeat(S, [np.asarray(h).reshape(-1, 2).shape[0] for h in hits], axis=0)
    hit_count = np.zeros(ny * nx, dtype=np.int64)
    pass_count = np.zeros(ny * nx, dtype=np.int64)
    if E.shape[0]:
        c0 = np.floor((O - lo) / resolution).astype(np.int64)
        ce = np.floor((E - lo) / resolution).astype(np.int64)
        hit_count = np.bincount(ce[:, 1] * nx + ce[:, 0], minlength=ny * nx)
        pass_count = count_passes(c0, ce, nx, ny)
    occ = (hit_count > 0) & (hit_count >= pass_count)
    free = (pass_count > 0) & ~occ
    return evidence_map(occ.reshape(ny, nx), free.reshape(ny, nx), lo, resolution, margin)


@dataclass(frozen=True)
class BeamConflicts:
    """Per beam: does it contradict the map, and does the map know the place it looked at."""

    through: BoolArray
    """The beam crosses an occupied cell more than the margin before its end."""
    in_free: BoolArray
    """Its end point lies in the map's deep free space."""
    known: BoolArray
    """The map knows the end cell or a cell the beam crosses (occupied or deep free): only these beams could
    contradict it."""

    @property
    def count(self) -> int:
        return int(self.through.shape[0])

    def fractions(self) -> tuple[float, float, int]:
        """(fraction through, fraction in free space, beams known): both fractions are of the known beams (nan
        when there are none)."""
        n = int(self.known.sum())
        if n == 0:
            return float("nan"), float("nan"), 0
        return float(self.through[self.known].mean()), float(self.in_free[self.known].mean()), n


def beam_conflicts(ev: EvidenceMap, sensors: FloatArray, ends: FloatArray, margin: float) -> BeamConflicts:
    """Check the beams from ``sensors`` ((2,) for one scan, or (B, 2): one per beam) to ``ends`` (B, 2) (hits, in
    the map's frame) against ``ev``.

    A beam is traversed up to ``margin`` short of its end point (cells beyond the map read unknown); the end point
    is looked up in the deep-free mask.
    """
    E = np.asarray(ends, dtype=float).reshape(-1, 2)
    B = E.shape[0]
    O = np.broadcast_to(np.asarray(sensors, dtype=float).reshape(-1, 2), (B, 2))
    if B == 0:
        empty = np.zeros(0, dtype=bool)
        return BeamConflicts(empty, empty, empty)
    ny, nx = ev.shape
    d = E - O
    r = np.hypot(d[:, 0], d[:, 1])
    short = np.maximum(r - margin, 0.0)
    scale = np.divide(short, r, out=np.zeros_like(r), where=r > 0)
    c0 = ev.cells(O)
    cs = ev.cells(O + d * scale[:, None])
    through, crossed_known = first_marked(c0, cs, ev.occupied, ev.free)
    through &= short > 0
    ce = ev.cells(E)
    ok = (ce[:, 0] >= 0) & (ce[:, 0] < nx) & (ce[:, 1] >= 0) & (ce[:, 1] < ny)
    in_free = np.zeros(B, dtype=bool)
    end_known = np.zeros(B, dtype=bool)
    cx, cy = ce[ok, 0], ce[ok, 1]
    in_free[ok] = ev.free[cy, cx]
    end_known[ok] = ev.free[cy, cx] | ev.occupied[cy, cx]
    return BeamConflicts(through, in_free, crossed_known | end_known)


# ----------------------------------------------------------------------------------------------------------------
# The map's self-check: every scan of a map against the map it built


class MapCheckConfig(Config):
    """The self-check of a finished map: each scan that built it, checked against it."""

    enabled: bool = field(True, "Check the final map against the scans that built it")
    margin: float = field(
        0.2,
        "A beam must cross an occupied cell this far before its end, or end this far inside free space, to "
        "contradict the map",
        "m",
        gt=0,
    )
    region_size: float = field(10.0, "Side of the square regions the contradictions are summed over", "m", gt=0)
    time_window: float = field(60.0, "Length of the time windows the contradictions are summed over", "s", gt=0)
    min_beams: int = field(5000, "A region or time window needs this many checked beams to be judged", "beams", ge=1)
    max_conflict: float = field(
        0.4,
        "A region or time window whose beams contradict the map more often than this is reported (and the run "
        "warns that its map contradicts itself)",
        "-",
        gt=0,
        le=1,
    )


@dataclass(frozen=True)
class CheckBin:
    """One region (``label`` = its centre) or time window (``label`` = its start and end) of the self-check."""

    label: str
    scans: int
    beams: int
    through: float
    in_free: float

    @property
    def conflict(self) -> float:
        """Fraction of the bin's checked beams that contradict the map (through a wall or ending in free space)."""
        return self.through + self.in_free


@dataclass(frozen=True)
class MapCheck:
    """Per scan and per region / time window: how often the scans contradict the map they built."""

    scans: NDArray[np.int64]
    """Index of every checked scan."""
    through: NDArray[np.int64]
    """(K,) per scan: checked beams that cross an occupied cell of the map."""
    in_free: NDArray[np.int64]
    """(K,) per scan: checked end points in the map's free space."""
    known: NDArray[np.int64]
    """(K,) per scan: beams the map could check (it knows a cell they cross or end in)."""
    regions: tuple[CheckBin, ...]
    windows: tuple[CheckBin, ...]
    config: MapCheckConfig

    @property
    def beams(self) -> int:
        return int(self.known.sum())

    @property
    def conflict(self) -> float:
        """Fraction of all checked beams that contradict the map."""
        n = self.beams
        return float((self.through.sum() + self.in_free.sum()) / n) if n else float("nan")

    def flagged(self) -> list[CheckBin]:
        """Regions and time windows above ``max_conflict``, worst first."""
        bins = [b for b in (*self.regions, *self.windows) if b.conflict > self.config.max_conflict]
        return sorted(bins, key=lambda b: -b.conflict)

    @property
    def consistent(self) -> bool:
        return not self.flagged()

    def worst(self, bins: Sequence[CheckBin]) -> CheckBin | None:
        return max(bins, key=lambda b: b.conflict) if bins else None

    def metrics(self, prefix: str = "map_check") -> dict[str, float | int | str | bool]:
        n = self.beams
        out: dict[str, float | int | str | bool] = {
            f"{prefix}_scans": int(self.scans.shape[0]),
            f"{prefix}_beams": n,
            f"{prefix}_through_fraction": float(self.through.sum() / n) if n else float("nan"),
            f"{prefix}_in_free_fraction": float(self.in_free.sum() / n) if n else float("nan"),
            f"{prefix}_conflict_fraction": self.conflict,
            f"{prefix}_flagged_regions": sum(b in self.regions for b in self.flagged()),
            f"{prefix}_flagged_windows": sum(b in self.windows for b in self.flagged()),
            f"{prefix}_consistent": self.consistent,
        }
        for name, bins in (("region", self.regions), ("window", self.windows)):
            w = self.worst(bins)
            if w is not None:
                out[f"{prefix}_worst_{name}"] = w.label
                out[f"{prefix}_worst_{name}_conflict"] = w.conflict
        return out

    def summary(self) -> list[str]:
        """Lines for the run's log: the totals, the worst region and window, every flagged bin."""
        cfg = self.config
        n = max(self.beams, 1)
        lines = [
            f"map self-check: {self.scans.shape[0]} scans, {self.beams} beams checked against the final map: "
            f"{100 * self.conflict:.1f} % contradict it (through a wall {100 * self.through.sum() / n:.1f} %, "
            f"ending in free space {100 * self.in_free.sum() / n:.1f} %); regions of "
            f"{cfg.region_size:g} m and windows of {cfg.time_window:g} s above {100 * cfg.max_conflict:.0f} % are "
            "flagged"
        ]
        for what, bins in (("region", self.regions), ("time window", self.windows)):
            w = self.worst(bins)
            if w is not None:
                lines.append(
                    f"map self-check: worst {what} {w.label}: {100 * w.conflict:.1f} % of {w.beams} beams "
                    f"({w.scans} scans)"
                )
        for b in self.flagged():
            kind = "region" if b in self.regions else "time window"
            lines.append(
                f"map self-check: the map contradicts itself in {kind} {b.label}: {100 * b.conflict:.1f} % of "
                f"{b.beams} beams (through a wall {100 * b.through:.1f} %, in free space {100 * b.in_free:.1f} %)"
            )
        return lines


def _bins(
    keys: NDArray[np.int64], through: NDArray[np.int64], in_free: NDArray[np.int64], known: NDArray[np.int64],
    labels: dict[int, str], min_beams: int,
) -> tuple[CheckBin, ...]:  # fmt: skip
    out = []
    for key in np.unique(keys):
        m = keys == key
        n = int(known[m].sum())
        if n >= min_beams:
            out.append(
                CheckBin(labels[int(key)], int(m.sum()), n, float(through[m].sum() / n), float(in_free[m].sum() / n))
            )
    return tuple(out)


def map_self_check(
    grid: OccupancyGrid,
    scans: Sequence[LaserScan],
    poses: FloatArray,
    config: MapCheckConfig | None = None,
) -> MapCheck:
    """Check every scan with a pose (``poses`` (N, 3) T_map_base, NaN rows skipped) against the map ``grid`` they
    built: its hits (returns within the grid's ``max_range``) must not cross occupied cells nor end in free space
    (see the module doc). The counts are summed per square region (by the sensor's position) and per time window
    (by the scan's stamp)."""
    cfg = config or MapCheckConfig()
    P = np.asarray(poses, dtype=float).reshape(-1, 3)
    if P.shape[0] != len(scans):
        raise InputError(f"map self-check: {len(scans)} scans but {P.shape[0]} poses")
    ev = evidence_from_grid(grid, cfg.margin)
    idx = np.flatnonzero(np.all(np.isfinite(P), axis=1))
    origins: list[FloatArray] = []
    ends: list[FloatArray] = []
    counts: list[int] = []
    for i in idx:
        s = scans[int(i)]
        sensor = se2.compose_one(P[i], s.T_base_laser)
        hit = s.valid & (s.ranges <= grid.config.max_range)
        a = sensor[2] + s.angles[hit]
        e = sensor[:2] + s.ranges[hit, None] * np.column_stack([np.cos(a), np.sin(a)])
        ends.append(e)
        origins.append(np.broadcast_to(sensor[:2], e.shape))
        counts.append(e.shape[0])
    n = len(idx)
    empty = np.zeros(0, dtype=np.int64)
    if n == 0 or sum(counts) == 0:
        return MapCheck(idx.astype(np.int64), empty, empty, empty, (), (), cfg)
    bc = beam_conflicts(ev, np.vstack(origins), np.vstack(ends), cfg.margin)
    owner = np.repeat(np.arange(n), counts)
    known = np.bincount(owner, weights=bc.known, minlength=n).astype(np.int64)
    through = np.bincount(owner, weights=bc.through & bc.known, minlength=n).astype(np.int64)
    in_free = np.bincount(owner, weights=bc.in_free & bc.known, minlength=n).astype(np.int64)
    xy = P[idx, :2]
    cell = np.floor(xy / cfg.region_size).astype(np.int64)
    rkey = cell[:, 0] * 1_000_003 + cell[:, 1]
    rlabels = {
        int(k): f"({(c[0] + 0.5) * cfg.region_size:.0f}, {(c[1] + 0.5) * cfg.region_size:.0f}) m"
        for k, c in zip(rkey, cell, strict=True)
    }
    stamps = np.array([scans[int(i)].stamp for i in idx], dtype=float)
    t0 = float(stamps.min())
    wkey = np.floor((stamps - t0) / cfg.time_window).astype(np.int64)
    wlabels = {int(k): f"t = {k * cfg.time_window:.0f}-{(k + 1) * cfg.time_window:.0f} s" for k in np.unique(wkey)}
    regions = _bins(rkey, through, in_free, known, rlabels, cfg.min_beams)
    windows = _bins(wkey, through, in_free, known, wlabels, cfg.min_beams)
    return MapCheck(idx.astype(np.int64), through, in_free, known, regions, windows, cfg)
