"""3D LiDAR simulator: geometry of the hits, sensor presets, trajectories, determinism, KITTI-layout output."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.kitti import KittiSequence
from icpslam.errors import ConfigError, InputError
from icpslam.geometry import se3
from icpslam.sim.lidar3d import (
    GROUND_LABELS,
    LABEL_BUILDING,
    LidarSimulator,
    Scenario,
    WorldConfig,
    make_scenario,
    revisit_stats,
    sensor_preset,
    write_kitti_sequence,
)

PRESETS = ("urban", "sparse", "campus")


def small(preset: str, seed: int = 0, **sensor_changes: object) -> Scenario:
    """A few-hundred-metre world and a light sensor so that a frame takes tens of milliseconds."""
    sensor = sensor_preset("hdl64e", columns=600, **sensor_changes)
    return make_scenario(WorldConfig(preset=preset, length=400, extent=500), sensor, seed)  # type: ignore[arg-type]


@pytest.mark.parametrize("preset", PRESETS)
def test_points_lie_on_the_primitives_they_hit(preset: str) -> None:
    sc = small(preset, range_noise_std=0.0, dropout_prob=0.0)
    sim = sc.simulator()
    for k in (0, sim.n_frames // 2):
        fr = sim.frame(k)
        d = sc.world.surface_distance(fr.points_world, fr.hit_id)
        assert np.all(np.isfinite(d))
        assert d.max() < 1e-5, f"{preset} frame {k}: a point is {d.max():.2e} m off its primitive"
        # Without noise the raw points are exact too: same ranges along the sensor-frame rays.
        np.testing.assert_allclose(np.linalg.norm(fr.scan.points, axis=1), fr.ranges_true, atol=1e-9)
        assert np.count_nonzero(fr.hit_id >= 0) > 50  # objects are seen, not only ground
        assert np.count_nonzero(fr.hit_id < 0) > 0.3 * len(fr.scan)


def test_noisy_points_stay_within_the_noise_of_their_surface() -> None:
    sigma = 0.03
    sc = small("urban", range_noise_std=sigma)
    fr = sc.simulator().frame(3)
    assert fr.scan.T_world_lidar is not None
    P = se3.transform_points(fr.scan.T_world_lidar, fr.points_undistorted)  # measured points in the world
    d = sc.world.surface_distance(P, fr.hit_id)
    rms = float(np.sqrt(np.mean(d**2)))
    assert 0.2 * sigma < rms < 1.05 * sigma  # |noise * cos(incidence)|, so at most sigma in RMS
    assert d.max() < 6 * sigma


def test_same_seed_same_world_and_frames() -> None:
    a, b, c = small("campus", seed=7), small("campus", seed=7), small("campus", seed=8)
    for name in ("boxes", "cylinders", "ellipsoids"):
        for fa, fb in zip(vars(getattr(a.world, name)).values(), vars(getattr(b.world, name)).values(), strict=True):
            np.testing.assert_array_equal(fa, fb)
    np.testing.assert_array_equal(a.world.terrain.amp, b.world.terrain.amp)
    assert not np.array_equal(a.world.boxes.center, c.world.boxes.center)
    fa, fb = a.simulator().frame(5), b.simulator().frame(5)
    np.testing.assert_array_equal(fa.scan.points, fb.scan.points)
    assert fa.scan.intensity is not None and fb.scan.intensity is not None
    np.testing.assert_array_equal(fa.scan.intensity, fb.scan.intensity)
    # a frame does not depend on which frames were simulated before it
    sim = a.simulator()
    sim.frame(9)
    np.testing.assert_array_equal(sim.frame(5).scan.points, fa.scan.points)


def test_sensor_presets_match_their_specifications() -> None:
    hdl = sensor_preset("hdl64e")
    el = np.degrees(hdl.elevations())
    assert hdl.rings == 64 and el[0] == pytest.approx(-24.8) and el[-1] == pytest.approx(2.0)
    assert np.all(np.diff(el) > 0)
    assert 125_000 < hdl.rings * hdl.columns < 140_000  # ~130k rays per 10 Hz sweep
    assert np.diff(el)[:31].mean() > np.diff(el)[33:].mean()  # lower block coarser than the upper block
    assert hdl.range_max == 120.0
    vlp = sensor_preset("VLP-16")
    np.testing.assert_allclose(np.degrees(vlp.elevations()), np.arange(-15, 16, 2))
    assert vlp.range_max == 100.0
    os1 = sensor_preset("os1-64")
    assert os1.rings == 64 and np.degrees(os1.elevations()).max() == pytest.approx(22.5)
    D = hdl.directions()
    np.testing.assert_allclose(np.linalg.norm(D, axis=-1), 1.0)
    with pytest.raises(ConfigError, match=r"unknown sensor preset"):
        sensor_preset("hdl32")
    with pytest.raises(ConfigError):
        sensor_preset("vlp16", rings=0)


@pytest.mark.parametrize("stamp_at", ["start", "middle", "end"])
def test_ranges_times_and_returns(stamp_at: str) -> None:
    sc = small("sparse", stamp_at=stamp_at)
    sim = sc.simulator()
    fr = sim.frame(2)
    s = sc.sensor
    r = np.linalg.norm(fr.scan.points, axis=1)
    assert r.min() >= s.range_min - 5 * s.range_noise_std and r.max() <= s.range_max + 5 * s.range_noise_std
    t = fr.scan.times
    assert t is not None
    lo = {"start": 0.0, "middle": -0.05, "end": -0.1 + 0.1 / s.columns}[stamp_at]
    assert t.min() >= lo - 1e-12 and t.max() < lo + 0.1
    assert fr.scan.stamp == pytest.approx(sim.stamp(2))
    assert fr.scan.ring is not None and fr.scan.ring.max() < s.rings
    assert fr.counts["rays"] == s.rings * s.columns
    assert fr.counts["points"] == len(fr.scan) < fr.counts["hits"]  # dropouts and range limits remove some
    assert fr.scan.intensity is not None
    assert 0.0 <= fr.scan.intensity.min() and fr.scan.intensity.max() <= 1.0


def test_sweep_distortion_of_a_moving_vehicle() -> None:
    sc = small("urban", range_noise_std=0.0)
    sim = sc.simulator()
    fr = sim.frame(10)
    speed = float(sc.trajectory.speed_at(np.array([fr.scan.stamp]))[0])
    assert speed > 3.0
    shift = np.linalg.norm(fr.scan.points - fr.points_undistorted, axis=1)
    t = fr.scan.times
    assert t is not None
    late = t > 0.09
    # points fired at the end of the sweep are displaced by about speed x 0.1 s, the first ones not at all
    assert np.median(shift[late]) == pytest.approx(speed * 0.095, rel=0.25)
    assert shift[t == 0].max() < 1e-9


@pytest.mark.parametrize("preset", PRESETS)
def test_trajectory_revisits_places(preset: str) -> None:
    sc = make_scenario(WorldConfig(preset=preset, length=1200, laps=2, extent=600), sensor_preset("vlp16"), 1)  # type: ignore[arg-type]
    tr = sc.trajectory
    assert tr.length == pytest.approx(1200, rel=0.02)
    ts = np.arange(0, tr.duration, 0.5)
    T = tr.poses_at(ts)
    # every pose is a rotation with the sensor above the terrain
    np.testing.assert_allclose(
        np.einsum("nij,nkj->nik", T[:, :3, :3], T[:, :3, :3]), np.tile(np.eye(3), (ts.size, 1, 1)), atol=1e-9
    )
    h = sc.world.terrain.height(T[:, 0, 3], T[:, 1, 3])
    assert np.all(T[:, 2, 3] - h > 0.5 * sc.sensor.mount_height)
    assert revisit_stats(T[:, :3, 3], ts, radius=sc.config.lap_offset + 1.0, min_gap=30.0) > 0.3 * ts.size
    # the speed never exceeds the cruise speed
    assert tr.speed_at(ts).max() <= (sc.config.speed or 8.0) + 1e-6


def test_default_world_is_km_scale_with_every_primitive_type() -> None:
    for preset in PRESETS:
        sc = make_scenario(WorldConfig(preset=preset, length=600), sensor_preset("vlp16"), 0)  # type: ignore[arg-type]
        xmin, xmax, ymin, ymax = sc.world.bounds
        assert xmax - xmin >= 2000 and ymax - ymin >= 2000
        assert all(v > 0 for v in sc.world.counts().values()), (preset, sc.world.counts())
    assert np.any(sc.world.boxes.label == LABEL_BUILDING)


def test_labels_follow_the_hit_primitive() -> None:
    sc = small("urban")
    fr = sc.simulator().frame(4)
    assert fr.scan.labels is not None
    sem = fr.scan.labels & 0xFFFF
    inst = fr.scan.labels >> 16
    ground = fr.hit_id < 0
    assert np.all(np.isin(sem[ground], GROUND_LABELS)) and np.all(inst[ground] == 0)
    assert not np.any(np.isin(sem[~ground], GROUND_LABELS))
    np.testing.assert_array_equal(inst[~ground], (fr.hit_id[~ground] + 1) % 65536)
    nb = len(sc.world.boxes)
    b = (fr.hit_id >= 0) & (fr.hit_id < nb)
    np.testing.assert_array_equal(sem[b], sc.world.boxes.label[fr.hit_id[b]])


def test_kitti_layout_round_trip(tmp_path: Path) -> None:
    sc = small("sparse")
    sim = sc.simulator()
    stats = write_kitti_sequence(tmp_path, sim, range(2, 8, 2), sequence="07")
    assert stats["frames"] == 3
    seq = KittiSequence(tmp_path / "sequences" / "07")
    assert len(seq) == 3 and seq.has_point_times
    gt = sim.ground_truth(range(2, 8, 2))
    expected = se3.inverse(gt[0]) @ gt  # KITTI's world is the first written frame
    assert seq.ground_truth is not None
    np.testing.assert_allclose(seq.ground_truth, expected, atol=1e-7)
    np.testing.assert_allclose(seq.stamps, [sim.stamp(k) for k in (2, 4, 6)], atol=1e-6)
    fr = sim.frame(4)
    got = seq[1]
    np.testing.assert_allclose(got.points, fr.scan.points, atol=1e-4)  # float32 on disk
    assert got.times is not None and fr.scan.times is not None
    np.testing.assert_allclose(got.times, fr.scan.times, atol=1e-8)
    assert got.ring is not None and got.labels is not None and fr.scan.labels is not None
    np.testing.assert_array_equal(got.labels, fr.scan.labels)
    assert (tmp_path / "poses" / "07.txt").read_text() == (tmp_path / "sequences" / "07" / "poses.txt").read_text()


def test_cli_sim_lidar3d(tmp_path: Path) -> None:
    from icpslam.cli.main import main

    out = tmp_path / "run"
    rc = main(["sim", "lidar3d", "--preset", "urban", "--length", "150", "--extent", "300", "--sensor", "vlp16",
               "--frames", "3", "--no-plots", "--out", str(out)])  # fmt: skip
    assert rc == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] == 3 and metrics["points_per_frame_mean"] > 1000
    for name in ("config.yaml", "log.txt", "sequences/00/calib.txt", "sequences/00/times.txt",
                 "sequences/00/poses.txt", "sequences/00/velodyne/000002.bin"):  # fmt: skip
        assert (out / name).is_file(), name
    assert main(["sim", "lidar3d", "--preset", "forest", "--out", str(tmp_path / "bad")]) == 1


def test_bad_simulation_requests() -> None:
    with pytest.raises(ConfigError):
        WorldConfig.create(preset="forest")
    with pytest.raises(ConfigError):
        WorldConfig.create(length=-5)
    sim = small("sparse").simulator()
    with pytest.raises(InputError, match=r"outside"):
        sim.frame(sim.n_frames + 10)


class _BruteForce(LidarSimulator):
    """Every primitive in range against every ray: no angular windows."""

    def _windows(self, geo, cxy, r_xy, zb, zt):  # type: ignore[no-untyped-def]
        n = cxy.shape[0]
        s = self.sensor
        z = np.zeros(n, np.intp)
        return z, np.full(n, s.rings, np.intp), z, np.full(n, s.columns, np.intp)


@pytest.mark.parametrize("preset", PRESETS)
def test_ray_windows_miss_nothing(preset: str) -> None:
    """The windowed ray casting finds exactly the hits of the brute-force casting, on a moving, turning vehicle."""
    sensor = sensor_preset("vlp16", columns=180, range_noise_std=0.0, dropout_prob=0.0)
    sc = make_scenario(WorldConfig(preset=preset, length=400, extent=500, speed=10.0), sensor, 3)  # type: ignore[arg-type]
    e = sc.world.ellipsoids
    world = dataclasses.replace(sc.world, ellipsoids=dataclasses.replace(e, porosity=np.zeros(len(e))))
    fast = LidarSimulator(world, sc.trajectory, sensor, np.random.default_rng(0))
    slow = _BruteForce(world, sc.trajectory, sensor, np.random.default_rng(0))
    for k in (5, 70):
        a, b = fast.frame(k), slow.frame(k)
        assert a.counts["pairs_tested"] < b.counts["pairs_tested"] / 5
        np.testing.assert_array_equal(a.hit_id, b.hit_id)
        np.testing.assert_allclose(a.ranges_true, b.ranges_true, rtol=0, atol=1e-12)
