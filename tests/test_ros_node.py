"""The ROS 1 nodes against a real rosmaster: the simulated laboratory log played as messages at 5x real time.

- ``icpslam ros slam2d``: its final /map and map -> odom match the offline ``icpslam slam2d`` run of the same bag
  (within 1 cm; the grid cell for cell) when no message was dropped: the test counts what it published, the node
  reports what it received and dropped; its latency per scan is printed.
- ``icpslam ros localize2d``: converges from an /initialpose sent as RViz sends it, and tracks the ground truth.
- ``icpslam ros slam3d``: its final path matches the offline ``icpslam slam3d`` run of the same PointCloud2 bag.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import rosharness as rh
from conftest import skip_unless_required
from icpslam.cli.main import main
from icpslam.datasets.trajectory import read_trajectory
from icpslam.mapping.mapfiles import load_ros_map
from icpslam.sim.laser2d import DiffDriveConfig, laboratory_route, laboratory_world, laser_preset, simulate_run

RATE = 5.0


@pytest.fixture(scope="module")
def ros(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, rh.Master]]:
    """rospy (Debian's, through the node's own import rule), a rosmaster on a free port, this process as a node."""
    from icpslam.ros.ros1 import RosUnavailableError, import_rospy

    try:
        rospy = import_rospy()
        import rosgraph  # noqa: F401  (the master probe)
    except (RosUnavailableError, ImportError) as exc:
        skip_unless_required(f"ROS 1 not installed ({exc}); `make ros` installs it", "the ROS node tests to run")
    home = tmp_path_factory.mktemp("roshome")
    master = rh.start_master(home)
    rospy.init_node("icpslam_test_player", anonymous=True, disable_signals=True)
    yield rospy, master
    rospy.signal_shutdown("tests done")
    master.stop()


@pytest.fixture(scope="module")
def lab_bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulated laboratory: corridor, lab S1 and back (a loop), SICK LMS200 at 10 Hz, as a ROS 1 bag."""
    out = tmp_path_factory.mktemp("labbag")
    log = simulate_run(
        laboratory_world(), laboratory_route(["S1"]), laser_preset("sick_lms200"), np.random.default_rng(7),
        robot=DiffDriveConfig(scan_rate=10.0), start_stamp=1.7e9,
    )  # fmt: skip
    from icpslam.datasets.rosbag2d import write_rosbag

    return write_rosbag(out / "lab.bag", log, storage="ros1")


def _publishers(rospy: Any, bag: Path) -> dict[str, Any]:
    topics = {}
    for topic, msgtype, _, _ in rh.bag_messages(bag):
        if topic not in topics:
            topics[topic] = msgtype
    return {
        t: rospy.Publisher(t, rh.ros1_class(mt), queue_size=1000, latch=t == "/tf_static") for t, mt in topics.items()
    }


def _finish(rospy: Any, node: str) -> dict[str, Any]:
    from std_srvs.srv import Trigger

    rospy.wait_for_service(f"/{node}/finish", timeout=30)
    # The last messages played may still be in their topics' TCP connections (ROS acknowledges no delivery), and the
    # service call, on a connection of its own, can overtake them: CI on 2198072 saw the node receive 400 of 401
    # scans. The node's ~finish waits only for scans already queued, so give the connections time to drain.
    time.sleep(1.0)
    reply = rospy.ServiceProxy(f"/{node}/finish", Trigger)()
    assert reply.success, reply.message
    return dict(json.loads(reply.message))


def _report(
    capsys: pytest.CaptureFixture[str], what: str, status: dict[str, Any], play: rh.Playback, rate: float = RATE
) -> None:
    """The node's figures in the test output (shown even when the test passes)."""

    def ms(key: str) -> str:
        return f"{status.get(key, float('nan')):.1f} ms"

    scans = play.published.get("/scan", play.published.get("/points", 0))
    with capsys.disabled():
        print(
            f"\n[{what}] played {scans} scans in {play.seconds:.1f} s ({rate:g}x real time); the node received "
            f"{status['received']}, processed {status['processed']}, dropped {status['dropped']}, at most "
            f"{status.get('waiting_max', '?')} waiting; per scan: latency (arrival -> published) median "
            f"{ms('latency_median_ms')}, p95 {ms('latency_p95_ms')}, max {ms('latency_max_ms')}; pipeline median "
            f"{ms('pipeline_median_ms')}, p95 {ms('pipeline_p95_ms')}; publishing median {ms('publish_median_ms')}"
        )


