"""The CARMEN reader's no-return detection for logs that store a no-return as a fixed maximum (ACES: 50.0)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from icpslam.datasets.carmen import SATURATION_MIN_COUNT, read_carmen, saturation_value
from icpslam.datasets.laserscan import LaserScan


def write_flaser_log(path: Path, ranges: np.ndarray, params: dict[str, str] | None = None) -> Path:
    """A CARMEN log of FLASER lines (one per row of ``ranges``), standing still at the origin."""
    lines = [f"PARAM {k} {v} nohost 0" for k, v in (params or {}).items()]
    for i, row in enumerate(ranges):
        t = 0.1 * i
        vals = " ".join(f"{r:.2f}" for r in row)
        lines.append(f"FLASER {row.size} {vals} 0 0 0 0 0 0 {t:.3f} nohost {t:.3f}")
    path.write_text("\n".join(lines) + "\n")
    return path


def ranges_with_saturation(rng: np.random.Generator, scans: int, beams: int, saturated: int) -> np.ndarray:
    R = rng.uniform(0.5, 30.0, size=(scans, beams)).round(2)
    flat = R.reshape(-1)
    flat[rng.choice(flat.size, saturated, replace=False)] = 50.0
    return R


def test_saturated_readings_become_no_returns(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    R = ranges_with_saturation(rng, 20, 180, 200)
    log = read_carmen(write_flaser_log(tmp_path / "sat.clf", R))
    at50 = np.concatenate([s.ranges for s in log.scans]) == 50.0
    valid = np.concatenate([s.valid for s in log.scans])
    no_ret = np.concatenate([s.no_return for s in log.scans])
    assert at50.sum() == 200
    assert not valid[at50].any() and no_ret[at50].all()
    assert valid[~at50].all() and not no_ret[~at50].any()
    assert log.report.beams["no_return"] == 200 and log.report.beams["valid"] == R.size - 200
    assert any("no-returns" in n for n in log.report.notes)
    # free-space rays only: the points of a scan hold no 50 m endpoint
    assert all(np.hypot(*s.points_sensor().T).max() < 50.0 for s in log.scans)


def test_detection_needs_a_repeated_maximum_and_no_declared_range(tmp_path: Path) -> None:
    rng = np.random.default_rng(2)
    few = ranges_with_saturation(rng, 20, 180, SATURATION_MIN_COUNT - 1)  # chance repeats, not saturation
    log = read_carmen(write_flaser_log(tmp_path / "few.clf", few))
    assert all(s.valid.all() for s in log.scans)
    R = ranges_with_saturation(rng, 20, 180, 200)
    declared = read_carmen(write_flaser_log(tmp_path / "decl.clf", R, {"robot_front_laser_max": "80"}))
    assert all(s.valid.all() for s in declared.scans)
    off = read_carmen(write_flaser_log(tmp_path / "off.clf", R), saturation_fraction=0.0)
    assert all(s.valid.all() for s in off.scans)
    given = read_carmen(write_flaser_log(tmp_path / "given.clf", R), range_max=60.0)
    assert all(s.valid.all() for s in given.scans)


def test_saturation_value() -> None:
    def scan(r: np.ndarray) -> LaserScan:
        return LaserScan.from_ranges(0.0, r, -np.pi / 2, np.pi / r.size, 0.0, 80.0)

    r = np.linspace(1.0, 20.0, 100)
    assert saturation_value([scan(r)], 0.001) is None
    r2 = r.copy()
    r2[:SATURATION_MIN_COUNT] = 25.0
    assert saturation_value([scan(r2)], 0.001) == 25.0
    assert saturation_value([scan(r2)], 0.5) is None  # 20 % of the beams < 50 %
    assert saturation_value([], 0.001) is None
