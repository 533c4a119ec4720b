"""The Rerun sink of :mod:`icpslam.viz.observer`: each frame logged to the Rerun viewer, or to a ``.rrd`` file.

Entities (``<system>`` = slam2d, localize2d, slam3d, multirobot; ``_<robot>`` appended when a run has several):
``<system>/scan`` (points), ``<system>/sensor`` (the sensor's pose, a transform), ``<system>/trajectory`` (a line
strip), ``<system>/keyframes`` (points), ``<system>/loops`` (segments), ``<system>/map`` (occupied cells of the grid,
or the point map). Timelines: ``scan`` (the frame index) and ``stamp`` (the input's stamps). Needs ``rerun-sdk``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from icpslam.errors import IcpSlamError
from icpslam.viz.observer import MapThrottle, Throttle, VizFrame

INSTALL_HINT = "pip install 'icpslam[viz]' (or: pip install rerun-sdk)"


def _rerun() -> Any:
    try:
        import rerun
    except ImportError:
        raise IcpSlamError(f"--viz rerun needs the rerun-sdk package: {INSTALL_HINT}") from None
    return rerun


class RerunSink:
    """Frames to a spawned Rerun viewer (``save`` None) or into the recording ``save``, written beside it and
    renamed into place by :meth:`close` (a failed run leaves no half file)."""

    def __init__(self, save: str | Path | None = None, map_period: float = 1.0, track_period: float = 0.2,
                 application: str = "icpslam") -> None:  # fmt: skip
        self.rr = rr = _rerun()
        self.map_period = map_period
        self.save = None if save is None else Path(save)
        self.rec = rr.RecordingStream(application, send_properties=False)
        if self.save is not None:
            self.save.parent.mkdir(parents=True, exist_ok=True)
            self._tmp = self.save.with_name(f".{self.save.name}.{os.getpid()}.tmp")
            self.rec.save(self._tmp)
        else:
            self.rec.spawn(connect=True)
        self.track_period = track_period
        self._throttle: dict[str, MapThrottle] = {}
        self._track: dict[str, Throttle] = {}
        self._loops: dict[str, int] = {}
        self._last: dict[str, VizFrame] = {}
        self.frames = 0

    def frame(self, f: VizFrame) -> None:
        rr, rec = self.rr, self.rec
        base = f.system + (f"_{f.robot}" if f.robot else "")
        rec.set_time("scan", sequence=f.index)
        rec.set_time("stamp", timestamp=f.stamp)
        if f.scan.shape[0]:
            rec.log(f"{base}/scan", rr.Points3D(f.scan, radii=0.03, colors=[(220, 60, 40)]))
        rec.log(f"{base}/sensor", rr.Transform3D(translation=f.T_map_sensor[:3, 3], mat3x3=f.T_map_sensor[:3, :3]))
        if f.status:
            rec.log(f"{base}/status", rr.TextLog(f.status))
        # The trajectory, keyframes and loops grow with the run: logged whole at most every track_period (and at
        # close), not at every scan, which would make the recording grow with the square of the run's length.
        track = self._track.setdefault(base, Throttle(self.track_period))
        if track.due(force=f.loops.shape[0] != self._loops.get(base, 0)):
            self._log_track(base, f)
        throttle = self._throttle.setdefault(base, MapThrottle(self.map_period))
        if throttle.due_for(f):
            self._log_map(base, f)
        self._last[base] = f
        self.frames += 1

    def _log_track(self, base: str, f: VizFrame) -> None:
        rr, rec = self.rr, self.rec
        if f.trajectory.shape[0] > 1:
            rec.log(f"{base}/trajectory", rr.LineStrips3D([f.trajectory], colors=[(31, 119, 180)]))
        if f.keyframes.shape[0]:
            rec.log(f"{base}/keyframes", rr.Points3D(f.keyframes, radii=0.06, colors=[(255, 160, 0)]))
        if f.loops.shape[0]:
            rec.log(f"{base}/loops", rr.LineStrips3D(list(f.loops), colors=[(44, 160, 44)]))
        self._loops[base] = int(f.loops.shape[0])

    def _log_map(self, base: str, f: VizFrame) -> None:
        assert f.map is not None
        pic = f.map()
        if pic.grid is not None:
            cells = pic.grid.occupied_centres()
            self.rec.log(f"{base}/map", self.rr.Points3D(cells, radii=pic.grid.resolution / 2, colors=[(0, 0, 0)]))
        if pic.points is not None and pic.points.shape[0]:
            self.rec.log(f"{base}/map_points", self.rr.Points3D(np.asarray(pic.points), radii=0.05))

    def _send_view(self) -> None:
        """A 3D view looking down on everything the run covered (for 2D runs: the map from above)."""
        tracks = [f.trajectory for f in self._last.values() if f.trajectory.shape[0]]
        if not tracks:
            return
        import rerun.blueprint as rrb

        P = np.vstack(tracks)
        lo, hi = P.min(axis=0), P.max(axis=0)
        centre = (lo + hi) / 2
        span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1.0))
        eye = rrb.EyeControls3D(position=[centre[0], centre[1] - 0.05 * span, centre[2] + 1.3 * span],
                                look_target=centre.tolist(), eye_up=[0.0, 0.0, 1.0])  # fmt: skip
        self.rec.send_blueprint(rrb.Blueprint(rrb.Spatial3DView(origin="/", eye_controls=eye), collapse_panels=True))

    def close(self) -> None:
        """The last frame's map (the run's final state), then the recording file moved into place."""
        for base, f in self._last.items():
            self.rec.set_time("scan", sequence=f.index)
            self.rec.set_time("stamp", timestamp=f.stamp)
            self._log_track(base, f)
            if f.map is not None:
                self._log_map(base, f)
        self._send_view()
        self.rec.flush()
        self.rec.disconnect()
        if self.save is not None:
            os.replace(self._tmp, self.save)
