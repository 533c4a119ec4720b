"""``icpslam slam3d DATA --prior FILE``: a malformed odometry prior is an IcpSlamError naming the file, the line
and what was expected; the CLI prints it on one line, exits with 1 and writes nothing into ``--out``."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from icpslam.cli.main import main
from icpslam.datasets.trajectory import read_tum_trajectory, write_kitti_trajectory, write_tum_trajectory
from icpslam.errors import DataFormatError, DataNotFoundError, IcpSlamError, InputError
from icpslam.geometry import se3
from icpslam.runs.slam3d import load_config, load_prior, slam3d

FRAMES = 4
IDENTITY_KITTI = "1 0 0 0 0 1 0 0 0 0 1 0"


@pytest.fixture(scope="module")
def sequence(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset, write_kitti_sequence

    root = tmp_path_factory.mktemp("prior") / "sim"
    sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
    scenario = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=0)
    write_kitti_sequence(root, scenario.simulator(), frames=range(0, 3 * FRAMES, 3))
    return root / "sequences" / "00"


@pytest.fixture(scope="module")
def tum_lines(sequence: Path) -> list[str]:
    """The data lines of a valid TUM prior of the sequence (its true LiDAR poses at its scan stamps)."""
    lines = (sequence / "poses_lidar_tum.txt").read_text().splitlines()
    data = [ln for ln in lines if ln.strip() and not ln.startswith("#")]
    assert len(data) == FRAMES
    return data


def _kitti_line(T: np.ndarray) -> str:
    return " ".join(f"{v:.9e}" for v in T[:3, :4].reshape(-1))


def _write(tmp_path: Path, name: str, text: str | bytes) -> Path:
    p = tmp_path / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def _malformed(tmp_path: Path, tum_lines: list[str]) -> list[tuple[Path, str, str]]:
    """(file, --prior-format, regex of the error after ``<file>:``) of every malformed prior."""
    tum = list(tum_lines)
    header = "# timestamp tx ty tz qx qy qz qw\n"
    kit = [IDENTITY_KITTI] * FRAMES

    def tum_with(line_no: int, new: str) -> str:
        rows = list(tum)
        rows[line_no - 2] = new  # line 1 is the header comment
        return header + "\n".join(rows) + "\n"

    fields = tum[2].split()
    cases = [
        # wrong number of columns, on a later line (the format is decided from the first one)
        (_write(tmp_path, "cols_tum.txt", tum_with(4, " ".join(fields[:7]))), "auto",
         r"4: expected 8 numbers \(TUM: t tx ty tz qx qy qz qw\), found 7"),
        (_write(tmp_path, "cols_kitti.txt", "\n".join([*kit[:2], "1 0 0 0 0 1 0 0 0 0 1"]) + "\n"), "auto",
         r"3: expected 12 numbers \(a KITTI pose: 3x4 row-major\), found 11"),
        # neither format on the first line; a format given that the file is not in
        (_write(tmp_path, "five.txt", "0.0 1 2 3 4\n"), "auto", r"1: 5 columns: neither KITTI \(12\) nor TUM \(8\)"),
        (_write(tmp_path, "kitti_as_tum.txt", "\n".join(kit) + "\n"), "tum", r"1: expected 8 numbers"),
        (_write(tmp_path, "tum_as_kitti.txt", header + "\n".join(tum) + "\n"), "kitti", r"2: expected 12 numbers"),
        # a value that is not a number
        (_write(tmp_path, "word.txt", tum_with(3, " ".join([*fields[:3], "abc", *fields[4:]]))), "auto",
         r"3: expected a number in column 4, found 'abc'"),
        (_write(tmp_path, "word_kitti.txt", "\n".join([kit[0], IDENTITY_KITTI.replace("1", "one", 1)]) + "\n"),
         "kitti", r"2: expected a number in column 1, found 'one'"),
        # NaN and inf
        (_write(tmp_path, "nan.txt", tum_with(5, " ".join([*fields[:2], "nan", *fields[3:]]))), "auto",
         r"5: NaN or inf in a pose \(column 3: 'nan'\)"),
        (_write(tmp_path, "inf.txt", tum_with(2, " ".join([*fields[:6], "inf", fields[7]]))), "tum",
         r"2: NaN or inf in a pose \(column 7: 'inf'\)"),
        (_write(tmp_path, "minus_inf.txt", "\n".join([kit[0], IDENTITY_KITTI[:-1] + "-inf"]) + "\n"), "auto",
         r"2: NaN or inf in a pose \(column 12: '-inf'\)"),
        # TUM stamps that do not increase: a repeated stamp, a stamp going back
        (_write(tmp_path, "same_stamp.txt", tum_with(4, tum[1])), "auto",
         r"4: stamp 0\.300000000 is not after 0\.300000000 \(line 3\): stamps must be strictly increasing"),
        (_write(tmp_path, "back.txt", tum_with(5, " ".join(["0.1", *fields[1:]]))), "tum",
         r"5: stamp 0\.100000000 is not after 0\.600000000 \(line 4\): stamps must be strictly increasing"),
        # a zero quaternion
        (_write(tmp_path, "zero_q.txt", tum_with(3, " ".join([*fields[:4], "0", "0", "0", "0"]))), "auto",
         r"3: zero quaternion in pose 1"),
        # KITTI 3x3 blocks that are not rotations: scaled, a reflection, garbage
        (_write(tmp_path, "scaled.txt", "\n".join([kit[0], _kitti_line(np.diag([2.0, 2.0, 2.0, 1.0]))]) + "\n"),
         "auto", r"2: the 3x3 block is not a rotation \(\|R\^T R - I\| = 3, det R = 8\)"),
        (_write(tmp_path, "mirror.txt", "\n".join([*kit[:2], _kitti_line(np.diag([1.0, 1.0, -1.0, 1.0]))]) + "\n"),
         "kitti", r"3: the 3x3 block is not a rotation \(\|R\^T R - I\| = 0, det R = -1\)"),
        (_write(tmp_path, "garbage.txt", "# T_odom_lidar\n\n" + " ".join(str(i) for i in range(1, 13)) + "\n"),
         "auto", r"3: the 3x3 block is not a rotation"),
        # not a text file
        (_write(tmp_path, "binary.txt", IDENTITY_KITTI.encode() + b"\n\xff\xfe\x00\x01\n"), "auto",
         r"2: binary content"),
    ]  # fmt: skip
    return cases


def test_malformed_priors_name_file_line_and_what_was_expected(tmp_path: Path, tum_lines: list[str]) -> None:
    for path, fmt, message in _malformed(tmp_path, tum_lines):
        with pytest.raises(DataFormatError, match=re.escape(str(path)) + ":" + message) as info:
            load_prior(path, fmt)
        assert isinstance(info.value, IcpSlamError)
        assert info.value.path == str(path)
        assert info.value.line == int(message.split(":")[0])


def test_a_valid_prior_still_reads(tmp_path: Path, tum_lines: list[str]) -> None:
    """The checks accept what they should: comments, blank lines, commas, rotations rounded to 4 decimals."""
    header = "# timestamp tx ty tz qx qy qz qw\n"
    tum = _write(tmp_path, "ok_tum.txt", header + "\n\n".join(tum_lines).replace(" ", ",", 3) + "\n")
    prior = load_prior(tum)
    assert prior.stamps is not None and len(prior.poses) == FRAMES
    R = se3.exp(np.array([1.0, 2.0, 3.0, 0.3, -0.2, 1.1]))
    rounded = " ".join(f"{v:.4f}" for v in R[:3, :4].reshape(-1))
    kit = _write(tmp_path, "ok_kitti.txt", f"{IDENTITY_KITTI}\n{rounded}\n")
    prior = load_prior(kit)
    assert prior.stamps is None
    np.testing.assert_allclose(prior.poses[1], R, atol=1e-4)


def test_empty_priors(tmp_path: Path) -> None:
    empty = _write(tmp_path, "empty.txt", "")
    comments = _write(tmp_path, "comments.txt", "# timestamp tx ty tz qx qy qz qw\n\n   \n")
    for f in (empty, comments):
        with pytest.raises(DataFormatError, match=re.escape(f"{f}: empty trajectory file")):
            load_prior(f)
        for fmt in ("kitti", "tum"):
            with pytest.raises(InputError, match=re.escape(f"{f}: the odometry prior has no pose")):
                load_prior(f, fmt)
    absent = re.escape(f"{tmp_path / 'absent.txt'}: no such file, expected a trajectory file")
    with pytest.raises(DataNotFoundError, match=absent):
        load_prior(tmp_path / "absent.txt")
    with pytest.raises(IcpSlamError, match="prior format must be auto, kitti or tum, got 'csv'"):
        load_prior(empty, "csv")


# -------------------------------------------------------------------------------------------------------- CLI


def _slam3d(sequence: Path, out: Path, prior: Path, *extra: str) -> list[str]:
    return ["slam3d", str(sequence), "--out", str(out), "--levels", "1", "--prior", str(prior), "--quiet",
            "--no-plots", *extra]  # fmt: skip


def _assert_clean_failure(code: int, out_dir: Path, stdout: str, stderr: str, *expected: str) -> None:
    assert code == 1, (stdout, stderr)
    assert "Traceback" not in stdout + stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert lines[0].startswith("error: ")
    for e in expected:
        assert e in lines[0], (e, lines[0])
    # Nothing half-written: the prior is read before anything goes into --out.
    assert not out_dir.exists() or not any(out_dir.iterdir())


def test_cli_malformed_prior_is_one_line_and_exit_1(
    sequence: Path, tum_lines: list[str], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "priors").mkdir()
    empty = _write(tmp_path / "priors", "empty.txt", "")
    for k, (path, fmt, message) in enumerate(_malformed(tmp_path / "priors", tum_lines)):
        out = tmp_path / f"out{k}"
        code = main(_slam3d(sequence, out, path, "--prior-format", fmt))
        captured = capsys.readouterr()
        line = message.split(":")[0]
        _assert_clean_failure(code, out, captured.out, captured.err, f"{path}:{line}: ")
    for fmt, what in (("auto", "empty trajectory file"), ("tum", "has no pose")):
        code = main(_slam3d(sequence, tmp_path / "out_empty", empty, "--prior-format", fmt))
        captured = capsys.readouterr()
        _assert_clean_failure(code, tmp_path / "out_empty", captured.out, captured.err, str(empty), what)
    code = main(_slam3d(sequence, tmp_path / "out_fmt", empty, "--prior-format", "csv"))
    captured = capsys.readouterr()
    _assert_clean_failure(code, tmp_path / "out_fmt", captured.out, captured.err, "prior format must be")


def test_cli_subprocess_no_traceback(sequence: Path, tum_lines: list[str], tmp_path: Path) -> None:
    """The installed console script, as a user runs it: exit code 1 and one line on stderr."""
    rows = list(tum_lines)
    fields = rows[2].split()
    fields[5] = "x"
    rows[2] = " ".join(fields)
    bad = _write(tmp_path, "bad prior.txt", "\n".join(rows) + "\n")
    exe = Path(sys.executable).parent / "icpslam"
    cmd = [str(exe)] if exe.is_file() else [sys.executable, "-c", "import sys; from icpslam.cli.main import main; "
                                                                  "sys.exit(main())"]  # fmt: skip
    out = tmp_path / "out"
    proc = subprocess.run([*cmd, *_slam3d(sequence, out, bad)], capture_output=True, text=True, timeout=120)
    _assert_clean_failure(proc.returncode, out, proc.stdout, proc.stderr, f"{bad}:3: expected a number in column 6")


# ------------------------------------------------------------------------------------- coverage of the frames


def test_prior_with_fewer_poses_than_frames(sequence: Path, tmp_path: Path) -> None:
    """A prior that covers part of the frames is used where it can be (the others keep the constant-velocity
    guess) and the log says how much; one that covers none of them is an error before anything is written."""
    truth = read_tum_trajectory(sequence / "poses_lidar_tum.txt")
    assert truth.stamps is not None
    # KITTI prior (one pose per frame number) of the first two frames only.
    short = write_kitti_trajectory(tmp_path / "short_kitti.txt", truth.poses[:2])
    out = tmp_path / "short"
    assert main(_slam3d(sequence, out, short)) == 0
    log = (out / "log.txt").read_text()
    assert "odometry prior: poses for 2 of 4 frames" in log
    # TUM prior of the first three stamps only.
    short_tum = write_tum_trajectory(tmp_path / "short_tum.txt", truth.poses[:3], truth.stamps[:3])
    out = tmp_path / "short_tum"
    assert main(_slam3d(sequence, out, short_tum)) == 0
    assert "odometry prior: poses for 3 of 4 frames" in (out / "log.txt").read_text()
    # Covering nothing: frames 2.. with a two-pose KITTI prior; TUM stamps on another clock (the file itself
    # reads fine: the mismatch is one of the pair prior / sequence).
    config = load_config(None, levels=1)
    with pytest.raises(InputError, match=re.escape(f"{short}: the odometry prior covers none of the 2 frames")):
        slam3d(sequence, config, tmp_path / "none1", options={"start": 2}, prior=short, plots=False)
    assert not (tmp_path / "none1").exists()
    clock = write_tum_trajectory(tmp_path / "clock.txt", truth.poses, truth.stamps + 1.7e9)
    assert len(load_prior(clock).poses) == FRAMES
    with pytest.raises(InputError, match=r"covers none of the 4 frames \(prior stamps 1700000000\.000\.\."):
        slam3d(sequence, config, tmp_path / "none2", prior=clock, plots=False)
    assert not (tmp_path / "none2").exists()
    code = main(_slam3d(sequence, tmp_path / "none3", clock))
    assert code == 1 and not (tmp_path / "none3").exists()
