"""Preprocessing chain: crops, ground / non-ground split against the simulator's labels, timings, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.lidar import LidarScan
from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se3
from icpslam.sim.lidar3d import GROUND_LABELS, WorldConfig, make_scenario, sensor_preset
from icpslam.spatial.deskew import twist_from_poses
from icpslam.spatial.preprocess import (
    PreprocessConfig,
    crop_box,
    crop_range,
    finite_mask,
    fit_ground_plane,
    preprocess_scan,
    segment_ground,
)


@pytest.fixture(scope="module")
def frames() -> dict[str, tuple[LidarScan, np.ndarray]]:
    out = {}
    for preset in ("urban", "sparse", "campus"):
        sc = make_scenario(WorldConfig(preset=preset, length=500, extent=500), sensor_preset("hdl64e", columns=700), 5)  # type: ignore[arg-type]
        fr = sc.simulator().frame(30)
        assert fr.scan.labels is not None
        out[preset] = (fr.scan, np.isin(fr.scan.labels & 0xFFFF, GROUND_LABELS))
    return out


@pytest.mark.parametrize("method", ["plane", "patches", "rings"])
@pytest.mark.parametrize("preset", ["urban", "sparse", "campus"])
def test_ground_split_against_simulated_labels(
    frames: dict[str, tuple[LidarScan, np.ndarray]], preset: str, method: str
) -> None:
    scan, truth = frames[preset]
    g = segment_ground(scan.points, method, ring=scan.ring, rng=np.random.default_rng(1))  # type: ignore[arg-type]
    tp = np.count_nonzero(g & truth)
    precision = tp / max(np.count_nonzero(g), 1)
    recall = tp / np.count_nonzero(truth)
    # A single plane cannot follow the rolling field of the sparse world: lower recall is expected there.
    min_recall = 0.85 if (method == "plane" and preset == "sparse") else 0.95
    assert precision > 0.9, f"{preset}/{method}: precision {precision:.3f}"
    assert recall > min_recall, f"{preset}/{method}: recall {recall:.3f}"


def test_fit_ground_plane_recovers_a_tilted_plane(rng: np.random.Generator) -> None:
    n_true = np.array([0.1, -0.05, 1.0])
    n_true /= np.linalg.norm(n_true)
    xy = rng.uniform(-30, 30, (3000, 2))
    z = -(n_true[0] * xy[:, 0] + n_true[1] * xy[:, 1] - 1.7) / n_true[2] + rng.normal(0, 0.02, 3000)
    ground = np.column_stack([xy, z])
    clutter = rng.uniform([-30, -30, 0], [30, 30, 8], (1500, 3))
    P = np.vstack([ground, clutter])
    n, d, inl = fit_ground_plane(P, rng)
    assert np.degrees(np.arccos(min(1.0, float(n @ n_true)))) < 0.5
    assert d == pytest.approx(-1.7, abs=0.03)
    assert inl[:3000].mean() > 0.99 and inl[3000:].mean() < 0.1
    with pytest.raises(InputError, match=r"near-horizontal"):
        fit_ground_plane(np.column_stack([np.zeros(50), rng.normal(size=(50, 2))]), rng)  # a vertical wall


def test_crops_and_finite_mask() -> None:
    P = np.array([[0.5, 0, 0], [3, 4, 0], [60, 80, 0], [np.nan, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(finite_mask(P), [True, True, True, False, True])
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(crop_range(P, 1.0, 50.0), [False, True, False, False, True])
    np.testing.assert_array_equal(crop_box(P[:3], [-1, -1, -1], [4, 5, 1]), [True, True, False])
    np.testing.assert_array_equal(crop_box(P[:3], [-1, -1, -1], [4, 5, 1], inside=False), [False, False, True])
    with pytest.raises(InputError):
        crop_range(P, 5.0, 1.0)


def test_preprocess_chain_times_every_step(frames: dict[str, tuple[LidarScan, np.ndarray]]) -> None:
    scan, truth = frames["urban"]
    twist = np.array([8.0, 0, 0, 0, 0, 0.05])
    cfg = PreprocessConfig(voxel_size=0.4, normals_k=8, ground="rings")
    out = preprocess_scan(scan, cfg, twist=twist)
    for step in ("finite_ms", "deskew_ms", "crop_ms", "ground_ms", "voxel_ms", "normals_ms", "total_ms"):
        assert out.timing_ms[step] >= 0.0
    assert out.counts["deskewed"] == 1 and out.counts["input"] == len(scan)
    assert out.counts["downsampled"] == out.points.shape[0] < out.counts["cropped"] <= len(scan)
    r = np.linalg.norm(scan.points[out.index], axis=1)
    assert r.min() >= cfg.min_range and r.max() <= cfg.max_range
    assert out.normals is not None and out.normals.shape == out.points.shape
    # the ground labels survive the downsampling unchanged (each class is downsampled on its own)
    full = preprocess_scan(scan, cfg.replace(voxel_size=0.0, normals_k=0), twist=twist)
    label_of = dict(zip(full.index.tolist(), full.ground.tolist(), strict=True))
    assert all(label_of[i] == g for i, g in zip(out.index.tolist(), out.ground.tolist(), strict=True))
    assert np.mean(full.ground == truth[full.index]) > 0.95
    # no deskewing without a velocity estimate (first frame)
    assert preprocess_scan(scan, cfg).counts["deskewed"] == 0


def test_preprocess_keeps_the_times_of_the_points_it_keeps(frames: dict[str, tuple[LidarScan, np.ndarray]]) -> None:
    """The per-point times come along with the points (MIM_SLAM deskews the kept points itself, several times);
    without recorded times the azimuth gives an estimate; non-finite times are no times."""
    from icpslam.spatial.deskew import azimuth_times

    scan, _ = frames["sparse"]
    assert scan.times is not None
    cfg = PreprocessConfig(deskew=False, ground="none", voxel_size=0.5)
    out = preprocess_scan(scan, cfg)
    assert out.times is not None
    np.testing.assert_array_equal(out.times, scan.times[out.index])
    # ground "none": one point per voxel of the whole cloud, in input order
    np.testing.assert_array_equal(np.diff(out.index) > 0, True)
    assert preprocess_scan(scan, cfg.replace(point_times="none")).times is None
    bare = LidarScan(points=scan.points, stamp=scan.stamp)
    assert preprocess_scan(bare, cfg).times is None
    est = preprocess_scan(bare, cfg.replace(point_times="azimuth", sweep_period=0.2))
    assert est.times is not None
    np.testing.assert_allclose(est.times, azimuth_times(scan.points[est.index], 0.2) - 0.1)
    # recorded times win over the estimate; one non-finite time (on a finite point) makes them unusable
    np.testing.assert_array_equal(preprocess_scan(scan, cfg.replace(point_times="azimuth")).times, out.times)
    bad = scan.times.copy()
    bad[0] = np.nan
    broken = LidarScan(points=scan.points, stamp=scan.stamp, times=bad, source="broken.pcd")
    assert preprocess_scan(broken, cfg).times is None
    assert preprocess_scan(broken, cfg.replace(point_times="azimuth")).times is not None
    with pytest.raises(InputError, match=r"broken.pcd.*no per-point times"):
        preprocess_scan(broken, cfg.replace(deskew=True), twist=np.zeros(6))


def test_preprocess_refuses_to_deskew_without_times(rng: np.random.Generator) -> None:
    scan = LidarScan(points=rng.normal(size=(500, 3)) * 10, stamp=0.0, source="scan_0001.pcd")
    with pytest.raises(InputError, match=r"scan_0001.pcd.*no per-point times"):
        preprocess_scan(scan, PreprocessConfig(), twist=np.zeros(6))
    out = preprocess_scan(scan, PreprocessConfig(deskew=False, ground="none", voxel_size=0.0, min_range=0.0))
    assert out.points.shape[0] == 500 and not out.ground.any()
    with pytest.raises(InputError, match=r"ring"):
        segment_ground(scan.points, "rings")
    with pytest.raises(ConfigError):
        PreprocessConfig.create(ground="magic")


@pytest.mark.data
def test_preprocessed_kitti_frame(shared_data: Path) -> None:
    from icpslam.datasets.kitti import KittiSequence

    seq = KittiSequence(shared_data / "lidar3d" / "kitti_mini" / "sequences" / "05", count=2)
    gt = seq.ground_truth
    assert gt is not None
    twist = twist_from_poses(gt[0], gt[1], float(seq.stamps[1] - seq.stamps[0]))
    scan = seq[1]
    with pytest.raises(InputError, match=r"000001.bin"):
        preprocess_scan(scan, PreprocessConfig(), twist=twist)  # real KITTI: no per-point time
    out = preprocess_scan(scan, PreprocessConfig(deskew=False, ground="patches"))
    # the road under the car: points within 10 m and below the sensor are mostly ground
    near = np.linalg.norm(out.points[:, :2], axis=1) < 10
    assert out.ground[near & (out.points[:, 2] < -1.4)].mean() > 0.9
    assert out.ground.mean() > 0.3
    assert np.degrees(se3.rotation_angle(gt[1][:3, :3])) < 5
