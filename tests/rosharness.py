"""A real ROS 1 master for the node tests: started on a free port, torn down after; a player that publishes a bag's
messages at a multiple of real time; subscribers that keep the last message of each output topic.

The ROS packages are Debian's (``make ros``); when rospy cannot be imported the tests skip (fail with
ICPSLAM_REQUIRE_DATA=1, as in CI, which runs ``make ros`` first).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Master:
    """A rosmaster process and the environment that points nodes at it."""

    process: subprocess.Popen[bytes]
    env: dict[str, str]
    log: Path

    def stop(self) -> None:
        self.process.terminate()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


def start_master(home: Path) -> Master:
    port = free_port()
    env = dict(os.environ)
    env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_HOSTNAME="127.0.0.1", ROS_HOME=str(home),
               ROS_LOG_DIR=str(home / "log"), PYTHONUNBUFFERED="1")  # fmt: skip
    env.pop("ROS_IP", None)
    log = home / "rosmaster.log"
    with log.open("wb") as fh:
        proc = subprocess.Popen(["rosmaster", "--core", "-p", str(port)], env=env, stdout=fh, stderr=subprocess.STDOUT)
    import rosgraph

    os.environ.update({k: env[k] for k in ("ROS_MASTER_URI", "ROS_HOSTNAME", "ROS_HOME", "ROS_LOG_DIR")})
    deadline = time.monotonic() + 30
    while True:
        try:
            rosgraph.Master("/probe", master_uri=env["ROS_MASTER_URI"]).getPid()
            break
        except Exception:
            if proc.poll() is not None or time.monotonic() > deadline:
                proc.kill()
                raise RuntimeError(f"rosmaster did not start: {log.read_text()}") from None
            time.sleep(0.1)
    return Master(proc, env, log)


@dataclass
class Node:
    """An ``icpslam ros ...`` node in its own process."""

    process: subprocess.Popen[bytes]
    log: Path
    name: str

    def stop(self) -> str:
        if self.process.poll() is None:
            self.process.send_signal(2)  # SIGINT: rospy shuts down, the command prints its last status
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        return self.log.read_text(errors="replace")


def start_node(master: Master, args: list[str], log: Path, name: str) -> Node:
    cmd = [sys.executable, "-m", "icpslam.cli", "ros", *args, f"__name:={name}"]
    with log.open("wb") as fh:
        proc = subprocess.Popen(cmd, env=master.env, stdout=fh, stderr=subprocess.STDOUT)
    return Node(proc, log, name)


class Latest:
    """Subscribes to a topic and keeps every message (in arrival order)."""

    def __init__(self, rospy: Any, topic: str, cls: Any) -> None:
        self.messages: list[Any] = []
        self.lock = threading.Lock()
        self.sub = rospy.Subscriber(topic, cls, self._cb, queue_size=None)

    def _cb(self, msg: Any) -> None:
        with self.lock:
            self.messages.append(msg)

    def wait(self, predicate: Any = None, timeout: float = 30.0) -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            with self.lock:
                for msg in reversed(self.messages):
                    if predicate is None or predicate(msg):
                        return msg
            time.sleep(0.05)
        raise AssertionError(f"no matching message on {self.sub.name} within {timeout} s")


@dataclass
class Playback:
    published: Counter[str] = field(default_factory=Counter)
    seconds: float = 0.0


def bag_messages(path: Path, topics: set[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, ROS 1 message type, record time ns, raw ROS 1 bytes) of a ROS 1 ``.bag``, in record order."""
    from rosbags.rosbag1 import Reader

    with Reader(path) as reader:
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        for conn, t, raw in reader.messages(connections=conns):
            yield conn.topic, conn.msgtype, t, raw


def ros1_class(msgtype: str) -> Any:
    """The rospy class of ``pkg/msg/Name``."""
    import importlib

    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def play(rospy: Any, bag: Path, rate: float, publishers: dict[str, Any], wait_for: list[str], stop_after: float | None
         = None) -> Playback:  # fmt: skip
    """Publish the bag's messages on their topics at ``rate`` x real time (by record time); ``wait_for``: topics whose
    publishers must have a subscriber first. Returns what was published."""
    msgs = list(bag_messages(bag, set(publishers)))
    deadline = time.monotonic() + 30
    while any(publishers[t].get_num_connections() == 0 for t in wait_for):
        if time.monotonic() > deadline:
            raise AssertionError("the node did not subscribe to " + ", ".join(wait_for))
        time.sleep(0.05)
    time.sleep(0.5)  # let the latched /tf_static reach the node first
    out = Playback()
    t0_bag = msgs[0][2]
    t0 = time.perf_counter()
    for topic, msgtype, t, raw in msgs:
        rel = (t - t0_bag) * 1e-9
        if stop_after is not None and rel > stop_after:
            break
        wait = t0 + rel / rate - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
        msg = ros1_class(msgtype)()
        msg.deserialize(raw)
        publishers[topic].publish(msg)
        out.published[topic] += 1
    out.seconds = time.perf_counter() - t0
    return out


def stamp(msg: Any) -> float:
    return float(msg.header.stamp.secs) + 1e-9 * float(msg.header.stamp.nsecs)


def yaw(q: Any) -> float:
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z)))
