"""Fuzz suite, readers (issue 19): every reader is fed corrupted copies of a real sample from ../shared/data, or of
a file icpslam wrote, and must either read it or raise an ``IcpSlamError`` whose one line names the file.

Corruptions (deterministic: hypothesis with ``derandomize=True`` and a fixed example budget): truncated, flipped,
deleted and spliced bytes, binary garbage, an empty file, a folder or an unreadable file in its place, and for
text formats one field replaced by NaN / inf / huge / negative / non-numbers, dropped or duplicated, a line
dropped or duplicated. A second table of targeted corruptions (a count that disagrees with the data, a negative
field of view, a non-rigid transform, ...) must be *rejected*, not read: those were the silent acceptances.

Unreadable files: the tests may run as root, whom permission bits do not stop, so a file is made unreadable for
root by replacing it with a link to ``/proc/sys/vm/drop_caches`` (mode 0200: not even root may read it); where
that does not raise, the case is skipped with the reason.
"""

from __future__ import annotations

import bz2
import json
import os
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fuzzing import BYTE_MUTATIONS, TALLY, TEXT_MUTATIONS, mutate_text_fields
from icpslam.errors import IcpSlamError

EXAMPLES = int(os.environ.get("ICPSLAM_FUZZ_EXAMPLES", "30"))
"""Corrupted copies per reader (hypothesis examples); CI keeps the default, a deeper local run raises it."""

UNREADABLE_TARGET = Path("/proc/sys/vm/drop_caches")


# ------------------------------------------------------------------------------------------------ the samples


def _head_lines(text: str, n: int) -> str:
    return "".join(text.splitlines(keepends=True)[:n])


def _sim_log() -> Any:
    from icpslam.sim import laser2d as sim2d

    laser = sim2d.laser_preset("rplidar_a1")
    route = np.array([[1.0, 3.0], [3.0, 3.0]])
    return sim2d.simulate_run(sim2d.as_world(sim2d.room_world()), route, laser, np.random.default_rng(0))


