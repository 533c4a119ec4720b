"""Fuzz suite, command line (issue 19): for every command the output-location cases (``--out`` a file, under a
file, in /proc, not empty), a reused ``--out`` (refused, then replaced whole with ``--overwrite``), an interrupted
run (Ctrl-C while the run folder is written, a hard kill's ``*.incomplete`` left behind), the single-file outputs,
and the bad inputs of issue 19's table, run as a user would (``icpslam ...``, in this process).

Each case holds the outcome to one contract (:func:`fuzzing.verdict`): exit code 1 and one line on stderr without a
traceback, ``--out`` untouched (no folder, no ``*.incomplete``); or exit code 0 for a documented warning. The
commands run on small excerpts of the real data in ../shared/data; ``experiment kitti-pairs`` (30 s) and ``demo``
(100 s) are checked on the cases that fail before any work only, which is where their run folder is involved.
"""

from __future__ import annotations

import bz2
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fuzzing import TALLY, leftovers, run_cli, snapshot, verdict

# --------------------------------------------------------------------------------------------- the inputs


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Small inputs cut from ../shared/data (and a few files icpslam writes from them)."""
    from conftest import require_shared_data
    from icpslam.datasets.kitti import read_velodyne_bin
    from icpslam.datasets.trajectory import read_tum_trajectory

    root = require_shared_data()
    d = tmp_path_factory.mktemp("inputs")
    f: dict[str, Path] = {"root": d}
    intel = bz2.decompress((root / "laser2d/intel/intel.clf.bz2").read_bytes()).decode().splitlines(keepends=True)
    f["clf"] = d / "intel.clf"
    f["clf"].write_text("".join(intel[:240]))
    # a map and a trajectory from the log itself, and relations between the trajectory's own stamps
    assert run_cli(["slam2d", f["clf"], "-o", d / "slam2d", "-q"]).code == 0
    f["map"] = d / "slam2d" / "map.yaml"
    f["npz"] = d / "slam2d" / "map.npz"
    f["traj"] = d / "slam2d" / "trajectory_tum.txt"
    t = read_tum_trajectory(f["traj"]).stamps
    assert t is not None
    f["relations"] = d / "small.relations"
    pairs = zip(t[:-5:5], t[5::5], strict=False)
    f["relations"].write_text("".join(f"{a:.6f} {b:.6f} 0.1 0 0 0 0 0.01\n" for a, b in pairs))
    # KITTI 05: two frames, every 8th point
    k05 = root / "lidar3d/kitti_mini/sequences/05"
    seq = d / "kitti" / "05"
    (seq / "velodyne").mkdir(parents=True)
    for name in ("calib.txt", "times.txt", "poses_gt_kitti.txt"):
        shutil.copy(k05 / name, seq / name)
    for k in range(3):
        pts = read_velodyne_bin(k05 / "velodyne" / f"{k:06d}.bin")[::8]
        (seq / "velodyne" / f"{k:06d}.bin").write_bytes(np.ascontiguousarray(pts).tobytes())
    f["kitti"] = seq
    f["bin0"], f["bin1"] = seq / "velodyne/000000.bin", seq / "velodyne/000001.bin"
    f["kitti_gt"] = k05 / "poses_gt_kitti.txt"
    # MR.CLAM: every file, its first lines (about 20 s of the run)
    mr = d / "mrclam"
    mr.mkdir()
    for p in (root / "multirobot/mrclam/Dataset6").iterdir():
        lines = p.read_text().splitlines(keepends=True)
        (mr / p.name).write_text("".join(lines if p.name in ("Barcodes.dat", "Landmark_Groundtruth.dat")
                                         else lines[:2500]))  # fmt: skip
    f["mrclam"] = mr
    # a small landmark world (Bailey's CSV format) for the FastSLAM simulator
    f["world"] = d / "tiny_lm.csv"
    f["world"].write_text("5,5\n10,-5\n15,5\n20,-5\n")
    (d / "tiny_wp.csv").write_text("0,0\n25,0\n")
    f["waypoints"] = d / "wp.txt"
    f["waypoints"].write_text("1 1\n2 1\n")
    f["g2o"] = root / "posegraph/ring/ring.g2o"
    # Bailey's reference run (seed 1): its first 2000 steps (50 s)
    ref = d / "bailey_ref"
    ref.mkdir()
    for p in (root / "multirobot/bailey_reference/seed1").iterdir():
        if p.suffix == ".csv":
            lines = p.read_text().splitlines(keepends=True)
            (ref / p.name).write_text(lines[0] + "".join(ln for ln in lines[1:] if int(ln.split(",", 1)[0]) <= 2000))
        else:
            shutil.copy(p, ref / p.name)
    f["bailey_ref"] = ref
    return f


# ----------------------------------------------------------------------------------------------- the commands


@dataclass(frozen=True)
class Command:
    name: str
    argv: Callable[[dict[str, Path], Path], list[object]]
    """The command line that writes the run folder ``out``."""
    runs: bool = True
    """Cheap enough to run to completion (the reuse and interruption cases)."""


COMMANDS = [
    Command("slam2d", lambda f, o: ["slam2d", f["clf"], "-o", o, "-q"]),
    Command("localize2d", lambda f, o: ["localize2d", f["clf"], "--map", f["map"], "-o", o, "-q", "-n", "4"]),
    Command("map2d", lambda f, o: ["map2d", f["clf"], "-o", o, "-q"]),
    Command("slam3d", lambda f, o: ["slam3d", f["kitti"], "-o", o, "-q", "-n", "2", "--no-plots"]),
    Command(
        "benchmark lidar",
        lambda f, o: ["benchmark", "lidar", f["kitti"], "-o", o, "-n", "2", "--workers", "0", "--no-plots"],
    ),
    Command(
        "fastslam sim",
        lambda f, o: [
            "fastslam",
            "sim",
            "-o",
            o,
            "-q",
            "--no-plots",
            "--world",
            f["world"],
            "--set",
            "sim.n_loops=1",
            "--particles",
            "5",
        ],
    ),
    Command(
        "fastslam mrclam",
        lambda f, o: [
            "fastslam",
            "mrclam",
            f["mrclam"],
            "-o",
            o,
            "-q",
            "--no-plots",
            "--robot",
            "1",
            "--particles",
            "5",
        ],
    ),
    Command(
        "fastslam replay",
        lambda f, o: ["fastslam", "replay", f["bailey_ref"], "-o", o, "-q", "--no-plots", "--particles", "5"],
    ),
    Command(
        "multirobot mrclam",
        lambda f, o: ["multirobot", "mrclam", f["mrclam"], "-o", o, "-q", "--no-plots", "--particles", "5"],
    ),
    Command("multirobot grid", lambda f, o: ["multirobot", "grid", f["npz"], f["npz"], "--init", "0,0,0", "-o", o]),
    Command(
        "sim laser2d",
        lambda f, o: [
            "sim",
            "laser2d",
            "-o",
            o,
            "--world",
            "room",
            "--waypoints",
            f["waypoints"],
            "--laser",
            "rplidar_a1",
        ],
    ),
    Command(
        "sim lidar3d",
        lambda f, o: [
            "sim",
            "lidar3d",
            "-o",
            o,
            "--frames",
            "1",
            "--sensor",
            "vlp16",
            "--no-plots",
            "--length",
            "100",
            "--extent",
            "200",
        ],
    ),
    Command("register pair", lambda f, o: ["register", "pair", f["bin0"], f["bin1"], "--voxel", "1", "-o", o]),
    Command("graph optimize", lambda f, o: ["graph", "optimize", f["g2o"], "-o", o]),
    Command("eval kitti", lambda f, o: ["eval", "kitti", f["kitti_gt"], f["kitti_gt"], "-o", o]),
    Command("eval relations", lambda f, o: ["eval", "relations", f["traj"], f["relations"], "-o", o]),
    Command("experiment table1", lambda f, o: ["experiment", "table1", "--trials", "1", "-o", o]),
    Command("experiment uncertainty", lambda f, o: ["experiment", "uncertainty", "--trials", "2", "-o", o]),
    Command(
        "experiment laserazos",
        lambda f, o: ["experiment", "laserazos", "--every", "300", "--pairs", "xy0.1_th5", "-o", o],
    ),
    Command(
        "experiment multirobot",
        lambda f, o: [
            "experiment",
            "multirobot",
            "--trials",
            "1",
            "--workers",
            "0",
            "--settings",
            "paper",
            "-o",
            o,
            "-q",
            "--no-plots",
        ],
    ),
    Command("experiment kitti-pairs", lambda f, o: ["experiment", "kitti-pairs", "-o", o], runs=False),
    Command("demo", lambda f, o: ["demo", "-o", o, "-q", "--no-plots"], runs=False),
]
RUNS = [c for c in COMMANDS if c.runs]


def check(command: str, kind: str, argv: list[object], expect: str = "error", out: Path | None = None,
          names: tuple[str, ...] = (), before: set[str] | None = None) -> None:  # fmt: skip
    """Run ``icpslam argv``, judge it (:func:`fuzzing.verdict`), count it and fail with the whole outcome."""
    o = run_cli(argv)  # type: ignore[arg-type]
    failure = verdict(o, expect, out, before, names)
    said = [ln for ln in o.stderr_lines if ln.startswith(("error: ", "warning: "))] if failure is None else []
    TALLY.add(command, kind, failure, said)
    assert failure is None, f"{command} / {kind}: {failure}\n{o.describe()}"


# ------------------------------------------------------------------------------------------ output location


@pytest.mark.parametrize("cmd", COMMANDS, ids=[c.name for c in COMMANDS])
def test_unusable_output_locations(cmd: Command, inputs: dict[str, Path], tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    check(cmd.name, "out: is a file", cmd.argv(inputs, afile), names=("afile",))
    assert afile.read_text() == "not a folder"
    check(cmd.name, "out: under a file", cmd.argv(inputs, afile / "run"), names=("afile",))
    check(cmd.name, "out: cannot be created (/proc)", cmd.argv(inputs, Path("/proc/icpslam_fuzz")), names=("/proc",))
    full = tmp_path / "earlier"
    full.mkdir()
    (full / "keep.txt").write_text("an earlier run")
    check(cmd.name, "out: not empty", cmd.argv(inputs, full), out=full, before=snapshot(full), names=("earlier",))
    assert (full / "keep.txt").read_text() == "an earlier run"


@pytest.mark.parametrize("cmd", RUNS, ids=[c.name for c in RUNS])
def test_reused_out_is_refused_then_replaced_whole(cmd: Command, inputs: dict[str, Path], tmp_path: Path) -> None:
    out = tmp_path / "run"
    check(cmd.name, "reused out: first run", cmd.argv(inputs, out), expect="ok")
    (out / "stale_from_an_earlier_run.txt").write_text("old")
    first = snapshot(out)
    if cmd.name == "experiment multirobot":  # resumable by design: the same study into its own --out extends it
        check(cmd.name, "reused out: resumed", cmd.argv(inputs, out), expect="ok")
    else:
        check(cmd.name, "reused out: refused", cmd.argv(inputs, out), out=out, before=first, names=(str(out),))
        assert snapshot(out) == first
    argv = cmd.argv(inputs, out) + ["--restart" if cmd.name == "experiment multirobot" else "--overwrite"]
    check(cmd.name, "reused out: --overwrite", argv, expect="ok")
    assert not (out / "stale_from_an_earlier_run.txt").exists(), "--overwrite kept a file of the earlier run"
    assert not leftovers(out, snapshot(out)), leftovers(out, snapshot(out))


@pytest.mark.parametrize("cmd", RUNS, ids=[c.name for c in RUNS])
def test_interrupted_runs_leave_nothing(
    cmd: Command, inputs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C while the run folder is being written (after its first file): exit code 130, nothing at --out. Then a
    hard kill's staging folder (``OUT.incomplete``) is removed by the next run into the same --out."""
    out = tmp_path / "run"
    real_fsync = os.fsync
    calls = {"n": 0}

    def interrupt_on_second_file(fd: int) -> None:
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        real_fsync(fd)

    with monkeypatch.context() as m:
        m.setattr(os, "fsync", interrupt_on_second_file)
        o = run_cli(cmd.argv(inputs, out))
    left = leftovers(out)
    stale = out.with_name(out.name + ".incomplete")
    if cmd.name == "experiment multirobot":  # resumable by design: the next run continues from OUT.incomplete
        left = [p for p in left if p != str(stale)]
    failure = None if o.code == 130 and not left and o.escaped is None else f"exit {o.code}, left {left}"
    TALLY.add(cmd.name, "interrupted while writing", failure)
    assert failure is None, o.describe()
    if cmd.name == "experiment multirobot":
        check(cmd.name, "interrupted study resumed", cmd.argv(inputs, out), expect="ok")
        assert not stale.exists() and (out / "study.json").is_file()
        return
    stale.mkdir()
    (stale / "half_written.txt").write_text("from a run that was killed")
    check(cmd.name, "killed run's .incomplete left", cmd.argv(inputs, out), expect="ok")
    assert not stale.exists() and not (out / "half_written.txt").exists()


