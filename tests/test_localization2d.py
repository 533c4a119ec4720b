"""Localization in a saved map (slam2d/localization.py): convergence, global relocalization, lost, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.cli.options import parse_pose
from icpslam.datasets.laserscan import Laser2DLog
from icpslam.errors import DataNotFoundError
from icpslam.geometry import se2
from icpslam.mapping.grid import OccupancyGridConfig
from icpslam.mapping.map2d import build_map, write_map
from icpslam.sim.laser2d import (
    DiffDriveConfig,
    laboratory_route,
    laboratory_world,
    laser_preset,
    room_world,
    simulate_run,
)
from icpslam.slam2d.localization import MapModel, run_localization


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> tuple[Laser2DLog, Path]:
    """A run through lab S1 and its map built from the true poses, saved as map_server files."""
    rng = np.random.default_rng(11)
    log = simulate_run(
        laboratory_world(),
        laboratory_route(["S1"]),
        laser_preset("sick_lms200"),
        rng,
        robot=DiffDriveConfig(scan_rate=5.0),
    )
    out = tmp_path_factory.mktemp("labmap")
    res = build_map(log, log.true_poses(), OccupancyGridConfig(resolution=0.05))
    write_map(res, out, "map")
    return log, out / "map.yaml"


def _part(log: Laser2DLog, lo: int, hi: int) -> Laser2DLog:
    return Laser2DLog(log.scans[lo:hi], log.report, log.odometry)


def test_converges_from_a_half_metre_ten_degree_error(lab: tuple[Laser2DLog, Path]) -> None:
    log, yaml_path = lab
    model = MapModel.load(yaml_path)
    part = _part(log, 0, 80)
    truth = part.true_poses()
    initial = se2.compose_poses(truth[0], np.array([0.35, 0.35, np.deg2rad(10.0)]))  # 0.49 m, 10 deg off
    res = run_localization(part, model, initial=initial)
    assert res.status[0] == "initialized"
    err = np.hypot(*(res.poses[:, :2] - truth[:, :2]).T)
    head = np.degrees(np.abs(se2.wrap_angle(res.poses[:, 2] - truth[:, 2])))
    assert err.max() < 0.06 and head.max() < 1.0  # within about one 5 cm cell from the first scan on
    assert res.status.count("tracking") == len(part.scans) - 1
    m = res.metrics(truth)
    assert m["position_error_mean_m"] < 0.04


def test_relocalizes_from_an_unknown_start(lab: tuple[Laser2DLog, Path]) -> None:
    log, yaml_path = lab
    model = MapModel.load(yaml_path)
    # a stretch inside lab S1 (benches on both sides: not ambiguous like the corridor)
    truth_all = log.true_poses()
    inside = np.flatnonzero(truth_all[:, 1] < 8.0)
    lo = int(inside[len(inside) // 3])
    part = _part(log, lo, lo + 15)
    res = run_localization(part, model)
    assert res.status[0] == "relocalized", res.log
    truth = part.true_poses()
    err = np.hypot(*(res.poses[:, :2] - truth[:, :2]).T)
    assert err.max() < 0.1
    assert any("global relocalization at" in line for line in res.log)


def test_reports_when_the_match_is_lost(lab: tuple[Laser2DLog, Path]) -> None:
    log, yaml_path = lab
    model = MapModel.load(yaml_path)
    # the same robot, driving in a different building: the lab map cannot explain its scans
    rng = np.random.default_rng(5)
    other = simulate_run(
        room_world(),
        np.array([[1.0, 3.0], [6.5, 3.0]]),
        laser_preset("sick_lms200"),
        rng,
        robot=DiffDriveConfig(scan_rate=5.0),
    )
    start = log.true_poses()[0]
    res = run_localization(_part(other, 0, 40), model, initial=start)
    assert "lost" in res.status
    assert any("match lost" in line for line in res.log)


def test_map_yaml_with_missing_image(tmp_path: Path) -> None:
    y = tmp_path / "map.yaml"
    y.write_text(
        "image: nowhere.pgm\nresolution: 0.05\norigin: [0.0, 0.0, 0.0]\nnegate: 0\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\n"
    )
    with pytest.raises(DataNotFoundError):
        MapModel.load(y)
    out = tmp_path / "out"
    assert main(["localize2d", str(y), "--map", str(y), "--out", str(out), "--quiet"]) == 1
    assert not out.exists()


def test_cli_localizes_a_carmen_log(tmp_path: Path, lab: tuple[Laser2DLog, Path]) -> None:
    from icpslam.datasets.carmen import write_carmen

    log, yaml_path = lab
    clf = write_carmen(tmp_path / "run.clf", _part(log, 0, 40))
    p0 = log.true_poses()[0]
    out = tmp_path / "loc"
    code = main(
        [
            "localize2d",
            str(clf),
            "--map",
            str(yaml_path),
            "--out",
            str(out),
            "--quiet",
            "--initial",
            f"{p0[0] + 0.2},{p0[1] - 0.2},{p0[2] + 0.1}",
        ]
    )
    assert code == 0
    for name in ("trajectory_tum.txt", "status.txt", "metrics.json", "config.yaml", "log.txt"):
        assert (out / name).is_file()
    import json

    m = json.loads((out / "metrics.json").read_text())
    assert m["scans_tracking"] >= 38 and m["position_error_max_m"] < 0.06


def test_parse_pose() -> None:
    from icpslam.errors import InputError

    assert parse_pose("1, 2.5,-0.3") == (1.0, 2.5, -0.3)
    with pytest.raises(InputError):
        parse_pose("1,2")
    with pytest.raises(InputError):
        parse_pose("a,b,c")
