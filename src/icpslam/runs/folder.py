"""The run folder: what every pipeline command writes into ``--out``, whole or not at all.

A run is written into a staging folder beside ``--out`` (``<out>.incomplete``) and renamed onto ``--out`` only when
it has finished: an interrupted or failed run leaves nothing under ``--out`` (only, after a hard kill, the clearly
named ``*.incomplete`` folder, which the next run into the same ``--out`` removes). An existing non-empty ``--out``
is refused unless ``overwrite``, which replaces it whole (no file of the old run survives beside the new ones).

A *resumable* run (a long study that appends its records as it goes) keeps its staging folder when it fails or is
interrupted, and the next resumable run into the same ``--out`` continues from it (or from the finished ``--out``,
to extend it); it still appears at ``--out`` only when complete.

Every check on the output location runs when the folder is opened, before any work:

    with RunFolder(out, overwrite=False) as run:      # OutputError here: out is a file, not writable, not empty ...
        ... run.file("trajectory_tum.txt") ...        # paths inside the staging folder
        run.save_config(cfg); run.save_metrics(m); run.log("...")
    # here out/ holds config.yaml, metrics.json, log.txt and the products; on an exception nothing is left

Files inside the folder are written with :mod:`icpslam.outputs` (atomic writes), as before.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml

from icpslam.config import Config
from icpslam.errors import OutputError
from icpslam.outputs import check_parent, jsonable, write_text

Progress = Callable[[int, int], None]
"""A progress callback: ``progress(done, total)`` after each scan / frame / step."""

STAGING_SUFFIX = ".incomplete"
_REPLACED_SUFFIX = ".replaced"


def check_output_location(out: str | Path, overwrite: bool = False) -> Path:
    """``out`` as an absolute path after checking that a run can be written there (without creating anything):
    not an existing file, not under a file, its nearest existing ancestor a writable folder, and empty unless
    ``overwrite``. Raises :class:`OutputError` naming the path and the reason."""
    target = Path(out).expanduser().absolute()
    if target.exists() and not target.is_dir():
        raise OutputError(f"{out}: exists and is not a folder (--out must be a folder)")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise OutputError(f"{out}: folder exists and is not empty (pass --overwrite to replace it whole)")
    check_parent(out, target, "run folder")
    return target


class RunFolder:
    """The ``--out`` folder of one run (see the module docstring): config.yaml, metrics.json, log.txt, products."""

    def __init__(
        self, out: str | Path, overwrite: bool = False, resumable: bool = False, resume_marker: str | None = None
    ) -> None:
        self.path = check_output_location(out, overwrite or resumable)
        if resumable and not overwrite and resume_marker is not None:
            # A resumable run extends a finished run of its own kind only: a non-empty folder without the marker
            # file is something else, refused like any non-empty --out.
            for folder in (self.path, self.path.with_name(self.path.name + STAGING_SUFFIX)):
                if folder.is_dir() and any(folder.iterdir()) and not (folder / resume_marker).is_file():
                    raise OutputError(
                        f"{folder}: folder exists, is not empty and holds no {resume_marker} to resume from (use "
                        "another folder, or replace it whole)"
                    )
        """The final folder (exists only once the run is committed)."""
        self.overwrite = overwrite
        self.resumable = resumable and not overwrite
        self.staging = self.path.with_name(self.path.name + STAGING_SUFFIX)
        """Where the products are written while the run goes."""
        self._log: list[str] = []
        self._created: list[Path] = []
        self._open = False

    # ------------------------------------------------------------------------------------------ life cycle

    def __enter__(self) -> RunFolder:
        missing = []
        p = self.path.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        try:
            for d in reversed(missing):
                d.mkdir()
                self._created.append(d)
            if self.resumable and self.staging.is_dir():
                pass  # an interrupted resumable run: continue from what it wrote
            elif self.resumable and self.path.is_dir() and any(self.path.iterdir()):
                shutil.copytree(self.path, self.staging)  # a finished one being extended: start from its files
            else:
                if self.staging.exists():  # left by a run that was killed before it could clean up
                    shutil.rmtree(self.staging)
                self.staging.mkdir()
        except OSError as exc:
            self._remove_created()
            raise OutputError(f"{self.path}: cannot create the run folder: {exc.strerror or exc}") from None
        self._open = True
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self._open = False
        if exc_type is None:
            try:
                self.commit()
            except BaseException:  # interrupted while committing (Ctrl-C during log.txt): nothing is left either
                if not self.resumable:
                    self.discard()
                raise
        elif self.resumable:
            self._remove_created()  # keep the staging folder: the next resumable run continues from it
        else:
            self.discard()

    def commit(self) -> Path:
        """Write log.txt (when not written yet) and rename the staging folder onto ``path``."""
        if not (self.staging / "log.txt").exists():
            self.save_log()
        old = self.path.with_name(self.path.name + _REPLACED_SUFFIX)
        try:
            if self.path.exists():
                if old.exists():
                    shutil.rmtree(old)
                os.replace(self.path, old)  # an empty folder, or the earlier run that --overwrite replaces
            os.replace(self.staging, self.path)
        except OSError as exc:
            if old.exists() and not self.path.exists():
                os.replace(old, self.path)
            self.discard()
            raise OutputError(f"{self.path}: cannot move the finished run into place: {exc.strerror or exc}") from None
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def discard(self) -> None:
        """Remove the staging folder and any parent folder this run created."""
        shutil.rmtree(self.staging, ignore_errors=True)
        self._remove_created()

    def _remove_created(self) -> None:
        for d in reversed(self._created):
            try:
                d.rmdir()
            except OSError:
                break

    # ---------------------------------------------------------------------------------------------- writing

    def file(self, name: str) -> Path:
        """The path of product ``name`` inside the run (in the staging folder while the run goes)."""
        if not self._open and not self.staging.exists():
            raise OutputError(f"{self.path}: the run folder is not open (use it as a context manager)")
        return self.staging / name

    def final(self, name: str = "") -> Path:
        """Where product ``name`` will be once the run is committed (for messages and links)."""
        return self.path / name if name else self.path

    def write_text(self, name: str, text: str) -> Path:
        return write_text(self.file(name), text)

    def save_config(self, *configs: Config, extra: dict[str, Any] | None = None) -> Path:
        """config.yaml: every field of every config (derived values included), one section per class, then
        ``extra`` (the run's input options)."""
        doc: dict[str, Any] = {type(c).__name__: c.to_dict() for c in configs}
        if extra:
            doc.update(extra)
        return write_text(self.file("config.yaml"), yaml.safe_dump(doc, sort_keys=False))

    def save_metrics(self, metrics: dict[str, Any]) -> Path:
        """metrics.json: flat keys with the unit in the name; non-finite floats become null."""
        flat = {k: jsonable(v) for k, v in metrics.items()}
        return write_text(self.file("metrics.json"), json.dumps(flat, indent=2, sort_keys=True) + "\n")

    def log(self, line: str) -> None:
        self._log.append(line)

    def log_lines(self, lines: Sequence[str]) -> None:
        self._log.extend(lines)

    def save_log(self) -> Path:
        return write_text(self.file("log.txt"), "\n".join(self._log) + ("\n" if self._log else ""))
