"""UTIAS Multi-Robot Cooperative Localization and Mapping dataset (MR.CLAM, Leung et al., IJRR 30(8), 2011).

One folder per dataset (``Dataset6/``) with whitespace-separated text files, ``#`` comment lines:

- ``Barcodes.dat``: subject, barcode (robots are subjects 1-5, landmarks 6-20);
- ``Landmark_Groundtruth.dat``: subject, x m, y m, sd_x m, sd_y m;
- ``RobotN_Odometry.dat``: t s, v m/s, w rad/s (~67-100 Hz);
- ``RobotN_Measurement.dat``: t s, barcode, range m, bearing rad;
- ``RobotN_Groundtruth.dat``: t s, x m, y m, theta rad (Vicon).

:func:`mrclam_log` turns one robot into a :class:`~icpslam.datasets.landmark_log.LandmarkLog` for FastSLAM:
landmark ids 0..L-1 in the order of ``Landmark_Groundtruth.dat``; a measurement of another robot's barcode is a
robot-robot observation, not a landmark, and is excluded; a barcode missing from ``Barcodes.dat`` (a spurious
read) is skipped; both are counted in :class:`MrclamStats`. The time grid is the odometry times plus the measurement
times; each odometry sample's (v, w) is held until the next one. Ground truth is interpolated at the grid times
and the local frame is the robot's first ground-truth pose at the first odometry time.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from icpslam.datasets.landmark_log import LandmarkLog
from icpslam.datasets.registry import register_reader
from icpslam.errors import DataFormatError, DataNotFoundError, InputError
from icpslam.inputs import read_table, table_row_line

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

N_ROBOTS = 5
_MAX_ID = 2**31 - 1  # subjects and barcodes are small integers; a larger value is a corrupt field


def _load_table(path: Path, ncols: int, what: str) -> FloatArray:
    """Numeric table with ``ncols`` columns; errors name the file and the first bad line."""
    if not path.exists() and not path.is_symlink():
        raise DataNotFoundError(f"{path}: MR.CLAM file missing")
    return read_table(path, ncols, what)


def _fail_row(path: Path, row: int, message: str) -> DataFormatError:
    return DataFormatError(path, table_row_line(path, row), message)


def _check_time_order(path: Path, t: FloatArray) -> None:
    """Stamps may repeat (several measurements in one camera frame) but never go back: a log that does was cut and
    joined, and sorting it would hide that."""
    back = np.flatnonzero(np.diff(t) < 0)
    if back.size:
        k = int(back[0]) + 1
        raise _fail_row(path, k, f"time goes back: {t[k]:.3f} s after {t[k - 1]:.3f} s")


def _check_measurements(path: Path, m: FloatArray) -> None:
    _check_time_order(path, m[:, 0])
    bad = np.flatnonzero(~(m[:, 2] > 0))
    if bad.size:
        k = int(bad[0])
        raise _fail_row(path, k, f"range {m[k, 2]:g} m: a measured range must be positive")
    odd = np.flatnonzero((m[:, 1] != np.round(m[:, 1])) | (np.abs(m[:, 1]) > _MAX_ID))
    if odd.size:
        k = int(odd[0])
        raise _fail_row(path, k, f"barcode {m[k, 1]:g} is not an integer id")


def _barcodes(path: Path) -> dict[int, int]:
    bc = _load_table(path, 2, "subject barcode")
    seen_subject: dict[int, int] = {}
    seen_barcode: dict[int, int] = {}
    for k, (s, b) in enumerate(bc):
        if s != round(s) or b != round(b) or max(abs(s), abs(b)) > _MAX_ID:
            raise _fail_row(path, k, f"subject {s:g} and barcode {b:g} must be integer ids")
        if int(s) in seen_subject:
            raise _fail_row(path, k, f"subject {int(s)} listed twice (first in data row {seen_subject[int(s)] + 1})")
        if int(b) in seen_barcode:
            raise _fail_row(path, k, f"barcode {int(b)} given to two subjects ({int(bc[seen_barcode[int(b)], 0])} "
                            f"and {int(s)}): their observations could not be told apart")  # fmt: skip
        seen_subject[int(s)], seen_barcode[int(b)] = k, k
    return {int(s): int(b) for s, b in bc}


@dataclass(frozen=True)
class MrclamRobot:
    robot: int
    odometry: FloatArray  # (n, 3) t, v, w
    measurements: FloatArray  # (m, 4) t, barcode, range, bearing
    groundtruth: FloatArray  # (g, 4) t, x, y, theta


@dataclass(frozen=True)
class MrclamDataset:
    path: Path
    barcode_of_subject: dict[int, int]
    landmark_subjects: IntArray  # (L,) subject numbers, the order of landmark ids
    landmarks: FloatArray  # (L, 2) true positions, m
    landmark_sd: FloatArray  # (L, 2) their std, m
    robots: dict[int, MrclamRobot]

    @property
    def robot_barcodes(self) -> set[int]:
        return {b for s, b in self.barcode_of_subject.items() if 1 <= s <= N_ROBOTS}


def _is_mrclam_dir(path: Path) -> bool:
    return path.is_dir() and (path / "Barcodes.dat").is_file()


@register_reader(
    "mrclam",
    kind="mrclam",
    matches=_is_mrclam_dir,
    description="UTIAS MR.CLAM dataset folder (Barcodes.dat, Landmark_Groundtruth.dat, RobotN_*.dat)",
)
def read_mrclam(path: str | Path, robots: list[int] | None = None) -> MrclamDataset:
    """Read an MR.CLAM dataset folder (all robots, or those listed)."""
    root = Path(path)
    if not root.is_dir():
        raise DataNotFoundError(f"{root}: MR.CLAM dataset folder not found")
    barcode_of_subject = _barcodes(root / "Barcodes.dat")
    lg = _load_table(root / "Landmark_Groundtruth.dat", 5, "subject x y sd_x sd_y")
    if lg.shape[0] == 0:
        raise DataFormatError(root / "Landmark_Groundtruth.dat", None, "no landmarks")
    bad = np.flatnonzero((lg[:, 0] != np.round(lg[:, 0])) | (np.abs(lg[:, 0]) > _MAX_ID))
    if bad.size:
        raise _fail_row(
            root / "Landmark_Groundtruth.dat", int(bad[0]), f"subject {lg[bad[0], 0]:g} is not an integer id"
        )
    subjects = lg[:, 0].astype(np.intp)
    missing = [int(s) for s in subjects if int(s) not in barcode_of_subject]
    if missing:
        raise DataFormatError(root / "Barcodes.dat", None, f"no barcode for landmark subjects {missing}")
    wanted = list(range(1, N_ROBOTS + 1)) if robots is None else [int(r) for r in robots]
    out: dict[int, MrclamRobot] = {}
    for r in wanted:
        if not 1 <= r <= N_ROBOTS:
            raise InputError(f"MR.CLAM robot must be 1..{N_ROBOTS}, got {r}")
        files = [root / f"Robot{r}_{kind}.dat" for kind in ("Odometry", "Measurement", "Groundtruth")]
        odometry = _load_table(files[0], 3, "t v w")
        measurements = _load_table(files[1], 4, "t barcode range bearing")
        groundtruth = _load_table(files[2], 4, "t x y theta")
        _check_time_order(files[0], odometry[:, 0])
        _check_measurements(files[1], measurements)
        _check_time_order(files[2], groundtruth[:, 0])
        out[r] = MrclamRobot(r, odometry, measurements, groundtruth)
    return MrclamDataset(root, barcode_of_subject, subjects, lg[:, 1:3].copy(), lg[:, 3:5].copy(), out)


@dataclass(frozen=True)
class MrclamStats:
    """What :func:`mrclam_log` kept and dropped for one robot."""

    n_measurements: int
    n_landmark_observations: int
    n_robot_observations: int  # excluded: another robot's barcode (rendezvous)
    n_unknown_barcodes: int  # skipped: not in Barcodes.dat
    unknown_barcodes: tuple[int, ...]
    n_outside_odometry: int  # skipped: before the first or after the last odometry sample
    n_scans: int
    n_steps: int
    duration_s: float


def _interp_poses(gt: FloatArray, t: FloatArray) -> FloatArray:
    th = np.unwrap(gt[:, 3])
    out = np.column_stack(
        [np.interp(t, gt[:, 0], gt[:, 1]), np.interp(t, gt[:, 0], gt[:, 2]), np.interp(t, gt[:, 0], th)]
    )
    out[:, 2] = (out[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return out


def mrclam_log(dataset: MrclamDataset, robot: int, duration_s: float | None = None) -> tuple[LandmarkLog, MrclamStats]:
    """One robot of a dataset as a FastSLAM log (optionally only its first ``duration_s`` seconds)."""
    if robot not in dataset.robots:
        raise InputError(f"robot {robot} not loaded from {dataset.path} (loaded: {sorted(dataset.robots)})")
    rd = dataset.robots[robot]
    odo = rd.odometry
    if odo.shape[0] < 2:
        raise DataFormatError(dataset.path / f"Robot{robot}_Odometry.dat", None, "fewer than 2 odometry samples")
    if rd.groundtruth.shape[0] < 2:
        raise DataFormatError(dataset.path / f"Robot{robot}_Groundtruth.dat", None, "fewer than 2 poses")
    order = np.argsort(odo[:, 0], kind="stable")
    odo = odo[order]
    t0, t1 = float(odo[0, 0]), float(odo[-1, 0])
    if duration_s is not None:
        t1 = min(t1, t0 + float(duration_s))
        odo = odo[odo[:, 0] <= t1]
        if odo.shape[0] < 2:
            raise InputError(f"duration_s = {duration_s:g} s keeps fewer than 2 odometry samples of robot {robot}")
    meas = rd.measurements[np.argsort(rd.measurements[:, 0], kind="stable")]
    id_of_barcode = {dataset.barcode_of_subject[int(s)]: i for i, s in enumerate(dataset.landmark_subjects)}
    known = set(dataset.barcode_of_subject.values())
    robots = dataset.robot_barcodes
    bcodes = meas[:, 1].astype(np.intp)
    is_robot = np.isin(bcodes, list(robots))
    is_unknown = ~np.isin(bcodes, list(known))
    inside = (meas[:, 0] >= t0) & (meas[:, 0] <= t1)
    keep = inside & ~is_robot & ~is_unknown & np.isin(bcodes, list(id_of_barcode))
    m = meas[keep]
    ids = np.array([id_of_barcode[int(b)] for b in m[:, 1]], dtype=np.intp)
    # Time grid: odometry times and scan times; control k = the odometry sample active at grid time k.
    scan_t, first = np.unique(m[:, 0], return_index=True)
    grid = np.union1d(odo[:, 0], scan_t)
    active = np.searchsorted(odo[:, 0], grid[:-1], side="right") - 1
    controls = odo[np.clip(active, 0, None), 1:3]
    scan_step = np.searchsorted(grid, scan_t).astype(np.intp)
    offsets = np.concatenate([first, [m.shape[0]]]).astype(np.intp)
    z = m[:, 2:4].copy()
    gt = rd.groundtruth[np.argsort(rd.groundtruth[:, 0], kind="stable")]
    true_poses = _interp_poses(gt, grid)
    log = LandmarkLog(
        t=grid - t0,
        controls=controls,
        scan_step=scan_step,
        scan_offsets=offsets,
        z=z,
        ids=ids,
        n_landmarks=int(dataset.landmarks.shape[0]),
        start_pose=true_poses[0].copy(),
        true_poses=true_poses,
        true_landmarks=dataset.landmarks.copy(),
        name=f"robot{robot}",
    )
    unknown = tuple(sorted({int(b) for b in bcodes[is_unknown]}))
    stats = MrclamStats(
        n_measurements=int(meas.shape[0]),
        n_landmark_observations=int(m.shape[0]),
        n_robot_observations=int(np.sum(is_robot & inside)),
        n_unknown_barcodes=int(np.sum(is_unknown & inside)),
        unknown_barcodes=unknown,
        n_outside_odometry=int(np.sum(~inside)),
        n_scans=int(scan_t.shape[0]),
        n_steps=int(controls.shape[0]),
        duration_s=float(grid[-1] - grid[0]),
    )
    return log, stats
