"""Relations files (Kuemmerle et al. 2009, "On measuring the accuracy of SLAM algorithms").

One relation per line: ``t1 t2 x y z roll pitch yaw``, the true relative pose of the robot between the scans
stamped t1 and t2 (ipc timestamps of the log's laser lines), expressed in the frame of the pose at t1. For 2D
logs z, roll and pitch are 0. Blank lines and ``#`` comments are skipped; anything else malformed raises
:class:`DataFormatError` with the line number.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.laserscan import FloatArray
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, InputError
from icpslam.inputs import iter_lines


@dataclass(frozen=True, eq=False)
class Relations:
    """Relative-pose ground truth: stamps (N,) t1 and t2, and the 6-DoF relation (N, 6) x y z roll pitch yaw."""

    t1: FloatArray
    t2: FloatArray
    relation6: FloatArray
    path: str = ""

    def __len__(self) -> int:
        return int(self.t1.shape[0])

    @property
    def delta(self) -> FloatArray:
        """(N, 3) planar relations (x, y, yaw): the pose at t2 in the frame of the pose at t1."""
        return self.relation6[:, [0, 1, 5]]

    def match(self, stamps: ArrayLike, tolerance: float = 1e-6) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Indices (i1, i2) into ``stamps`` of each relation's t1 and t2; -1 where no stamp is within tolerance.

        Stamps need not be sorted (the Intel log's go backwards); the first of equal stamps is taken.
        """
        s = np.asarray(stamps, dtype=float).reshape(-1)
        if s.size == 0:
            raise InputError("match: no stamps to match relations against")
        order = np.argsort(s, kind="stable")
        ss = s[order]

        def lookup(t: FloatArray) -> NDArray[np.int64]:
            pos = np.searchsorted(ss, t - tolerance, side="left")
            pos = np.clip(pos, 0, ss.size - 1)
            ok = np.abs(ss[pos] - t) <= tolerance
            return np.where(ok, order[pos], -1).astype(np.int64)

        return lookup(self.t1), lookup(self.t2)


@register_reader("relations", kind="relations", suffixes=(".relations",), description="SLAM-benchmark relations")
def read_relations(path: str | Path) -> Relations:
    """Read a relations file (optionally .bz2 / .gz)."""
    p = Path(path)
    rows: list[list[float]] = []
    for lineno, line in iter_lines(p, "a relations file (t1 t2 x y z roll pitch yaw per line)"):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        tokens = text.split()
        if len(tokens) != 8:
            raise DataFormatError(p, lineno, f"expected 8 numbers (t1 t2 x y z roll pitch yaw), found {len(tokens)}")
        try:
            vals = [float(t) for t in tokens]
        except ValueError:
            raise DataFormatError(p, lineno, "expected 8 numbers (t1 t2 x y z roll pitch yaw)") from None
        if not all(np.isfinite(vals)):
            raise DataFormatError(p, lineno, "relation values must be finite")
        rows.append(vals)
    if not rows:
        raise DataFormatError(p, None, "no relations in file")
    a = np.array(rows, dtype=float)
    return Relations(a[:, 0], a[:, 1], a[:, 2:], str(p))
