"""The fuzz suite's summary (issue 19): how many cases ran, per command and per kind, and that none broke the
contract. It runs after tests/test_fuzz_cli.py and tests/test_fuzz_readers.py (files run in name order), which fill
the session's tally; run alone, it has nothing to count and skips."""

from __future__ import annotations

from pathlib import Path

import pytest

from fuzzing import TALLY, documented_messages, undocumented
from icpslam.cli.main import _SUBCOMMANDS

# Every pipeline command and the commands with single-file outputs: each must have met the output-location cases.
TROUBLESHOOTING = Path(__file__).parents[1] / "docs" / "troubleshooting.md"
LOCATION_KINDS = ("out: is a file", "out: under a file", "out: cannot be created (/proc)", "out: not empty")


def test_fuzz_summary(capsys: pytest.CaptureFixture[str]) -> None:
    if not TALLY.cases:
        pytest.skip("no fuzz case ran in this session (run tests/test_fuzz_*.py together)")
    with capsys.disabled():
        print("\n\nfuzz suite (issue 19): cases per command and per kind\n" + TALLY.table())
        for failure in TALLY.failures[:20]:
            print("  FAILED", failure)
    assert not TALLY.failures, f"{len(TALLY.failures)} cases broke the contract (listed above)"
    # every error and warning line the cases met is one docs/troubleshooting.md quotes (with its meaning and fix)
    missing = undocumented(sorted(TALLY.messages), TROUBLESHOOTING.read_text())
    with capsys.disabled():
        print(f"{len(TALLY.messages)} distinct error / warning lines, {len(missing)} not in docs/troubleshooting.md")
        for m in missing:
            print(f"  UNDOCUMENTED {m!r}  ({TALLY.messages[m]})")
    assert not missing, f"{len(missing)} messages are not in docs/troubleshooting.md (listed above)"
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


def test_troubleshooting_templates_match_what_they_quote() -> None:
    """The reading of docs/troubleshooting.md's message tables that the summary relies on: each quoted message is
    found, placeholders match any text and the rest literally."""
    templates = documented_messages(TROUBLESHOOTING.read_text())
    assert len(templates) > 100
    by_text = dict(templates)
    p = by_text["PATH:LINE: binary content (byte 0xNN at offset N), expected WHAT"]
    assert p.search("/tmp/x.g2o:3: binary content (byte 0x00 at offset 17), expected a g2o pose graph")
    assert not p.search("/tmp/x.g2o:3: not UTF-8 text (byte 0xff at offset 17), expected a g2o pose graph")
    assert undocumented(["/tmp/x.clf: something no one wrote down"], TROUBLESHOOTING.read_text())
