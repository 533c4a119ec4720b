"""Scan-matching problems of the laserazos protocol (``pairs_*.jsonl.bz2``, JSON Lines).

Line 1 is a header: ``nrays``, ``theta`` (bearing of each ray, rad), ``sigma`` (range noise of ``sens``), the
displacement bounds and the pose convention. Every following line is one pair: ``ref`` and ``sens`` ranges
(``null`` = invalid ray), ``first_guess`` and ``true`` as CSM poses (x, y, theta): the pose of the sens frame in
the ref frame, p_ref = R(theta) p_sens + (x, y). The matcher starts from ``first_guess`` and must return ``true``.

    pairs = read_laserazos_pairs(data_path("laser2d", "laserazos", "pairs_xy0.1_th5_seed1.jsonl.bz2"))
    p = pairs[0]
    register(p.sens_points(), p.ref_points(), "point_to_line", init=p.T_ref_sens_guess)
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError
from icpslam.geometry.se2 import from_xytheta
from icpslam.inputs import iter_lines

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


@dataclass(frozen=True)
class ScanPair:
    """One matching problem: two range scans over the same bearings and the pose to recover."""

    id: int
    scan: int  # index of the scan of the source log that both ranges come from
    theta: FloatArray  # (nrays,) bearing of each ray (rad), shared with the pair set
    ref: FloatArray  # (nrays,) ranges (m), NaN = invalid
    sens: FloatArray  # (nrays,) ranges (m), NaN = invalid
    first_guess: FloatArray  # (3,) x, y, theta (m, m, rad): initial pose of sens in ref
    true: FloatArray  # (3,) the pose the matcher must return

    @property
    def T_ref_sens_guess(self) -> FloatArray:
        """``first_guess`` as a 3x3 transform (p_ref = T p_sens)."""
        return from_xytheta(self.first_guess)

    @property
    def T_ref_sens_true(self) -> FloatArray:
        return from_xytheta(self.true)

    def ref_points(self) -> FloatArray:
        """Valid ``ref`` rays as (M, 2) points in ray order (consecutive rows are neighbouring beams)."""
        return scan_points(self.ref, self.theta)[0]

    def sens_points(self) -> FloatArray:
        return scan_points(self.sens, self.theta)[0]


@dataclass(frozen=True)
class PairSet(Sequence[ScanPair]):
    """All pairs of one file, with its header."""

    path: Path
    name: str
    theta: FloatArray
    sigma: float
    header: dict[str, Any]
    pairs: tuple[ScanPair, ...]

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> ScanPair:  # type: ignore[override]
        return self.pairs[i]

    def __iter__(self) -> Iterator[ScanPair]:
        return iter(self.pairs)


def scan_points(ranges: FloatArray, theta: FloatArray) -> tuple[FloatArray, IntArray]:
    """(M, 2) Cartesian points of the valid (finite, positive) rays, and their ray indices."""
    valid = np.isfinite(ranges) & (ranges > 0)
    idx = np.flatnonzero(valid)
    r = ranges[idx]
    pts = np.empty((idx.size, 2))
    pts[:, 0] = r * np.cos(theta[idx])
    pts[:, 1] = r * np.sin(theta[idx])
    return pts, idx


def _ranges(path: Path, lineno: int, obj: dict[str, Any], key: str, nrays: int) -> FloatArray:
    vals = obj.get(key)
    if not isinstance(vals, list):
        raise DataFormatError(path, lineno, f"'{key}' must be a list of {nrays} ranges (null = invalid)")
    if len(vals) != nrays:
        raise DataFormatError(path, lineno, f"'{key}' has {len(vals)} ranges, the header says nrays = {nrays}")
    out = np.empty(nrays)
    for i, v in enumerate(vals):
        if v is None:
            out[i] = np.nan
        elif isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v):
            out[i] = float(v)
        else:
            raise DataFormatError(path, lineno, f"'{key}'[{i}] = {v!r} is not a finite number or null")
    return out


def _pose(path: Path, lineno: int, obj: dict[str, Any], key: str) -> FloatArray:
    vals = obj.get(key)
    ok = isinstance(vals, list) and len(vals) == 3
    ok = ok and all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)  # type: ignore[union-attr]
    if not ok:
        raise DataFormatError(path, lineno, f"'{key}' must be a pose [x, y, theta] of 3 numbers, got {vals!r}")
    out = np.array(vals, dtype=float)
    if not np.all(np.isfinite(out)):
        raise DataFormatError(path, lineno, f"'{key}' has a non-finite value: {vals!r}")
    return out


def _int(path: Path, lineno: int, obj: dict[str, Any], key: str, default: int) -> int:
    v = obj.get(key, default)
    if not isinstance(v, int) or isinstance(v, bool):
        raise DataFormatError(path, lineno, f"'{key}' must be an integer, got {v!r}")
    return v


def _parse_header(path: Path, line: str) -> tuple[dict[str, Any], FloatArray, int]:
    try:
        header = json.loads(line)
    except json.JSONDecodeError as exc:
        raise DataFormatError(path, 1, f"header is not valid JSON: {exc.msg}") from None
    if not isinstance(header, dict):
        raise DataFormatError(path, 1, "header must be a JSON object")
    nrays = header.get("nrays")
    if not isinstance(nrays, int) or isinstance(nrays, bool) or nrays < 2:
        raise DataFormatError(path, 1, f"header 'nrays' must be an integer >= 2, got {nrays!r}")
    theta_list = header.get("theta")
    if not isinstance(theta_list, list) or len(theta_list) != nrays:
        got = len(theta_list) if isinstance(theta_list, list) else theta_list
        raise DataFormatError(path, 1, f"header 'theta' must list {nrays} bearings, got {got!r}")
    try:
        theta = np.array(theta_list, dtype=float)
    except (TypeError, ValueError):
        raise DataFormatError(path, 1, "header 'theta' must hold numbers") from None
    if not np.all(np.isfinite(theta)) or np.any(np.diff(theta) <= 0):
        raise DataFormatError(path, 1, "header 'theta' must be finite and strictly increasing (ray order)")
    return header, theta, nrays


@register_reader(
    "laserazos_pairs",
    kind="scan_pairs",
    suffixes=(".jsonl",),
    description="laserazos displaced-copy scan-matching problems (JSON Lines, header + one pair a line)",
)
def read_laserazos_pairs(path: str | Path) -> PairSet:
    """Read a ``pairs_*.jsonl[.bz2|.gz]`` file; a malformed line raises :class:`DataFormatError` (file, line)."""
    p = Path(path)
    pairs: list[ScanPair] = []
    header: dict[str, Any] | None = None
    theta = np.zeros(0)
    nrays = 0
    for lineno, line in iter_lines(p, "a scan-pairs file (JSON Lines)"):
        if not line.strip():
            continue
        if header is None:
            header, theta, nrays = _parse_header(p, line)
            continue
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            raise DataFormatError(p, lineno, f"not valid JSON: {exc.msg}") from None
        if not isinstance(obj, dict):
            raise DataFormatError(p, lineno, "a pair must be a JSON object")
        pairs.append(
            ScanPair(
                id=_int(p, lineno, obj, "id", len(pairs)),
                scan=_int(p, lineno, obj, "scan", -1),
                theta=theta,
                ref=_ranges(p, lineno, obj, "ref", nrays),
                sens=_ranges(p, lineno, obj, "sens", nrays),
                first_guess=_pose(p, lineno, obj, "first_guess"),
                true=_pose(p, lineno, obj, "true"),
            )
        )
    if header is None:
        raise DataFormatError(p, None, "empty file: expected a header line and one line per pair")
    declared = header.get("n_pairs")
    if isinstance(declared, int) and declared != len(pairs):
        raise DataFormatError(p, None, f"header says n_pairs = {declared} but the file holds {len(pairs)} pairs")
    sigma = header.get("sigma", float("nan"))
    return PairSet(
        path=p,
        name=str(header.get("name", p.name)),
        theta=theta,
        sigma=float(sigma) if isinstance(sigma, int | float) else float("nan"),
        header=header,
        pairs=tuple(pairs),
    )