@pytest.fixture(scope="module")
def samples(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """One sample per reader: real data (excerpts of ../shared/data) and files icpslam writes."""
    from conftest import require_shared_data
    from icpslam.datasets.carmen import write_carmen
    from icpslam.datasets.kitti import read_velodyne_bin, write_velodyne_bin
    from icpslam.datasets.lidar import LidarScan
    from icpslam.datasets.pointcloud import read_pcd, write_npy, write_pcd, write_ply
    from icpslam.datasets.rosbag import write_pointcloud2_bag
    from icpslam.datasets.rosbag2d import write_rosbag
    from icpslam.datasets.trajectory import read_kitti_trajectory, write_tum_trajectory
    from icpslam.mapping.grid import OccupancyGrid, OccupancyGridConfig
    from icpslam.mapping.mapfiles import save_npz, save_ros_map

    root = require_shared_data()
    d = tmp_path_factory.mktemp("samples")
    out: dict[str, Path] = {}

    def put(name: str, content: str | bytes) -> Path:
        p = d / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(content.encode() if isinstance(content, str) else content)
        return p

    # 2D laser: the Intel log (FLASER, ODOM), and a simulated log written by icpslam (ROBOTLASER1, TRUEPOS,
    # PARAM) in CARMEN, a ROS 1 bag and a ROS 2 bag.
    intel = bz2.decompress((root / "laser2d/intel/intel.clf.bz2").read_bytes()).decode()
    out["carmen"] = put("intel.clf", _head_lines(intel, 120))
    out["carmen.bz2"] = put("intel_bz2.clf.bz2", bz2.compress(out["carmen"].read_bytes()))
    log = _sim_log()
    out["carmen (written)"] = write_carmen(d / "sim.clf", log)
    out["rosbag2d ros1"] = write_rosbag(d / "sim.bag", log, storage="ros1")
    out["rosbag2d sqlite3"] = write_rosbag(d / "sim_bag", log, storage="sqlite3") / next(
        p.name for p in (d / "sim_bag").iterdir() if p.suffix == ".db3"
    )
    out["relations"] = put("intel.relations", _head_lines((root / "laser2d/intel/intel.relations").read_text(), 40))
    laz = bz2.decompress((root / "laser2d/laserazos/pairs_xy0.1_th5_seed1.jsonl.bz2").read_bytes()).decode()
    head, *pairs = laz.splitlines()
    header = json.loads(head)
    header["n_pairs"] = 3
    out["laserazos pairs"] = put("pairs.jsonl", "\n".join([json.dumps(header), *pairs[:3]]) + "\n")

    # Trajectories: KITTI ground truth (real), the same as TUM (written), an x y theta table (real).
    kitti_gt = _head_lines((root / "lidar3d/kitti_gt_poses/05.txt").read_text(), 30)
    out["trajectory kitti"] = put("gt_kitti.txt", kitti_gt)
    T = read_kitti_trajectory(out["trajectory kitti"]).poses
    out["trajectory tum"] = write_tum_trajectory(d / "gt_tum.txt", T, np.arange(len(T)) * 0.1)
    xyt = _head_lines((root / "posegraph/manhattan/olson3500_nodes_groundtruth.dat").read_text(), 50)
    out["poses2d"] = put("nodes.dat", xyt)

    # Pose graphs: g2o 2D (ring), 3D (the first garage vertices and the edges among them), TORO, iSAM.
    out["g2o 2D"] = put("ring.g2o", (root / "posegraph/ring/ring.g2o").read_text())
    garage = (root / "posegraph/garage/parking-garage.g2o").read_text().splitlines()
    keep = [ln for ln in garage if ln.startswith("VERTEX") and int(ln.split()[1]) < 60]
    keep += [ln for ln in garage if ln.startswith("EDGE") and max(int(ln.split()[1]), int(ln.split()[2])) < 60]
    out["g2o 3D"] = put("garage.g2o", "\n".join(keep) + "\n")
    out["toro"] = put("csail.graph", (root / "posegraph/csail/csail.toro.graph").read_text())
    isam = (root / "posegraph/sphere2500/sphere2500_groundtruth_edges_isam.txt").read_text().splitlines()
    out["isam"] = put("sphere.isam", "\n".join(ln for ln in isam if max(map(int, ln.split()[1:3])) < 80) + "\n")

    # 3D LiDAR: a KITTI sequence of two frames (real), PCD keyframes (real), the other cloud formats (written).
    seq = d / "kitti" / "05"
    (seq / "velodyne").mkdir(parents=True)
    k05 = root / "lidar3d/kitti_mini/sequences/05"
    for name in ("calib.txt",):
        shutil.copy(k05 / name, seq / name)
    (seq / "times.txt").write_text(_head_lines((k05 / "times.txt").read_text(), 2))
    (seq / "poses_gt_kitti.txt").write_text(_head_lines((k05 / "poses_gt_kitti.txt").read_text(), 2))
    for k in range(2):  # every 16th point keeps the sample small and the reads fast
        pts = read_velodyne_bin(k05 / "velodyne" / f"{k:06d}.bin")[::16]
        (seq / "velodyne" / f"{k:06d}.bin").write_bytes(np.ascontiguousarray(pts).tobytes())
    out["kitti sequence"] = seq
    pcd = root / "lidar3d/fastlio_keyframes/HKU_1_bag/scans/000000.pcd"
    out["pcd binary"] = put("scan.pcd", pcd.read_bytes())
    fields = {k: np.asarray(v)[::4] for k, v in read_pcd(pcd).items()}
    out["pcd ascii"] = write_pcd(d / "ascii.pcd", fields, "ascii")
    out["pcd binary_compressed"] = write_pcd(d / "lzf.pcd", fields, "binary_compressed")
    out["ply"] = write_ply(d / "scan.ply", fields)
    out["npy"] = write_npy(d / "scan.npy", fields)
    xyz = np.column_stack([fields["x"], fields["y"], fields["z"]])
    out["bin"] = write_velodyne_bin(d / "scan.bin", xyz, fields.get("intensity"))
    out["points text"] = put("points.txt", "\n".join(f"{x:.4f} {y:.4f} {z:.4f}" for x, y, z in xyz[:200]) + "\n")
    folder = d / "scans"
    folder.mkdir()
    for k, name in enumerate(("000000.pcd", "000001.pcd")):
        shutil.copy(root / "lidar3d/fastlio_keyframes/HKU_1_bag/scans" / name, folder / f"{k:06d}.pcd")
    out["scan folder"] = folder
    scans = [LidarScan(points=xyz.astype(float) + k, stamp=100.0 + 0.1 * k, index=k) for k in range(2)]
    out["rosbag pointcloud2 ros1"] = write_pointcloud2_bag(d / "cloud.bag", scans, version=1, time_field=None)

    # Landmarks: MR.CLAM robot 1 (excerpts of every file it reads), Bailey's world (.mat and CSV).
    mr = d / "mrclam"
    mr.mkdir()
    src = root / "multirobot/mrclam/Dataset6"
    for name in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        shutil.copy(src / name, mr / name)
    for name in ("Robot1_Odometry.dat", "Robot1_Measurement.dat", "Robot1_Groundtruth.dat"):
        (mr / name).write_text(_head_lines((src / name).read_text(), 1500))
    out["mrclam"] = mr
    out["bailey mat"] = put("example_webmap.mat", (root / "multirobot/bailey_webmap/example_webmap.mat").read_bytes())
    for suffix in ("lm", "wp"):
        out[f"bailey csv {suffix}"] = put(
            f"webmap_{suffix}.csv", (root / f"multirobot/bailey_webmap/example_webmap_{suffix}.csv").read_text()
        )

    # Maps written by icpslam: map_server YAML + PGM, the grid .npz; a config.yaml as a run writes it.
    grid = OccupancyGrid(OccupancyGridConfig())
    grid.integrate_beams(np.zeros(2), np.array([[2.0, 0.0], [0.0, 2.0], [-1.5, -1.5]]), np.ones(3, bool))
    yaml_path, pgm_path = save_ros_map(grid, d / "map.yaml")
    out["map yaml"], out["map pgm"] = yaml_path, pgm_path
    out["grid npz"] = save_npz(grid, d / "map.npz")
    from icpslam.slam2d.pipeline import Slam2DConfig

    out["config yaml"] = put("config.yaml", Slam2DConfig().to_yaml())
    return out


# ---------------------------------------------------------------------------------------------- the readers


def _read_kitti(p: Path) -> None:
    from icpslam.datasets.kitti import KittiSequence

    seq = KittiSequence(p if p.is_dir() else p.parent if p.parent.name != "velodyne" else p.parent.parent)
    for k in range(len(seq)):
        seq[k]


def _read_folder(p: Path) -> None:
    from icpslam.datasets.scan_folder import ScanFolder

    seq = ScanFolder(p if p.is_dir() else p.parent)
    for k in range(len(seq)):
        seq[k]


def _read_bag3d(p: Path) -> None:
    from icpslam.datasets.rosbag import read_bag

    with read_bag(p) as seq:
        for _ in seq:
            pass


def _read_mrclam(p: Path) -> None:
    from icpslam.datasets.mrclam import mrclam_log, read_mrclam

    ds = read_mrclam(p if p.is_dir() else p.parent, robots=[1])
    mrclam_log(ds, 1)


def _read_bag2d(p: Path) -> None:
    from icpslam.datasets.rosbag2d import read_rosbag

    read_rosbag(p.parent if p.suffix in (".db3", ".mcap") else p)


def _reader(module: str, func: str, **kw: Any) -> Callable[[Path], Any]:
    def read(p: Path) -> Any:
        mod = __import__(module, fromlist=[func])
        return getattr(mod, func)(p, **kw)

    return read


@dataclass(frozen=True)
class ReaderCase:
    name: str
    sample: str
    """Key of the sample in the ``samples`` fixture."""
    read: Callable[[Path], Any]
    text: bool = False
    """A line-oriented text format: also corrupted field by field."""
    target: str = ""
    """For a folder sample, the file inside it that is corrupted."""
    optional: bool = False
    """The file may be missing (the reader falls back: no times.txt, no ground truth, one scan fewer)."""


READERS = [
    ReaderCase("carmen", "carmen", _reader("icpslam.datasets.carmen", "read_carmen"), text=True),
    ReaderCase("carmen .bz2", "carmen.bz2", _reader("icpslam.datasets.carmen", "read_carmen")),
    ReaderCase("carmen (written)", "carmen (written)", _reader("icpslam.datasets.carmen", "read_carmen"), text=True),
    ReaderCase("rosbag2d ros1", "rosbag2d ros1", _read_bag2d),
    ReaderCase("rosbag2d sqlite3", "rosbag2d sqlite3", _read_bag2d),
    ReaderCase("relations", "relations", _reader("icpslam.datasets.relations", "read_relations"), text=True),
    ReaderCase("laserazos pairs", "laserazos pairs", _reader("icpslam.datasets.laserazos", "read_laserazos_pairs")),
    ReaderCase(
        "trajectory kitti", "trajectory kitti", _reader("icpslam.datasets.trajectory", "read_trajectory"), text=True
    ),
    ReaderCase("trajectory tum", "trajectory tum", _reader("icpslam.runs.slam3d", "load_prior"), text=True),
    ReaderCase("poses2d", "poses2d", _reader("icpslam.datasets.poses2d", "read_poses2d"), text=True),
    ReaderCase("g2o 2D", "g2o 2D", _reader("icpslam.posegraph.io", "read_graph"), text=True),
    ReaderCase("g2o 3D", "g2o 3D", _reader("icpslam.posegraph.io", "read_graph"), text=True),
    ReaderCase("toro", "toro", _reader("icpslam.posegraph.io", "read_graph"), text=True),
    ReaderCase("isam", "isam", _reader("icpslam.posegraph.io", "read_graph", format="isam"), text=True),
    ReaderCase("pose table", "poses2d", _reader("icpslam.posegraph.io", "read_poses"), text=True),
    ReaderCase("kitti calib.txt", "kitti sequence", _read_kitti, text=True, target="calib.txt"),
    ReaderCase("kitti times.txt", "kitti sequence", _read_kitti, text=True, target="times.txt", optional=True),
    ReaderCase("kitti poses", "kitti sequence", _read_kitti, text=True, target="poses_gt_kitti.txt", optional=True),
    ReaderCase("kitti .bin", "kitti sequence", _read_kitti, target="velodyne/000001.bin", optional=True),
    ReaderCase("pcd binary", "pcd binary", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")),
    ReaderCase("pcd ascii", "pcd ascii", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")),
    ReaderCase(
        "pcd binary_compressed", "pcd binary_compressed", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")
    ),
    ReaderCase("ply", "ply", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")),
    ReaderCase("npy", "npy", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")),
    ReaderCase("bin", "bin", _reader("icpslam.datasets.pointcloud", "read_cloud_fields")),
    ReaderCase("points text", "points text", _reader("icpslam.datasets.pointcloud", "read_points"), text=True),
    ReaderCase("scan folder", "scan folder", _read_folder, target="000001.pcd", optional=True),
    ReaderCase("rosbag pointcloud2", "rosbag pointcloud2 ros1", _read_bag3d),
    ReaderCase("mrclam barcodes", "mrclam", _read_mrclam, text=True, target="Barcodes.dat"),
    ReaderCase("mrclam landmarks", "mrclam", _read_mrclam, text=True, target="Landmark_Groundtruth.dat"),
    ReaderCase("mrclam odometry", "mrclam", _read_mrclam, text=True, target="Robot1_Odometry.dat"),
    ReaderCase("mrclam measurements", "mrclam", _read_mrclam, text=True, target="Robot1_Measurement.dat"),
    ReaderCase("mrclam ground truth", "mrclam", _read_mrclam, text=True, target="Robot1_Groundtruth.dat"),
    ReaderCase("bailey mat", "bailey mat", _reader("icpslam.datasets.bailey", "read_landmark_world")),
    ReaderCase("bailey csv", "bailey csv lm", _reader("icpslam.datasets.bailey", "read_landmark_world"), text=True),
    ReaderCase("map yaml", "map yaml", _reader("icpslam.mapping.mapfiles", "load_ros_map"), text=True),
    ReaderCase("map pgm", "map pgm", _reader("icpslam.datasets.mapfiles", "read_image")),
    ReaderCase("grid npz", "grid npz", _reader("icpslam.mapping.mapfiles", "load_npz")),
    ReaderCase(
        "config yaml",
        "config yaml",
        lambda p: __import__("icpslam.slam2d.pipeline", fromlist=["x"]).Slam2DConfig.from_file(p),
        text=True,
    ),
]


# ---------------------------------------------------------------------------------------------- the contract


def _copy_sample(case: ReaderCase, samples: dict[str, Path], where: Path) -> tuple[Path, Path]:
    """A private copy of the case's sample in ``where``: (what the reader opens, the file to corrupt)."""
    src = samples[case.sample]
    where.mkdir(parents=True, exist_ok=True)
    if src.is_dir():
        dst = where / src.name
        shutil.copytree(src, dst)
        return dst, dst / case.target
    if src.parent.name.endswith("_bag") or src.parent.name == "sim_bag":  # a ROS 2 bag: its folder comes along
        dst_dir = where / src.parent.name
        shutil.copytree(src.parent, dst_dir)
        return dst_dir / src.name, dst_dir / src.name
    dst = where / src.name
    shutil.copy(src, dst)
    return dst, dst


def judge(case: ReaderCase, path: Path, corrupted: Path, kind: str, expect_error: bool = False) -> None:
    """Read ``path`` and hold the outcome to the contract; count it in the session's tally."""
    command = f"read {case.name}"
    try:
        case.read(path)
    except IcpSlamError as exc:
        msg = str(exc)
        names = {str(corrupted), corrupted.name, str(path), path.name, corrupted.parent.name}
        failure = None
        if "\n" in msg:
            failure = f"message of {len(msg.splitlines())} lines: {msg!r}"
        elif not any(n and n in msg for n in names):
            failure = f"message names no file: {msg!r}"
        TALLY.add(command, kind, failure, [msg] if failure is None else ())
        assert failure is None, f"{case.name} / {kind}: {failure}"
        return
    except Exception as exc:  # what the suite is here to find: an error that is not the package's own
        TALLY.add(command, kind, f"{type(exc).__name__}: {exc}")
        raise AssertionError(f"{case.name} / {kind}: {type(exc).__name__}: {exc}") from exc
    failure = "silently accepted" if expect_error else None
    TALLY.add(command, kind, failure)
    assert failure is None, f"{case.name} / {kind}: read without an error"


KINDS = [*BYTE_MUTATIONS, *TEXT_MUTATIONS]


@pytest.mark.parametrize("case", READERS, ids=[c.name for c in READERS])
def test_corrupted_samples_read_or_fail_cleanly(case: ReaderCase, samples: dict[str, Path]) -> None:
    kinds = KINDS if case.text else list(BYTE_MUTATIONS)

    @settings(max_examples=EXAMPLES, derandomize=True, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
    @given(kind=st.sampled_from(kinds), seed=st.integers(0, 2**32 - 1))
    def run(kind: str, seed: int) -> None:
        rng = np.random.default_rng(seed)
        with tempfile.TemporaryDirectory() as tmp:
            path, target = _copy_sample(case, samples, Path(tmp))
            data = target.read_bytes()
            if kind in BYTE_MUTATIONS:
                new = BYTE_MUTATIONS[kind](data, rng)
            else:
                new = mutate_text_fields(data.decode("utf-8", "replace"), rng, kind).encode()
            target.write_bytes(new)
            judge(case, path, target, kind)

    run()


@pytest.mark.parametrize("case", READERS, ids=[c.name for c in READERS])
def test_missing_folder_and_unreadable_files(case: ReaderCase, samples: dict[str, Path], tmp_path: Path) -> None:
    path, target = _copy_sample(case, samples, tmp_path / "missing")
    target.unlink()
    judge(case, path, target, "missing file", expect_error=not case.optional)
    path, target = _copy_sample(case, samples, tmp_path / "folder")
    target.unlink()
    target.mkdir()
    judge(case, path, target, "folder in place of a file", expect_error=case.name != "scan folder")
    path, target = _copy_sample(case, samples, tmp_path / "unreadable")
    target.unlink()
    if os.geteuid() == 0:
        try:
            UNREADABLE_TARGET.read_bytes()
        except PermissionError:
            target.symlink_to(UNREADABLE_TARGET)
        else:
            pytest.skip(f"no file here that root cannot read ({UNREADABLE_TARGET} is readable)")
    else:
        target.write_bytes(samples[case.sample].read_bytes() if samples[case.sample].is_file() else b"x")
        target.chmod(0)
    judge(case, path, target, "unreadable file", expect_error=True)


# ------------------------------------------------------------------------------------- targeted corruptions
# What a random corruption seldom produces, and what used to be read without a word (issue 19's "silently
# accepted" row): each must be rejected with a one-line error naming the file.


def _edit_line(text: str, pick: Callable[[str], bool], edit: Callable[[list[str]], list[str]]) -> str:
    """``text`` with the first line for which ``pick`` holds rewritten by ``edit`` (on its fields)."""
    lines = text.splitlines()
    k = next(i for i, ln in enumerate(lines) if pick(ln))
    lines[k] = " ".join(edit(lines[k].split()))
    return "\n".join(lines) + "\n"


def _set(index: int, value: str) -> Callable[[list[str]], list[str]]:
    def edit(t: list[str]) -> list[str]:
        t[index] = value
        return t

    return edit


def _flaser(edit: Callable[[list[str]], list[str]]) -> Callable[[str], str]:
    return lambda text: _edit_line(text, lambda ln: ln.startswith("FLASER"), edit)


def _flaser_field(offset_after_ranges: int, value: str) -> Callable[[str], str]:
    return _flaser(lambda t: _set(2 + int(t[1]) + offset_after_ranges, value)(t))


def _data_line(edit: Callable[[list[str]], list[str]], skip: int = 0) -> Callable[[str], str]:
    """Edit the ``skip``-th line that is not blank or a comment."""

    def apply(text: str) -> str:
        seen = -1

        def pick(ln: str) -> bool:
            nonlocal seen
            if ln.strip() and not ln.lstrip().startswith("#"):
                seen += 1
            return seen == skip and bool(ln.strip()) and not ln.lstrip().startswith("#")

        return _edit_line(text, pick, edit)

    return apply


def _swap_time(row: int) -> Callable[[str], str]:
    """Move data row ``row`` 100 s back in time (its first field)."""
    return _data_line(lambda t: _set(0, f"{float(t[0]) - 100:.3f}")(t), skip=row)


def _scale_tr(factor: float) -> Callable[[str], str]:
    def edit(t: list[str]) -> list[str]:
        v = np.array(t[1:], dtype=float).reshape(3, 4)
        v[:, :3] *= factor
        return [t[0], *(f"{x:.12e}" for x in v.reshape(-1))]

    return lambda text: _edit_line(text, lambda ln: ln.startswith("Tr"), edit)


def _rows(text: str) -> list[list[str]]:
    """The fields of the data lines (not blank, not comments)."""
    return [ln.split() for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]


def _yaml_set(key: str, value: str) -> Callable[[str], str]:
    return lambda text: "\n".join(f"{key}: {value}" if ln.startswith(f"{key}:") else ln for ln in text.splitlines())


TARGETED: list[tuple[str, str, str, Callable[[str], str]]] = [
    # (reader case, kind, description, corruption of the text)
    (
        "carmen",
        "wrong count",
        "FLASER count one less than its ranges",
        _flaser(lambda t: _set(1, str(int(t[1]) - 1))(t)),
    ),
    (
        "carmen",
        "wrong count",
        "FLASER count one more than its ranges",
        _flaser(lambda t: _set(1, str(int(t[1]) + 1))(t)),
    ),
    ("carmen", "nan", "NaN ipc_timestamp", _flaser_field(6, "nan")),
    ("carmen", "nan", "NaN odometry", _flaser_field(3, "nan")),
    ("carmen", "inf", "inf laser pose", _flaser_field(0, "inf")),
    ("carmen", "huge", "odometry of 1e300 m", _flaser_field(4, "1e300")),
    ("carmen", "negative", "negative field of view", lambda t: "PARAM laser_front_laser_fov -180 0 nohost 0\n" + t),
    ("carmen", "zero", "zero field of view", lambda t: "PARAM laser_front_laser_fov 0 0 nohost 0\n" + t),
    (
        "carmen",
        "wrong count",
        "ODOM with a field too many",
        lambda text: _edit_line(text, lambda ln: ln.startswith("ODOM"), lambda t: [*t[:7], "0", *t[7:]]),
    ),
    (
        "carmen (written)",
        "negative",
        "ROBOTLASER1 with a negative field of view",
        lambda text: _edit_line(text, lambda ln: ln.startswith("ROBOTLASER1"), lambda t: _set(3, "-" + t[3])(t)),
    ),
    (
        "carmen (written)",
        "wrong count",
        "ROBOTLASER1 remission count off by one",
        lambda text: _edit_line(
            text,
            lambda ln: ln.startswith("ROBOTLASER1"),
            lambda t: _set(9 + int(t[8]), str(int(t[9 + int(t[8])]) + 1))(t),
        ),
    ),
    ("relations", "nan", "NaN relation", _data_line(_set(3, "nan"))),
    ("relations", "drop field", "a relation of 7 numbers", _data_line(lambda t: t[:7])),
    (
        "trajectory kitti",
        "not rigid",
        "a pose scaled by 2",
        _data_line(lambda t: [f"{2 * float(v):.9e}" if k not in (3, 7, 11) else v for k, v in enumerate(t)], skip=3),
    ),
    ("trajectory kitti", "nan", "NaN pose", _data_line(_set(3, "nan"), skip=2)),
    ("trajectory tum", "zero", "zero quaternion", _data_line(lambda t: [*t[:4], "0", "0", "0", "0"], skip=1)),
    ("trajectory tum", "time back", "a stamp that goes back", _data_line(_set(0, "-5"), skip=4)),
    ("poses2d", "nan", "NaN pose", _data_line(_set(2, "nan"), skip=3)),
    ("poses2d", "drop field", "a row narrower than the first", _data_line(lambda t: t[:2], skip=3)),
    (
        "g2o 2D",
        "nan",
        "NaN edge measurement",
        lambda text: _edit_line(text, lambda ln: ln.startswith("EDGE"), _set(3, "nan")),
    ),
    (
        "g2o 2D",
        "missing vertex",
        "an edge to a node without a vertex",
        lambda t: t + "EDGE_SE2 0 99999 1 0 0 1 0 0 1 0 1\n",
    ),
    (
        "g2o 2D",
        "duplicate",
        "a vertex defined twice",
        lambda text: text + next(ln for ln in text.splitlines() if ln.startswith("VERTEX")) + "\n",
    ),
    (
        "g2o 2D",
        "edges only",
        "edges only, in two pieces the chain cannot join",
        lambda text: "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 5 6 1 0 0 1 0 0 1 0 1\n",
    ),
    (
        "g2o 3D",
        "nan",
        "NaN quaternion",
        lambda text: _edit_line(text, lambda ln: ln.startswith("EDGE"), _set(6, "nan")),
    ),
    ("toro", "nan", "NaN edge", lambda text: _edit_line(text, lambda ln: ln.startswith("EDGE2"), _set(3, "nan"))),
    ("isam", "nan", "NaN edge", _data_line(_set(4, "nan"))),
    (
        "kitti calib.txt",
        "not rigid",
        "an all-zero Tr",
        lambda t: _edit_line(t, lambda ln: ln.startswith("Tr"), lambda f: [f[0], *["0"] * 12]),
    ),
    ("kitti calib.txt", "not rigid", "a Tr scaled by 2", _scale_tr(2.0)),
    ("kitti calib.txt", "nan", "NaN in Tr", lambda t: _edit_line(t, lambda ln: ln.startswith("Tr"), _set(4, "nan"))),
    ("kitti times.txt", "nan", "NaN stamp", _data_line(_set(0, "nan"), skip=1)),
    ("kitti times.txt", "wrong count", "fewer stamps than frames", lambda t: t.splitlines()[0] + "\n"),
    (
        "kitti poses",
        "not rigid",
        "a pose scaled by 2",
        _data_line(lambda t: [f"{2 * float(v):.9e}" if k not in (3, 7, 11) else v for k, v in enumerate(t)], skip=1),
    ),
    ("kitti poses", "wrong count", "fewer poses than frames", lambda t: t.splitlines()[0] + "\n"),
    (
        "pcd ascii",
        "wrong count",
        "POINTS larger than the data",
        lambda t: _edit_line(t, lambda ln: ln.startswith("POINTS"), lambda f: [f[0], str(int(f[1]) + 5)]),
    ),
    (
        "pcd ascii",
        "wrong count",
        "a SIZE missing",
        lambda t: _edit_line(t, lambda ln: ln.startswith("SIZE"), lambda f: f[:-1]),
    ),
    ("mrclam measurements", "negative", "a negative range", _data_line(lambda t: _set(2, "-" + t[2])(t), skip=5)),
    ("mrclam measurements", "zero", "a zero range", _data_line(_set(2, "0"), skip=5)),
    ("mrclam measurements", "time back", "a measurement back in time", _swap_time(20)),
    ("mrclam odometry", "time back", "odometry back in time", _swap_time(50)),
    ("mrclam ground truth", "time back", "ground truth back in time", _swap_time(50)),
    ("mrclam odometry", "nan", "NaN velocity", _data_line(_set(1, "nan"), skip=7)),
    ("mrclam barcodes", "duplicate", "one barcode for two subjects", lambda text: text + f"99\t{_rows(text)[-1][1]}\n"),
    ("mrclam barcodes", "duplicate", "a subject listed twice", lambda text: text + f"{_rows(text)[0][0]}\t999\n"),
    ("bailey csv", "nan", "NaN landmark", _data_line(lambda t: ["nan," + t[0].split(",", 1)[1]], skip=2)),
    ("map yaml", "nan", "NaN origin", _yaml_set("origin", "[.nan, 0.0, 0.0]")),
    ("map yaml", "zero", "zero resolution", _yaml_set("resolution", "0")),
    ("map yaml", "negative", "negative resolution", _yaml_set("resolution", "-0.05")),
    (
        "map yaml",
        "thresholds",
        "occupied_thresh below free_thresh",
        lambda t: _yaml_set("free_thresh", "0.7")(_yaml_set("occupied_thresh", "0.2")(t)),
    ),
    ("config yaml", "unknown section", "an unknown top-level section", lambda t: t + "\nbogus_section:\n  a: 1\n"),
    (
        "config yaml",
        "min > max",
        "scan.min_range above scan.max_range",
        lambda t: t.replace("  min_range: 0.05", "  min_range: 40.0"),
    ),
    ("config yaml", "nan", "a NaN field", lambda t: t.replace("  min_range: 0.05", "  min_range: .nan")),
]


@pytest.mark.parametrize(
    ("name", "kind", "description", "corrupt"), TARGETED, ids=[f"{c[0]}: {c[2]}" for c in TARGETED]
)
def test_targeted_corruptions_are_rejected(
    name: str, kind: str, description: str, corrupt: Callable[[str], str], samples: dict[str, Path], tmp_path: Path
) -> None:
    case = next(c for c in READERS if c.name == name)
    path, target = _copy_sample(case, samples, tmp_path)
    before = target.read_text()
    after = corrupt(before)
    assert after != before, f"the corruption {description!r} changed nothing"
    target.write_text(after)
    judge(case, path, target, kind, expect_error=True)
