"""KITTI's raw spinning sweeps: the reader marks them, so that MIM_SLAM's ``deskew: auto`` estimates their point
times from the azimuth, and can correct their vertical angles; simulated KITTI-layout folders and PCD keyframes
are left as they are."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from icpslam.datasets.kitti import (
    KITTI_VERTICAL_OFFSET_DEG,
    KittiSequence,
    correct_vertical_angle,
    read_velodyne_bin,
    write_velodyne_bin,
)
from icpslam.datasets.lidar import LidarScan, open_lidar
from icpslam.datasets.pointcloud import write_scan
from icpslam.datasets.scan_folder import ScanFolder
from icpslam.errors import InputError
from icpslam.runs.slam3d import slam3d
from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset, write_kitti_sequence
from icpslam.slam3d.config import MimSlamConfig
from icpslam.spatial.deskew import azimuth_times
from icpslam.spatial.preprocess import preprocess_scan


def _mim_times(scan: LidarScan, **changes: object) -> np.ndarray | None:
    """The per-point times MIM_SLAM's preprocessing keeps for ``scan``."""
    return preprocess_scan(scan, MimSlamConfig(**changes).preprocess()).times


def test_vertical_correction_is_a_rotation_about_the_horizontal_axis_across_the_azimuth(
    rng: np.random.Generator,
) -> None:
    P = rng.normal(size=(500, 3)) * np.array([20.0, 20.0, 3.0])
    out = correct_vertical_angle(P, 0.205)
    # the same rotation built another way: Rodrigues about p x z (horizontal, perpendicular to the azimuth)
    axis = np.cross(P, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    expected = Rotation.from_rotvec(axis * np.radians(0.205)).apply(P)
    np.testing.assert_allclose(out, expected, atol=1e-12)
    # it raises every point by the angle and keeps its range and azimuth
    elev = np.degrees(np.arctan2(P[:, 2], np.hypot(P[:, 0], P[:, 1])))
    elev_out = np.degrees(np.arctan2(out[:, 2], np.hypot(out[:, 0], out[:, 1])))
    np.testing.assert_allclose(elev_out - elev, 0.205, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), np.linalg.norm(P, axis=1), rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(out[:, 1], out[:, 0]), np.arctan2(P[:, 1], P[:, 0]), atol=1e-12)
    # a point on the vertical axis has no azimuth: it stays; zero angle changes nothing
    np.testing.assert_array_equal(correct_vertical_angle(np.array([[0.0, 0.0, 2.0]]), 0.205), [[0.0, 0.0, 2.0]])
    np.testing.assert_allclose(correct_vertical_angle(P, 0.0), P)
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        correct_vertical_angle(P[:, :2], 0.205)


def _bare_kitti_folder(root: Path, rng: np.random.Generator) -> Path:
    """A KITTI-layout folder as KITTI ships it: .bin scans and times.txt, no sidecars."""
    seq = root / "sequences" / "00"
    for k in range(2):
        write_velodyne_bin(seq / "velodyne" / f"{k:06d}.bin", rng.normal(size=(300, 3)) * 15)
    (seq / "times.txt").write_text("0.0\n0.1\n")
    return seq


def test_a_kitti_folder_is_raw_sweeps_with_azimuth_times(tmp_path: Path, rng: np.random.Generator) -> None:
    seq_dir = _bare_kitti_folder(tmp_path, rng)
    seq = KittiSequence(seq_dir)
    assert seq.raw_sweep and seq.vertical_correction_deg == 0.0
    scan = seq[1]
    assert scan.raw_spinning_sweep and scan.times is None
    raw = read_velodyne_bin(seq_dir / "velodyne" / "000001.bin")[:, :3].astype(float)
    np.testing.assert_array_equal(scan.points, raw)
    # deskew auto: times from the azimuth, centred on the stamp (as deskew='azimuth' gives them)
    times = _mim_times(scan)
    assert times is not None
    azimuth = _mim_times(scan, deskew="azimuth")
    assert azimuth is not None
    np.testing.assert_array_equal(times, azimuth)
    pre = preprocess_scan(scan, MimSlamConfig().preprocess())
    np.testing.assert_allclose(times, azimuth_times(scan.points[pre.index], 0.1) - 0.05)
    assert _mim_times(scan, deskew="off") is None
    # a caller that knows better says so
    plain = KittiSequence(seq_dir, raw_sweep=False)
    assert not plain.raw_sweep and not plain[1].raw_spinning_sweep and _mim_times(plain[1]) is None
    # KITTI's vertical-angle correction, on request
    corrected = KittiSequence(seq_dir, vertical_correction_deg=KITTI_VERTICAL_OFFSET_DEG)[1]
    np.testing.assert_allclose(corrected.points, correct_vertical_angle(raw, KITTI_VERTICAL_OFFSET_DEG))
    assert corrected.raw_spinning_sweep
    with pytest.raises(InputError, match="vertical_correction_deg"):
        KittiSequence(seq_dir, vertical_correction_deg=float("nan"))


