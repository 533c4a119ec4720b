"""What the ROS nodes do, without ROS: the pipelines fed one message at a time, in our own types.

A node is a thin adapter (:mod:`icpslam.ros.ros1`) around one of these cores; the messages are converted in
:mod:`icpslam.ros.messages`. The cores hold the same pipeline objects as the command line (``Slam2D``,
``Localizer``, ``MimSlam``), unchanged, so a ROS 2 adapter needs only new wiring and message conversion.

Scans and odometry arrive on separate topics, in no guaranteed order. :class:`ScanSync` holds each scan until the
odometry covers its header stamp, then takes T_odom_base interpolated at that stamp exactly as the bag reader does
(:meth:`~icpslam.datasets.laserscan.PoseSeries.interpolate`, the same gap and tolerance), so a node given the
messages of a bag sees the scans the offline run of that bag sees. A scan whose odometry does not come within
``odom_wait`` seconds, or that falls in an odometry gap, is dropped and counted by reason; so is a scan pushed out
of a full queue (the node is behind), and a gap in the scans' header ``seq`` (lost in transport). Before the first
odometry sample, scans wait without a time limit (only the queue bounds them): a scan is dropped as
``before_first_odometry`` when its stamp precedes that sample, as the bag reader drops it, not for arriving early.
"""

from __future__ import annotations

import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.datasets.laserscan import Laser2DLog, LaserScan, PoseSeries, ReadReport
from icpslam.datasets.lidar import LidarScan
from icpslam.errors import IcpSlamError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGrid
from icpslam.mapping.live import LiveGrid
from icpslam.runs.slam2d import map_from_result
from icpslam.slam2d.localization import LocalizationConfig, Localizer, MapModel
from icpslam.slam2d.pipeline import Slam2D, Slam2DConfig, Slam2DResult
from icpslam.slam3d.mim_slam import FrameResult, MimSlam, MimSlamConfig, MimSlamResult

FloatArray = NDArray[np.float64]


class RosNodeConfig(Config):
    """Topics, frames and timing of a node (the ``~node/...`` parameters)."""

    scan_topic: str = cfield("scan", "sensor_msgs/LaserScan input (2D nodes)")
    cloud_topic: str = cfield("points", "sensor_msgs/PointCloud2 input (slam3d)")
    odom_topic: str = cfield("odom", "nav_msgs/Odometry input; '' = odometry from the odom -> base transform on /tf")
    odom_source: Literal["topic", "tf", "none"] = cfield(
        "topic", "Odometry from odom_topic, from odom_frame -> base_frame on /tf, or none (2D nodes)"
    )
    map_frame: str = cfield("map", "The map frame (parent of odom_frame on /tf)")
    odom_frame: str = cfield("odom", "The odometry frame")
    base_frame: str = cfield("base_link", "The robot frame (slam3d: '' = the cloud's frame)")
    max_odometry_gap: float = cfield(0.5, "Largest odometry spacing to interpolate across (as the bag reader)", "s",
                                     gt=0)  # fmt: skip
    stamp_tolerance: float = cfield(1e-3, "A scan this close to an odometry sample takes that sample", "s", ge=0)
    odom_wait: float = cfield(2.0, "A scan waits this long (wall time) for odometry covering its stamp, once the "
                              "first odometry has come (before it, scans wait in the queue)", "s", gt=0)  # fmt: skip
    queue_size: int = cfield(2000, "Scans buffered while the pipeline is busy; beyond, the oldest is dropped",
                             "scans", ge=1)  # fmt: skip
    map_period: float = cfield(2.0, "Publish the live map at most this often (wall time); 0 = never", "s", ge=0)
    path_period: float = cfield(0.5, "Publish the path at most this often (wall time; a path is a long message)",
                                "s", ge=0)  # fmt: skip
    save_map_prefix: str = cfield("map", "~save_map writes <prefix>.yaml + <prefix>.pgm (map_server format)")


# ------------------------------------------------------------------------------------------------ synchronizer


@dataclass
class Drops:
    """Why scans were lost, by reason (the node reports these on ``~status``)."""

    counts: Counter[str] = field(default_factory=Counter)

    @property
    def total(self) -> int:
        return int(sum(self.counts.values()))


@dataclass
class PendingScan:
    """A scan message as received, before its odometry is known (``make`` builds the LaserScan)."""

    stamp: float
    seq: int
    received: float
    """Wall time (time.perf_counter) of arrival: the start of its latency."""
    make: Callable[[FloatArray | None], Any]
    """Builds the scan (a LaserScan, or a LidarScan for slam3d) with its T_odom_base (None without odometry)."""


