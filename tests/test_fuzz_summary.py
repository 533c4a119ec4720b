"""The fuzz suite's summary (issue 19): how many cases ran, per command and per kind, and that none broke the
contract. It runs after tests/test_fuzz_cli.py and tests/test_fuzz_readers.py (files run in name order), which fill
the session's tally; run alone, it has nothing to count and skips."""

from __future__ import annotations

import pytest

from fuzzing import TALLY
from icpslam.cli.main import _SUBCOMMANDS

# Every pipeline command and the commands with single-file outputs: each must have met the output-location cases.
LOCATION_KINDS = ("out: is a file", "out: under a file", "out: cannot be created (/proc)", "out: not empty")


def test_fuzz_summary(capsys: pytest.CaptureFixture[str]) -> None:
    if not TALLY.cases:
        pytest.skip("no fuzz case ran in this session (run tests/test_fuzz_*.py together)")
    with capsys.disabled():
        print("\n\nfuzz suite (issue 19): cases per command and per kind\n" + TALLY.table())
        for failure in TALLY.failures[:20]:
            print("  FAILED", failure)
    assert not TALLY.failures, f"{len(TALLY.failures)} cases broke the contract (listed above)"
    commands = {c for c, _ in TALLY.cases}
    if any(c.startswith("read ") for c in commands) and any(not c.startswith("read ") for c in commands):
        top = {name for name, _, _ in _SUBCOMMANDS} | {"demo"}
        untested = sorted(t for t in top if not any(c == t or c.startswith(t + " ") for c in commands))
        assert not untested, f"commands without fuzz cases: {untested}"
        for c in commands:
            if c.startswith("read ") or c not in {k for k, kind in TALLY.cases if kind == "out: is a file"}:
                continue
            missing = [k for k in LOCATION_KINDS if (c, k) not in TALLY.cases]
            assert not missing, f"{c}: no {missing} case"
