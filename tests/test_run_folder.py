"""The run folder: written whole or not at all, checked before work, replaced whole with overwrite."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from icpslam.config import Config, field
from icpslam.errors import OutputError
from icpslam.runs.folder import STAGING_SUFFIX, RunFolder, check_output_location


class _Cfg(Config):
    voxel: float = field(0.5, "voxel size", "m", gt=0)


def _write_run(folder: RunFolder) -> None:
    folder.save_config(_Cfg(), extra={"input": {"path": "x"}})
    folder.save_metrics({"ate_rmse_m": 0.5, "bad_m": float("nan")})
    folder.write_text("trajectory_tum.txt", "0 0 0 0 0 0 0 1\n")
    folder.log("done")


def test_a_finished_run_appears_whole(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b" / "run"  # parents are created
    with RunFolder(out) as folder:
        _write_run(folder)
        assert not out.exists() and folder.staging.is_dir()  # nothing at --out while the run goes
    assert sorted(p.name for p in out.iterdir()) == ["config.yaml", "log.txt", "metrics.json", "trajectory_tum.txt"]
    assert json.loads((out / "metrics.json").read_text()) == {"ate_rmse_m": 0.5, "bad_m": None}
    assert (out / "log.txt").read_text() == "done\n"
    assert not folder.staging.exists()


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_a_failed_or_interrupted_run_leaves_nothing(tmp_path: Path, error: BaseException) -> None:
    out = tmp_path / "new" / "run"
    with pytest.raises(type(error)), RunFolder(out) as folder:
        _write_run(folder)
        raise error
    assert not out.exists() and not folder.staging.exists()
    assert not (tmp_path / "new").exists()  # the parent it created is removed too


def test_existing_folder_is_refused_unless_overwrite_which_replaces_it_whole(tmp_path: Path) -> None:
    out = tmp_path / "run"
    out.mkdir()
    (out / "keyframes_tum.txt").write_text("from an earlier run\n")
    with pytest.raises(OutputError, match=r"not empty.*--overwrite"):
        RunFolder(out)
    assert (out / "keyframes_tum.txt").is_file()  # refused before anything was touched
    with RunFolder(out, overwrite=True) as folder:
        _write_run(folder)
    assert not (out / "keyframes_tum.txt").exists()  # no file of the old run survives beside the new ones
    assert (out / "trajectory_tum.txt").is_file()
    # an empty existing folder is fine without overwrite
    empty = tmp_path / "empty"
    empty.mkdir()
    with RunFolder(empty) as folder:
        _write_run(folder)
    assert (empty / "config.yaml").is_file()


def test_a_failed_overwrite_keeps_the_old_run(tmp_path: Path) -> None:
    out = tmp_path / "run"
    with RunFolder(out) as folder:
        _write_run(folder)
    before = (out / "metrics.json").read_text()
    with pytest.raises(ValueError), RunFolder(out, overwrite=True):
        raise ValueError("the new run failed")
    assert (out / "metrics.json").read_text() == before


def test_a_stale_staging_folder_is_removed(tmp_path: Path) -> None:
    out = tmp_path / "run"
    stale = tmp_path / f"run{STAGING_SUFFIX}"
    stale.mkdir()
    (stale / "half.txt").write_text("left by a killed run")
    with RunFolder(out) as folder:
        _write_run(folder)
    assert not stale.exists() and not (out / "half.txt").exists()


def test_unusable_locations_are_one_line_errors_before_any_work(tmp_path: Path) -> None:
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(OutputError, match="not a folder"):
        check_output_location(f)
    with pytest.raises(OutputError, match="is a file"):
        check_output_location(f / "run")
    # A folder where nothing can be created: tried for real (permission bits do not stop root), so /proc, which
    # refuses every new entry whoever asks, stands for a read-only one.
    with pytest.raises(OutputError, match="cannot create the run folder in /proc"):
        check_output_location("/proc/icpslam_run")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # nothing was created


def test_runs_nest_inside_a_run(tmp_path: Path) -> None:
    """The demo writes one run folder per system inside its own: each appears in the parent's staging folder, the
    whole appears at the end."""
    out = tmp_path / "demo"
    with RunFolder(out) as root:
        for name in ("slam2d", "slam3d"):
            with RunFolder(root.staging / name) as sub:
                _write_run(sub)
        root.log("both systems done")
        assert not out.exists()
    assert (out / "slam2d" / "trajectory_tum.txt").is_file() and (out / "slam3d" / "metrics.json").is_file()


def test_files_are_only_given_while_the_folder_is_open(tmp_path: Path) -> None:
    with pytest.raises(OutputError, match="not open"):
        RunFolder(tmp_path / "run").file("x.txt")


def test_a_resumable_run_keeps_its_staging_folder_and_continues_from_it(tmp_path: Path) -> None:
    """A long study appends its records as it goes: interrupted, it leaves ``DIR.incomplete`` (clearly named), which
    the next resumable run continues from; a finished one is extended from its own files; it appears whole."""
    out = tmp_path / "study"
    with pytest.raises(KeyboardInterrupt), RunFolder(out, resumable=True) as folder:
        (folder.staging / "trials.jsonl").write_text('{"trial": 0}\n')
        raise KeyboardInterrupt
    assert not out.exists() and (tmp_path / f"study{STAGING_SUFFIX}" / "trials.jsonl").is_file()
    with RunFolder(out, resumable=True) as folder:
        with open(folder.staging / "trials.jsonl", "a") as fh:
            fh.write('{"trial": 1}\n')
    assert (out / "trials.jsonl").read_text().splitlines() == ['{"trial": 0}', '{"trial": 1}']
    assert not (tmp_path / f"study{STAGING_SUFFIX}").exists()
    with RunFolder(out, resumable=True) as folder:  # extend the finished study
        with open(folder.staging / "trials.jsonl", "a") as fh:
            fh.write('{"trial": 2}\n')
    assert len((out / "trials.jsonl").read_text().splitlines()) == 3
    with RunFolder(out, overwrite=True) as folder:  # --restart: start from scratch, replace it whole
        folder.write_text("trials.jsonl", '{"trial": 0}\n')
    assert len((out / "trials.jsonl").read_text().splitlines()) == 1