class ScanSync:
    """Scans waiting for odometry, in arrival order (see the module docstring)."""

    def __init__(self, cfg: RosNodeConfig) -> None:
        self.cfg = cfg
        self.odom_t: list[float] = []
        self.odom_p: list[FloatArray] = []
        self.queue: deque[PendingScan] = deque()
        self.drops = Drops()
        self.received = 0
        self.errors: list[str] = []
        """Why messages were dropped as bad (the last ones)."""
        self.waiting_max = 0
        """The longest the queue has been (the node's backlog)."""
        self._last_seq: int | None = None
        self.last_handout = float("-inf")
        """Wall time a scan was last handed to the pipeline. A scan's ``odom_wait`` counts from its arrival or from
        this, whichever is later: behind a busy pipeline a scan can have arrived long ago while the odometry callback
        (starved of CPU on a loaded machine) is still catching up, and it must not be dropped for the backlog."""

    def waited(self, p: PendingScan, now: float) -> float:
        """How long ``p`` has waited for its odometry / transform (see ``last_handout``), in s."""
        return now - max(p.received, self.last_handout)

    def add_odometry(self, stamp: float, pose: FloatArray) -> None:
        if self.odom_t and stamp <= self.odom_t[-1]:
            if stamp == self.odom_t[-1]:
                return  # the same sample twice (topic and /tf)
            self.drops.counts["odometry_out_of_order"] += 1
            return
        self.odom_t.append(float(stamp))
        self.odom_p.append(np.asarray(pose, dtype=float))

    def add_scan(self, pending: PendingScan) -> None:
        self.received += 1
        if self._last_seq is not None and pending.seq > self._last_seq + 1:
            self.drops.counts["lost_in_transport"] += pending.seq - self._last_seq - 1
        self._last_seq = pending.seq
        self.queue.append(pending)
        self.waiting_max = max(self.waiting_max, len(self.queue))
        while len(self.queue) > self.cfg.queue_size:
            self.queue.popleft()
            self.drops.counts["queue_full"] += 1

    def ready(self, now: float | None = None, flush: bool = False) -> list[tuple[PendingScan, Any]]:
        """The scans that can be processed now, in order, with their odometry; drops the ones that waited too long
        (or all undecidable ones with ``flush``)."""
        now = time.perf_counter() if now is None else now
        out: list[tuple[PendingScan, Any]] = []
        use_odom = self.cfg.odom_source != "none"
        series = PoseSeries(np.asarray(self.odom_t), np.asarray(self.odom_p).reshape(-1, 3)) if use_odom else None
        while self.queue:
            p = self.queue[0]
            if series is None:
                self._made(p, None, out)
                continue
            poses, status = series.interpolate([p.stamp], self.cfg.max_odometry_gap, self.cfg.stamp_tolerance)
            st = int(status[0])
            if st == 0:
                self._made(p, poses[0], out)
                self.last_handout = now
            elif not self.odom_t and not flush:
                # No odometry at all yet: the first may be in flight however long the scans have waited (a node
                # starting on a loaded machine; CI on 191cac4 lost 4 scans this way). Whether a scan precedes the
                # odometry is known only from the first sample's stamp; until then the queue bounds the wait.
                break
            elif st == 1 and not flush and self.waited(p, now) < self.cfg.odom_wait:
                break  # odometry for this stamp may still come
            else:
                reason = {-1: "before_first_odometry", 1: "no_odometry_in_time", 2: "odometry_gap"}[st]
                self.drops.counts[reason] += 1
                self.queue.popleft()
        self._trim()
        return out

    def _made(self, p: PendingScan, odom: FloatArray | None, out: list[tuple[PendingScan, Any]]) -> None:
        """Build the scan at the head of the queue; a message that cannot be used is dropped and counted (its error
        kept in ``errors``), the node goes on."""
        try:
            item = p.make(odom)
        except IcpSlamError as exc:
            self.queue.popleft()
            self.drops.counts["bad_message"] += 1
            self.errors.append(str(exc))
            return
        out.append((self.queue.popleft(), item))

    def _trim(self) -> None:
        """Odometry older than every waiting scan (minus one sample to interpolate from) is no longer needed."""
        if not self.odom_t:
            return
        oldest = self.queue[0].stamp if self.queue else self.odom_t[-1]
        k = int(np.searchsorted(self.odom_t, oldest - self.cfg.max_odometry_gap)) - 1
        if k > 0:
            del self.odom_t[:k]
            del self.odom_p[:k]


# ------------------------------------------------------------------------------------------------ latency


@dataclass
class Latency:
    """Per processed scan (s): wall time from its arrival to its results being published (``latency``), the
    pipeline's own time (``pipeline``) and the time spent publishing (``publish``)."""

    total: list[float] = field(default_factory=list)
    pipeline: list[float] = field(default_factory=list)
    publish: list[float] = field(default_factory=list)

    def add(self, received: float, started: float, computed: float, done: float) -> None:
        self.total.append(done - received)
        self.pipeline.append(computed - started)
        self.publish.append(done - computed)

    def summary(self) -> dict[str, float]:
        out: dict[str, float] = {}
        for name, v in (("latency", self.total), ("pipeline", self.pipeline), ("publish", self.publish)):
            a = np.asarray(v)
            if a.size:
                out[f"{name}_median_ms"] = float(np.median(a) * 1e3)
                out[f"{name}_p95_ms"] = float(np.percentile(a, 95) * 1e3)
                out[f"{name}_max_ms"] = float(a.max() * 1e3)
        return out


