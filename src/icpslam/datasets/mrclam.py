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

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

N_ROBOTS = 5


def _load_table(path: Path, ncols: int) -> FloatArray:
    """Numeric table with ``ncols`` columns; errors name the file and the first bad line."""
    if not path.is_file():
        raise DataNotFoundError(f"{path}: MR.CLAM file missing")
    try:
        with open(path) as fh:
            a = np.loadtxt(fh, comments="#", ndmin=2)
    except ValueError:
        a = None
    if a is not None and a.shape[1] == ncols and np.all(np.isfinite(a)):
        return a
    if a is not None and a.size == 0:
        return np.zeros((0, ncols))
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):  # locate the bad line
        s = line.split("#", 1)[0].split()
        if not s:
            continue
        if len(s) != ncols:
            raise DataFormatError(path, lineno, f"expected {ncols} numbers, got {len(s)}: {line.strip()!r}")
        try:
            vals = [float(x) for x in s]
        except ValueError:
            raise DataFormatError(path, lineno, f"not numbers: {line.strip()!r}") from None
        if not all(np.isfinite(vals)):
            raise DataFormatError(path, lineno, f"NaN or inf: {line.strip()!r}")
    raise DataFormatError(path, None, f"cannot read as a table of {ncols} columns")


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
    bc = _load_table(root / "Barcodes.dat", 2)
    barcode_of_subject = {int(s): int(b) for s, b in bc}
    lg = _load_table(root / "Landmark_Groundtruth.dat", 5)
    if lg.shape[0] == 0:
        raise DataFormatError(root / "Landmark_Groundtruth.dat", None, "no landmarks")
    subjects = lg[:, 0].astype(np.intp)
    missing = [int(s) for s in subjects if int(s) not in barcode_of_subject]
    if missing:
        raise DataFormatError(root / "Barcodes.dat", None, f"no barcode for landmark subjects {missing}")
    wanted = list(range(1, N_ROBOTS + 1)) if robots is None else [int(r) for r in robots]
    out: dict[int, MrclamRobot] = {}
    for r in wanted:
        if not 1 <= r <= N_ROBOTS:
            raise InputError(f"MR.CLAM robot must be 1..{N_ROBOTS}, got {r}")
        out[r] = MrclamRobot(
            r,
            _load_table(root / f"Robot{r}_Odometry.dat", 3),
            _load_table(root / f"Robot{r}_Measurement.dat", 4),
            _load_table(root / f"Robot{r}_Groundtruth.dat", 4),
        )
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
