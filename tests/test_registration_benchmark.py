"""benchmarks/registration.py's Open3D worker: an import failure is reported, not a broken pipe."""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _bench_module(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    sys.path.insert(0, str(BENCH))  # the script imports its sibling _machine
    try:
        spec = importlib.util.spec_from_file_location("registration_bench", BENCH / "registration.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        monkeypatch.setitem(sys.modules, "registration_bench", module)  # its dataclasses look their module up
        # It sets OpenMP's variables for its own run: let it set them in a copy (later tests' subprocesses inherit
        # the real environment).
        monkeypatch.setattr(os, "environ", dict(os.environ))
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def test_open3d_worker_reports_an_import_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    bench = _bench_module(monkeypatch)
    monkeypatch.setitem(sys.modules, "open3d", None)  # `import open3d` now raises ImportError
    monkeypatch.setattr(bench.os, "sched_setaffinity", lambda *_: None, raising=False)  # leave this process's cores
    parent, child = mp.Pipe()
    bench._open3d_worker(child, "point_to_point", 1)  # returns at once: it cannot serve
    state, detail = parent.recv()
    assert state == "error" and "open3d" in detail
    assert not parent.poll()  # and it sent nothing else