# ------------------------------------------------------------------------------------------------ the cores


@dataclass(frozen=True, eq=False)
class PoseOutput:
    """What a 2D node publishes after a scan."""

    stamp: float
    T_map_base: FloatArray
    covariance: FloatArray | None
    """(3, 3) in (x, y, theta), or None when the step has none."""
    T_map_odom: FloatArray | None
    status: str


class Slam2DCore:
    """``Slam2D`` fed scan by scan; the live grid of its keyframes; the final result as the offline run has it."""

    def __init__(self, config: Slam2DConfig, has_odometry: bool) -> None:
        self.slam = Slam2D(config, has_odometry=has_odometry)
        self.scans: list[LaserScan] = []
        self.live = LiveGrid(config.grid)
        self.result: Slam2DResult | None = None

    def process(self, scan: LaserScan) -> PoseOutput:
        i = len(self.scans)
        self.scans.append(scan)
        step = self.slam.process(i, scan)
        pose = self.slam.current_pose(i)
        return PoseOutput(scan.stamp, pose, step.covariance, map_odom(pose, scan.odom_pose), step.outcome)

    def keyframe_poses(self) -> FloatArray:
        return np.array([self.slam.kf_poses[k] for k in range(len(self.slam.kf_scans))]).reshape(-1, 3)

    def keyframe_stamps(self) -> FloatArray:
        return np.asarray(self.slam.kf_stamps, dtype=float)

    def live_grid(self) -> OccupancyGrid:
        """The grid of the keyframes at their current poses."""
        return self.live.update([self.scans[i] for i in self.slam.kf_scans], self.keyframe_poses())

    def finish(self) -> tuple[Slam2DResult, OccupancyGrid]:
        """The final optimization and the grid rebuilt from the optimized poses: what ``icpslam slam2d`` writes."""
        if self.result is None:
            self.result = self.slam.result()
        return self.result, map_from_result(self.result, self.log()).grid

    def log(self) -> Laser2DLog:
        """The scans received so far as a log (for the offline map builder)."""
        report = ReadReport("ros", "ros")
        report.counts["scans"] = len(self.scans)
        return Laser2DLog(list(self.scans), report)


def map_odom(T_map_base: FloatArray, T_odom_base: FloatArray | None) -> FloatArray | None:
    """The map -> odom correction T_map_odom = T_map_base T_odom_base^-1 (None without odometry)."""
    if T_odom_base is None:
        return None
    return se2.to_xytheta(se2.from_xytheta(T_map_base) @ se2.inverse(se2.from_xytheta(T_odom_base)))


class Localize2DCore:
    """``Localizer`` fed scan by scan; a new initial pose (``/initialpose``) restarts it from there."""

    def __init__(self, model: MapModel, config: LocalizationConfig) -> None:
        self.model = model
        self.loc = Localizer(model, config)
        self.index = 0
        self._initial: FloatArray | None = None

    def set_initial(self, pose: FloatArray) -> None:
        self.loc.reset()
        self._initial = np.asarray(pose, dtype=float)

    def process(self, scan: LaserScan) -> PoseOutput:
        initial, self._initial = self._initial, None
        pose, status, _, _ = self.loc.step(scan, self.index, initial)
        self.index += 1
        if status == "lost" and np.all(np.isnan(pose)) and self.loc.pose is not None:
            pose = self.loc.pose
        return PoseOutput(scan.stamp, pose, None, map_odom(pose, scan.odom_pose), status)


class Slam3DCore:
    """``MimSlam`` fed cloud by cloud (its public ``process`` / ``result`` only)."""

    def __init__(self, config: MimSlamConfig) -> None:
        self.slam = MimSlam(config)
        self.frames: list[FrameResult] = []
        self.keyframe_clouds: list[FloatArray] = []
        """Keyframe clouds in the world frame at the front end's pose (the live point map)."""
        self.result: MimSlamResult | None = None
        self.index = 0

    def process(self, scan: LidarScan) -> FrameResult:
        scan = LidarScan(scan.points, scan.stamp, self.index, scan.times, scan.intensity, scan.ring,
                         source=scan.source, meta=scan.meta)  # fmt: skip
        self.index += 1
        fr = self.slam.process(scan)
        self.frames.append(fr)
        if fr.keyframe is not None and fr.skipped is None:
            T = fr.T_world_lidar
            self.keyframe_clouds.append(scan.points[:: max(1, len(scan) // 4000)] @ T[:3, :3].T + T[:3, 3])
        return fr

    def finish(self) -> MimSlamResult:
        if self.result is None:
            self.result = self.slam.result()
        return self.result