@pytest.mark.data
def test_kitti_mini_scans_are_raw_sweeps(shared_data: Path) -> None:
    seq = KittiSequence(shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05")
    scan = seq[0]
    assert seq.raw_sweep and scan.raw_spinning_sweep and scan.times is None
    times = _mim_times(scan)
    assert times is not None and times.min() >= -0.05 and times.max() <= 0.05


def test_a_simulated_kitti_folder_keeps_its_own_times_and_angles(tmp_path: Path) -> None:
    sensor = sensor_preset("hdl64e", columns=300)
    sim = make_scenario(WorldConfig(preset="sparse", length=300, extent=400), sensor, 0).simulator()
    write_kitti_sequence(tmp_path, sim, range(0, 4, 2), sequence="03")
    seq_dir = tmp_path / "sequences" / "03"
    seq = KittiSequence(seq_dir)
    assert not seq.raw_sweep
    scan = seq[1]
    assert not scan.raw_spinning_sweep
    raw = read_velodyne_bin(seq_dir / "velodyne" / "000001.bin")[:, :3].astype(float)
    np.testing.assert_array_equal(scan.points, raw)
    assert scan.times is not None
    pre = preprocess_scan(scan, MimSlamConfig().preprocess())
    assert pre.times is not None
    np.testing.assert_array_equal(pre.times, scan.times[pre.index])  # recorded, not the azimuth estimate


def test_a_pcd_keyframe_folder_is_not_a_raw_sweep(tmp_path: Path, rng: np.random.Generator) -> None:
    # keyframes without per-point times (as the FAST-LIO sequences: already deskewed): nothing is estimated
    for k in range(2):
        write_scan(tmp_path / f"{k:06d}.pcd", LidarScan(points=rng.normal(size=(200, 3)) * 10, stamp=0.5 * k))
    folder = ScanFolder(tmp_path, warn_no_time=False)
    scan = folder[1]
    assert scan.times is None and not scan.raw_spinning_sweep
    assert _mim_times(scan) is None
    assert _mim_times(scan, deskew="azimuth") is not None  # still there when asked for


@pytest.mark.data
def test_the_fastlio_keyframes_are_not_raw_sweeps(shared_data: Path) -> None:
    run = shared_data / "lidar3d" / "fastlio_keyframes" / "HKU_1_bag" / "scans"
    scan = ScanFolder(run, warn_no_time=False)[0]
    assert not scan.raw_spinning_sweep and _mim_times(scan) is None


@pytest.mark.filterwarnings("ignore::icpslam.datasets.lidar.NoPointTimeWarning")
@pytest.mark.parametrize(
    ("raw_sweep_folder", "deskew", "expected"),
    [
        (True, "auto", "times estimated from the azimuth (raw spinning sweeps)"),
        (True, "off", "they are not deskewed"),
        (False, "auto", "they are not deskewed"),
        (False, "azimuth", "times estimated from the azimuth"),
    ],
)
def test_the_run_log_says_what_the_preprocessing_does_with_point_times(
    tmp_path: Path, rng: np.random.Generator, raw_sweep_folder: bool, deskew: str, expected: str
) -> None:
    # The log line and the preprocessing share one rule (estimates_point_times): the line must match the times the
    # front end got.
    if raw_sweep_folder:
        data = _bare_kitti_folder(tmp_path, rng)
    else:
        data = tmp_path / "pcd"
        for k in range(2):
            write_scan(data / f"{k:06d}.pcd", LidarScan(points=rng.normal(size=(300, 3)) * 15, stamp=0.1 * k))
    run = slam3d(data, MimSlamConfig(deskew=deskew), plots=False)
    lines = [line for line in run.log if "per-point time" in line]
    assert len(lines) == 1 and lines[0].endswith(expected), lines
    first = open_lidar(data)[0]
    assert (_mim_times(first, deskew=deskew) is not None) == ("azimuth" in expected)
