"""``icpslam benchmark lidar --scheduler tcp://HOST:PORT``: the sequences run on an existing Dask cluster (a real
scheduler listening on TCP), with the same results as a run without Dask."""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import distributed
import pytest
from distributed.diagnostics.plugin import SchedulerPlugin

from icpslam.cli.main import main
from icpslam.runs.dask_executor import run_tasks
from icpslam.runs.lidar_benchmark import sequence_names

FRAMES = 4
# Metrics that measure the machine (time, memory), not the run: they differ between any two runs.
TIMING = ("_ms", "_s", "frames_per_s", "peak_rss_mb")


class TaskRecorder(SchedulerPlugin):
    """Every task the scheduler saw finish: (key, worker address)."""

    def __init__(self) -> None:
        self.finished: list[tuple[str, str | None]] = []

    def transition(self, key: Any, start: str, finish: str, *args: Any, **kwargs: Any) -> None:
        if finish == "memory":
            self.finished.append((str(key), kwargs.get("worker")))


@pytest.fixture(scope="module")
def sequences(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    from icpslam.sim.lidar3d import WorldConfig, make_scenario, sensor_preset, write_kitti_sequence

    base = tmp_path_factory.mktemp("sched")
    out = []
    for seed in (0, 1):
        sensor = sensor_preset("hdl64e", columns=360, rings=32, elevation_split_deg=None)
        scenario = make_scenario(WorldConfig(preset="urban", length=200.0, laps=1, extent=100.0), sensor, seed=seed)
        write_kitti_sequence(base / f"sim{seed}", scenario.simulator(), frames=range(0, 3 * FRAMES, 3))
        out.append(base / f"sim{seed}" / "sequences" / "00")
    return out


@pytest.fixture
def cluster() -> Iterator[Any]:
    """A real scheduler on tcp://127.0.0.1:<free port> with one single-threaded worker (in this process, so that
    its scheduler can be inspected); closed whatever the test does."""
    c = distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        scheduler_port=0,
        dashboard_address=None,
        silence_logs=logging.ERROR,
    )
    try:
        yield c
    finally:
        c.close()


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(a == b)


def _run_metrics(out: Path, name: str) -> dict[str, Any]:
    m = json.loads((out / name / "metrics.json").read_text())
    return {k: v for k, v in m.items() if not k.endswith(TIMING)}


def _frames_without_time(folder: Path) -> list[dict[str, str]]:
    rows = list(csv.DictReader((folder / "frames.csv").open()))
    assert len(rows) == FRAMES
    return [{k: v for k, v in r.items() if k != "total_ms"} for r in rows]


def test_benchmark_on_a_real_scheduler_matches_a_serial_run(
    sequences: list[Path], cluster: Any, tmp_path: Path
) -> None:
    address = cluster.scheduler_address
    assert address.startswith("tcp://127.0.0.1:")
    recorder = TaskRecorder()
    cluster.scheduler.add_plugin(recorder)
    args = [*map(str, sequences), "--levels", "2", "--no-plots"]
    serial, dask = tmp_path / "serial", tmp_path / "dask"
    assert main(["benchmark", "lidar", *args, "--out", str(serial), "--workers", "0"]) == 0
    assert recorder.finished == []
    assert main(["benchmark", "lidar", *args, "--out", str(dask), "--scheduler", address]) == 0

    names = sequence_names(sequences)
    assert len(set(names)) == 2
    # Every sequence was one task that the scheduler saw finish on its (only) worker.
    (worker,) = cluster.scheduler.workers
    assert sorted(key.rsplit("-", 1)[0] for key, _ in recorder.finished) == sorted(names)
    assert {w for _, w in recorder.finished} == {worker}
    (w,) = cluster.workers.values()
    assert w.state.executed_count == len(names)
    # The benchmark used the cluster without shutting it down: the worker is still there, nothing is left behind.
    assert list(cluster.scheduler.workers) == [worker]
    assert not cluster.scheduler.tasks

    flat_serial = json.loads((serial / "metrics.json").read_text())
    flat_dask = json.loads((dask / "metrics.json").read_text())
    assert flat_serial["workers"] == "in-process"
    assert flat_dask["workers"] == "1"
    assert flat_dask["sequences"] == 2 and flat_dask["sequences_failed"] == 0
    assert "scheduler: " + address in (dask / "config.yaml").read_text()
    assert f"dask: 1 workers at {address}" in (dask / "log.txt").read_text()
    for name in names:
        a, b = _run_metrics(serial, name), _run_metrics(dask, name)
        assert a["frames_processed"] == FRAMES
        assert a.keys() == b.keys()
        assert [k for k in a if not _same(a[k], b[k])] == []
        for f in ("trajectory_tum.txt", "trajectory_kitti.txt", "loop_candidates.csv"):
            assert (serial / name / f).read_text() == (dask / name / f).read_text(), f
        assert _frames_without_time(serial / name) == _frames_without_time(dask / name)
        # Per-sequence products went to the sequence's own folder of --out, not the worker's working directory.
        assert (dask / name / "map.ply").is_file()
    assert (dask / "summary.csv").read_text().splitlines()[0] == (serial / "summary.csv").read_text().splitlines()[0]


def test_run_tasks_on_a_shared_scheduler_does_not_reuse_another_clients_task(cluster: Any) -> None:
    """Another client of the same scheduler holds a task keyed "t0" (another benchmark's sequence 00): a new run
    with a task "t0" computes its own result instead of receiving that one."""
    with distributed.Client(cluster.scheduler_address) as other:
        held = other.submit(sum, [100], key="t0", pure=False)
        assert held.result() == 100
        got: dict[str, int] = {}
        used = run_tasks(sum, [("t0", ([1, 1],)), ("t1", ([2, 2],))], got.__setitem__,
                         scheduler=cluster.scheduler_address)  # fmt: skip
        assert used == 1
        assert got == {"t0": 2, "t1": 4}
        assert held.result() == 100
