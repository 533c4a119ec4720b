"""KITTI odometry: Velodyne ``.bin`` scans, ``calib.txt`` and ground-truth poses in the LiDAR frame.

Ground truth is given as T_cam0(0)_cam0(k) (3x4 row-major per line). With Tr = T_cam0_velo from calib.txt, the
LiDAR pose in the LiDAR frame of frame 0 is T_velo0_velok = Tr^-1 P_k Tr.

:class:`KittiSequence` (registered as the ``kitti`` reader) reads a sequence folder as :class:`LidarScan` frames
with frame ranges, stamps from times.txt and that ground truth; see docs/lidar-data.md.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from icpslam.datasets.lidar import FileSequence, FrameRange, LidarScan, NanPolicy, natural_key
from icpslam.datasets.registry import register_reader
from icpslam.datasets.trajectory import read_kitti_trajectory
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.geometry import se3
from icpslam.inputs import read_bytes, read_text
from icpslam.outputs import atomic_open, write_text

FloatArray = NDArray[np.float64]


def read_velodyne_bin(path: str | Path) -> NDArray[np.float32]:
    """(N, 4) float32 x y z reflectance of one KITTI Velodyne scan."""
    p = Path(path)
    data = read_bytes(p, "a KITTI Velodyne scan (float32 x y z reflectance)")
    if len(data) % 16 != 0:
        raise DataFormatError(p, None, f"size {len(data)} bytes is not a multiple of 16 (4 float32 per point)")
    return np.frombuffer(data, dtype=np.float32).reshape(-1, 4)


def _parse_matrix_line(path: Path, lineno: int, values: list[str], n: int) -> FloatArray:
    if len(values) != n:
        raise DataFormatError(path, lineno, f"expected {n} numbers, found {len(values)}")
    try:
        return np.array([float(v) for v in values])
    except ValueError:
        raise DataFormatError(path, lineno, "expected numbers") from None


def read_calib(path: str | Path) -> dict[str, FloatArray]:
    """calib.txt as 4x4 matrices (P0..P3 padded, Tr = T_cam0_velo)."""
    p = Path(path)
    out: dict[str, FloatArray] = {}
    tr_line = 0
    text = read_text(p, "a KITTI calib.txt (P0..P3 and Tr: 12 numbers each)")
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        key, _, rest = line.partition(":")
        vals = _parse_matrix_line(p, i, rest.split(), 12)
        M = np.eye(4)
        M[:3, :4] = vals.reshape(3, 4)
        out[key.strip()] = M
        tr_line = i if key.strip() == "Tr" else tr_line
    if "Tr" not in out:
        raise DataFormatError(p, None, "no 'Tr:' line (velodyne -> cam0 transform)")
    problem = se3.rigidity_problem(out["Tr"])
    if problem is not None:  # every ground-truth pose is conjugated by Tr: a scaled or zero Tr corrupts them all
        raise DataFormatError(p, tr_line, f"Tr (velodyne -> cam0) is not a rigid transform: {problem}")
    return out


def read_kitti_poses(path: str | Path) -> FloatArray:
    """(N, 4, 4) poses from a KITTI pose file (12 numbers per line, 3x4 row-major)."""
    return read_kitti_trajectory(path).poses


def poses_in_lidar_frame(T_cam: FloatArray, Tr: FloatArray) -> FloatArray:
    """T_velo0_velok = Tr^-1 P_k Tr for every pose."""
    return np.linalg.inv(Tr) @ T_cam @ Tr


# ------------------------------------------------------------------------------------------ sequence reader

DEFAULT_PERIOD_S = 0.1  # KITTI's HDL-64E spins at 10 Hz; used only when times.txt is missing
# Optional per-frame sidecars written by icpslam's simulator (and read when present):
TIMES_DIR = "velodyne_times"  # float32 per point: seconds relative to the frame's times.txt stamp
RINGS_DIR = "velodyne_rings"  # uint16 per point: laser index, 0 = lowest beam
LABELS_DIR = "labels"  # uint32 per point, SemanticKITTI layout: class in the low 16 bits, instance in the high 16


# KITTI's HDL-64E scans carry a known error of the vertical-angle calibration: every beam points about 0.205 deg
# higher than the .bin coordinates say. IMLS-SLAM (Deschaud, "IMLS-SLAM: scan-to-model matching based on 3D data",
# ICRA 2018) found it, and CT-ICP's and KISS-ICP's KITTI loaders (CorrectKITTIScan in KISS-ICP's preprocessing)
# rotate each point up by that angle about the horizontal axis perpendicular to its azimuth. A property of that
# recording, not of the layout: a simulated sequence in the same layout has exact angles.
KITTI_VERTICAL_OFFSET_DEG = 0.205


def correct_vertical_angle(points: ArrayLike, angle_deg: float) -> FloatArray:
    """``points`` (N, 3) each rotated by ``angle_deg`` in its own vertical plane (about the horizontal axis
    perpendicular to its azimuth; positive raises it): the elevation grows by the angle, azimuth and range stay.
    A point on the vertical axis (no azimuth) is left as it is."""
    P = np.asarray(points, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"points must be (N, 3), got shape {P.shape}")
    r = np.hypot(P[:, 0], P[:, 1])
    a = np.radians(angle_deg)
    r_new = r * np.cos(a) - P[:, 2] * np.sin(a)
    out = np.empty_like(P)
    scale = np.divide(r_new, r, out=np.ones_like(r), where=r > 0)
    out[:, 0] = P[:, 0] * scale
    out[:, 1] = P[:, 1] * scale
    out[:, 2] = np.where(r > 0, r * np.sin(a) + P[:, 2] * np.cos(a), P[:, 2])
    return out


def is_kitti_sequence(path: Path) -> bool:
    """A KITTI sequence folder (holds ``velodyne/``) or its ``velodyne/`` folder beside calib.txt/times.txt."""
    p = Path(path)
    if not p.is_dir():
        return False
    if (p / "velodyne").is_dir():
        return True
    return p.name == "velodyne" and ((p.parent / "calib.txt").is_file() or (p.parent / "times.txt").is_file())


def _sequence_dir(path: Path, sequence: str | None) -> Path:
    p = Path(path)
    if sequence is not None:
        for cand in (p / "sequences" / sequence, p / sequence):
            if (cand / "velodyne").is_dir():
                return cand
        raise DataNotFoundError(f"{p}: no sequence {sequence!r} (looked for sequences/{sequence}/velodyne)")
    if (p / "velodyne").is_dir():
        return p
    if p.name == "velodyne" and p.is_dir():
        return p.parent
    raise DataNotFoundError(f"{p}: not a KITTI sequence folder (no velodyne/ inside)")


def read_times(path: str | Path) -> FloatArray:
    """times.txt: one stamp (s) per line."""
    p = Path(path)
    vals = []
    for i, line in enumerate(read_text(p, "a times.txt (one stamp in seconds per line)").splitlines(), 1):
        s = line.strip()
        if not s:
            continue
        try:
            vals.append(float(s.split()[0]))
        except ValueError:
            raise DataFormatError(p, i, f"expected a time in seconds, found {s[:40]!r}") from None
        if not np.isfinite(vals[-1]):
            raise DataFormatError(p, i, f"the stamp {s[:40]!r} is not finite")
    return np.asarray(vals, dtype=float)


def find_pose_file(seq_dir: Path) -> Path | None:
    """The ground-truth pose file of a sequence, looked up in the usual places (None when there is none)."""
    name = seq_dir.name
    for cand in (
        seq_dir / "poses.txt",
        seq_dir / "poses_gt_kitti.txt",
        seq_dir.parent.parent / "poses" / f"{name}.txt",
        seq_dir.parent / "poses" / f"{name}.txt",
    ):
        if cand.exists():
            return cand
    return None


class KittiSequence(FileSequence):
    """Frames of one KITTI odometry sequence, with ground truth in the LiDAR frame (T = Tr^-1 P Tr).

    ``path`` is the sequence folder (``.../sequences/05``), its ``velodyne/`` folder, or the dataset root with
    ``sequence="05"``. ``poses`` is a pose file (KITTI format, cam0 frame unless ``poses_frame="lidar"``); by
    default it is looked up as ``poses.txt`` or ``poses_gt_kitti.txt`` in the sequence folder or
    ``poses/XX.txt`` beside ``sequences/``; ``poses=False`` skips ground truth. Frame numbers come from the file
    names, so a pose or time file covering the whole sequence works with an excerpt of its scans.

    The world frame of ``T_world_lidar`` is the LiDAR frame of frame 0 of the whole sequence (not of ``start``).

    ``raw_sweep``: the scans are KITTI's own HDL-64E recording, one turn each, without per-point times and not
    motion-compensated: every scan says so (:attr:`LidarScan.raw_spinning_sweep`, from which MIM_SLAM's
    ``deskew: auto`` estimates times from the azimuth). None (default) decides from the folder: a folder with
    icpslam's per-point time sidecar (``velodyne_times/``, which the simulator always writes) is not KITTI's
    recording; any other is. ``vertical_correction_deg`` rotates every point up by that angle about the horizontal
    axis perpendicular to its azimuth (:func:`correct_vertical_angle`); pass :data:`KITTI_VERTICAL_OFFSET_DEG` for
    KITTI's known calibration error. It is off by default: on kitti_mini it moved MIM_SLAM's mean frame-to-frame
    error by as much as the same angle with the opposite sign did (benchmarks/results/kitti_raw.md), so those
    27 steps do not show that it helps.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        sequence: str | None = None,
        start: int = 0,
        count: int | None = None,
        stride: int = 1,
        poses: str | Path | bool | None = None,
        poses_frame: str = "cam0",
        nan_policy: NanPolicy = "drop",
        raw_sweep: bool | None = None,
        vertical_correction_deg: float = 0.0,
    ) -> None:
        self.dir = _sequence_dir(Path(path), sequence)
        self.raw_sweep = not self.has_point_times if raw_sweep is None else bool(raw_sweep)
        if not np.isfinite(vertical_correction_deg) or abs(vertical_correction_deg) > 5.0:
            raise InputError(
                f"vertical_correction_deg must be a finite angle of at most 5 deg, got {vertical_correction_deg!r}"
            )
        self.vertical_correction_deg = float(vertical_correction_deg)
        self.name = self.dir.name
        self.source = str(self.dir)
        self.nan_policy: NanPolicy = nan_policy
        files = sorted((f for f in (self.dir / "velodyne").iterdir() if f.suffix.lower() == ".bin"), key=natural_key)
        if not files:
            raise DataNotFoundError(f"{self.dir / 'velodyne'}: no .bin scans")
        ids = []
        for pos, f in enumerate(files):
            ids.append(int(f.stem) if f.stem.isdigit() else pos)
        sel = FrameRange(start, count, stride).select(len(files))
        self.files = [files[i] for i in sel]
        self._ids = np.asarray([ids[i] for i in sel], dtype=np.intp)

        calib_path = self.dir / "calib.txt"
        self.calib = read_calib(calib_path) if calib_path.exists() else None
        self.Tr: FloatArray | None = None if self.calib is None else self.calib["Tr"]

        times_path = self.dir / "times.txt"
        if times_path.exists():  # a folder or an unreadable file there is an error, not a missing file
            all_times = read_times(times_path)
            self._check_cover(times_path, all_times.shape[0], "stamps")
            self._stamps = all_times[self._ids] if self._ids.size else np.zeros(0)
            self.stamp_source = "times.txt"
        else:
            self._stamps = self._ids.astype(float) * DEFAULT_PERIOD_S
            self.stamp_source = f"assumed {1 / DEFAULT_PERIOD_S:g} Hz (no times.txt)"

        self.pose_file: Path | None = None
        self._gt: FloatArray | None = None
        if poses is not False:
            pf = find_pose_file(self.dir) if poses is None or poses is True else Path(poses)
            if pf is None and poses is True:
                raise DataNotFoundError(f"{self.dir}: no ground-truth pose file found")
            if pf is not None:
                P = read_kitti_poses(pf)
                self._check_cover(pf, P.shape[0], "poses")
                if poses_frame == "cam0":
                    if self.Tr is None:
                        raise DataNotFoundError(
                            f"{calib_path}: needed to convert the cam0 poses of {pf} to the LiDAR frame"
                        )
                    P = poses_in_lidar_frame(P, self.Tr)
                elif poses_frame != "lidar":
                    raise InputError(f"poses_frame must be 'cam0' or 'lidar', got {poses_frame!r}")
                self.pose_file = pf
                self._gt = P[self._ids] if self._ids.size else np.zeros((0, 4, 4))

    def _check_cover(self, path: Path, n: int, what: str) -> None:
        if self._ids.size and int(self._ids.max()) >= n:
            last = int(self._ids.max())
            raise DataFormatError(path, None, f"has {n} {what} but frame {last:06d}.bin needs line {last + 1}")

    @property
    def has_point_times(self) -> bool:
        """True when per-point time sidecars exist (simulated data); real KITTI scans carry none."""
        return (self.dir / TIMES_DIR).is_dir()

    def _sidecar(self, sub: str, stem: str, suffix: str, dtype: type, n: int) -> NDArray[Any] | None:
        f = self.dir / sub / f"{stem}{suffix}"
        if not f.is_file():
            return None
        item = np.dtype(dtype).itemsize
        data = read_bytes(f, f"a per-point {sub} file")
        if len(data) != n * item:
            raise DataFormatError(f, None, f"{len(data)} bytes for {n} points (expected {n * item})")
        return np.frombuffer(data, dtype=dtype)

    def _load(self, i: int) -> LidarScan:
        f = self.files[i]
        raw = read_velodyne_bin(f)
        n = raw.shape[0]
        times = self._sidecar(TIMES_DIR, f.stem, ".bin", np.float32, n)
        rings = self._sidecar(RINGS_DIR, f.stem, ".bin", np.uint16, n)
        labels = self._sidecar(LABELS_DIR, f.stem, ".label", np.uint32, n)
        ok = np.all(np.isfinite(raw), axis=1)
        skipped = int(n - np.count_nonzero(ok))
        if skipped and self.nan_policy == "raise":
            raise DataFormatError(f, None, f"{skipped} of {n} points are NaN/inf")
        if skipped:
            raw = raw[ok]

        def take(a: NDArray[Any] | None) -> NDArray[Any] | None:
            return None if a is None else (a[ok] if skipped else a)

        t = take(times)
        r = take(rings)
        lab = take(labels)
        P = raw[:, :3].astype(np.float64)
        if self.vertical_correction_deg:
            P = correct_vertical_angle(P, self.vertical_correction_deg)
        return LidarScan(
            points=P,
            stamp=float(self._stamps[i]),
            index=int(self._ids[i]),
            times=None if t is None else t.astype(np.float64),
            intensity=raw[:, 3].astype(np.float64),
            ring=None if r is None else r.astype(np.int16),
            labels=None if lab is None else lab.astype(np.uint32),
            T_world_lidar=None if self._gt is None else self._gt[i].copy(),
            source=str(f),
            skipped_nonfinite=skipped,
            raw_spinning_sweep=self.raw_sweep and t is None,
        )


