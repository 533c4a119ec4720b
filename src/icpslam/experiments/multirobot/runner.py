"""Running the study: every (setting, trial) not yet in ``trials.jsonl``, in this process or on Dask distributed.

Records are appended (and fsynced) as trials finish, so an interrupted study resumes where it stopped: a partial
last line (an interrupted write) is cut, trials already recorded are not run again, and ``study.json`` holds the
:meth:`~icpslam.experiments.multirobot.study_config.StudyConfig.fingerprint` so that a folder holding another
study's trials is refused. A trial is a pure function of (study seed, trial index), so where and in which order it
runs does not change its record.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from icpslam.errors import ConfigError, InputError
from icpslam.experiments.multirobot.study_config import StudyConfig
from icpslam.experiments.multirobot.trial import TrialRecord, run_trial
from icpslam.outputs import write_text
from icpslam.runs.dask_executor import run_tasks


def read_records(path: Path) -> list[TrialRecord]:
    """Trial records of a JSON-lines file; a partial last line (an interrupted write) and lines that are not trial
    records are ignored."""
    if not path.is_file():
        return []
    out = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        try:
            out.append(TrialRecord.from_json(rec))
        except InputError:
            continue
    return out


def _repair_tail(path: Path) -> None:
    """Cut a partial last line (no newline) so the next append starts on a fresh line."""
    if not path.is_file() or path.stat().st_size == 0:
        return
    with open(path, "rb+") as fh:
        fh.seek(-1, os.SEEK_END)
        if fh.read(1) == b"\n":
            return
        data = path.read_bytes()
        cut = data.rfind(b"\n") + 1
        fh.truncate(cut)


@dataclass(frozen=True)
class StudyRun:
    """What :func:`run_study` did: the records of the requested trials (sorted), how many were computed now."""

    records: list[TrialRecord]
    computed: int
    resumed: int
    wall_time_s: float
    workers: int | str


def _check_state(out: Path, cfg: StudyConfig) -> None:
    state = out / "study.json"
    fp = cfg.fingerprint()
    if state.is_file():
        try:
            old = json.loads(state.read_text()).get("fingerprint")
        except (json.JSONDecodeError, AttributeError):
            old = None
        if old is not None and old != fp:
            raise ConfigError(
                f"{out}: holds trials of a study with other settings (fingerprint {old}, now {fp}); "
                "use another --out or --restart to discard them"
            )
    write_text(state, json.dumps({"fingerprint": fp, "config": cfg.model_dump(mode="json")}, indent=2) + "\n")


def run_study(
    cfg: StudyConfig,
    out: str | Path,
    *,
    scheduler: str | None = None,
    workers: int = 2,
    restart: bool = False,
    progress: Callable[[int, int], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> StudyRun:
    """Run every (setting, trial) not yet in ``out/trials.jsonl`` and return all requested records.

    ``scheduler`` = a Dask scheduler address (``tcp://host:8786``) uses that cluster; otherwise a ``LocalCluster``
    of ``workers`` single-threaded worker processes is started; ``workers=0`` runs in this process, no Dask.
    Records are appended (and fsynced) as trials finish, so an interrupted study resumes where it stopped."""
    cfg = cfg.checked()
    if workers < 0:
        raise ConfigError(f"workers must be >= 0, got {workers}")
    say = log or (lambda _line: None)
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "trials.jsonl"
    if restart:
        path.unlink(missing_ok=True)
        (folder / "study.json").unlink(missing_ok=True)
    _check_state(folder, cfg)
    _repair_tail(path)
    wanted = {(s, i) for s in cfg.settings for i in range(cfg.trials)}
    done = {(r.setting, r.trial) for r in read_records(path) if not r.retry}
    pending = sorted(wanted - done, key=lambda k: (k[1], cfg.settings.index(k[0])))
    total = len(wanted)
    resumed = len(wanted & done)
    say(f"study {cfg.fingerprint()}: {total} trials wanted, {resumed} already in {path}, {len(pending)} to run")
    t0 = time.perf_counter()
    finished = resumed
    if progress is not None:
        progress(finished, total)
    used: int | str = "in-process"
    with open(path, "a") as fh:

        def store(rec: TrialRecord) -> None:
            nonlocal finished
            fh.write(json.dumps(rec.to_json(), allow_nan=False) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
            finished += 1
            if progress is not None:
                progress(finished, total)

        if pending and scheduler is None and workers == 0:
            for s, i in pending:
                store(_safe_trial(cfg, s, i))
        elif pending:
            used = _run_dask(cfg, pending, store, scheduler, workers, say)
    records = [r for r in read_records(path) if (r.setting, r.trial) in wanted and not r.retry]
    uniq: dict[tuple[str, int], TrialRecord] = {}
    for r in records:
        uniq.setdefault((r.setting, r.trial), r)
    ordered = [uniq[k] for k in sorted(uniq, key=lambda k: (cfg.settings.index(k[0]), k[1]))]
    return StudyRun(ordered, len(pending), resumed, time.perf_counter() - t0, used)


def _safe_trial(cfg: StudyConfig, setting: str, trial: int) -> TrialRecord:
    """A trial whose unexpected failure (a bug, not bad input) becomes a record marked for a retry."""
    try:
        return run_trial(cfg, setting, trial)
    except Exception as exc:
        return TrialRecord(setting, trial, False, f"unexpected {type(exc).__name__}: {exc}", retry=True)


def _run_dask(
    cfg: StudyConfig,
    pending: Sequence[tuple[str, int]],
    store: Callable[[TrialRecord], None],
    scheduler: str | None,
    workers: int,
    say: Callable[[str], None],
) -> int | str:
    fp = cfg.fingerprint()
    tasks = [(f"icpslam-trial-{fp}-{s}-{i}", (cfg, s, i)) for s, i in pending]
    return run_tasks(_safe_trial, tasks, lambda _key, rec: store(rec), scheduler=scheduler, workers=max(1, workers),
                     log=say)  # fmt: skip