def test_slam2d_node_matches_the_offline_run(
    ros: tuple[Any, rh.Master], lab_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rospy, master = ros
    from nav_msgs.msg import OccupancyGrid
    from nav_msgs.msg import Path as PathMsg
    from tf2_msgs.msg import TFMessage

    assert main(["slam2d", str(lab_bag), "-o", str(tmp_path / "offline"), "-q"]) == 0
    pubs = _publishers(rospy, lab_bag)
    grids = rh.Latest(rospy, "/map", OccupancyGrid)
    paths = rh.Latest(rospy, "/path", PathMsg)
    tfs = rh.Latest(rospy, "/tf", TFMessage)
    node = rh.start_node(master, ["slam2d", "_node/map_period:=1.0"], tmp_path / "node.log", "slam2d_node")
    try:
        play = rh.play(rospy, lab_bag, RATE, pubs, ["/scan", "/odom", "/tf_static"])
        status = _finish(rospy, "slam2d_node")
    finally:
        log = node.stop()
    _report(capsys, "ros slam2d", status, play)
    assert status["received"] == play.published["/scan"], log
    assert status["dropped"] == 0, status
    assert status["processed"] == play.published["/scan"]

    # the final map: same lattice (origin within 1 cm), the same class in every cell
    offline = load_ros_map(tmp_path / "offline" / "map.yaml")
    grid = grids.wait(lambda g: g.info.width == offline.classes.shape[1] and g.info.height == offline.classes.shape[0])
    from icpslam.ros.messages import grid_classes

    classes, origin, resolution = grid_classes(grid)
    assert resolution == pytest.approx(offline.resolution)
    assert np.hypot(origin[0] - offline.origin[0], origin[1] - offline.origin[1]) < 0.01
    assert np.array_equal(classes, offline.classes)

    # the final trajectory and map -> odom
    traj = read_trajectory(tmp_path / "offline" / "trajectory_tum.txt", "tum")
    path = paths.wait(lambda p: len(p.poses) == len(traj))
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])
    assert np.abs(xy - traj.poses[:, :2, 3]).max() < 0.01
    mo = read_trajectory(tmp_path / "offline" / "map_odom_tum.txt", "tum")
    last = float(mo.stamps[-1])

    def final_tf(msg: Any) -> bool:
        return any(t.child_frame_id == "odom" and abs(rh.stamp(t) - last) < 1e-6 for t in msg.transforms)

    tf = next(t for t in tfs.wait(final_tf).transforms if t.child_frame_id == "odom")
    d = np.hypot(tf.transform.translation.x - mo.poses[-1, 0, 3], tf.transform.translation.y - mo.poses[-1, 1, 3])
    yaw_off = np.arctan2(mo.poses[-1, 1, 0], mo.poses[-1, 0, 0])
    assert d < 0.01 and abs(rh.yaw(tf.transform.rotation) - yaw_off) < 1e-3


