"""The fuzz suite's machinery (tests/test_fuzz_*.py): run a command in this process, corrupt a file, and judge the
outcome against issue 19's contract.

Every bad input must give exit code 1 and one line on stderr (``error: ...``) without a traceback, and leave the
``--out`` of the command untouched (no folder, no ``*.incomplete`` beside it); a documented warning keeps exit code
0. :func:`verdict` says which part of the contract an outcome breaks (``None`` when it keeps it), so that the tests
and the summary count the same thing.
"""

from __future__ import annotations

import io
import re
import sys
import traceback
import warnings
from collections import Counter
from collections.abc import Callable, Sequence
from contextlib import redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from icpslam.cli.main import main

# --------------------------------------------------------------------------------------------- running a command


@dataclass
class Outcome:
    """What one command did: exit code, the two streams, an exception that escaped ``main`` (a bug)."""

    argv: list[str]
    code: int
    stdout: str
    stderr: str
    escaped: str | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def stderr_lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip()]

    def describe(self) -> str:
        tail = f"\n{self.escaped}" if self.escaped else ""
        return f"icpslam {' '.join(self.argv)} -> exit {self.code}, stderr {self.stderr_lines!r}{tail}"


def run_cli(argv: Sequence[str]) -> Outcome:
    """``icpslam ARGV`` in this process (the console script's ``main``), its output captured."""
    out, err = io.StringIO(), io.StringIO()
    escaped = None
    code = -1
    with warnings.catch_warnings(record=True) as caught, redirect_stdout(out), redirect_stderr(err):
        warnings.simplefilter("always")
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:
            code = int(exc.code or 0) if not isinstance(exc.code, str) else 1
        except BaseException:  # anything that escapes main() is what the suite looks for
            escaped = traceback.format_exc()
    return Outcome([str(a) for a in argv], code, out.getvalue(), err.getvalue(), escaped,
                   [f"{w.category.__name__}: {w.message}" for w in caught])  # fmt: skip


# --------------------------------------------------------------------------------------------------- the contract


def leftovers(out: Path | None, before: set[str] | None = None) -> list[str]:
    """What a failed run left at ``out``: the folder itself (or new entries in it, when it existed before with
    ``before`` its entries) and any ``out.*`` sibling (``.incomplete``, ``.replaced``, an atomic write's temp)."""
    if out is None:
        return []
    found = []
    if before is None:
        if out.exists() or out.is_symlink():
            found.append(str(out))
    elif out.is_dir():
        now = {p.name for p in out.iterdir()}
        found += [str(out / n) for n in sorted(now - before)]
    if out.parent.is_dir():
        found += [str(p) for p in out.parent.iterdir() if p.name.startswith(out.name + ".")]
    return found


def snapshot(out: Path | None) -> set[str] | None:
    """The entries of an existing ``--out`` folder (``None`` when there is none), for :func:`leftovers`."""
    if out is None or not out.is_dir():
        return None
    return {p.name for p in out.iterdir()}


def verdict(
    o: Outcome,
    expect: str,
    out: Path | None = None,
    before: set[str] | None = None,
    names: Sequence[str] = (),
) -> str | None:
    """The kind of failure of ``o`` against ``expect`` ('error': exit 1 with one clean line; 'ok': exit 0; 'either':
    one of the two, as for a random corruption that may leave a valid file), or ``None`` when it keeps the contract.

    ``names``: strings one of which the error line must contain (the corrupted file's name, the option), so that a
    message that names nothing counts as weak."""
    if o.escaped is not None or "Traceback" in o.stderr:
        return "traceback"
    if "internal error" in o.stderr:
        return "internal error"
    if o.code == 0:
        if expect == "error":
            return "silently accepted"
        return None
    if o.code == 1:
        left = leftovers(out, before)
        if left:
            return f"leftovers {left}"
        if expect == "ok":
            return "failed"
        # one error line; library warnings before it are one line each (``warning: ...``)
        lines = [ln for ln in o.stderr_lines if not ln.startswith("warning:")]
        if len(lines) != 1 or not lines[0].startswith("error:"):
            return "not one line"
        if names and not any(n in lines[0] for n in names):
            return "weak message"
        return None
    return f"exit code {o.code}"


# ------------------------------------------------------------------------------------------------- corruptions


def truncate(data: bytes, rng: np.random.Generator) -> bytes:
    return data[: int(rng.integers(0, max(len(data), 1)))]


def flip_bytes(data: bytes, rng: np.random.Generator, n: int = 8) -> bytes:
    if not data:
        return data
    b = bytearray(data)
    for i in rng.integers(0, len(b), size=n):
        b[int(i)] ^= 1 << int(rng.integers(0, 8))
    return bytes(b)


def delete_bytes(data: bytes, rng: np.random.Generator, n: int = 8) -> bytes:
    if not data:
        return data
    keep = np.ones(len(data), dtype=bool)
    keep[rng.integers(0, len(data), size=n)] = False
    return bytes(np.frombuffer(data, dtype=np.uint8)[keep])


def garbage(data: bytes, rng: np.random.Generator) -> bytes:
    return rng.integers(0, 256, size=max(64, min(len(data), 4096)), dtype=np.uint8).tobytes()


def splice_garbage(data: bytes, rng: np.random.Generator) -> bytes:
    at = int(rng.integers(0, max(len(data), 1)))
    return data[:at] + rng.integers(0, 256, size=64, dtype=np.uint8).tobytes() + data[at:]


