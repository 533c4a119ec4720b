"""The command line: version, help, error mapping, and the commands of the registration core."""

from __future__ import annotations

import bz2
import importlib.abc
import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from icpslam import __version__
from icpslam.cli import entry
from icpslam.cli.main import describe, main
from icpslam.errors import IcpSlamError


def test_version_and_help(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"icpslam {__version__}"
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert "register" in out and "experiment" in out and "demo" in out


def test_console_script_maps_errors_to_one_line_and_exit_1(tmp_path: Path) -> None:
    """An IcpSlamError becomes one line on stderr and exit code 1, no traceback."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("- not a mapping\n")
    code = (
        "import sys; from icpslam.cli.main import app, main;"
        "from icpslam.registration import RegistrationConfig;"
        f"RegistrationConfig.from_yaml({str(bad)!r})"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode != 0 and "ConfigError" in proc.stderr  # raised as a library error...
    # ...and through the CLI: an option out of bounds is a one-line message with exit code 1.
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "icpslam.cli",
            "experiment",
            "table1",
            "--trials",
            "0",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "trials" in lines[0]
    assert "Traceback" not in proc.stderr


def test_usage_error_exit_code(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["experiment", "no-such-command"]) == 2


def test_register_methods_lists_every_option(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["register", "methods"]) == 0
    out = capsys.readouterr().out
    for name in ("max_correspondence_distance", "kernel", "trim_fraction", "degeneracy_threshold"):
        assert name in out


def test_experiment_table1_writes_run_folder(tmp_path: Path) -> None:
    out = tmp_path / "t1"
    assert main(["experiment", "table1", "--trials", "2", "--out", str(out)]) == 0
    for name in ("config.yaml", "metrics.json", "log.txt", "table1.md"):
        assert (out / name).is_file(), name
    metrics = json.loads((out / "metrics.json").read_text())
    # Noise-free: every method exact to 1e-9 (the paper's ICP still had 0.97 / 0.36 deg of error).
    for method in ("point_to_point", "point_to_line", "point_to_plane", "gicp"):
        for n in (500, 1000):
            key = f"{method}_{n}pts_noise0mm"
            assert metrics[f"{key}_converged_fraction"] == 1.0
            assert metrics[f"{key}_max_abs_rot_err_deg"] < 1e-9 * 180 / 3.14159
            assert metrics[f"{key}_max_abs_trans_err_m"] < 1e-9
        assert metrics[f"{method}_500pts_noise10mm_max_abs_rot_err_deg"] < 0.2
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["Table1Config"]["trials"] == 2


def test_registration_showcase_runs_and_reports(tmp_path: Path) -> None:
    # the registration part of `icpslam demo` (the whole demo: tests/test_demo.py)
    from icpslam.demo import registration_showcase

    out = tmp_path / "demo"
    registration_showcase(out)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["corridor_degenerate"] == 1.0
    assert metrics["room_point_to_line_trans_err_m"] < 0.02
    assert metrics["room_point_to_line_iterations"] < metrics["room_point_to_point_iterations"]
    for name in (
        "room_point_to_line.png",
        "room_point_to_point.png",
        "corridor.png",
        "summary.md",
        "config.yaml",
    ):
        assert (out / name).stat().st_size > 0, name


def test_docs_list_every_registration_option() -> None:
    """docs/registration.md's options table must name every field with its current default."""
    from icpslam.registration.config import RegistrationConfig

    doc = (Path(__file__).resolve().parents[1] / "docs" / "registration.md").read_text()
    for row in RegistrationConfig.reference_table():
        assert f"| `{row['name']}` | `{row['default']}` |" in doc, row["name"]


def test_register_pair_on_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import numpy as np

    from icpslam.geometry import se2
    from icpslam.sim.laser2d import LaserModel, room_world, simulate_scan

    laser = LaserModel(range_noise_std=0.0)
    target = simulate_scan(room_world(), [3.6, 2.8, 0.3], laser).points()
    T = se2.from_xytheta([0.1, -0.05, 0.04])
    np.savetxt(tmp_path / "target.txt", target)
    np.savetxt(tmp_path / "source.csv", se2.transform_points(se2.inverse(T), target), delimiter=",")
    out = tmp_path / "run"
    args = ["register", "pair", str(tmp_path / "source.csv"), str(tmp_path / "target.txt")]
    assert main([*args, "--method", "point_to_line", "--out", str(out)]) == 0
    est = np.loadtxt(out / "transform.txt")
    np.testing.assert_allclose(est, T, atol=1e-9)
    assert json.loads((out / "metrics.json").read_text())["status"] == "converged"
    assert main([*args, "--init", "0.1 -0.05 0.04"]) == 0
    assert main([*args, "--init", "1 2"]) == 1
    assert "3 numbers" in capsys.readouterr().err
    (tmp_path / "bad.txt").write_text("1 2\nthree four\n")
    assert main(["register", "pair", str(tmp_path / "bad.txt"), str(tmp_path / "target.txt")]) == 1
    assert "bad.txt" in capsys.readouterr().err
    assert main(["register", "pair", str(tmp_path / "missing.pcd"), str(tmp_path / "target.txt")]) == 1


def test_main_returns_the_code_of_typer_exit(monkeypatch: pytest.MonkeyPatch) -> None:
    import typer

    from icpslam.cli import main as cli

    probe = typer.Typer()

    @probe.command()
    def fail(code: int) -> None:
        raise typer.Exit(code)

    monkeypatch.setattr(cli, "app", probe)
    assert cli.main(["3"]) == 3
    assert cli.main(["0"]) == 0


def test_errors_from_bad_input_are_one_line_and_exit_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Not only IcpSlamError: a truncated compressed log (click turns its EOFError into an abort), an OS error on a
    path, undecodable text. Each is one line and exit code 1; ``--debug`` gives the traceback instead."""
    clf = tmp_path / "cut.clf.bz2"
    clf.write_bytes(
        bz2.compress(b"".join(f"ODOM {i} 0 0 0 0 0 {i}.0 host {i}.0\n".encode() for i in range(20000)))[:400]
    )
    assert main(["slam2d", str(clf), "--out", str(tmp_path / "run"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error:") and "truncated or corrupt" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
    # an error Python raises on a path: named in the message

    assert (
        describe(IsADirectoryError(21, "Is a directory", str(tmp_path)))
        == f"{tmp_path}: is a folder, where a file was expected"
    )
    assert "not UTF-8" in describe(UnicodeDecodeError("utf-8", b"\xff", 0, 1, "invalid start byte"))
    assert "truncated or corrupt" in describe(EOFError("Compressed file ended"))
    # --debug: the traceback, for a bug report
    with pytest.raises(IcpSlamError):
        main(["--debug", "slam2d", str(tmp_path / "missing.clf"), "--out", str(tmp_path / "r2"), "--quiet"])


# ------------------------------------------------------------------------------------------ Ctrl-C


def test_ctrl_c_in_a_command_is_one_line_and_exit_130(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """typer turns a KeyboardInterrupt into exit code 130 and says nothing (CI on 191cac4): main says
    ``interrupted``, and the run folder is not there."""
    import icpslam.runs.slam3d as runs

    def interrupted(*_: object, **__: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(runs, "open_lidar", interrupted)
    assert main(["slam3d", str(tmp_path), "-o", str(tmp_path / "run"), "-q"]) == 130
    assert capsys.readouterr().err.strip() == "interrupted"
    assert not (tmp_path / "run").exists()


def test_ctrl_c_while_the_command_loads_is_exit_130(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The process's entry catches a Ctrl-C during the import of the command modules (CI on 191cac4: a SIGINT
    during a slow start-up killed the process, exit -2, with an import traceback)."""

    class Interrupting(importlib.abc.MetaPathFinder):
        def find_spec(self, name: str, *_: object) -> None:
            if name == "icpslam.cli.main":
                raise KeyboardInterrupt

    monkeypatch.delitem(sys.modules, "icpslam.cli.main")
    monkeypatch.setattr(sys, "meta_path", [Interrupting(), *sys.meta_path])
    assert entry() == 130
    assert capsys.readouterr().err == "interrupted\n"


def test_after_the_command_the_process_ignores_ctrl_c(monkeypatch: pytest.MonkeyPatch) -> None:
    """Once the command has returned its outputs are whole; the interpreter's shutdown restores the default SIGINT
    handler, so a Ctrl-C then would kill a finished run (exit -2): the entry ignores SIGINT from there on."""
    monkeypatch.setattr(sys, "argv", ["icpslam", "--version"])
    before = signal.getsignal(signal.SIGINT)
    try:
        assert entry() == 0
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, before)


def test_ctrl_c_inside_llvmlite_waits_and_is_sent_again(monkeypatch: pytest.MonkeyPatch) -> None:
    """An interrupt that arrives inside llvmlite (numba compiling through LLVM's C callbacks, where an exception
    cannot leave and the process crashed) is not raised there: it is sent again a moment later. Anywhere else it is
    a KeyboardInterrupt, as Python's default handler makes it."""
    import os
    import signal
    import sys
    import time

    from icpslam.cli import on_sigint

    sent: list[tuple[int, int]] = []
    monkeypatch.setattr(os, "kill", lambda pid, sig: sent.append((pid, sig)))
    fake = compile(
        "def callback(handler):\n    handler(2, sys._getframe())\n", f"{os.sep}x{os.sep}llvmlite{os.sep}ee.py", "exec"
    )
    scope: dict[str, object] = {"sys": sys}
    exec(fake, scope)
    scope["callback"](on_sigint)  # type: ignore[operator]
    deadline = time.monotonic() + 5.0
    while not sent and time.monotonic() < deadline:
        time.sleep(0.01)
    assert sent == [(os.getpid(), signal.SIGINT)]
    with pytest.raises(KeyboardInterrupt):
        on_sigint(2, sys._getframe())
