"""The quick starts work exactly as written: every shell block marked ``<!-- runnable ... -->`` in
docs/quickstart-*.md and README.md runs, unchanged, with the test's virtual environment on PATH (what ``source
.venv/bin/activate`` gives), from a folder laid out like the repository root (``../shared/data`` beside it), and
must exit 0 and create the files its marker lists.

Marker syntax, on the line before a fenced ```` ```bash ```` block::

    <!-- runnable[: flag flag]; creates: path path ... -->

flags: ``data`` (needs ../shared/data: skips without it unless ICPSLAM_REQUIRE_DATA=1), ``slow`` (marked slow).
Each block is self-contained (it makes its own inputs), so any one can run alone.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from docs_figures import figures, mismatch

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("quickstart-*.md"))]
MARKER = re.compile(
    r"^<!-- runnable(?::(?P<flags>[^;>]*))?(?:; creates: (?P<files>[^>]*?))? -->\n"
    r"```bash\n(?P<code>.*?)^```$",
    re.M | re.S,
)


@dataclass(frozen=True)
class Block:
    page: str
    line: int
    flags: frozenset[str]
    creates: tuple[str, ...]
    code: str


def runnable_blocks(text: str, page: str) -> list[Block]:
    out = []
    for m in MARKER.finditer(text):
        flags = frozenset((m.group("flags") or "").split())
        unknown = flags - {"data", "slow"}
        assert not unknown, f"{page}: unknown runnable flags {sorted(unknown)}"
        creates = tuple((m.group("files") or "").split())
        out.append(Block(page, text.count("\n", 0, m.start()) + 1, flags, creates, m.group("code")))
    return out


BLOCKS = [b for p in PAGES for b in runnable_blocks(p.read_text(encoding="utf-8"), p.name)]


def test_every_quickstart_has_runnable_blocks_and_no_marker_is_malformed() -> None:
    assert {p.name for p in PAGES} == {"README.md", "quickstart-2d.md", "quickstart-3d.md", "quickstart-multirobot.md"}
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        blocks = runnable_blocks(text, page.name)
        assert blocks, f"{page.name} has no runnable block"
        # a marker the regex does not understand would silently not run: count them independently
        assert text.count("<!-- runnable") == len(blocks), f"{page.name}: a runnable marker is malformed"
        for b in blocks:
            assert b.creates, f"{page.name}:{b.line}: a runnable block must list the files it creates"


def test_marker_parser_reads_flags_files_and_code() -> None:
    text = "x\n<!-- runnable: data slow; creates: out/a/b.txt out/c -->\n```bash\necho hi\necho there\n```\n"
    (b,) = runnable_blocks(text, "t.md")
    assert b.flags == {"data", "slow"} and b.creates == ("out/a/b.txt", "out/c") and b.line == 2
    assert b.code == "echo hi\necho there\n"
    assert runnable_blocks("<!-- runnable; creates: x -->\n```python\nprint(1)\n```\n", "t.md") == []


def _params() -> list[object]:
    out: list[object] = []
    for b in BLOCKS:
        marks = [pytest.mark.slow] if "slow" in b.flags else []
        out.append(pytest.param(b, id=f"{b.page}:{b.line}", marks=marks))
    return out


@pytest.fixture
def repo_like(tmp_path: Path, request: pytest.FixtureRequest) -> Path:
    """A folder laid out like the repository root after `make demo`: ../shared/data beside it, .venv/, docs/ and
    examples/ inside."""
    block: Block = request.node.callspec.params["block"]
    root = tmp_path / "icpslam"
    root.mkdir()
    for name in ("docs", "examples"):
        (root / name).symlink_to(ROOT / name)
    (root / ".venv").symlink_to(Path(sys.executable).parent.parent)  # what `make demo` leaves in a fresh clone
    if "data" in block.flags:
        data: Path = request.getfixturevalue("shared_data")
        (tmp_path / "shared").mkdir()
        (tmp_path / "shared" / "data").symlink_to(data.resolve())
    return root


@pytest.mark.parametrize("block", _params())
def test_quickstart_block_runs_as_written(block: Block, repo_like: Path) -> None:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(Path(sys.executable).parent.parent)
    env.pop("ICPSLAM_DATA", None)  # the commands name ../shared/data themselves
    env["COLUMNS"] = "120"
    proc = subprocess.run(
        ["bash", "-euo", "pipefail", "-c", block.code],
        cwd=repo_like,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    where = f"{block.page}:{block.line}"
    assert proc.returncode == 0, (
        f"{where} failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}"
    )
    for rel in block.creates:
        path = repo_like / rel
        assert path.exists(), f"{where}: {rel} was not created"
        if path.is_file():
            assert path.stat().st_size > 0, f"{where}: {rel} is empty"
            if path.suffix == ".json":
                assert isinstance(json.loads(path.read_text()), dict), f"{where}: {rel} is not a JSON object"
    # The page's figures that name this block's run (``<!-- fig: out/... key -->``) say what the run says.
    page = next(p for p in PAGES if p.name == block.page)
    mine = [f for f in figures(page.read_text(encoding="utf-8"), block.page) if f.source in block.creates]
    wrong = [m for m in (mismatch(f, lambda s: repo_like / s) for f in mine) if m is not None]
    assert not wrong, "\n".join(wrong)
