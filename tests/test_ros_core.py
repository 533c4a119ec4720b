"""The ROS nodes' logic without ROS: parameters mirror the configs, scans wait for their odometry, drops are counted."""

from __future__ import annotations

import numpy as np
import pytest

from icpslam.errors import ConfigError
from icpslam.ros.core import PendingScan, RosNodeConfig, ScanSync
from icpslam.ros.params import config_params, configs_from_params
from icpslam.slam2d.pipeline import Slam2DConfig


def test_parameters_mirror_every_config_field_and_read_back() -> None:
    bases = {"node": RosNodeConfig(), "slam2d": Slam2DConfig()}
    params = config_params(bases)
    assert set(params["slam2d"]) == set(Slam2DConfig.model_fields)  # every field, nested configs as dicts
    assert params["slam2d"]["frontend"]["registration"]["method"] == "point_to_line"
    params["slam2d"]["frontend"]["registration"]["method"] = "point_to_point"
    params["node"]["odom_source"] = "tf"
    cfgs = configs_from_params(bases, params)
    assert cfgs["slam2d"].frontend.registration.method == "point_to_point" and cfgs["node"].odom_source == "tf"
    assert (
        cfgs["slam2d"].model_dump()
        == Slam2DConfig().with_overrides({"frontend": {"registration": {"method": "point_to_point"}}}).model_dump()
    )


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"slam2d": {"frontend": {"nonsense": 1}}}, r"~slam2d/frontend/nonsense: no such field of FrontendConfig"),
        ({"slam2d": {"grid": {"resolution": -1}}}, r"under ~slam2d: Slam2DConfig.grid.resolution"),
        ({"slamm": {}}, r"unknown sections"),
    ],
)
def test_bad_parameters_name_the_parameter(params: dict[str, object], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        configs_from_params({"node": RosNodeConfig(), "slam2d": Slam2DConfig()}, params)  # type: ignore[arg-type]


def _pending(stamp: float, seq: int, received: float = 0.0) -> PendingScan:
    return PendingScan(stamp, seq, received, lambda odom: (stamp, None if odom is None else odom.copy()))


def test_scans_wait_for_odometry_covering_their_stamp() -> None:
    sync = ScanSync(RosNodeConfig(odom_wait=1.0))
    sync.add_scan(_pending(10.0, 0))  # before any odometry: waits (the first odometry may be in flight)
    assert sync.ready(now=0.1) == []
    assert sync.ready(now=60.0) == [] and sync.drops.total == 0  # however long: only its stamp can rule it out
    sync.add_odometry(9.9, np.array([0.0, 0.0, 0.0]))
    assert sync.ready(now=0.2) == []  # odometry does not reach 10.0 yet
    sync.add_odometry(10.1, np.array([1.0, 0.0, 0.2]))
    ((_, (stamp, odom)),) = sync.ready(now=0.3)
    assert stamp == 10.0 and np.allclose(odom, [0.5, 0.0, 0.1])  # interpolated at the scan's stamp
    assert sync.drops.total == 0


def test_drops_are_counted_by_reason() -> None:
    sync = ScanSync(RosNodeConfig(odom_wait=1.0, queue_size=2))
    sync.add_odometry(5.0, np.zeros(3))
    sync.add_scan(_pending(4.0, 0))  # before the first odometry sample
    sync.add_scan(_pending(6.0, 3))  # seq 1 and 2 never arrived
    assert sync.drops.counts["lost_in_transport"] == 2
    sync.add_scan(_pending(6.1, 4))
    sync.add_scan(_pending(6.2, 5))  # a queue of 2: the two oldest (4.0, 6.0) go
    assert sync.drops.counts["queue_full"] == 2
    assert sync.ready(now=0.5) == []  # 6.1 and 6.2 wait for odometry
    assert sync.ready(now=5.0) == []  # waited longer than odom_wait
    assert sync.drops.counts["no_odometry_in_time"] == 2 and sync.drops.total == 6
    sync.add_scan(_pending(4.5, 6, received=5.0))  # older than the first odometry sample: dropped at once
    assert sync.ready(now=5.0) == [] and sync.drops.counts["before_first_odometry"] == 1


def test_a_scan_is_dropped_before_the_first_odometry_by_its_stamp_not_by_its_wait() -> None:
    """CI on 191cac4: a node starting on a loaded machine read its first odometry more than odom_wait after the first
    scans and dropped 4 of them; scans wait for the first sample, which decides from the stamps alone."""
    sync = ScanSync(RosNodeConfig(odom_wait=1.0))
    sync.add_scan(_pending(9.0, 0, received=0.0))
    sync.add_scan(_pending(10.0, 1, received=0.0))
    assert sync.ready(now=30.0) == []  # 30 s without odometry: both still wait
    for t in (9.5, 9.9, 10.3):
        sync.add_odometry(t, np.zeros(3))
    ((pending, _),) = sync.ready(now=30.1)
    assert pending.stamp == 10.0 and dict(sync.drops.counts) == {"before_first_odometry": 1}  # 9.0 < 9.5
    sync.add_scan(_pending(11.0, 2, received=31.0))
    assert sync.ready(now=31.0, flush=True) == [] and sync.drops.counts["no_odometry_in_time"] == 1


def test_flush_drops_scans_that_never_saw_odometry() -> None:
    sync = ScanSync(RosNodeConfig(odom_wait=1.0))
    sync.add_scan(_pending(10.0, 0))
    assert sync.ready(now=5.0, flush=True) == [] and dict(sync.drops.counts) == {"before_first_odometry": 1}


def test_a_backlog_is_not_mistaken_for_missing_odometry() -> None:
    """Behind a busy pipeline a scan may have arrived long before its odometry was read (the callback starved of
    CPU): its odom_wait counts from the last scan handed to the pipeline, not from its arrival."""
    sync = ScanSync(RosNodeConfig(odom_wait=1.0))

    def odometry(t0: float, t1: float) -> None:
        for t in np.arange(t0, t1 + 1e-9, 0.05):
            sync.add_odometry(float(t), np.zeros(3))

    odometry(0.0, 0.6)
    for i in range(3):
        sync.add_scan(_pending(0.5 + 0.5 * i, i, received=0.0))  # all three arrived at t = 0
    assert len(sync.ready(now=10.0)) == 1 and sync.drops.total == 0  # 0.5 handed out at t = 10; 1.0 waits
    odometry(0.65, 1.1)
    assert len(sync.ready(now=10.5)) == 1 and sync.drops.total == 0  # 1.0 was not dropped for the backlog
    assert sync.ready(now=12.0) == [] and sync.drops.counts["no_odometry_in_time"] == 1  # 1.5 waited > 1 s
