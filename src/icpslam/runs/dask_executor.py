"""Independent tasks on Dask distributed: an existing cluster (``tcp://host:8786``), a ``LocalCluster``, or none.

One helper for every study that fans work out (the LiDAR benchmark of many sequences; the multi-robot Monte Carlo
study's ``_run_dask`` follows the same pattern): results are handed to ``store`` as they finish, in completion
order, so the caller can write each one at once and an interrupted run keeps what was done.
"""

from __future__ import annotations

import logging
import uuid
from collections.abc import Callable, Sequence
from typing import Any

from icpslam.errors import ConfigError


def run_tasks(
    fn: Callable[..., Any],
    tasks: Sequence[tuple[str, tuple[Any, ...]]],
    store: Callable[[str, Any], None],
    *,
    scheduler: str | None = None,
    workers: int = 2,
    processes: bool = True,
    log: Callable[[str], None] | None = None,
    connect_timeout: str = "20s",
) -> int | str:
    """Call ``fn(*args)`` for every ``(key, args)`` of ``tasks`` and pass ``(key, result)`` to ``store``.

    ``scheduler`` = a Dask scheduler address uses that cluster; otherwise a ``LocalCluster`` of ``workers``
    single-threaded workers (worker processes, or threads of this process with ``processes=False``) is started
    and closed at the end; ``workers=0`` runs in this process without Dask. ``fn`` and its arguments must pickle
    (a module-level function). An unreachable ``scheduler`` is a ConfigError after ``connect_timeout``. Returns
    the number of Dask workers used, or ``"in-process"``."""
    say = log or (lambda _line: None)
    if workers < 0:
        raise ConfigError(f"workers must be >= 0, got {workers}")
    if not tasks:
        return 0
    if scheduler is None and workers == 0:
        for key, args in tasks:
            store(key, fn(*args))
        return "in-process"
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout=connect_timeout)
            except (OSError, TimeoutError) as exc:
                raise ConfigError(f"cannot reach the Dask scheduler {scheduler}: {exc}") from None
        else:
            cluster = LocalCluster(
                n_workers=max(1, workers),
                threads_per_worker=1,
                processes=processes,
                dashboard_address=":0",
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        with client:
            info = client.scheduler_info()
            n = len(info.get("workers", {}))
            say(f"dask: {n} workers at {info.get('address', scheduler)}")
            # Keys unique to this call: a shared scheduler hands the result of an existing task with the same
            # key (another run's "00") to a new submission instead of computing it.
            run_id = uuid.uuid4().hex[:8]
            futures = {client.submit(fn, *args, key=f"{key}-{run_id}", pure=False): key for key, args in tasks}
            for fut in as_completed(list(futures)):
                store(futures[fut], fut.result())
                fut.release()
            return n
    finally:
        if cluster is not None:
            cluster.close()