@register_reader(
    "kitti",
    kind="lidar3d",
    matches=is_kitti_sequence,
    description="KITTI odometry sequence: velodyne/*.bin, calib.txt, times.txt, poses",
)
def read_kitti_sequence(path: str | Path, **options: Any) -> KittiSequence:
    """Open a KITTI sequence (see :class:`KittiSequence` for the options)."""
    return KittiSequence(path, **options)


def write_velodyne_bin(path: str | Path, points: ArrayLike, intensity: ArrayLike | None = None) -> Path:
    """Write (N, 3) points (+ reflectance, zeros if absent) as a KITTI float32 x y z r file, atomically."""
    P = np.asarray(points, dtype=np.float32)
    if P.ndim != 2 or P.shape[1] not in (3, 4):
        raise InputError(f"points must be (N, 3) or (N, 4), got shape {P.shape}")
    out = np.zeros((P.shape[0], 4), dtype=np.float32)
    out[:, : P.shape[1]] = P
    if intensity is not None:
        out[:, 3] = np.asarray(intensity, dtype=np.float32).reshape(-1)
    with atomic_open(path, "wb") as fh:
        fh.write(out.tobytes())
    return Path(path)


def write_calib(path: str | Path, Tr: ArrayLike, P: ArrayLike | None = None) -> Path:
    """Write a calib.txt with P0..P3 (the same 3x4 ``P`` for all four, a unit pinhole if absent) and Tr."""
    T = np.asarray(Tr, dtype=float)
    Pm = np.asarray(P, dtype=float) if P is not None else np.hstack([np.eye(3), np.zeros((3, 1))])
    lines = []
    for k in range(4):
        lines.append(f"P{k}: " + " ".join(f"{v:.12e}" for v in Pm[:3, :4].reshape(-1)))
    lines.append("Tr: " + " ".join(f"{v:.12e}" for v in T[:3, :4].reshape(-1)))
    return write_text(path, "\n".join(lines) + "\n")
