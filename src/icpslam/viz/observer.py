"""What a pipeline shows while it runs: one observer interface, called like the progress callback.

A pipeline that is given an :class:`Observer` hands it a :class:`VizFrame` after each scan / frame / step: plain
NumPy arrays in the map frame (never a viewer's types: the pipelines import neither rerun nor foxglove). The sinks
that send frames to a viewer live beside this module (:mod:`~icpslam.viz.rerun_sink`,
:mod:`~icpslam.viz.foxglove_sink`); :func:`~icpslam.viz.sinks.open_viz` picks one from the ``--viz`` option.

The map can be expensive to build (an occupancy grid rebuilt from the keyframes, thousands of map points), so a
frame carries it as a callable that a sink calls only when it wants a new picture (:attr:`VizFrame.map`),
at most every :attr:`Observer.map_period` seconds of wall time.

    observer = open_viz("rerun", save="run.rrd")
    run_slam2d(log, cfg, observer=slam2d_observer(observer))   # the pipeline calls observer.frame(...)
    observer.close()
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class GridPicture:
    """An occupancy grid as a viewer draws it: cell classes (rows = y, row 0 = smallest y) and the lattice."""

    classes: NDArray[np.int8]
    """100 occupied, 0 free, -1 unknown (nav_msgs/OccupancyGrid's values)."""
    origin: tuple[float, float]
    """(x, y) of the lower-left corner of cell (0, 0), in the map frame (m)."""
    resolution: float
    """Cell size (m)."""

    def occupied_centres(self) -> FloatArray:
        """(N, 3) centres of the occupied cells at z = 0."""
        iy, ix = np.nonzero(self.classes == 100)
        ox, oy = self.origin
        r = self.resolution
        return np.column_stack([ox + (ix + 0.5) * r, oy + (iy + 0.5) * r, np.zeros(ix.size)])


@dataclass(frozen=True, eq=False)
class MapPicture:
    """The map of a frame: an occupancy grid (2D systems) or a point map (3D, landmarks), or both."""

    grid: GridPicture | None = None
    points: FloatArray | None = None
    """(N, 3) map points in the map frame."""


@dataclass(frozen=True, eq=False)
class VizFrame:
    """One step of a run as the viewers show it. Positions are (N, 3) in the map frame (z = 0 in 2D)."""

    system: str
    """slam2d, localize2d, slam3d, multirobot: the viewers' top-level entity / topic prefix."""
    index: int
    stamp: float
    """The input's stamp of this step (s): the viewers' time line."""
    T_map_sensor: FloatArray
    """(4, 4) the sensor's pose in the map frame."""
    scan: FloatArray
    """(N, 3) this step's returns in the map frame (may be empty)."""
    trajectory: FloatArray
    """(M, 3) the positions so far (the estimate as it stands now)."""
    keyframes: FloatArray = field(default_factory=lambda: np.zeros((0, 3)))
    """(K, 3) keyframe positions."""
    loops: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 3)))
    """(L, 2, 3) accepted loop closures as segments between the two keyframes' positions."""
    map: Callable[[], MapPicture] | None = None
    """Builds the current map when a sink asks for it (None: no map in this step)."""
    robot: str = ""
    """The robot's name when a run has several (multirobot): entities get it as a suffix."""
    status: str = ""
    """A word on this step (tracking, lost, keyframe, ...), shown as text."""


class Observer(Protocol):
    """Receives the frames of a run; a sink for one viewer, or several at once (:class:`Fanout`)."""

    map_period: float
    """Call :attr:`VizFrame.map` at most this often (s of wall time); 0 = at every frame that has one."""

    def frame(self, f: VizFrame) -> None: ...

    def close(self) -> None: ...


class Throttle:
    """Decides when a sink sends something that grows with the run (the map, the trajectory): the first time, then
    every ``period`` seconds of wall time, and whenever ``force``."""

    def __init__(self, period: float) -> None:
        self.period = period
        self._last = -np.inf

    def due(self, force: bool = False) -> bool:
        now = time.perf_counter()
        if force or now - self._last >= self.period:
            self._last = now
            return True
        return False


class MapThrottle(Throttle):
    """A :class:`Throttle` for frames' maps: never due for a frame without one."""

    def due_for(self, f: VizFrame, force: bool = False) -> bool:
        return f.map is not None and self.due(force)


class Fanout:
    """Several observers as one (``--viz rerun --viz foxglove``)."""

    def __init__(self, observers: Sequence[Observer]) -> None:
        self.observers = list(observers)
        self.map_period = min((o.map_period for o in self.observers), default=0.0)

    def frame(self, f: VizFrame) -> None:
        for o in self.observers:
            o.frame(f)

    def close(self) -> None:
        for o in self.observers:
            o.close()


def fixed_map(picture: MapPicture) -> Callable[[], MapPicture]:
    """A frame's map that does not change (a loaded map, a finished robot's landmarks)."""
    return lambda: picture


def lift(points: FloatArray) -> FloatArray:
    """(N, 2) planar points -> (N, 3) at z = 0 (an (N, 3) array passes through)."""
    P = np.asarray(points, dtype=float).reshape(-1, points.shape[-1] if points.ndim > 1 else 2)
    return P if P.shape[1] == 3 else np.column_stack([P[:, :2], np.zeros(P.shape[0])])
