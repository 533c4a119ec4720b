"""Live visualization (``--viz``): the observer frames of a real run read back by real clients.

- Rerun: ``icpslam slam2d --viz-save run.rrd`` / ``localize2d --viz-save``; the recording read back chunk by chunk
  with Rerun's own reader: every entity, one scan per processed scan on the ``scan`` timeline, the final map.
- Foxglove: a run streaming to a Foxglove WebSocket server while a WebSocket client (the ``websockets`` package,
  speaking the Foxglove protocol) connects, sees the channels advertised, subscribes and receives their messages.
"""

from __future__ import annotations

import asyncio
import json
import re
import struct
import threading
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.carmen import write_carmen
from icpslam.datasets.laserscan import Laser2DLog
from icpslam.sim.laser2d import DiffDriveConfig, laboratory_route, laboratory_world, laser_preset, simulate_run


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> tuple[Laser2DLog, Path]:
    log = simulate_run(
        laboratory_world(), laboratory_route(["S1"]), laser_preset("sick_lms200"), np.random.default_rng(3),
        robot=DiffDriveConfig(scan_rate=5.0),
    )  # fmt: skip
    out = tmp_path_factory.mktemp("vizlab")
    return log, write_carmen(out / "lab.clf", log)


def _chunks(path: Path) -> tuple[Counter[str], dict[str, list[object]]]:
    """Rows per entity of a recording, and the arrow columns of every chunk per entity."""
    from rerun.chunk import RrdReader

    rows: Counter[str] = Counter()
    batches: dict[str, list[object]] = {}
    for chunk in RrdReader(path).stream():
        if chunk.is_empty:
            continue
        rows[chunk.entity_path] += chunk.num_rows
        batches.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return rows, batches


def test_slam2d_viz_save_is_a_rerun_recording_of_the_run(lab: tuple[Laser2DLog, Path], tmp_path: Path) -> None:
    log, clf = lab
    rrd = tmp_path / "run.rrd"
    assert main(["slam2d", str(clf), "-o", str(tmp_path / "run"), "-q", "--viz-save", str(rrd)]) == 0
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    rows, batches = _chunks(rrd)
    n = len(log.scans)
    assert rows["/slam2d/scan"] == n and rows["/slam2d/sensor"] == n  # one per scan, on the scan timeline
    # the trajectory, keyframes, loops and map as they grow (throttled), and their final state at close
    assert rows["/slam2d/trajectory"] >= 2 and rows["/slam2d/keyframes"] >= 2 and rows["/slam2d/map"] >= 2
    last = batches["/slam2d/keyframes"][-1]
    positions = last.column(last.schema.names.index("Points3D:positions")).to_pylist()[-1]  # type: ignore[attr-defined]
    assert len(positions) == metrics["keyframes"]  # every keyframe, at its final front-end pose
    if metrics["loop_closures_accepted"]:
        loops = batches["/slam2d/loops"][-1]
        strips = loops.column(loops.schema.names.index("LineStrips3D:strips")).to_pylist()[-1]  # type: ignore[attr-defined]
        assert len(strips) == metrics["loop_closures_accepted"]


def test_localize2d_viz_save(lab: tuple[Laser2DLog, Path], tmp_path: Path) -> None:
    log, clf = lab
    from icpslam.geometry import se2

    assert main(["map2d", str(clf), "--poses", "truth", "-o", str(tmp_path / "map"), "-q"]) == 0
    rrd = tmp_path / "loc.rrd"
    start = se2.compose_one(log.scans[0].true_pose, np.array([0.2, 0.1, 0.05]))
    init = ",".join(f"{v:.4f}" for v in start)
    args = ["localize2d", str(clf), "--map", str(tmp_path / "map" / "map.yaml"), "--initial", init, "-o",
            str(tmp_path / "loc"), "-q", "--count", "60", "--viz-save", str(rrd)]  # fmt: skip
    assert main(args) == 0
    rows, _ = _chunks(rrd)
    assert rows["/localize2d/scan"] == 60 and rows["/localize2d/map"] >= 1 and rows["/localize2d/trajectory"] >= 2


