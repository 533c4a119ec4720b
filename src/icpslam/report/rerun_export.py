"""A run folder as a Rerun recording (``.rrd``): point maps, trajectories against ground truth, loop edges.

Optional: needs the ``rerun`` extra (``pip install 'icpslam[rerun]'``, the ``rerun-sdk`` package); without it
:func:`export_rerun` raises :class:`MissingExtraError` saying what to install. The recording holds, per run
(entity ``<run folder name>/...``): ``map/<file>`` (PLY points; occupied cells of occupancy grids and merged
landmarks at z = 0), ``<trajectory>/estimate``, ``/ground_truth``, ``/odometry`` (line strips) and
``<trajectory>/loops`` (one segment per accepted loop closure), all static. Open it with ``rerun FILE.rrd``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from icpslam.errors import InputError
from icpslam.outputs import write_with
from icpslam.report import MissingExtraError
from icpslam.report.runs import find_runs, grid_maps, landmark_maps, loop_edges, point_maps, trajectories

INSTALL_HINT = "pip install 'icpslam[rerun]' (or: pip install rerun-sdk)"


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise MissingExtraError(f"the Rerun export needs the rerun-sdk package: {INSTALL_HINT}") from None
    return rerun


def _entity(name: str) -> str:
    """A Rerun entity path part: letters, digits, ``_`` and ``-`` only."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name) or "run"


def export_rerun(root: str | Path, out: str | Path) -> tuple[Path, list[str]]:
    """Write the runs of ``root`` into the recording ``out`` (atomically); returns (path, entity paths logged)."""
    rr = _rerun()
    runs = find_runs(root)
    items: list[tuple[str, Any]] = []
    for run in runs:
        base = _entity(run.path.resolve().name)
        tracks = trajectories(run)
        for path, P in point_maps(run):
            items.append((f"{base}/map/{_entity(path.stem)}", rr.Points3D(P, radii=0.05)))
        for path, m in grid_maps(run):
            iy, ix = np.nonzero(m.classes == 100)
            ox, oy, _ = m.origin
            cells = np.column_stack([ox + (ix + 0.5) * m.resolution, oy + (iy + 0.5) * m.resolution, np.zeros(ix.size)])
            items.append((f"{base}/map/{_entity(path.stem)}", rr.Points3D(cells, radii=m.resolution / 2)))
        for frames, L in landmark_maps(run).items():
            pts = np.column_stack([L, np.zeros(L.shape[0])])
            items.append((f"{base}/map/landmarks_{_entity(frames)}", rr.Points3D(pts, radii=0.3)))
        for tt in tracks:
            name = f"{base}/{_entity(tt.path.stem.replace('_tum', ''))}"  # trajectory_tum_robot1 -> trajectory_robot1
            items.append((f"{name}/estimate", rr.LineStrips3D([tt.estimate.positions], colors=[(31, 119, 180)])))
            if tt.truth is not None:
                items.append((f"{name}/ground_truth", rr.LineStrips3D([tt.truth.positions], colors=[(0, 0, 0)])))
            if tt.odometry is not None:
                items.append((f"{name}/odometry", rr.LineStrips3D([tt.odometry.positions], colors=[(255, 127, 14)])))
            edges = loop_edges(run, tt.estimate)
            if edges.shape[0]:
                items.append((f"{name}/loops", rr.LineStrips3D(list(edges), colors=[(44, 160, 44)])))
    if not items:
        raise InputError(f"{root}: nothing to export to Rerun (no point map, grid, landmarks or trajectory)")

    def write(tmp: Path) -> None:
        rec = rr.RecordingStream("icpslam", send_properties=False)
        rec.save(tmp)
        for entity, archetype in items:
            rec.log(entity, archetype, static=True)
        rec.flush()
        rec.disconnect()

    return write_with(out, write), [e for e, _ in items]
