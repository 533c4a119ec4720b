"""3D LiDAR readers and writers: KITTI sequences, PCD / PLY / NPY / BIN files, scan folders, trajectories."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from icpslam.datasets.kitti import (
    KittiSequence,
    poses_in_lidar_frame,
    read_calib,
    read_kitti_poses,
    read_velodyne_bin,
    write_velodyne_bin,
)
from icpslam.datasets.lidar import FrameRange, LidarScan, open_lidar, point_times_seconds
from icpslam.datasets.pointcloud import (
    read_npy,
    read_pcd,
    read_ply,
    read_scan_file,
    write_map,
    write_npy,
    write_pcd,
    write_ply,
    write_scan,
)
from icpslam.datasets.registry import reader_for
from icpslam.datasets.scan_folder import ScanFolder
from icpslam.datasets.trajectory import (
    Trajectory,
    read_kitti_trajectory,
    read_trajectory,
    read_tum_trajectory,
    write_kitti_trajectory,
    write_trajectory,
    write_tum_trajectory,
)
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.geometry import se3

SEQUENCES = ("01", "03", "05")


def _kitti_dir(shared_data: Path, seq: str) -> Path:
    return shared_data / "lidar3d" / "kitti_mini" / "sequences" / seq


def _random_poses(rng: np.random.Generator, n: int) -> np.ndarray:
    xi = rng.normal(size=(n, 6)) * np.array([5, 5, 1, 0.5, 0.5, 2.0])
    return se3.exp(xi)


def _scan(rng: np.random.Generator, n: int = 500, stamp: float = 1.7e9 + 0.25) -> LidarScan:
    return LidarScan(
        points=rng.normal(size=(n, 3)) * 20,
        stamp=stamp,
        times=np.sort(rng.uniform(0, 0.1, n)),
        intensity=rng.uniform(0, 1, n),
        ring=rng.integers(0, 64, n).astype(np.int16),
    )


# ------------------------------------------------------------------------------------------------- KITTI


@pytest.mark.data
@pytest.mark.parametrize("seq", SEQUENCES)
def test_kitti_mini_counts_and_ground_truth_in_lidar_frame(shared_data: Path, seq: str) -> None:
    d = _kitti_dir(shared_data, seq)
    kitti = open_lidar(d)
    assert isinstance(kitti, KittiSequence)
    assert len(kitti) == 10  # the README: the first 10 frames of each sequence
    assert list(kitti.frame_ids) == list(range(10))
    files = sorted((d / "velodyne").glob("*.bin"))
    for scan, f in zip(kitti, files, strict=True):
        assert len(scan) == f.stat().st_size // 16  # x y z r float32 per point
        assert 110_000 < len(scan) < 135_000  # "about 120k points each"
        assert scan.times is None  # real KITTI scans carry no per-point time
        assert scan.intensity is not None and 0.0 <= scan.intensity.min() and scan.intensity.max() <= 1.0
    gt = kitti.ground_truth
    assert gt is not None
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-6)
    rel = se3.inverse(gt[:-1]) @ gt[1:]
    step = np.linalg.norm(rel[:, :3, 3], axis=1)
    # In the LiDAR frame (x forward) consecutive-frame motion is forward, 0.5-1.3 m at 10 Hz.
    assert np.all((step > 0.5) & (step < 1.3))
    assert np.all(rel[:, 0, 3] > 0.97 * step)
    # ... and turning happens about the LiDAR's z axis (yaw), not about cam0's y axis.
    w = se3.so3_log(rel[:, :3, :3])
    assert np.all(np.degrees(np.linalg.norm(w, axis=1)) < 5.0)
    turning = np.linalg.norm(w, axis=1) > np.radians(1.0)  # sequence 01 turns ~2.6 deg per frame
    assert np.all(np.abs(w[turning, 2]) > 0.9 * np.linalg.norm(w[turning], axis=1))
    stamps = np.loadtxt(d / "times.txt")[:10]
    np.testing.assert_allclose(kitti.stamps, stamps)


@pytest.mark.data
def test_kitti_ground_truth_matches_the_seed_functions(shared_data: Path) -> None:
    d = _kitti_dir(shared_data, "05")
    Tr = read_calib(d / "calib.txt")["Tr"]
    P = read_kitti_poses(d / "poses_gt_kitti.txt")
    expected = poses_in_lidar_frame(P, Tr)
    k = KittiSequence(d, start=2, count=3, stride=3)
    assert list(k.frame_ids) == [2, 5, 8]
    assert k.ground_truth is not None
    np.testing.assert_allclose(k.ground_truth, expected[[2, 5, 8]])
    scan = k[1]
    assert scan.index == 5
    np.testing.assert_allclose(scan.points, read_velodyne_bin(d / "velodyne" / "000005.bin")[:, :3], rtol=1e-7)
    assert scan.T_world_lidar is not None
    np.testing.assert_allclose(scan.T_world_lidar, expected[5])
    with pytest.raises(IndexError):
        k[3]


@pytest.mark.data
def test_kitti_dataset_root_layout_and_pose_lookup(shared_data: Path, tmp_path: Path) -> None:
    src = _kitti_dir(shared_data, "03")
    seq = tmp_path / "dataset" / "sequences" / "03"
    (seq / "velodyne").mkdir(parents=True)
    for f in sorted((src / "velodyne").glob("*.bin"))[:3]:
        (seq / "velodyne" / f.name).symlink_to(f)
    shutil.copy(src / "calib.txt", seq / "calib.txt")
    (tmp_path / "dataset" / "poses").mkdir()
    shutil.copy(src / "poses_gt_kitti.txt", tmp_path / "dataset" / "poses" / "03.txt")
    k = open_lidar(tmp_path / "dataset", reader="kitti", sequence="03")
    assert isinstance(k, KittiSequence)
    assert len(k) == 3 and k.pose_file == tmp_path / "dataset" / "poses" / "03.txt"
    assert k.stamp_source.startswith("assumed")  # no times.txt here
    np.testing.assert_allclose(k.stamps, [0.0, 0.1, 0.2])
    ref = KittiSequence(src, count=3)
    assert ref.ground_truth is not None and k.ground_truth is not None
    np.testing.assert_allclose(k.ground_truth, ref.ground_truth)
    # poses=False: no ground truth at all
    assert KittiSequence(seq, poses=False).ground_truth is None


def _fake_kitti(tmp_path: Path, rng: np.random.Generator, n_frames: int = 3, n_poses: int | None = None) -> Path:
    seq = tmp_path / "sequences" / "00"
    for k in range(n_frames):
        write_velodyne_bin(seq / "velodyne" / f"{k:06d}.bin", rng.normal(size=(100, 3)), rng.uniform(0, 1, 100))
    Tr = se3.exp([0.1, -0.05, -0.3, 0.01, -0.02, 0.03])
    from icpslam.datasets.kitti import write_calib

    write_calib(seq / "calib.txt", Tr)
    (seq / "times.txt").write_text("".join(f"{0.1 * k:.6f}\n" for k in range(n_frames)))
    write_kitti_trajectory(seq / "poses.txt", _random_poses(rng, n_poses if n_poses is not None else n_frames))
    return seq


def test_kitti_bad_bin_size_names_the_file(tmp_path: Path, rng: np.random.Generator) -> None:
    seq = _fake_kitti(tmp_path, rng)
    bad = seq / "velodyne" / "000001.bin"
    bad.write_bytes(bad.read_bytes()[:-4])  # 1596 bytes: not a multiple of 16
    k = KittiSequence(seq)
    k[0]
    with pytest.raises(DataFormatError, match=r"000001.bin.*multiple of 16"):
        k[1]
    with pytest.raises(DataFormatError, match=r"multiple of 16"):
        read_velodyne_bin(bad)


def test_kitti_pose_file_too_short(tmp_path: Path, rng: np.random.Generator) -> None:
    seq = _fake_kitti(tmp_path, rng, n_frames=3, n_poses=2)
    with pytest.raises(DataFormatError, match=r"poses.txt.*2 poses.*000002.bin"):
        KittiSequence(seq)
    assert len(KittiSequence(seq, count=2)) == 2  # frames 0-1 are covered


def test_kitti_nan_points_counted_or_raised(tmp_path: Path, rng: np.random.Generator) -> None:
    seq = _fake_kitti(tmp_path, rng)
    P = rng.normal(size=(50, 4)).astype(np.float32)
    P[[3, 17, 40], 1] = np.nan
    P[22, 0] = np.inf
    (seq / "velodyne" / "000000.bin").write_bytes(P.tobytes())
    scan = KittiSequence(seq)[0]
    assert scan.skipped_nonfinite == 4 and len(scan) == 46
    assert np.all(np.isfinite(scan.points))
    with pytest.raises(DataFormatError, match=r"000000.bin.*4 of 50 points are NaN"):
        KittiSequence(seq, nan_policy="raise")[0]


def test_kitti_missing_folder_and_frame_range_errors(tmp_path: Path) -> None:
    with pytest.raises(DataNotFoundError):
        KittiSequence(tmp_path / "nowhere")
    with pytest.raises(InputError):
        FrameRange(stride=0)
    with pytest.raises(InputError):
        FrameRange(start=-1)
    assert list(FrameRange(1, 3, 2).select(20)) == [1, 3, 5]
    assert list(FrameRange(5).select(3)) == []


# ---------------------------------------------------------------------------------------------------- PCD


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_round_trip(tmp_path: Path, rng: np.random.Generator, encoding: str) -> None:
    scan = _scan(rng)
    path = write_scan(tmp_path / f"s_{encoding}.pcd", scan, encoding=encoding)  # type: ignore[arg-type]
    back = read_scan_file(path, stamp=scan.stamp)
    np.testing.assert_allclose(back.points, scan.points, atol=1e-5 * 60)  # float32
    assert back.times is not None and back.intensity is not None and back.ring is not None
    np.testing.assert_allclose(back.times, scan.times, atol=1e-8)
    np.testing.assert_allclose(back.intensity, scan.intensity, atol=1e-6)
    np.testing.assert_array_equal(back.ring, scan.ring)
    assert path.read_bytes().count(f"DATA {encoding}\n".encode()) == 1


@pytest.mark.parametrize("encoding", ["ascii", "binary", "binary_compressed"])
def test_pcd_reads_pypcd4_files_and_pypcd4_reads_ours(tmp_path: Path, rng: np.random.Generator, encoding: str) -> None:
    pypcd4 = pytest.importorskip("pypcd4")
    pts = rng.normal(size=(300, 4)).astype(np.float32)
    pc = pypcd4.PointCloud.from_xyzi_points(pts)
    pc.save(tmp_path / "peer.pcd", encoding=pypcd4.Encoding(encoding))
    f = read_pcd(tmp_path / "peer.pcd")
    np.testing.assert_allclose(np.column_stack([f["x"], f["y"], f["z"], f["intensity"]]), pts, atol=1e-6)
    write_pcd(tmp_path / "ours.pcd", {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], "intensity": pts[:, 3]},
              encoding=encoding)  # type: ignore[arg-type]  # fmt: skip
    peer = pypcd4.PointCloud.from_path(tmp_path / "ours.pcd").numpy(("x", "y", "z", "intensity"))
    np.testing.assert_allclose(peer, pts, atol=1e-6)


def test_pcd_count_and_padding_fields(tmp_path: Path) -> None:
    header = (
        "VERSION 0.7\nFIELDS x y z _ normal\nSIZE 4 4 4 1 4\nTYPE F F F U F\nCOUNT 1 1 1 4 3\n"
        "WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n"
    )
    (tmp_path / "c.pcd").write_text(header + "1 2 3 0 0 0 0 0.1 0.2 0.3\n4 5 6 9 9 9 9 0.4 0.5 0.6\n")
    f = read_pcd(tmp_path / "c.pcd")
    assert sorted(f) == ["normal", "x", "y", "z"]
    np.testing.assert_allclose(f["normal"], [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], atol=1e-7)
    np.testing.assert_allclose(f["z"], [3, 6])


def _pcd_bytes(n_header: int, body: bytes, encoding: str, width: int | None = None) -> bytes:
    w = n_header if width is None else width
    head = (
        f"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n_header}\nDATA {encoding}\n"
    )
    return head.encode() + body


def test_pcd_header_lying_about_point_count(tmp_path: Path, rng: np.random.Generator) -> None:
    P = rng.normal(size=(10, 3)).astype(np.float32)
    p = tmp_path / "lie_binary.pcd"
    p.write_bytes(_pcd_bytes(12, P.tobytes(), "binary"))
    with pytest.raises(DataFormatError, match=r"lie_binary.pcd.*12 points.*120 bytes"):
        read_pcd(p)
    p = tmp_path / "lie_more.pcd"
    p.write_bytes(_pcd_bytes(8, P.tobytes(), "binary"))
    with pytest.raises(DataFormatError, match=r"8 points.*more bytes follow"):
        read_pcd(p)
    p = tmp_path / "lie_ascii.pcd"
    p.write_bytes(_pcd_bytes(12, "".join(f"{a} {b} {c}\n" for a, b, c in P).encode(), "ascii"))
    with pytest.raises(DataFormatError, match=r"lie_ascii.pcd.*12 points.*10 lines"):
        read_pcd(p)
    p = tmp_path / "lie_wh.pcd"
    p.write_bytes(_pcd_bytes(10, P.tobytes(), "binary", width=9))
    with pytest.raises(DataFormatError, match=r"POINTS 10 but WIDTH x HEIGHT = 9 x 1"):
        read_pcd(p)
    # binary_compressed: a valid file whose header is then edited to claim more points
    good = tmp_path / "good.pcd"
    write_pcd(good, {"x": P[:, 0], "y": P[:, 1], "z": P[:, 2]}, encoding="binary_compressed")
    text = good.read_bytes().replace(b"WIDTH 10", b"WIDTH 11").replace(b"POINTS 10", b"POINTS 11")
    p = tmp_path / "lie_compressed.pcd"
    p.write_bytes(text)
    with pytest.raises(DataFormatError, match=r"lie_compressed.pcd.*11 points.*unpacks to 120 bytes"):
        read_pcd(p)
    p = tmp_path / "truncated_header.pcd"
    p.write_bytes(b"VERSION 0.7\nFIELDS x y z\n")
    with pytest.raises(DataFormatError, match=r"DATA line"):
        read_pcd(p)


def test_pcd_nan_points_counted(tmp_path: Path, rng: np.random.Generator) -> None:
    P = rng.normal(size=(20, 3))
    P[5] = np.nan
    write_pcd(tmp_path / "n.pcd", {"x": P[:, 0], "y": P[:, 1], "z": P[:, 2]})
    scan = read_scan_file(tmp_path / "n.pcd")
    assert scan.skipped_nonfinite == 1 and len(scan) == 19
    with pytest.raises(DataFormatError, match=r"n.pcd.*1 of 20 points are NaN"):
        read_scan_file(tmp_path / "n.pcd", nan_policy="raise")


# ------------------------------------------------------------------------------------------ PLY, NPY, BIN


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path: Path, rng: np.random.Generator, binary: bool) -> None:
    scan = _scan(rng)
    write_scan(tmp_path / "s.ply", scan, encoding="binary" if binary else "ascii")
    back = read_scan_file(tmp_path / "s.ply", stamp=scan.stamp)
    np.testing.assert_allclose(back.points, scan.points, atol=1e-4)
    assert back.times is not None
    np.testing.assert_allclose(back.times, scan.times, atol=1e-8)
    assert (tmp_path / "s.ply").read_bytes().startswith(b"ply\nformat " + (b"binary" if binary else b"ascii"))


def test_ply_without_vertex_element_and_garbage(tmp_path: Path) -> None:
    (tmp_path / "faces.ply").write_text(
        "ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int v\nend_header\n3 0 1 2\n"
    )
    with pytest.raises(DataFormatError, match=r"faces.ply.*no 'vertex' element"):
        read_ply(tmp_path / "faces.ply")
    good = tmp_path / "good.ply"
    write_ply(good, {"x": np.arange(10.0), "y": np.zeros(10), "z": np.ones(10)})
    lying = tmp_path / "lying.ply"
    lying.write_bytes(good.read_bytes().replace(b"element vertex 10", b"element vertex 12"))
    with pytest.raises(DataFormatError, match=r"lying.ply"):
        read_ply(lying)
    (tmp_path / "junk.ply").write_bytes(b"not a ply file at all")
    with pytest.raises(DataFormatError, match=r"junk.ply"):
        read_ply(tmp_path / "junk.ply")


def test_npy_and_bin_scans(tmp_path: Path, rng: np.random.Generator) -> None:
    A = rng.normal(size=(40, 5))
    A[:, 4] = np.linspace(0, 0.1, 40)
    np.save(tmp_path / "plain.npy", A)
    s = read_scan_file(tmp_path / "plain.npy", stamp=5.0)
    np.testing.assert_allclose(s.points, A[:, :3])
    assert s.times is not None
    np.testing.assert_allclose(s.times, A[:, 4])
    write_npy(tmp_path / "struct.npy", {"x": A[:, 0], "y": A[:, 1], "z": A[:, 2], "reflectance": A[:, 3]})
    f = read_npy(tmp_path / "struct.npy")
    assert set(f) == {"x", "y", "z", "reflectance"}
    np.save(tmp_path / "bad.npy", np.zeros((4, 2)))
    with pytest.raises(DataFormatError, match=r"bad.npy"):
        read_npy(tmp_path / "bad.npy")
    write_velodyne_bin(tmp_path / "k.bin", A[:, :3], A[:, 3])
    k = read_scan_file(tmp_path / "k.bin")
    np.testing.assert_allclose(k.points, A[:, :3], atol=1e-5)
    with pytest.raises(DataNotFoundError):
        read_scan_file(tmp_path / "missing.pcd")


def test_map_writers(tmp_path: Path, rng: np.random.Generator) -> None:
    P = rng.normal(size=(200, 3)) * 100
    Nn = rng.normal(size=(200, 3))
    Nn /= np.linalg.norm(Nn, axis=1, keepdims=True)
    for name in ("map.ply", "map.pcd"):
        write_map(tmp_path / name, P, intensity=np.arange(200) / 200, normals=Nn)
        f = read_ply(tmp_path / name) if name.endswith("ply") else read_pcd(tmp_path / name)
        np.testing.assert_allclose(np.column_stack([f["x"], f["y"], f["z"]]), P, atol=1e-4)
        np.testing.assert_allclose(np.column_stack([f["normal_x"], f["normal_y"], f["normal_z"]]), Nn, atol=1e-6)
    # atomic: no temporary files left behind
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.pcd", "map.ply"]


# ------------------------------------------------------------------------------------------ per-point time


def test_point_time_units_and_bases() -> None:
    rel_s = np.linspace(0, 0.1, 50)
    np.testing.assert_allclose(point_times_seconds("time", rel_s.astype(np.float32), 10.0), rel_s, atol=1e-8)
    ns = (rel_s * 1e9).astype(np.uint32)
    np.testing.assert_allclose(point_times_seconds("t", ns, 10.0), rel_s, atol=1e-9)
    us = rel_s * 1e6  # float microseconds
    np.testing.assert_allclose(point_times_seconds("time", us, 10.0), rel_s, atol=1e-9)
    stamp = 1.7e9 + 0.5
    np.testing.assert_allclose(point_times_seconds("timestamp", stamp + rel_s, stamp), rel_s, atol=1e-6)
    abs_ns = (np.int64(round(stamp * 1e9)) + (rel_s * 1e9).astype(np.int64)).astype(np.uint64)
    np.testing.assert_allclose(point_times_seconds("timestamp", abs_ns, stamp), rel_s, atol=1e-9)
    with pytest.warns(UserWarning, match=r"constant"):
        assert point_times_seconds("t", np.zeros(10, np.uint32), 1.0) is None


# ------------------------------------------------------------------------------------------- scan folders


def test_scan_folder_with_tum_poses(tmp_path: Path, rng: np.random.Generator) -> None:
    poses = _random_poses(rng, 6)
    stamps = 100.0 + 0.1 * np.arange(6)
    for k in range(6):
        write_scan(tmp_path / f"scan_{k}.pcd", _scan(rng, 50, stamp=stamps[k]), encoding="binary_compressed")
    (tmp_path / "notes.txt").write_text("ignored")
    write_tum_trajectory(tmp_path / "poses_tum.txt", poses, stamps)
    seq = open_lidar(tmp_path, start=1, stride=2)
    assert isinstance(seq, ScanFolder)
    assert [f.name for f in seq.files] == ["scan_1.pcd", "scan_3.pcd", "scan_5.pcd"]
    np.testing.assert_allclose(seq.stamps, stamps[[1, 3, 5]])
    assert seq.ground_truth is not None
    np.testing.assert_allclose(seq.ground_truth, poses[[1, 3, 5]], atol=1e-9)
    s = seq[2]
    assert s.index == 5 and s.times is not None
    assert s.T_world_lidar is not None
    np.testing.assert_allclose(s.T_world_lidar, poses[5], atol=1e-9)


def test_scan_folder_natural_order_and_bad_pose_count(tmp_path: Path, rng: np.random.Generator) -> None:
    for k in (1, 2, 10):
        np.save(tmp_path / f"{k}.npy", rng.normal(size=(5, 3)))
    seq = ScanFolder(tmp_path, warn_no_time=False)
    assert [f.stem for f in seq.files] == ["1", "2", "10"]
    np.testing.assert_allclose(seq.stamps, [0.0, 0.1, 0.2])
    write_kitti_trajectory(tmp_path / "poses.txt", _random_poses(rng, 2))
    with pytest.raises(DataFormatError, match=r"poses.txt.*2 poses for 3 scans"):
        ScanFolder(tmp_path)
    with pytest.raises(DataNotFoundError):
        ScanFolder(tmp_path / "empty_or_missing")


def test_reader_dispatch(tmp_path: Path, rng: np.random.Generator) -> None:
    kitti = _fake_kitti(tmp_path / "k", rng)
    folder = tmp_path / "f"
    folder.mkdir()
    np.save(folder / "a.npy", rng.normal(size=(5, 3)))
    assert reader_for(kitti, kind="lidar3d").name == "kitti"
    assert reader_for(kitti / "velodyne", kind="lidar3d").name == "kitti"
    assert reader_for(folder, kind="lidar3d").name == "scan_folder"
    assert reader_for(tmp_path / "x.bag", kind="lidar3d").name == "rosbag"
    assert reader_for(folder / "a.npy", kind="pointcloud").name == "cloud_file"
    with pytest.raises(DataFormatError, match=r"no reader"):
        reader_for(tmp_path / "x.xyz", kind="lidar3d")


# ------------------------------------------------------------------------------------------- trajectories


def test_trajectory_round_trips_and_evo(tmp_path: Path, rng: np.random.Generator) -> None:
    T = _random_poses(rng, 25)
    t = 1.6e9 + np.cumsum(rng.uniform(0.05, 0.15, 25))
    write_kitti_trajectory(tmp_path / "a.txt", T)
    write_tum_trajectory(tmp_path / "b.txt", T, t)
    ka = read_kitti_trajectory(tmp_path / "a.txt")
    tb = read_tum_trajectory(tmp_path / "b.txt")
    np.testing.assert_allclose(ka.poses, T, atol=1e-8)
    np.testing.assert_allclose(tb.poses, T, atol=1e-8)
    assert tb.stamps is not None
    np.testing.assert_allclose(tb.stamps, t, atol=1e-6)
    assert read_trajectory(tmp_path / "a.txt").stamps is None
    assert read_trajectory(tmp_path / "b.txt").stamps is not None
    write_trajectory(tmp_path / "c.kitti", Trajectory(T, t))
    assert len((tmp_path / "c.kitti").read_text().split("\n")[0].split()) == 12
    assert Trajectory(T).path_length() == pytest.approx(np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1).sum())
    fi = pytest.importorskip("evo.tools.file_interface")
    ek = fi.read_kitti_poses_file(str(tmp_path / "a.txt"))
    np.testing.assert_allclose(np.asarray(ek.poses_se3), T, atol=1e-8)
    et = fi.read_tum_trajectory_file(str(tmp_path / "b.txt"))
    np.testing.assert_allclose(np.asarray(et.poses_se3), T, atol=1e-8)
    np.testing.assert_allclose(et.timestamps, t, atol=1e-6)


def test_trajectory_bad_files(tmp_path: Path) -> None:
    (tmp_path / "short.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0\n")
    with pytest.raises(DataFormatError, match=r"short.txt:2: expected 12 numbers"):
        read_kitti_trajectory(tmp_path / "short.txt")
    (tmp_path / "nan.txt").write_text("0.0 1 2 3 0 0 0 1\n0.1 nan 2 3 0 0 0 1\n")
    with pytest.raises(DataFormatError, match=r"nan.txt:2"):
        read_tum_trajectory(tmp_path / "nan.txt")
    (tmp_path / "zeroq.txt").write_text("0.0 1 2 3 0 0 0 0\n")
    with pytest.raises(DataFormatError, match=r"zero quaternion"):
        read_tum_trajectory(tmp_path / "zeroq.txt")
    (tmp_path / "five.txt").write_text("1 2 3 4 5\n")
    with pytest.raises(DataFormatError, match=r"neither KITTI"):
        read_trajectory(tmp_path / "five.txt")
    with pytest.raises(DataNotFoundError):
        read_trajectory(tmp_path / "absent.txt")
    with pytest.raises(InputError):
        write_tum_trajectory(tmp_path / "x.txt", np.tile(np.eye(4), (3, 1, 1)), [0.0, 1.0])