BYTE_MUTATIONS: dict[str, Callable[[bytes, np.random.Generator], bytes]] = {
    "truncate": truncate,
    "flip bytes": flip_bytes,
    "delete bytes": delete_bytes,
    "binary garbage": garbage,
    "splice garbage": splice_garbage,
    "empty": lambda data, rng: b"",
}

# Values a text field can be replaced with: not numbers, non-finite, huge, negative, zero.
BAD_NUMBERS = ("nan", "inf", "-inf", "1e300", "-1e300", "-1", "0", "x", "")


def mutate_text_fields(text: str, rng: np.random.Generator, kind: str, skip_comments: str = "#") -> str:
    """A line-oriented text file with one field changed (``kind``: 'bad value', 'drop field', 'duplicate field',
    'drop line', 'duplicate line')."""
    lines = text.splitlines(keepends=True)
    candidates = [i for i, ln in enumerate(lines) if ln.strip() and not ln.lstrip().startswith(skip_comments)]
    if not candidates:
        return text
    i = int(rng.choice(candidates))
    if kind == "drop line":
        return "".join(lines[:i] + lines[i + 1 :])
    if kind == "duplicate line":
        return "".join(lines[: i + 1] + lines[i:])
    tokens = lines[i].split()
    j = int(rng.integers(0, len(tokens)))
    if kind == "bad value":
        tokens[j] = str(rng.choice(BAD_NUMBERS))
    elif kind == "drop field":
        del tokens[j]
    elif kind == "duplicate field":
        tokens.insert(j, tokens[j])
    else:
        raise ValueError(kind)
    lines[i] = " ".join(tokens) + "\n"
    return "".join(lines)


TEXT_MUTATIONS = ("bad value", "drop field", "duplicate field", "drop line", "duplicate line")


# --------------------------------------------------------------------------------------------------- the tally


@dataclass
class Tally:
    """Cases run, per command and per kind, and the failures (for the summary test)."""

    cases: Counter[tuple[str, str]] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    messages: dict[str, str] = field(default_factory=dict)
    """Every error and warning line a case produced (without ``error: ``), with the first case that met it: the
    summary checks each against docs/troubleshooting.md."""

    def add(self, command: str, kind: str, failure: str | None = None, lines: Sequence[str] = ()) -> None:
        self.cases[(command, kind)] += 1
        if failure is not None:
            self.failures.append(f"{command} / {kind}: {failure}")
        for line in lines:
            self.messages.setdefault(line.removeprefix("error: ").removeprefix("warning: "), f"{command} / {kind}")

    def table(self) -> str:
        commands = sorted({c for c, _ in self.cases})
        kinds = sorted({k for _, k in self.cases})
        width = max((len(c) for c in commands), default=8)
        rows = [f"{'command':<{width}}  cases  kinds"]
        for c in commands:
            per = {k: self.cases[(c, k)] for k in kinds if self.cases[(c, k)]}
            rows.append(f"{c:<{width}}  {sum(per.values()):5d}  " + ", ".join(f"{k} {v}" for k, v in per.items()))
        rows.append("")
        rows.append("per kind: " + ", ".join(f"{k} {sum(v for (_, kk), v in self.cases.items() if kk == k)}"
                                             for k in kinds))  # fmt: skip
        rows.append(f"total {sum(self.cases.values())} cases, {len(self.failures)} failures")
        return "\n".join(rows)


TALLY = Tally()
"""The session's tally: every fuzz test adds its cases here; test_fuzz_summary prints it."""


def python_is_root() -> bool:
    return hasattr(sys, "getrefcount") and (getattr(__import__("os"), "geteuid", lambda: 1)() == 0)


# ------------------------------------------------------------------------------------ the documented messages

_PLACEHOLDERS = (
    "PATH OUT FILE LINE N M X Y A B C D K S R I J V NN WHAT REASON HINT ADDRESS TOPIC OPTION COMMAND VALUE TAG TYPE "
    "SOLVER KEY UNIT FORMAT Class field section"
).split()
_TOKEN = re.compile(r"(\.\.\.|'[xX]'|0xNN|min_X|max_X|\b(?:" + "|".join(_PLACEHOLDERS) + r")\b)")


def _placeholder(token: str) -> str:
    if token.lower() == "'x'":
        return "'[^']*'"
    if token == "Class":
        return r"[A-Z][\w.]*"
    if token in ("field", "section"):
        return r"[\w.]+"
    for literal in ("min_", "max_", "0x"):  # min_X, max_X, 0xNN: a literal prefix, then the value
        if token.startswith(literal):
            return re.escape(literal) + ".+?"
    return ".+?"


def documented_messages(doc: str) -> list[tuple[str, re.Pattern[str]]]:
    """The messages quoted in the first column of the tables under ``## Errors`` of docs/troubleshooting.md, each
    as (template, pattern): a placeholder (``PATH``, ``N``, ``REASON``, ``Class.field``, ...) or ``...`` stands for
    any text, the rest is literal."""
    section = doc.split("\n## Errors\n", 1)[1].split("\n## ", 1)[0]
    found = []
    for row in section.splitlines():
        if not row.startswith("| `"):
            continue
        first = row.split(" | ", 1)[0]
        for template in re.findall(r"`([^`]+)`", first):
            parts = _TOKEN.split(template)
            pattern = "".join(_placeholder(p) if k % 2 else re.escape(p) for k, p in enumerate(parts))
            found.append((template, re.compile(pattern)))
    return found


def undocumented(messages: Sequence[str], doc: str) -> list[str]:
    """The ``messages`` that no message quoted in ``doc`` (docs/troubleshooting.md) matches."""
    patterns = [p for _, p in documented_messages(doc)]
    return [m for m in messages if not any(p.search(m) for p in patterns)]
