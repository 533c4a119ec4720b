"""The Foxglove sink of :mod:`icpslam.viz.observer`: each frame on a Foxglove WebSocket server (``foxglove-sdk``).

Open Foxglove, "Open connection", ``ws://localhost:8765``. Channels (``<system>`` as in the Rerun sink), in
Foxglove's own schemas so that the 3D panel draws them without configuration:

| topic | schema | content |
|---|---|---|
| ``/<system>/scan`` | ``foxglove.PointCloud`` | the frame's returns in the map frame |
| ``/<system>/map`` | ``foxglove.PointCloud`` | occupied cells of the grid, or the point map (throttled) |
| ``/<system>/trajectory`` | ``foxglove.SceneUpdate`` | the trajectory (line strip), keyframes, loop closures |
| ``/tf`` | ``foxglove.FrameTransforms`` | map -> ``<system>_sensor`` |
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from icpslam.errors import IcpSlamError
from icpslam.geometry import se3
from icpslam.viz.observer import MapThrottle, Throttle, VizFrame

INSTALL_HINT = "pip install 'icpslam[viz]' (or: pip install foxglove-sdk)"


def _foxglove() -> Any:
    try:
        import foxglove
        import foxglove.channels
        import foxglove.messages
    except ImportError:
        raise IcpSlamError(f"--viz foxglove needs the foxglove-sdk package: {INSTALL_HINT}") from None
    return foxglove


class FoxgloveSink:
    """A Foxglove WebSocket server on ``host:port`` for the run's frames; :meth:`close` stops it."""

    def __init__(self, port: int = 8765, host: str = "127.0.0.1", map_period: float = 1.0,
                 track_period: float = 0.2) -> None:  # fmt: skip
        self.fg = fg = _foxglove()
        self.map_period = map_period
        self.track_period = track_period
        self._track: dict[str, Throttle] = {}
        self.server = fg.start_server(name="icpslam", host=host, port=port)
        self.port = int(self.server.port)
        self.m = fg.messages
        self._channels: dict[str, Any] = {}
        self._throttle: dict[str, MapThrottle] = {}
        self._last: dict[str, VizFrame] = {}
        self.tf = fg.channels.FrameTransformsChannel("/tf")

    def _channel(self, topic: str, kind: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._channels[topic] = getattr(self.fg.channels, kind)(topic)
        return ch

    def _time(self, t: float) -> Any:
        sec = math.floor(t)
        return self.m.Timestamp(int(sec), round((t - sec) * 1e9) % 1_000_000_000)

    def _cloud(self, points: NDArray[np.float64], t: float) -> Any:
        m = self.m
        P = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        f32 = m.PackedElementFieldNumericType.Float32
        fields = [m.PackedElementField(name=n, offset=4 * k, type=f32) for k, n in enumerate("xyz")]
        return m.PointCloud(timestamp=self._time(t), frame_id="map", point_stride=12, fields=fields, data=P.tobytes())

    def _point(self, p: NDArray[np.float64]) -> Any:
        return self.m.Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def frame(self, f: VizFrame) -> None:
        m = self.m
        base = f"/{f.system}" + (f"_{f.robot}" if f.robot else "")
        ts = f.stamp
        self._channel(f"{base}/scan", "PointCloudChannel").log(self._cloud(f.scan, ts))
        w, x, y, z = se3.matrix_to_quat(f.T_map_sensor[:3, :3])
        self.tf.log(
            m.FrameTransforms(
                transforms=[
                    m.FrameTransform(
                        timestamp=self._time(ts), parent_frame_id="map", child_frame_id=f"{base[1:]}_sensor",
                        translation=m.Vector3(x=float(f.T_map_sensor[0, 3]), y=float(f.T_map_sensor[1, 3]),
                                              z=float(f.T_map_sensor[2, 3])),
                        rotation=m.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w)),
                    )
                ]
            )
        )  # fmt: skip
        track = self._track.setdefault(base, Throttle(self.track_period))
        if track.due():
            self._log_track(base, f)
        throttle = self._throttle.setdefault(base, MapThrottle(self.map_period))
        if throttle.due_for(f):
            self._log_map(base, f)
        self._last[base] = f

    def _log_track(self, base: str, f: VizFrame) -> None:
        """The trajectory, keyframes and loop closures (a SceneUpdate; at most every ``track_period`` s)."""
        m, ts = self.m, f.stamp
        lines = []
        if f.trajectory.shape[0] > 1:
            lines.append(
                m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=0.05,
                                points=[self._point(p) for p in f.trajectory],
                                color=m.Color(r=0.12, g=0.47, b=0.71, a=1))
            )  # fmt: skip
        if f.loops.shape[0]:
            lines.append(
                m.LinePrimitive(type=m.LinePrimitiveLineType.LineList, thickness=0.05,
                                points=[self._point(p) for p in f.loops.reshape(-1, 3)],
                                color=m.Color(r=0.17, g=0.63, b=0.17, a=1))
            )  # fmt: skip
        upright = m.Quaternion(x=0, y=0, z=0, w=1)
        spheres = [
            m.SpherePrimitive(
                pose=m.Pose(position=m.Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=upright),
                size=m.Vector3(x=0.12, y=0.12, z=0.12),
                color=m.Color(r=1, g=0.63, b=0, a=1),
            )
            for p in f.keyframes
        ]
        entity = m.SceneEntity(timestamp=self._time(ts), frame_id="map", id=f"{base[1:]}_trajectory", lines=lines,
                               spheres=spheres)  # fmt: skip
        self._channel(f"{base}/trajectory", "SceneUpdateChannel").log(m.SceneUpdate(entities=[entity]))

    def _log_map(self, base: str, f: VizFrame) -> None:
        assert f.map is not None
        pic = f.map()
        pts = pic.grid.occupied_centres() if pic.grid is not None else pic.points
        if pts is not None:
            self._channel(f"{base}/map", "PointCloudChannel").log(self._cloud(pts, f.stamp))

    def close(self) -> None:
        for base, f in self._last.items():
            self._log_track(base, f)
            if f.map is not None:
                self._log_map(base, f)
        self.server.stop()
