"""Run reports: one self-contained HTML page per run folder (:mod:`.html`), read back from the folders written by
the pipelines (:mod:`.runs`); a Rerun recording (:mod:`.rerun_export`); a check in a real browser (:mod:`.browser`)."""

from __future__ import annotations

from icpslam.errors import IcpSlamError


class MissingExtraError(IcpSlamError):
    """An optional feature whose extra (or system package) is not installed: the message says what to install."""