def test_ctrl_c_during_slam3d_leaves_nothing(inputs: dict[str, Path], tmp_path: Path) -> None:
    """A real SIGINT (issue 19's example: slam3d left trajectories and map.ply without config.yaml, metrics.json
    and log.txt): sent once the run is under way, the process exits 130 and --out does not exist.

    "Under way" is known, not guessed: the process loads the command and the run's modules, says so on stderr, then
    runs the command through the same entry as the console script. (A fixed wait, as before, was load-dependent:
    CI on 191cac4 sent the signal during the start-up's imports and failed. Ctrl-C there is
    tests/test_cli.py's.)"""
    out = tmp_path / "run"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    start = ("import sys; import icpslam.cli.main, icpslam.runs.slam3d; from icpslam.cli import entry; "
             "sys.stderr.write('loaded\\n'); sys.exit(entry())")  # fmt: skip
    argv = [sys.executable, "-c", start, "slam3d", str(inputs["kitti"]), "-o", str(out), "--no-plots"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    loaded = proc.stderr.readline()
    assert loaded == "loaded\n", loaded + proc.stderr.read()
    time.sleep(0.3)  # into the run (the first scan's search alone takes longer), or writing if it is that far
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    left = leftovers(out)
    failure = (
        None if proc.returncode in (130, 0) and not (proc.returncode == 130 and left) else f"exit {proc.returncode}"
    )
    if proc.returncode == 0:
        failure = None if (out / "metrics.json").is_file() and not leftovers(out, snapshot(out)) else "half a run"
    if proc.returncode == 130 and "interrupted" not in err:
        failure = "exit 130 without its message"
    TALLY.add("slam3d", "SIGINT (real signal)", failure)
    assert failure is None and "Traceback" not in err, err


# ------------------------------------------------------------------------------------------ single files


SINGLE_FILES: list[tuple[str, Callable[[dict[str, Path], Path], list[object]]]] = [
    ("graph optimize --output", lambda f, p: ["graph", "optimize", f["g2o"], "--output", p]),
    ("graph optimize --plot", lambda f, p: ["graph", "optimize", f["g2o"], "--plot", p]),
    ("graph convert", lambda f, p: ["graph", "convert", f["g2o"], p]),
    ("report --out", lambda f, p: ["report", f["root"] / "slam2d", "--out", p]),
    ("report --rerun", lambda f, p: ["report", f["root"] / "slam2d", "--out", p.parent / "r.html", "--rerun", p]),
    ("config reference --out", lambda f, p: ["config", "reference", "--out", p]),
]


SUFFIX = {"graph optimize --plot": ".png", "report --out": ".html", "report --rerun": ".rrd",
          "config reference --out": ".md"}  # fmt: skip


@pytest.mark.parametrize(("name", "argv"), SINGLE_FILES, ids=[n for n, _ in SINGLE_FILES])
def test_single_file_outputs(
    name: str, argv: Callable[[dict[str, Path], Path], list[object]], inputs: dict[str, Path], tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    afile = tmp_path / "afile"
    afile.write_text("x")
    suffix = SUFFIX.get(name, ".g2o")
    check(name, "out: is a folder", argv(inputs, tmp_path), names=(str(tmp_path),))
    check(name, "out: under a file", argv(inputs, afile / f"x{suffix}"), names=("afile",))
    check(name, "out: cannot be created (/proc)", argv(inputs, Path(f"/proc/icpslam_fuzz{suffix}")), names=("/proc",))
    target = tmp_path / f"earlier{suffix}"
    target.write_text("an earlier file")
    real_replace = os.replace

    def interrupt_before_rename(src: str, dst: str) -> None:  # the last step of an atomic write
        if Path(dst) == target:
            raise KeyboardInterrupt
        real_replace(src, dst)

    with monkeypatch.context() as m:
        m.setattr(os, "replace", interrupt_before_rename)
        o = run_cli(argv(inputs, target))
    partial = [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]
    failure = None if o.code == 130 and target.read_text() == "an earlier file" and not partial else "overwritten"
    TALLY.add(name, "interrupted while writing", failure)
    assert failure is None, f"{o.describe()} {partial}"
    check(name, "replaces an earlier file", argv(inputs, target), expect="ok")
    assert target.read_bytes() != b"an earlier file"


# ----------------------------------------------------------------------------------------------- bad inputs

BINARY = bytes(range(256)) * 8


def _write(d: Path, name: str, content: str | bytes) -> Path:
    p = d / name
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_bytes(content.encode() if isinstance(content, str) else content)
    return p


def _mkdir(d: Path, name: str) -> Path:
    (d / name).mkdir(parents=True)
    return d / name


def _copy_dir(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def _clf_edit(f: dict[str, Path], edit: Callable[[list[str]], list[str]], which: str = "FLASER") -> str:
    """The log with the first ``which`` line's fields edited."""
    lines = f["clf"].read_text().splitlines()
    k = next(i for i, ln in enumerate(lines) if ln.startswith(which))
    lines[k] = " ".join(edit(lines[k].split()))
    return "\n".join(lines) + "\n"


def _flaser(index_after_ranges: int, value: str) -> Callable[[list[str]], list[str]]:
    def edit(t: list[str]) -> list[str]:
        t[2 + int(t[1]) + index_after_ranges] = value
        return t

    return edit


def _mrclam_edit(f: dict[str, Path], d: Path, name: str, edit: Callable[[list[str]], list[str]]) -> Path:
    """A copy of the MR.CLAM excerpt whose file ``name`` has its tenth data line edited."""
    dst = _copy_dir(f["mrclam"], d / f"mrclam_{name}")
    lines = (dst / name).read_text().splitlines()
    k = [i for i, ln in enumerate(lines) if ln.strip() and not ln.startswith("#")][10]
    lines[k] = "\t".join(edit(lines[k].split()))
    (dst / name).write_text("\n".join(lines) + "\n")
    return dst


def _with_file(d: Path, src: Path, name: str, content: str | bytes) -> Path:
    """A copy of the folder ``src`` with its file ``name`` replaced."""
    dst = _copy_dir(src, d / f"{src.name}_{name.replace('/', '_')}")
    (dst / name).unlink()
    _write(dst, name, content)
    return dst


def _kitti_tr(f: dict[str, Path], scale: float) -> str:
    lines = (f["kitti"] / "calib.txt").read_text().splitlines()
    out = []
    for ln in lines:
        if ln.startswith("Tr"):
            v = np.array(ln.split()[1:], dtype=float).reshape(3, 4)
            v[:, :3] *= scale
            ln = "Tr: " + " ".join(f"{x:.12e}" for x in v.reshape(-1))
        out.append(ln)
    return "\n".join(out) + "\n"


def _map_with(f: dict[str, Path], d: Path, **values: str) -> Path:
    dst = _copy_dir(f["map"].parent, d / ("map_" + "_".join(values)))
    text = (dst / "map.yaml").read_text().splitlines()
    (dst / "map.yaml").write_text(
        "\n".join(f"{k}: {values[k]}" if (k := ln.split(":")[0]) in values else ln for ln in text) + "\n"
    )
    return dst / "map.yaml"


Case = tuple[str, str, Callable[[dict[str, Path], Path, Path], list[object]], str, tuple[str, ...]]
"""(command, kind, argv from (inputs, a work folder, out), expect, names the error line must contain one of)."""

BAD_INPUTS: list[Case] = [
    # undecodable text: a binary file given as g2o, config YAML, calib.txt, MR.CLAM .dat, map YAML, log, waypoints
    ("graph optimize", "binary content", lambda f, d, o: ["graph", "optimize", _write(d, "bin.g2o", BINARY)], "error",
     ("bin.g2o",)),
    ("graph info", "binary content", lambda f, d, o: ["graph", "info", _write(d, "bin.g2o", BINARY)], "error",
     ("bin.g2o",)),
    ("slam2d", "binary content", lambda f, d, o: ["slam2d", f["clf"], "-o", o, "-c", _write(d, "c.yaml", BINARY)],
     "error", ("c.yaml",)),
    ("slam2d", "binary content", lambda f, d, o: ["slam2d", _write(d, "bin.clf", BINARY), "-o", o], "error",
     ("bin.clf",)),
    ("slam3d", "binary content", lambda f, d, o: ["slam3d", _with_file(d, f["kitti"], "calib.txt", BINARY), "-o", o],
     "error", ("calib.txt",)),
    ("register pair", "binary content", lambda f, d, o: ["register", "pair", f["bin0"], f["bin1"], "--config",
                                                         _write(d, "r.yaml", BINARY)], "error", ("r.yaml",)),
    ("fastslam mrclam", "binary content", lambda f, d, o: [
        "fastslam", "mrclam", _with_file(d, f["mrclam"], "Robot1_Measurement.dat", BINARY), "-o", o, "--robot", "1"],
     "error", ("Robot1_Measurement.dat",)),
    ("localize2d", "binary content", lambda f, d, o: ["localize2d", f["clf"], "--map", _write(d, "m.yaml", BINARY),
                                                      "-o", o], "error", ("m.yaml",)),
    ("sim laser2d", "binary content", lambda f, d, o: ["sim", "laser2d", "-o", o, "--waypoints",
                                                       _write(d, "wp.txt", BINARY)], "error", ("wp.txt",)),
    ("eval relations", "binary content", lambda f, d, o: ["eval", "relations", f["traj"], _write(d, "b.relations",
                                                                                                   BINARY)],
     "error", ("b.relations",)),
    ("report", "binary content", lambda f, d, o: [
        "report", _with_file(d, f["root"] / "slam2d", "metrics.json", BINARY), "--out", o / "r.html"], "error",
     ("metrics.json",)),
    # a folder or an unreadable file where a file should be
    ("slam2d", "folder in place of a file", lambda f, d, o: ["slam2d", _mkdir(d, "a.clf"), "-o", o],
     "error", ("a.clf",)),
    ("slam3d", "folder in place of a file", lambda f, d, o: [
        "slam3d", (lambda s: ((s / "calib.txt").unlink(), (s / "calib.txt").mkdir(), s)[2])(
            _copy_dir(f["kitti"], d / "k")), "-o", o], "error", ("calib.txt",)),
    ("eval kitti", "folder in place of a file", lambda f, d, o: ["eval", "kitti", _mkdir(d, "adir"), f["kitti_gt"]],
     "error", ("adir",)),
    # degenerate values
    ("slam3d", "degenerate values", lambda f, d, o: [
        "slam3d", _with_file(d, f["kitti"], "calib.txt", _kitti_tr(f, 0.0)), "-o", o], "error", ("calib.txt",)),
    ("slam3d", "silently accepted", lambda f, d, o: [
        "slam3d", _with_file(d, f["kitti"], "calib.txt", _kitti_tr(f, 2.0)), "-o", o], "error", ("calib.txt",)),
    ("register pair", "degenerate values", lambda f, d, o: [
        "register", "pair", _write(d, "zero.pcd", "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n"
                                   "WIDTH 0\nHEIGHT 1\nPOINTS 0\nDATA ascii\n"), f["bin1"]], "error", ("zero.pcd",)),
    ("localize2d", "degenerate values", lambda f, d, o: [
        "localize2d", f["clf"], "--map", _map_with(f, d, origin="[.nan, .nan, 0.0]"), "-o", o], "error",
     ("map.yaml",)),
    ("slam2d", "degenerate values", lambda f, d, o: ["slam2d", _write(d, "odo.clf", _clf_edit(f, _flaser(4, "1e300"))),
                                                     "-o", o], "error", ("odo.clf",)),
    ("slam2d", "degenerate values", lambda f, d, o: [
        "slam2d", _write(d, "jump.clf", "".join(
            ln if not ln.startswith("FLASER") or k < 150 else " ".join(_flaser(3, "1e7")(ln.split())) + "\n"
            for k, ln in enumerate(f["clf"].read_text().splitlines(keepends=True)))), "-o", o], "error", ("jump.clf",)),
    ("map2d", "degenerate values", lambda f, d, o: ["map2d", f["clf"], "-o", o, "--resolution", "1e-6"], "error",
     ("intel.clf", "resolution")),
    ("map2d", "degenerate values", lambda f, d, o: ["map2d", f["clf"], "-o", o, "--resolution", "nan"], "error",
     ("resolution",)),
    ("multirobot mrclam", "degenerate values", lambda f, d, o: ["multirobot", "mrclam", f["mrclam"], "-o", o,
                                                                "--duration", "-5"], "error", ("duration",)),
    ("multirobot grid", "degenerate values", lambda f, d, o: ["multirobot", "grid", f["npz"], f["npz"], "--init",
                                                              "1e12,0,0", "-o", o], "error", ("--init", "grid")),
    ("register pair", "degenerate values", lambda f, d, o: ["register", "pair", f["bin0"], f["bin1"], "--voxel",
                                                            "-1"], "error", ("--voxel",)),
    ("register pair", "degenerate values", lambda f, d, o: ["register", "pair", f["bin0"], f["bin1"], "--voxel",
                                                            "nan"], "error", ("--voxel",)),
    ("register pair", "degenerate values", lambda f, d, o: ["register", "pair", f["bin0"], f["bin1"], "--init",
                                                            "nan,0,0,0,0,0"], "error", ("--init",)),
    ("graph optimize", "degenerate values", lambda f, d, o: ["graph", "optimize", f["g2o"], "--f-star", "0"], "error",
     ("f*", "f-star")),
    ("fastslam sim", "degenerate values", lambda f, d, o: ["fastslam", "sim", "-o", o, "--seed", "-1"], "error",
     ("--seed",)),
    ("sim lidar3d", "degenerate values", lambda f, d, o: ["sim", "lidar3d", "-o", o, "--frames", "1", "--extent",
                                                          "1e7"], "error", ("--extent",)),
    ("sim lidar3d", "degenerate values", lambda f, d, o: ["sim", "lidar3d", "-o", o, "--frames", "1", "--length",
                                                          "1e9"], "error", ("--length",)),
    ("experiment multirobot", "degenerate values", lambda f, d, o: ["experiment", "multirobot", "-o", o, "--settings",
                                                                    "obs_x0", "--workers", "0"], "error",
     ("obs_x0",)),
    ("experiment table1", "degenerate values", lambda f, d, o: ["experiment", "table1", "-o", o, "--side", "1e300"],
     "error", ("side",)),
    # huge values (an exploratory pass of 1e300 / 1e12 on every numeric option found these)
    ("sim laser2d", "huge", lambda f, d, o: ["sim", "laser2d", "-o", o, "--start-stamp", "1e300"], "error",
     ("--start-stamp",)),
    ("sim lidar3d", "huge", lambda f, d, o: ["sim", "lidar3d", "-o", o, "--length", "1e300"], "error", ("--length",)),
    ("sim lidar3d", "huge", lambda f, d, o: ["sim", "lidar3d", "-o", o, "--laps", "1000000000000"], "error",
     ("--laps",)),
    ("graph optimize", "huge", lambda f, d, o: ["graph", "optimize", f["g2o"], "-o", o, "--max-iterations",
                                                "1000000000000"], "error", ("--max-iterations",)),
    ("fastslam sim", "huge", lambda f, d, o: ["fastslam", "sim", "-o", o, "--particles", "1000000000000"], "error",
     ("n_particles",)),
    ("benchmark lidar", "huge", lambda f, d, o: ["benchmark", "lidar", f["kitti"], "-o", o, "--workers",
                                                 "1000000000000"], "error", ("--workers",)),
    ("experiment table1", "huge", lambda f, d, o: ["experiment", "table1", "-o", o, "--trials", "1000000000000"],
     "error", ("--trials",)),
    # truncated compressed input
    ("slam2d", "truncated compressed input", lambda f, d, o: [
        "slam2d", _write(d, "cut.clf.bz2", bz2.compress(f["clf"].read_bytes())[:3000]), "-o", o], "error",
     ("cut.clf.bz2",)),
    ("graph optimize", "truncated compressed input", lambda f, d, o: [
        "graph", "optimize", _write(d, "cut.g2o.bz2", bz2.compress(f["g2o"].read_bytes())[:3000])], "error",
     ("cut.g2o.bz2",)),
    ("graph optimize", "truncated compressed input", lambda f, d, o: ["graph", "optimize", _write(d, "x.g2o.bz2",
                                                                                                   BINARY)],
     "error", ("x.g2o.bz2",)),
    # silently accepted before
    ("slam2d", "silently accepted", lambda f, d, o: ["slam2d", _write(d, "nan.clf", _clf_edit(f, _flaser(6, "nan"))),
                                                     "-o", o], "error", ("nan.clf",)),
    ("slam2d", "silently accepted", lambda f, d, o: [
        "slam2d", _write(d, "count.clf", _clf_edit(f, lambda t: [t[0], str(int(t[1]) - 1), *t[2:]])), "-o", o],
     "error", ("count.clf",)),
    ("slam2d", "silently accepted", lambda f, d, o: [
        "slam2d", _write(d, "zeros.clf", "".join(
            " ".join([t[0], t[1], *["0"] * int(t[1]), *t[2 + int(t[1]):]]) + "\n" if (t := ln.split())[0] == "FLASER"
            else ln for ln in f["clf"].read_text().splitlines(keepends=True))), "-o", o], "error", ("zeros.clf",)),
    ("slam2d", "silently accepted", lambda f, d, o: [
        "slam2d", _write(d, "fov.clf", "PARAM laser_front_laser_fov -180 0 nohost 0\n" + f["clf"].read_text()), "-o",
        o], "error", ("fov.clf",)),
    ("slam2d", "messages", lambda f, d, o: [
        "slam2d", _write(d, "zfov.clf", "PARAM laser_front_laser_fov 0 0 nohost 0\n" + f["clf"].read_text()), "-o",
        o], "error", ("zfov.clf",)),
    ("slam2d", "messages", lambda f, d, o: ["slam2d", _write(d, "onan.clf", _clf_edit(f, _flaser(3, "nan"))), "-o", o],
     "error", ("onan.clf",)),
    ("map2d", "silently accepted", lambda f, d, o: [
        "map2d", _write(d, "noscan.clf", "".join(ln for ln in f["clf"].read_text().splitlines(keepends=True)
                                                   if not ln.startswith("FLASER"))), "-o", o], "error",
     ("noscan.clf",)),
    ("slam2d", "silently accepted", lambda f, d, o: [
        "slam2d", f["clf"], "-o", o, "-c", _write(d, "mm.yaml", "scan:\n  min_range: 40\n  max_range: 30\n")],
     "error", ("min_range",)),
    ("slam2d", "silently accepted", lambda f, d, o: ["slam2d", f["clf"], "-o", o, "-c",
                                                     _write(d, "unk.yaml", "bogus_section:\n  a: 1\n")], "error",
     ("bogus_section",)),
    ("sim laser2d", "silently accepted", lambda f, d, o: ["sim", "laser2d", "-o", o, "--storage", "foo"], "error",
     ("storage", "foo")),
    ("sim laser2d", "silently accepted", lambda f, d, o: [
        "sim", "laser2d", "-o", o, "--world", "room", "--waypoints", _write(d, "out.txt", "1 1\n5000 5000\n")],
     "error", ("out.txt",)),
    ("fastslam mrclam", "silently accepted", lambda f, d, o: [
        "fastslam", "mrclam", _mrclam_edit(f, d, "Robot1_Measurement.dat", lambda t: [t[0], t[1], "-" + t[2], t[3]]),
        "-o", o, "--robot", "1"], "error", ("Robot1_Measurement.dat",)),
    ("fastslam mrclam", "silently accepted", lambda f, d, o: [
        "fastslam", "mrclam", _with_file(d, f["mrclam"], "Barcodes.dat", (f["mrclam"] / "Barcodes.dat").read_text()
                                         + "99\t14\n"), "-o", o, "--robot", "1"], "error", ("Barcodes.dat",)),
    ("fastslam mrclam", "silently accepted", lambda f, d, o: [
        "fastslam", "mrclam", _mrclam_edit(f, d, "Robot1_Odometry.dat", lambda t: [f"{float(t[0]) - 100:.3f}", *t[1:]]),
        "-o", o, "--robot", "1"], "error", ("Robot1_Odometry.dat",)),
    ("graph optimize", "silently accepted", lambda f, d, o: [
        "graph", "optimize", _write(d, "two.g2o", "EDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\nEDGE_SE2 5 6 1 0 0 1 0 0 1 0 1\n")],
     "error", ("two.g2o",)),
    ("graph optimize", "edges only (SE-Sync's files)", lambda f, d, o: [
        "graph", "optimize", _write(d, "edges.g2o", "".join(ln for ln in f["g2o"].read_text().splitlines(keepends=True)
                                                           if ln.startswith("EDGE")))], "ok", ()),
    ("localize2d", "silently accepted", lambda f, d, o: [
        "localize2d", f["clf"], "--map", _map_with(f, d, occupied_thresh="0.1", free_thresh="0.6"), "-o", o],
     "error", ("map.yaml",)),
    ("map2d", "silently accepted", lambda f, d, o: ["map2d", f["clf"], "-o", o, "--set", "occupied_thresh=0.1",
                                                    "--set", "free_thresh=0.6"], "error", ("thresh",)),
    # folders created before the checks: every error above left --out untouched; these fail on the input early
    ("experiment laserazos", "folder created before checks", lambda f, d, o: ["experiment", "laserazos", "-o", o,
                                                                              "--every", "0"], "error", ("every",)),
    ("multirobot mrclam", "folder created before checks", lambda f, d, o: ["multirobot", "mrclam", d / "nope", "-o",
                                                                           o], "error", ("nope",)),
    ("map2d", "folder created before checks", lambda f, d, o: ["map2d", d / "nope.clf", "-o", o], "error",
     ("nope.clf",)),
    ("slam2d", "messages", lambda f, d, o: ["slam2d", f["clf"], "-o", o, "--scan-topic", "/x"], "error",
     ("intel.clf",)),
]  # fmt: skip


@pytest.mark.parametrize("case", BAD_INPUTS, ids=[f"{c[0]}: {c[1]} {k}" for k, c in enumerate(BAD_INPUTS)])
def test_bad_inputs(case: Case, inputs: dict[str, Path], tmp_path: Path) -> None:
    command, kind, argv, expect, names = case
    out = tmp_path / "run"
    check(command, kind, argv(inputs, tmp_path / "work", out), expect, out if expect == "error" else None, names)


def test_broken_bag_index_is_repaired_or_refused(inputs: dict[str, Path], tmp_path: Path) -> None:
    """A ROS 1 bag cut off before its index: read by scanning its chunks (as rosbag reindex does), with a warning;
    cut inside its only chunk: refused with the reason, in one line."""
    from rosbags.rosbag1 import Reader, Writer

    from icpslam.datasets.laserscan import load_laser2d
    from icpslam.datasets.rosbag2d import write_rosbag

    one_chunk = write_rosbag(tmp_path / "sim.bag", load_laser2d(inputs["clf"]), storage="ros1")
    chunky = tmp_path / "chunky.bag"
    with Reader(one_chunk) as r, Writer(chunky) as w:
        w.chunk_threshold = 50_000  # a long recording has many chunks (rosbag's default: 768 KiB)
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, md5sum=c.digest) for c in r.connections
        }
        for c, t, raw in r.messages():
            w.write(conns[c.id], t, raw)
    data = chunky.read_bytes()
    cut = _write(tmp_path, "cut.bag", data[: len(data) * 2 // 3])
    out = tmp_path / "run"
    o = run_cli(["slam2d", cut, "-o", out, "-q"])
    failure = verdict(o, "ok", out)
    if failure is None and not any("recovered by scanning the chunks" in ln for ln in o.stderr_lines):
        failure = "no warning"
    TALLY.add("slam2d", "bag with a broken index (repaired, warning)", failure)
    assert failure is None, o.describe()
    assert "recovered by scanning the chunks" in (out / "log.txt").read_text()
    raw = one_chunk.read_bytes()
    check("slam2d", "bag with a broken index (refused)", ["slam2d", _write(tmp_path, "cut1.bag", raw[: len(raw) // 2]),
                                                           "-o", tmp_path / "run2"], out=tmp_path / "run2",
          names=("cut1.bag",))  # fmt: skip


# ------------------------------------------------------------------------------------------ option values


def _numeric_options(command: str) -> list[tuple[str, type]]:
    """(option name, int or float) of every numeric option of ``icpslam COMMAND``, from the command's signature."""
    import typing

    import typer.main
    from typer.models import OptionInfo

    from icpslam.cli.main import app

    node: Any = typer.main.get_command(app)
    for part in command.split():
        node = node.commands[part] if part in getattr(node, "commands", {}) else node
    out = []
    for name, hint in typing.get_type_hints(node.callback, include_extras=True).items():
        if typing.get_origin(hint) is not typing.Annotated:
            continue
        base, *meta = typing.get_args(hint)
        kinds = {t for t in typing.get_args(base) or (base,) if t in (int, float)}
        info = next((m for m in meta if isinstance(m, OptionInfo)), None)
        if not kinds or info is None:
            continue
        decls = [d for d in (info.param_decls or ()) if d.startswith("--")] or [f"--{name.replace('_', '-')}"]
        out.append((decls[0], float if float in kinds else int))
    return out


OPTION_CASES = [
    (cmd, option, value)
    for cmd in COMMANDS
    for option, kind in _numeric_options(cmd.name)
    for value in (("-1", "nan", "inf") if kind is float else ("-1",))
]


@pytest.mark.parametrize(("cmd", "option", "value"), OPTION_CASES,
                         ids=[f"{c.name} {o}={v}" for c, o, v in OPTION_CASES])  # fmt: skip
def test_numeric_options_are_validated_before_work(
    cmd: Command, option: str, value: str, inputs: dict[str, Path], tmp_path: Path
) -> None:
    """Every numeric option of every command: a negative, NaN or infinite value is one line and exit code 1 (the
    option's bound, or the bound of the config field it sets), before any work and without a run folder."""
    out = tmp_path / "run"
    argv = cmd.argv(inputs, out)
    if option in argv:  # the option is already part of the command line: replace its value
        k = argv.index(option)
        argv = argv[:k] + argv[k + 2 :]
    check(cmd.name, f"option value {'-1' if value == '-1' else 'nan / inf'}", [*argv, option, value], out=out,
          names=(option, option.lstrip("-").replace("-", "_")[:6]))  # fmt: skip


# ------------------------------------------------------------------------------------ ROS nodes, --bag-out

ROS_CASES: list[Case] = [
    ("ros slam2d", "binary content", lambda f, d, o: ["ros", "slam2d", "--config", _write(d, "c.yaml", BINARY)],
     "error", ("c.yaml",)),
    ("ros slam2d", "unknown config field", lambda f, d, o: ["ros", "slam2d", "--set", "bogus=1"], "error",
     ("bogus",)),
    ("ros slam2d", "option value nan / inf", lambda f, d, o: ["ros", "slam2d", "--set", "node.queue_size=-1"],
     "error", ("queue_size",)),
    ("ros localize2d", "missing file", lambda f, d, o: ["ros", "localize2d", "--map", d / "nope.yaml"], "error",
     ("nope.yaml",)),
    ("ros localize2d", "binary content", lambda f, d, o: ["ros", "localize2d", "--map", _write(d, "m.yaml", BINARY)],
     "error", ("m.yaml",)),
    ("ros localize2d", "degenerate values", lambda f, d, o: [
        "ros", "localize2d", "--map", _map_with(f, d, origin="[.nan, .nan, 0.0]")], "error", ("map.yaml",)),
    ("ros slam3d", "unknown config field", lambda f, d, o: ["ros", "slam3d", "--set", "mim.bogus=1"], "error",
     ("bogus",)),
    ("ros slam3d", "silently accepted", lambda f, d, o: ["ros", "slam3d", "--config",
                                                         _write(d, "u.yaml", "bogus_section:\n  a: 1\n")], "error",
     ("bogus_section",)),
]  # fmt: skip


@pytest.mark.parametrize("case", ROS_CASES, ids=[f"{c[0]}: {c[1]} {k}" for k, c in enumerate(ROS_CASES)])
def test_ros_nodes_refuse_bad_input_before_they_start(
    case: Case, inputs: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``icpslam ros ...``: a bad config, --set or map is one line before the node starts (a node waits for a ROS
    master: an error found only then would reach the user once roscore runs). Starting the node fails the case."""
    import icpslam.ros.ros1 as ros1

    def started(*args: object, **kwargs: object) -> None:
        raise AssertionError("the node was started: the bad input was not refused before")

    monkeypatch.setattr(ros1, "run_node", started)
    command, kind, argv, expect, names = case
    check(command, kind, argv(inputs, tmp_path / "work", None), expect, None, names)  # type: ignore[arg-type]


LIVE = [c for c in COMMANDS if c.name in ("slam2d", "slam3d")]


@pytest.mark.parametrize("cmd", LIVE, ids=[c.name for c in LIVE])
def test_bag_out_and_viz_save_locations_are_checked_before_work(
    cmd: Command, inputs: dict[str, Path], tmp_path: Path
) -> None:
    """``--bag-out`` (a bag folder) and ``--viz-save`` (a Rerun recording) of slam2d and slam3d: a location that
    cannot be written is an error before the run (and no --out)."""
    afile = tmp_path / "afile"
    afile.write_text("x")
    out = tmp_path / "run"
    base = [*cmd.argv(inputs, out), "--bag-out"]
    check(cmd.name, "bag-out: under a file", [*base, afile / "bag"], out=out, names=("afile",))
    check(cmd.name, "bag-out: cannot be created (/proc)", [*base, "/proc/icpslam_bag"], out=out, names=("/proc",))
    check(cmd.name, "bag-out: exists", [*base, afile], out=out, names=("afile",))
    assert afile.read_text() == "x"
    base = [*cmd.argv(inputs, out), "--viz-save"]
    check(cmd.name, "viz-save: under a file", [*base, afile / "x.rrd"], out=out, names=("afile",))
    check(cmd.name, "viz-save: cannot be created (/proc)", [*base, "/proc/icpslam.rrd"], out=out, names=("/proc",))
    check(cmd.name, "viz-save: is a folder", [*base, tmp_path], out=out, names=(str(tmp_path),))


def test_ros_node_stopped_before_a_master_answers(tmp_path: Path) -> None:
    """``icpslam ros slam2d`` with no ROS master, stopped by Ctrl-C while it waits for one: one error line saying
    so, exit code 1 and no traceback (rospy's ROSInitException was an 'internal error')."""
    from conftest import skip_unless_required
    from icpslam.ros.ros1 import RosUnavailableError, import_rospy
    from rosharness import free_port

    try:
        import_rospy()
    except (RosUnavailableError, ImportError) as exc:
        skip_unless_required(f"ROS 1 not installed ({exc}); `make ros` installs it", "the ROS node tests to run")
    env = {**os.environ, "ROS_MASTER_URI": f"http://127.0.0.1:{free_port()}", "ROS_HOME": str(tmp_path),
           "ROS_LOG_DIR": str(tmp_path / "log"), "PYTHONUNBUFFERED": "1"}  # fmt: skip
    # Signalled once the modules are loaded (the process says so) and then 4 s on, while it waits for the master,
    # which it does for ever: a fixed 4 s from the start, as before, can fall in the start-up's imports on a loaded
    # machine, where Ctrl-C is rightly 'interrupted', exit 130 (tests/test_cli.py).
    start = ("import sys; import icpslam.cli.main, icpslam.ros.ros1 as r; r.import_rospy(); "
             "from icpslam.cli import entry; sys.stderr.write('loaded\\n'); sys.exit(entry())")  # fmt: skip
    argv = [sys.executable, "-c", start, "ros", "slam2d"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    assert proc.stderr is not None
    loaded = proc.stderr.readline()
    assert loaded == "loaded\n", loaded + proc.stderr.read()
    time.sleep(4.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    ours = [ln for ln in err.splitlines() if ln.startswith("error:")]  # rospy logs its retries itself
    ok = proc.returncode == 1 and "Traceback" not in err and len(ours) == 1 and "roscore" in ours[0]
    TALLY.add("ros slam2d", "SIGINT (real signal)", None if ok else f"exit {proc.returncode}", ours)
    assert ok, err
