"""Every script in examples/ runs (as a user would: a subprocess from the repository root) and its printed
results make sense against the simulators' ground truth."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def run_example(name: str, *args: str, timeout: float = 120) -> str:
    proc = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert proc.returncode == 0, f"{name} failed:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def number(pattern: str, text: str) -> float:
    m = re.search(pattern, text)
    assert m, f"{pattern!r} not in output:\n{text}"
    return float(m.group(1))


def test_every_example_is_tested() -> None:
    tested = {"slam2d_lab.py", "slam3d_sparse.py", "multirobot_sim.py", "register_scans.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_register_scans_recovers_the_pose_and_flags_the_corridor() -> None:
    out = run_example("register_scans.py")
    rows = re.findall(r"^\s+(\w+)\s+(\w+)\s+iterations\s+(\d+)\s+error ([\d.]+) cm$", out, re.M)
    assert {r[0] for r in rows} == {"point_to_point", "point_to_line", "point_to_plane", "gicp"}
    for method, status, _, err in rows:
        assert status == "converged" and float(err) < 1.0, (method, status, err)
    its = {r[0]: int(r[2]) for r in rows}
    assert its["point_to_line"] < its["point_to_point"]  # PLICP's quadratic convergence
    assert "corridor: status degenerate, degenerate axes ('x',), valid False" in out


def test_slam2d_example_beats_odometry_and_closes_loops(tmp_path: Path) -> None:
    out = run_example("slam2d_lab.py", "--rooms", "N1", "--out", str(tmp_path / "run"))
    slam = number(r"SLAM position error:\s+rmse ([\d.]+) m", out)
    odom = number(r"odometry position error: rmse ([\d.]+) m", out)
    assert number(r"loop closures: (\d+)", out) >= 1
    assert slam < 0.05 and slam < odom / 3
    assert (tmp_path / "run" / "map.yaml").is_file() and (tmp_path / "run" / "trajectory_tum.txt").is_file()


def test_multirobot_example_aligns_and_merges() -> None:
    out = run_example("multirobot_sim.py")
    n_a = number(r"robot A (\d+)", out)
    n_b = number(r"robot B (\d+)", out)
    merged = number(r"merged (\d+)", out)
    assert max(n_a, n_b) <= merged < n_a + n_b  # shared landmarks were fused, none lost
    assert re.search(r"PLICP \(updated, \d+ pairs\)", out), out
    plicp = number(r"PLICP \(.*\) error: ([\d.]+) m", out)
    assert plicp < 1.5
    assert number(r"PLICP \(.*\) error: [\d.]+ m, ([\d.]+) deg", out) < 5.0


@pytest.mark.slow
def test_slam3d_example_tracks_the_sparse_sequence() -> None:
    out = run_example("slam3d_sparse.py", timeout=240)
    assert number(r"frames: (\d+)", out) >= 50
    assert number(r"loops: (\d+)", out) >= 1
    path = number(r"path: ([\d.]+) m", out)
    ate = number(r"after loop closure:\s+ATE ([\d.]+) m", out)
    assert ate < 0.01 * path  # under 1 % of the distance driven