def test_localize2d_node_converges_from_an_initial_pose(
    ros: tuple[Any, rh.Master], lab_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The map built at the true poses; /initialpose 0.36 m and 8 deg off the true start, as RViz's "2D Pose
    Estimate" sends it (PoseWithCovarianceStamped in the map frame); the first 40 s of the log."""
    rospy, master = ros
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from icpslam.datasets.rosbag2d import read_rosbag
    from icpslam.geometry import se2

    assert main(["map2d", str(lab_bag), "--poses", "truth", "-o", str(tmp_path / "map"), "-q"]) == 0
    truth = read_rosbag(lab_bag).ground_truth
    assert truth is not None
    pubs = _publishers(rospy, lab_bag)
    poses = rh.Latest(rospy, "/pose", PoseWithCovarianceStamped)
    initial_pub = rospy.Publisher("/initialpose", PoseWithCovarianceStamped, queue_size=1, latch=True)
    node = rh.start_node(master, ["localize2d", "--map", str(tmp_path / "map" / "map.yaml")], tmp_path / "node.log",
                         "localize_node")  # fmt: skip
    try:
        deadline = rospy.get_time() + 30
        while initial_pub.get_num_connections() == 0 and rospy.get_time() < deadline:
            rospy.sleep(0.05)
        start = se2.compose_one(truth.poses[0], np.array([0.3, -0.2, np.deg2rad(8.0)]))
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = "map"
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(start[0]), float(start[1])
        msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = np.sin(start[2] / 2), np.cos(start[2] / 2)
        msg.pose.covariance = [0.25, 0, 0, 0, 0, 0, 0, 0.25, 0, 0, 0, 0] + [0.0] * 23 + [0.07]
        initial_pub.publish(msg)
        rospy.sleep(0.5)
        play = rh.play(rospy, lab_bag, RATE, pubs, ["/scan", "/odom", "/tf_static"], stop_after=40.0)
        status = _finish(rospy, "localize_node")
    finally:
        log = node.stop()
    _report(capsys, "ros localize2d", status, play)
    assert status["received"] == play.published["/scan"] and status["dropped"] == 0, log
    with poses.lock:
        got = list(poses.messages)
    assert len(got) == status["processed"] == play.published["/scan"]
    t = np.array([rh.stamp(p) for p in got])
    est = np.array([[p.pose.pose.position.x, p.pose.pose.position.y, rh.yaw(p.pose.pose.orientation)] for p in got])
    ref, ok = truth.interpolate(t)
    assert np.all(ok == 0)
    err = np.hypot(*(est[:, :2] - ref[:, :2]).T)
    head = np.degrees(np.abs(se2.wrap_angle(est[:, 2] - ref[:, 2])))
    with capsys.disabled():
        print(f"[ros localize2d] position error: first scan {err[0]:.3f} m, max {err.max():.3f} m; heading max "
              f"{head.max():.2f} deg")  # fmt: skip
    assert err[0] < 0.1 and err.max() < 0.06 and head.max() < 1.0  # converged at the first scan, then tracks


def test_slam3d_node_matches_the_offline_run(
    ros: tuple[Any, rh.Master], shared_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Real LiDAR (kitti_mini/05) as PointCloud2 messages: the node's final path equals the offline
    ``icpslam slam3d`` run of the same bag within 1 cm."""
    rospy, master = ros
    from nav_msgs.msg import Path as PathMsg

    from icpslam.datasets.lidar import open_lidar
    from icpslam.datasets.rosbag import write_pointcloud2_bag

    seq = open_lidar(shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05")
    bag = write_pointcloud2_bag(tmp_path / "kitti.bag", list(seq), version=1, time_field=None)
    assert main(["slam3d", str(bag), "-o", str(tmp_path / "offline"), "-q", "--no-plots"]) == 0
    traj = read_trajectory(tmp_path / "offline" / "trajectory_tum.txt", "tum")
    pubs = _publishers(rospy, bag)
    paths = rh.Latest(rospy, "/path", PathMsg)
    node = rh.start_node(master, ["slam3d"], tmp_path / "node.log", "slam3d_node")
    try:
        play = rh.play(rospy, bag, 1.0, pubs, ["/points"])
        status = _finish(rospy, "slam3d_node")
    finally:
        log = node.stop()
    _report(capsys, "ros slam3d", status, play, rate=1.0)
    assert status["received"] == play.published["/points"] == len(traj) and status["dropped"] == 0, log
    path = paths.wait(lambda p: len(p.poses) == len(traj))
    xyz = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in path.poses])
    assert np.abs(xyz - traj.poses[:, :3, 3]).max() < 0.01
