"""Configs, atomic outputs, data location, dataset registry, error types."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from icpslam.config import Config, field
from icpslam.data import data_path, data_root
from icpslam.datasets.registry import reader_for, register_reader, strip_compression
from icpslam.errors import ConfigError, DataFormatError, DataNotFoundError, IcpSlamError
from icpslam.outputs import atomic_open, markdown_table, write_text
from icpslam.registration import AdaptiveThreshold
from icpslam.runs.folder import RunFolder


class _Demo(Config):
    speed: float = field(0.5, "Robot speed", "m/s", gt=0, le=3)
    name: str = field("lab", "World name")


def test_config_bounds_units_and_yaml(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="speed"):
        _Demo.create(speed=5)
    with pytest.raises(ConfigError, match="unknown field"):
        _Demo.create(sped=1.0)
    cfg = _Demo.create(speed=1.0)
    with pytest.raises(ValidationError):  # frozen
        cfg.speed = 2.0  # type: ignore[misc]
    p = tmp_path / "c.yaml"
    p.write_text(cfg.to_yaml())
    assert _Demo.from_yaml(p) == cfg
    row = {r["name"]: r for r in _Demo.reference_table()}["speed"]
    assert row["unit"] == "m/s" and "> 0" in row["bounds"] and "<= 3" in row["bounds"]
    (tmp_path / "bad.yaml").write_text("speed: [\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml"):
        _Demo.from_yaml(tmp_path / "bad.yaml")


def test_atomic_write_leaves_nothing_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "map.yaml"
    write_text(target, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(target) as fh:
            fh.write("half a ma")
            raise RuntimeError("interrupted")
    assert target.read_text() == "old\n"
    assert sorted(os.listdir(tmp_path)) == ["map.yaml"]  # no temp file left behind
    # Readable by others like any file open() creates (a map_server running as another user must read maps).
    mask = os.umask(0o022)
    try:
        write_text(tmp_path / "map2.yaml", "x\n")
    finally:
        os.umask(mask)
    assert (tmp_path / "map2.yaml").stat().st_mode & 0o777 == 0o644


def test_run_folder_files(tmp_path: Path) -> None:
    with RunFolder(tmp_path / "run") as run:
        run.save_config(_Demo(), extra={"seed": 3})
        run.save_metrics({"ate_rmse_m": np.float64(0.25), "bad_value_m": float("nan"), "count": np.int64(3)})
        run.log("hello")
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert metrics == {"ate_rmse_m": 0.25, "bad_value_m": None, "count": 3}
    assert (tmp_path / "run" / "log.txt").read_text() == "hello\n"
    assert "seed: 3" in (tmp_path / "run" / "config.yaml").read_text()


def test_data_location(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ICPSLAM_DATA", str(tmp_path))
    assert data_root() == tmp_path
    with pytest.raises(DataNotFoundError, match="ICPSLAM_DATA"):
        data_path("laser2d", "nope.clf")
    (tmp_path / "x.txt").write_text("1")
    assert data_path("x.txt") == tmp_path / "x.txt"


def test_reader_registry(tmp_path: Path) -> None:
    @register_reader("_test_fmt", kind="_test", suffixes=(".tfmt",))
    def _read(path: Path) -> str:
        return "ok"

    assert strip_compression(Path("intel.clf.bz2")) == ".clf"
    assert reader_for(tmp_path / "a.tfmt.gz", kind="_test").name == "_test_fmt"
    with pytest.raises(DataFormatError, match="no reader"):
        reader_for(tmp_path / "a.unknown", kind="_test")
    err = DataFormatError("f.clf", 12, "expected 180 ranges")
    assert str(err) == "f.clf:12: expected 180 ranges" and isinstance(err, IcpSlamError)


def test_adaptive_threshold() -> None:
    thr = AdaptiveThreshold(initial_threshold=2.0, min_motion=0.1, max_range=100.0)
    assert thr.threshold() == 2.0
    small_motion = np.eye(4)
    thr.update(np.eye(4), small_motion)  # too little motion: not counted
    assert thr.threshold() == 2.0
    motion = np.eye(4)
    motion[0, 3] = 1.0
    correction = np.eye(4)
    correction[0, 3] = 0.05
    thr.update(correction, motion)
    assert thr.threshold() == pytest.approx(3 * 0.05)


def test_registry_discovers_reader_modules_without_imports() -> None:
    """reader_for finds readers whose modules nobody imported yet."""
    import subprocess
    import sys

    code = (
        "from icpslam.datasets.registry import readers;"
        "names = {r.name for r in readers()}; assert 'mrclam' in names and 'bailey_world' in names, names"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_markdown_table_and_console_table() -> None:
    from rich.console import Console

    from icpslam.console import print_table

    md = markdown_table(("a", "b (m)"), [(1, "2.50"), ("x", 3)])
    assert md.splitlines() == ["| a | b (m) |", "|---|---|", "| 1 | 2.50 |", "| x | 3 |"]
    with pytest.raises(ValueError, match="2 columns"):
        markdown_table(("a", "b"), [(1,)])
    console = Console(record=True, width=60)
    print_table("title here", ("col", "value"), [("ate", 0.5)], console)
    text = console.export_text()
    assert "title here" in text and "ate" in text and "0.5" in text


def test_partial_nested_config_keeps_the_parents_defaults(tmp_path: Path) -> None:
    class Inner(Config):
        a: int = field(1, "a")
        b: str = field("x", "b")

    class Outer(Config):
        inner: Inner = field(Inner(a=5, b="parent"), "nested with a default that differs from Inner()")

    # Keyword and YAML paths both complete a partial nested mapping from the parent's default, not Inner().
    assert Outer.create(inner={"a": 7}).inner == Inner(a=7, b="parent")
    (tmp_path / "c.yaml").write_text("inner:\n  b: changed\n")
    assert Outer.from_yaml(tmp_path / "c.yaml").inner == Inner(a=5, b="changed")
    with pytest.raises(ConfigError, match="inner"):
        Outer.create(inner={"nope": 1})