def test_viz_options_are_checked(
    lab: tuple[Laser2DLog, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    _, clf = lab
    assert main(["slam2d", str(clf), "-o", str(tmp_path / "a"), "-q", "--viz", "vlc"]) == 1
    assert "--viz vlc: expected one of rerun, foxglove" in capsys.readouterr().err
    assert main(["slam2d", str(clf), "-o", str(tmp_path / "b"), "-q", "--viz-save", str(tmp_path / "x.txt")]) == 1
    assert "must end in .rrd" in capsys.readouterr().err
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


# messages the client must receive per channel. The sink sends the map and the trajectory every frame here
# (periods 0): throttled by wall time, an idle machine ran the 150 scans in about 0.25 s and sent the map once, as
# its channel was first advertised, before the client's subscription to it arrived, so the client got none.
NEEDED = {"/slam2d/scan": 10, "/tf": 10, "/slam2d/trajectory": 3, "/slam2d/map": 1}


def test_foxglove_websocket_client_receives_the_channels(lab: tuple[Laser2DLog, Path]) -> None:
    import websockets  # a test dependency (pyproject's test extra): the test must run, not skip

    from icpslam.slam2d.observe import slam2d_observer
    from icpslam.slam2d.pipeline import run_slam2d
    from icpslam.viz.foxglove_sink import FoxgloveSink
    from rosharness import free_port

    log, _ = lab
    part = Laser2DLog(log.scans[:150], log.report, log.odometry)
    sink = FoxgloveSink(port=free_port(), map_period=0.0, track_period=0.0)
    go = threading.Event()
    received: Counter[str] = Counter()
    advertised: dict[int, str] = {}
    log: list[str] = []

    def run() -> None:
        go.wait(30)
        run_slam2d(part, observer=slam2d_observer(sink))

    worker = threading.Thread(target=run)
    worker.start()

    async def client() -> None:
        uri = f"ws://127.0.0.1:{sink.port}"
        async with websockets.connect(uri, subprotocols=["foxglove.sdk.v1"]) as ws:
            subscribed: dict[int, str] = {}
            deadline = asyncio.get_running_loop().time() + 60
            while asyncio.get_running_loop().time() < deadline:
                try:
                    frame = await asyncio.wait_for(ws.recv(), timeout=5)
                except TimeoutError:
                    if not worker.is_alive():
                        break
                    continue
                if isinstance(frame, str):
                    msg = json.loads(frame)
                    chans = [(c["id"], c["topic"]) for c in msg.get("channels", [])]
                    log.append(f"{msg.get('op')} {chans or msg.get('message', '')}")
                    unknown = re.fullmatch(r"Unknown channel ID: (\d+)", str(msg.get("message", "")))
                    if msg.get("op") == "status" and unknown:
                        # foxglove-sdk 0.30 can advertise a channel a moment before it accepts subscriptions to it
                        # (a race in the server): subscribe again, as a viewer would on the next advertise
                        cid = int(unknown.group(1))
                        await asyncio.sleep(0.05)
                        await ws.send(
                            json.dumps({"op": "subscribe", "subscriptions": [{"id": 1000 + cid, "channelId": cid}]})
                        )
                        log.append(f"subscribed again to {cid}")
                    if msg.get("op") == "advertise":
                        for ch in msg["channels"]:
                            advertised[ch["id"]] = ch["topic"]
                        subs = [
                            {"id": 1000 + cid, "channelId": cid} for cid in advertised if 1000 + cid not in subscribed
                        ]
                        for s in subs:
                            subscribed[s["id"]] = advertised[s["channelId"]]
                        if subs:
                            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                            log.append(f"subscribed {subs}")
                        go.set()
                elif frame[0] == 1:  # message data: opcode, subscription id (u32), log time (u64), payload
                    (sub_id,) = struct.unpack_from("<I", frame, 1)
                    received[subscribed[sub_id]] += 1
                    if all(received[t] >= k for t, k in NEEDED.items()):
                        break

    try:
        asyncio.run(client())
    finally:
        go.set()
        worker.join()
        sink.close()
    assert {"/slam2d/scan", "/slam2d/trajectory", "/slam2d/map", "/tf"} <= set(advertised.values())
    assert all(received[t] >= k for t, k in NEEDED.items()), (received, log)


def test_slam3d_viz_save_on_kitti_frames(shared_data: Path, tmp_path: Path) -> None:
    seq = shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05"
    rrd = tmp_path / "kitti.rrd"
    args = ["slam3d", str(seq), "-o", str(tmp_path / "run"), "-q", "--count", "12", "--no-plots", "--viz-save",
            str(rrd)]  # fmt: skip
    assert main(args) == 0
    rows, _ = _chunks(rrd)
    processed = json.loads((tmp_path / "run" / "metrics.json").read_text())["frames_processed"]
    assert processed >= 10 and rows["/slam3d/scan"] == processed and rows["/slam3d/sensor"] == processed
    assert rows["/slam3d/map_points"] >= 2 and rows["/slam3d/keyframes"] >= 1 and rows["/slam3d/trajectory"] >= 2


def test_slam2d_bag_out_replays_the_run(lab: tuple[Laser2DLog, Path], tmp_path: Path) -> None:
    """--bag-out: a ROS 2 mcap bag read back with rosbags: every input scan at its stamp, the TF tree per scan
    (map -> odom from the run's map_odom_tum.txt, odom -> base_link), the final map equal to map.pgm, the path,
    the loop closures."""
    from rosbags.highlevel import AnyReader

    from icpslam.datasets.trajectory import read_trajectory
    from icpslam.mapping.mapfiles import load_ros_map

    log, clf = lab
    bag = tmp_path / "run_bag"
    assert main(["slam2d", str(clf), "-o", str(tmp_path / "run"), "-q", "--bag-out", str(bag)]) == 0
    assert any(bag.glob("*.mcap")) and (bag / "metadata.yaml").is_file()
    counts: Counter[str] = Counter()
    scan_stamps, map_odom, grid, path, markers = [], [], None, None, None
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            stamp = (msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec) if hasattr(msg, "header") else None
            if conn.topic == "/scan":
                assert abs(t * 1e-9 - stamp) < 1e-6  # recorded at the input's stamps
                scan_stamps.append(stamp)
            elif conn.topic == "/tf":
                tr = {x.child_frame_id: x for x in msg.transforms}
                assert set(tr) == {"odom", "base_link"}
                map_odom.append([tr["odom"].transform.translation.x, tr["odom"].transform.translation.y])
            elif conn.topic == "/map":
                grid = msg
            elif conn.topic == "/path":
                path = msg
            elif conn.topic == "/loop_closures":
                markers = msg
    n = len(log.scans)
    assert counts["/scan"] == n and counts["/tf"] == n and counts["/tf_static"] == 1 and counts["/map"] == 1
    assert np.allclose(scan_stamps, [s.stamp for s in log.scans], atol=1e-6)
    mo = read_trajectory(tmp_path / "run" / "map_odom_tum.txt", "tum")
    assert np.abs(np.array(map_odom) - mo.poses[:, :2, 3]).max() < 1e-6
    offline = load_ros_map(tmp_path / "run" / "map.yaml")
    assert grid is not None and (grid.info.height, grid.info.width) == offline.classes.shape
    assert np.array_equal(np.asarray(grid.data, dtype=np.int8).reshape(offline.classes.shape), offline.classes)
    assert path is not None and len(path.poses) == n
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert markers is not None
    lines = [m for m in markers.markers if m.ns == "loop_closures"]
    assert (len(lines[0].points) // 2 if lines else 0) == metrics["loop_closures_accepted"]


def test_slam3d_bag_out_replays_the_run(shared_data: Path, tmp_path: Path) -> None:
    """slam3d --bag-out on real KITTI frames: every processed cloud at its stamp (as many points as the input
    frame), map -> lidar per frame equal to trajectory_tum.txt, the point map equal to map.ply, the path."""
    from rosbags.highlevel import AnyReader

    from icpslam.datasets.lidar import open_lidar
    from icpslam.datasets.pointcloud import read_ply
    from icpslam.datasets.trajectory import read_trajectory

    seq = shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05"
    bag, run = tmp_path / "bag", tmp_path / "run"
    assert main(["slam3d", str(seq), "-o", str(run), "-q", "--count", "6", "--no-plots", "--bag-out", str(bag)]) == 0
    counts: Counter[str] = Counter()
    sizes, stamps, tf, map_points, path = [], [], [], None, None
    with AnyReader([bag]) as reader:
        for conn, t, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
            if conn.topic == "/points":
                sizes.append(msg.width)
                stamps.append(t * 1e-9)
            elif conn.topic == "/tf":
                (x,) = msg.transforms
                assert (x.header.frame_id, x.child_frame_id) == ("map", "lidar")
                tr = x.transform.translation
                tf.append([tr.x, tr.y, tr.z])
            elif conn.topic == "/map_points":
                map_points = msg.width
            elif conn.topic == "/path":
                path = msg
    traj = read_trajectory(run / "trajectory_tum.txt", "tum")
    n = len(traj.stamps)
    assert n == 6 and counts["/points"] == n and counts["/tf"] == n
    frames = open_lidar(seq, count=6)
    assert sizes == [frames[i].points.shape[0] for i in range(n)]
    assert np.allclose(stamps, traj.stamps, atol=1e-6)
    assert np.abs(np.array(tf) - traj.poses[:, :3, 3]).max() < 1e-6
    assert map_points == len(read_ply(run / "map.ply")["x"])
    assert path is not None and len(path.poses) == n


def test_multirobot_mrclam_viz_save(shared_data: Path, tmp_path: Path) -> None:
    """MR.CLAM (real robots, 60 s): each robot's filter path and landmarks, then the merged maps, in the recording."""
    dataset = shared_data / "multirobot" / "mrclam" / "Dataset6"
    rrd = tmp_path / "mrclam.rrd"
    args = ["multirobot", "mrclam", str(dataset), "--out", str(tmp_path / "run"), "--duration", "60", "--particles",
            "10", "--no-plots", "-q", "--viz-save", str(rrd)]  # fmt: skip
    assert main(args) == 0
    rows, _ = _chunks(rrd)
    robots = {e.split("/")[1] for e in rows if e.startswith("/multirobot_robot")}
    assert len(robots) == 5 and all(rows[f"/{r}/scan"] == 0 and rows[f"/{r}/sensor"] > 10 for r in robots)
    assert all(rows[f"/{r}/map_points"] >= 1 for r in robots)
    assert any(e.startswith("/multirobot_merged_") and e.endswith("/map_points") for e in rows)
