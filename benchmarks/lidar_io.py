"""3D LiDAR I/O benchmark: frames per second for reading, preprocessing and simulating, side by side with peers
(numpy.fromfile, pypcd4, Open3D, rosbags' own deserialization, KISS-ICP's C++ preprocessor, Open3D's ray caster)
in the same run. Writes benchmarks/results/lidar_io.md.

    .venv/bin/python benchmarks/lidar_io.py            # ~2 min on 2 cores
    .venv/bin/python benchmarks/lidar_io.py --quick    # fewer repeats and frames

Reading and preprocessing use KITTI sequence 05 frame 0 (126,956 points) from ../shared/data; the simulator
rows use full-size HDL-64E frames (2083 x 64 = 133,312 rays). Times are medians of wall-clock repeats.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from _machine import cpu_model
from icpslam.data import data_path
from icpslam.datasets.kitti import KittiSequence
from icpslam.datasets.lidar import LidarScan, NoPointTimeWarning
from icpslam.datasets.pointcloud import read_pcd, read_scan_file, write_scan
from icpslam.datasets.rosbag import BagSequence, pointcloud2_fields, write_pointcloud2_bag
from icpslam.geometry import se3
from icpslam.sim.lidar3d import (
    GROUND_LABELS,
    Scenario,
    WorldConfig,
    make_scenario,
    sensor_preset,
)
from icpslam.spatial.deskew import deskew
from icpslam.spatial.normals import estimate_normals
from icpslam.spatial.preprocess import PreprocessConfig, preprocess_scan, segment_ground
from icpslam.spatial.voxel import voxel_downsample

OUT = Path(__file__).parent / "results" / "lidar_io.md"


def machine() -> str:
    cpu = cpu_model()
    return (
        f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, NumPy {np.__version__}, "
        f"{platform.system()} {platform.release()}"
    )


def median_ms(fn: Callable[[], Any], repeat: int) -> float:
    fn()  # warm-up (imports, caches)
    ts = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(ts)


def row(task: str, ours: float, peer_name: str, peer: float | None, note: str = "") -> str:
    if peer is None:
        return f"| {task} | {ours:.1f} | {1e3 / ours:.1f} | {peer_name} | - | - | {note} |"
    return f"| {task} | {ours:.1f} | {1e3 / ours:.1f} | {peer_name} | {peer:.1f} | {ours / peer:.2f} | {note} |"


HEADER = [
    "| task | icpslam ms | icpslam frames/s | peer | peer ms | ratio (ours / peer) | note |",
    "|---|---|---|---|---|---|---|",
]


# ----------------------------------------------------------------------------------------------- reading


def reading(repeat: int, tmp: Path) -> list[str]:
    import open3d as o3d
    import pypcd4

    seq_dir = data_path("lidar3d", "kitti_mini", "sequences", "05")
    kitti = KittiSequence(seq_dir)
    scan = kitti[0]
    rows = list(HEADER)
    f0 = kitti.files[0]
    ours = median_ms(lambda: kitti[0], repeat)
    peer = median_ms(lambda: np.fromfile(f0, dtype=np.float32).reshape(-1, 4), repeat)
    rows.append(row("KITTI .bin frame (KittiSequence[i], with pose)", ours, "numpy.fromfile", peer))
    rng = np.random.default_rng(0)
    timed = LidarScan(
        points=scan.points,
        stamp=1.7e9,
        times=np.sort(rng.uniform(0, 0.1, len(scan))),
        intensity=scan.intensity,
        ring=np.zeros(len(scan), dtype=np.int16),
    )
    for enc in ("binary", "binary_compressed", "ascii"):
        p = write_scan(tmp / f"f_{enc}.pcd", timed, encoding=enc)  # type: ignore[arg-type]
        r = max(3, repeat // 3) if enc == "ascii" else repeat
        ours = median_ms(lambda p=p: read_scan_file(p), r)
        fields_only = median_ms(lambda p=p: read_pcd(p), r)
        peer = median_ms(lambda p=p: pypcd4.PointCloud.from_path(p).numpy(), r)
        rows.append(row(f"PCD {enc}, fields only (read_pcd)", fields_only, "pypcd4 from_path().numpy()", peer))
        rows.append(row(f"PCD {enc} as LidarScan (float64, checks)", ours, "pypcd4 from_path().numpy()", peer))
        peer2 = median_ms(lambda p=p: np.asarray(o3d.io.read_point_cloud(str(p)).points), r)
        rows.append(row(f"PCD {enc} (points only for Open3D)", ours, "Open3D read_point_cloud", peer2))
    p = write_scan(tmp / "f.ply", timed)
    ours = median_ms(lambda: read_scan_file(p), repeat)
    peer = median_ms(lambda: np.asarray(o3d.io.read_point_cloud(str(p)).points), repeat)
    rows.append(row("PLY binary (plyfile underneath)", ours, "Open3D read_point_cloud", peer))
    # Bags: 10 frames with per-point time, ROS 2 sqlite3 and ROS 1.
    frames = [
        LidarScan(points=s.points, stamp=1.7e9 + 0.1 * k, times=np.linspace(0, 0.1, len(s)), intensity=s.intensity)
        for k, s in enumerate(kitti)
    ]
    for version in (2, 1):
        path = tmp / ("b.bag" if version == 1 else "b2")
        write_pointcloud2_bag(path, frames, version=version, time_field="t")  # type: ignore[arg-type]

        def ours_bag(path: Path = path) -> None:
            with BagSequence(path) as bag:
                for _ in bag:
                    pass

        def peer_bag(path: Path = path) -> None:
            from rosbags.highlevel import AnyReader
            from rosbags.typesys import Stores, get_typestore

            with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
                for conn, _, raw in reader.messages():
                    msg: Any = reader.deserialize(raw, conn.msgtype)
                    pointcloud2_fields(msg, "peer")  # the minimal decode, no checks or time conversion

        r = max(3, repeat // 2)
        ours = median_ms(ours_bag, r) / len(frames)
        peer = median_ms(peer_bag, r) / len(frames)
        rows.append(
            row(
                f"ROS {version} bag, per PointCloud2 message",
                ours,
                "rosbags deserialize + field view",
                peer,
                "ours adds time units, NaN check, stamps",
            )
        )
    return rows


# ------------------------------------------------------------------------------------------ preprocessing


def preprocessing(repeat: int, sim_frame: Any) -> tuple[list[str], list[str]]:
    import open3d as o3d
    from kiss_icp.pybind import kiss_icp_pybind
    from kiss_icp.voxelization import voxel_down_sample as kiss_voxel

    scan = KittiSequence(data_path("lidar3d", "kitti_mini", "sequences", "05"), count=1)[0]
    P = scan.points
    rows = list(HEADER)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
    ours = median_ms(lambda: voxel_downsample(P, 0.5), repeat)
    peer = median_ms(lambda: pc.voxel_down_sample(0.5), repeat)
    rows.append(row("voxel 0.5 m, KITTI frame", ours, "Open3D voxel_down_sample", peer, "ours: first point"))
    peer = median_ms(lambda: kiss_voxel(P, 0.5), repeat)
    rows.append(row("voxel 0.5 m, KITTI frame", ours, "KISS-ICP voxel_down_sample", peer))
    rng = np.random.default_rng(0)
    ours = median_ms(lambda: segment_ground(P, "plane", rng=rng), repeat)
    peer = median_ms(lambda: pc.segment_plane(0.2, 3, 100), repeat)
    rows.append(row("ground plane (RANSAC 100 + 2 refits)", ours, "Open3D segment_plane (100 it.)", peer))
    ours_p = median_ms(lambda: segment_ground(P, "patches"), repeat)
    rows.append(row("ground patches (polar grid)", ours_p, "-", None))
    D = voxel_downsample(P, 0.5)
    pd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(D))
    ours = median_ms(lambda: estimate_normals(D, k=10), repeat)
    peer = median_ms(lambda: pd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(10)), repeat)
    rows.append(row(f"normals k=10 on {D.shape[0]} voxels", ours, "Open3D estimate_normals", peer))
    # Deskew: a simulated sweep (true per-point times). KISS-ICP 1.3 takes times normalized to [0, 1] and the
    # motion over one sweep, and moves the points to the end of the sweep (t = 1).
    sc = sim_frame.scan
    t = (sc.times - sc.times.min()) / (sc.times.max() - sc.times.min())
    rel = se3.exp(np.array([1.0, 0.02, 0.0, 0.0, 0.0, 0.02]))  # 10 m/s, 11 deg/s over a 0.1 s sweep
    xi = se3.log(rel)
    Q = sc.points
    pre = kiss_icp_pybind._Preprocessor(500.0, 0.0, True, 1)
    ours = median_ms(lambda: deskew(Q, t, xi, 1.0), repeat)
    peer = median_ms(lambda: np.asarray(pre._preprocess(kiss_icp_pybind._Vector3dVector(Q), t, rel)), repeat)
    a = deskew(Q, t, xi, 1.0)
    b = np.asarray(pre._preprocess(kiss_icp_pybind._Vector3dVector(Q), t, rel))
    agree = float(np.abs(a - b).max()) if a.shape == b.shape else float("nan")
    rows.append(
        row(
            f"deskew {len(Q)} points (to the sweep end)",
            ours,
            "KISS-ICP _Preprocessor (1 thread)",
            peer,
            f"outputs agree to {agree:.1e} m (ours: 2048 time bins)",
        )
    )
    cfg = PreprocessConfig(deskew=False, ground="patches", voxel_size=0.5, normals_k=10)
    res = [preprocess_scan(scan, cfg) for _ in range(max(3, repeat // 2))]
    chain = ["| step | median ms |", "|---|---|"]
    for key in res[0].timing_ms:
        chain.append(f"| {key[:-3]} | {statistics.median(r.timing_ms[key] for r in res):.1f} |")
    return rows, chain


# --------------------------------------------------------------------------------------------- simulator


def open3d_scene(sc: Scenario, geo: Any, reach: float) -> tuple[Any, float]:
    """The world around the sensor as triangle meshes in an Open3D RaycastingScene; returns (scene, build s)."""
    import open3d as o3d

    t0 = time.perf_counter()
    w = sc.world
    o = geo.T_stamp[:3, 3]
    mesh = o3d.geometry.TriangleMesh()
    b = w.boxes
    for j in w.near("box", o[:2], reach):
        m = o3d.geometry.TriangleMesh.create_box(*(2 * b.half[j]))
        m.translate(-b.half[j])
        T = np.eye(4)
        T[:3, :3] = se3.rpy_to_matrix(0.0, 0.0, b.yaw[j])
        T[:3, 3] = b.center[j]
        mesh += m.transform(T)
    c = w.cylinders
    for j in w.near("cyl", o[:2], reach):
        m = o3d.geometry.TriangleMesh.create_cylinder(c.radius[j], c.z1[j] - c.z0[j], resolution=24)
        mesh += m.translate([c.xy[j, 0], c.xy[j, 1], 0.5 * (c.z0[j] + c.z1[j])])
    e = w.ellipsoids
    for j in w.near("ell", o[:2], reach):
        m = o3d.geometry.TriangleMesh.create_sphere(1.0, resolution=12)
        v = np.asarray(m.vertices) * e.semi[j] + e.center[j]
        m.vertices = o3d.utility.Vector3dVector(v)
        mesh += m
    step = 0.5
    g = np.arange(-reach, reach + step, step)
    gx, gy = np.meshgrid(o[0] + g, o[1] + g, indexing="ij")
    gz = w.terrain.height(gx, gy)
    n = g.size
    verts = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    tris = np.vstack([np.column_stack([a, a + n, a + 1]), np.column_stack([a + 1, a + n, a + n + 1])])
    ground = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(tris))
    mesh += ground
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene, time.perf_counter() - t0


def simulating(repeat: int, frames: int) -> tuple[list[str], list[str], Any]:
    import open3d as o3d

    rows = [
        "| world | sensor | rays | points/frame | wall ms/frame | frames/s | CPU ms/frame | geometry | objects | "
        "ground | effects | (ray, primitive) pairs |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    peer_rows = [
        "| world | icpslam cast ms (objects + ground) | Open3D cast_rays ms | ratio | Open3D scene build ms | "
        "rays agreeing within 5 cm |",
        "|---|---|---|---|---|---|",
    ]
    keep = None
    for preset in ("urban", "sparse", "campus"):
        for sensor_name in ("hdl64e", "vlp16", "os1-64"):
            if sensor_name != "hdl64e" and preset != "urban":
                continue
            sensor = sensor_preset(sensor_name)
            sc = make_scenario(WorldConfig(preset=preset, length=2000), sensor, seed=1)  # type: ignore[arg-type]
            sim = sc.simulator()
            ks = np.linspace(10, sim.n_frames - 10, frames).astype(int)
            sim.frame(int(ks[0]))  # warm-up
            times, cpu, parts, npts, pairs = [], [], [], [], []
            for k in ks:
                t0 = time.perf_counter()
                c0 = time.process_time()
                fr = sim.frame(int(k))
                cpu.append(time.process_time() - c0)
                times.append(time.perf_counter() - t0)
                parts.append(fr.timing_ms)
                npts.append(len(fr.scan))
                pairs.append(fr.counts["pairs_tested"])
                if preset == "urban" and sensor_name == "hdl64e" and keep is None:
                    keep = fr
            med = 1e3 * statistics.median(times)

            def part(key: str, parts: list[dict[str, float]] = parts) -> str:
                return f"{statistics.median(p[key] for p in parts):.0f}"

            rows.append(
                f"| {preset} | {sensor_name} | {sensor.rings * sensor.columns} | {int(np.mean(npts))} | {med:.0f} | "
                f"{1e3 / med:.1f} | {1e3 * statistics.median(cpu):.0f} | {part('geometry_ms')} | "
                f"{part('objects_ms')} | {part('ground_ms')} | {part('effects_ms')} | {int(np.median(pairs))} |"
            )
            if sensor_name != "hdl64e":
                continue
            # Peer: the same rays (per-column origins of the moving sensor) against a mesh of the same world.
            k = int(ks[len(ks) // 2])
            geo = sim._geometry(sim.stamp(k))
            scene, build = open3d_scene(sc, geo, sensor.range_max + 10)
            cols = sensor.columns
            origins = geo.origins[np.tile(np.arange(cols), sensor.rings)]
            rays = o3d.core.Tensor(np.hstack([origins, geo.dirs]).astype(np.float32))
            o3d_ms = median_ms(lambda rays=rays, scene=scene: scene.cast_rays(rays), max(3, repeat // 2))
            hit_o3d = scene.cast_rays(rays)["t_hit"].numpy()
            fr = sim.frame(k)
            ours_ms = fr.timing_ms["objects_ms"] + fr.timing_ms["ground_ms"]
            ray_index = (fr.scan.ring.astype(np.intp) * cols) + np.round(  # type: ignore[union-attr]
                fr.scan.times / sensor.period * cols  # type: ignore[operator]
            ).astype(np.intp)
            agree = np.abs(hit_o3d[ray_index] - fr.ranges_true) < 0.05
            peer_rows.append(
                f"| {preset} | {ours_ms:.0f} | {o3d_ms:.0f} | {ours_ms / o3d_ms:.2f} | {1e3 * build:.0f} | "
                f"{100 * agree.mean():.1f} % |"
            )
    return rows, peer_rows, keep


def ground_quality(frame: Any) -> list[str]:
    scan = frame.scan
    truth = np.isin(scan.labels & 0xFFFF, GROUND_LABELS)
    rows = ["| method | precision | recall | ms |", "|---|---|---|---|"]
    for method in ("plane", "patches", "rings"):
        t0 = time.perf_counter()
        g = segment_ground(scan.points, method, ring=scan.ring, rng=np.random.default_rng(0))  # type: ignore[arg-type]
        ms = 1e3 * (time.perf_counter() - t0)
        tp = np.count_nonzero(g & truth)
        rows.append(f"| {method} | {tp / max(g.sum(), 1):.3f} | {tp / truth.sum():.3f} | {ms:.0f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="fewer repeats and simulated frames")
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    repeat = 5 if args.quick else 15
    frames = 4 if args.quick else 12
    warnings.simplefilter("ignore", NoPointTimeWarning)
    load0 = os.getloadavg()
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        read_rows = reading(repeat, Path(tmp))
    sim_rows, peer_rows, urban_frame = simulating(repeat, frames)
    pre_rows, chain_rows = preprocessing(repeat, urban_frame)
    gq = ground_quality(urban_frame)
    load1 = os.getloadavg()
    cmd = "`.venv/bin/python benchmarks/lidar_io.py" + (" --quick`" if args.quick else "`")
    lines = [
        "# 3D LiDAR I/O, preprocessing and simulation",
        "",
        f"Command: {cmd} ({time.perf_counter() - t_start:.0f} s). Machine: {machine()}. "
        f"Load average (1 min) {load0[0]:.2f} at the start, {load1[0]:.2f} at the end (other jobs share the "
        "machine). Medians of wall-clock repeats; frames/s = 1000 / ms.",
        "",
        "## Reading (KITTI 05 frame 0: 126,956 points)",
        "",
        *read_rows,
        "",
        "## Preprocessing",
        "",
        *pre_rows,
        "",
        "`preprocess_scan` (patches ground, 0.5 m voxels, k=10 normals) on the same KITTI frame, per step:",
        "",
        *chain_rows,
        "",
        "Ground split on a simulated urban HDL-64E frame against the simulator's labels:",
        "",
        *gq,
        "",
        "## Simulating (2000 m trajectories, worlds 2 km across, seed 1)",
        "",
        f"Per frame, median over {frames} frames spread along the trajectory; breakdown columns in wall ms. CPU "
        "ms/frame is the process time (one thread: NumPy's element-wise work here does not use more), less "
        "sensitive than wall time to other jobs on the machine.",
        "",
        *sim_rows,
        "",
        "Ray casting side by side with Open3D's RaycastingScene (Embree BVH, float32) on the same rays of one "
        "HDL-64E frame, the world within range tessellated (boxes; cylinders with 24 sides; ellipsoids as "
        "spheres of resolution 12; terrain as a 0.5 m triangle grid). Agreement differs from 100 % by the "
        "tessellation and the foliage porosity (our crowns let a share of rays through; the meshes do not).",
        "",
        *peer_rows,
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
