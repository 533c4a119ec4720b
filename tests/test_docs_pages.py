"""The documentation pages stay true: the index maps every page, links and anchors resolve, every ``icpslam``
command shown in README.md and the newcomer pages exists with the options it uses, and every number in
docs/benchmarks.md's tables is in the benchmark results file its section cites."""

from __future__ import annotations

import re
import shlex
from pathlib import Path
from typing import Any

import pytest
import typer

from icpslam.cli.main import app

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
# the pages a newcomer meets (their links, anchors and commands are checked)
PAGES = [ROOT / "README.md", ROOT / "examples" / "README.md"] + [
    DOCS / f"{n}.md"
    for n in (
        "index",
        "quickstart-2d",
        "quickstart-3d",
        "quickstart-multirobot",
        "troubleshooting",
        "benchmarks",
        "configuration",
    )
]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def github_slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = path.read_text(encoding="utf-8")
    out = set(re.findall(r'<a id="([^"]+)"></a>', text))
    out.update(github_slug(m) for m in re.findall(r"^#{1,6} (.+)$", text, re.M))
    return out


def test_slug_rule() -> None:
    assert github_slug("Bags of PointCloud2 (`BagSequence`, reader `rosbag`)") == (
        "bags-of-pointcloud2-bagsequence-reader-rosbag"
    )
    assert github_slug("3. Your own robot's data") == "3-your-own-robots-data"


def test_index_links_every_doc_page() -> None:
    index = (DOCS / "index.md").read_text(encoding="utf-8")
    linked = {Path(t.split("#")[0]).name for t in LINK.findall(index)}
    missing = sorted(p.name for p in DOCS.glob("*.md") if p.name != "index.md" and p.name not in linked)
    assert not missing, f"docs/index.md does not link {missing}"


@pytest.mark.parametrize("page", PAGES, ids=lambda p: p.name)
def test_links_and_anchors_resolve(page: Path) -> None:
    bad = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        if re.match(r"[a-z]+://", target):
            continue
        file_part, _, anchor = target.partition("#")
        dest = (page.parent / file_part).resolve() if file_part else page
        if not dest.exists():
            bad.append(f"{target}: no such file")
        elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
            bad.append(f"{target}: no such anchor")
    assert not bad, f"{page.name}: " + "; ".join(bad)


def _commands(text: str) -> list[str]:
    """Every ``icpslam ...`` command line inside the page's bash blocks (continuations joined)."""
    out = []
    for block in re.findall(r"```bash\n(.*?)```", text, re.S):
        for line in block.replace("\\\n", " ").splitlines():
            line = line.split(" #")[0].strip()
            for part in re.split(r"&&|\|", line):
                part = part.strip()
                if part.startswith(("icpslam ", ".venv/bin/icpslam ")):
                    out.append(part.split(maxsplit=1)[1] if part.startswith(".venv") else part[len("icpslam ") :])
    return out


def _resolve(group: Any, words: list[str]) -> tuple[Any, list[str]]:
    """Walk sub-commands (typer vendors its own click: groups are recognised by their ``commands`` mapping)."""
    cmd, rest = group, list(words)
    while getattr(cmd, "commands", None) and rest and rest[0] in cmd.commands:
        cmd, rest = cmd.commands[rest[0]], rest[1:]
    return cmd, rest


def test_every_shown_command_and_option_exists() -> None:
    root = typer.main.get_command(app)
    assert "slam2d" in root.commands  # type: ignore[attr-defined]
    checked, bad = 0, []
    for page in PAGES:
        for line in _commands(page.read_text(encoding="utf-8")):
            words = shlex.split(line)
            cmd, rest = _resolve(root, words)
            if getattr(cmd, "commands", None) and rest not in ([], ["--help"], ["--version"]):
                bad.append(f"{page.name}: `icpslam {line}`: {words[0]!r} names no command")
                continue
            known = {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)} | {"--help"}
            for w in rest:
                opt = w.split("=")[0]
                if opt.startswith("--") and opt not in known:
                    bad.append(f"{page.name}: `icpslam {line}`: no option {opt}")
            checked += 1
    assert checked >= 30, checked
    assert not bad, "\n".join(bad)


def _numbers(line: str) -> list[str]:
    return re.findall(r"(?<![\w.])[-+]?\d[\d,]*(?:\.\d+)?", line)


def test_benchmark_figures_are_copied_from_the_results_files() -> None:
    text = (DOCS / "benchmarks.md").read_text(encoding="utf-8")
    sections = re.split(r"^## ", text, flags=re.M)[1:]
    n_checked = 0
    for sec in sections:
        tables = [ln for ln in sec.splitlines() if ln.startswith("|") and not ln.startswith("|---")]
        if not tables:
            continue
        cited = re.search(r"\(\.\./(benchmarks/results/\w+\.md)\)", sec)
        assert cited, f"section {sec.splitlines()[0]!r} has a table but cites no results file"
        source = (ROOT / cited.group(1)).read_text(encoding="utf-8")
        for row in tables[1:]:  # the header row names columns
            for num in _numbers(row):
                assert num in source, f"{sec.splitlines()[0]!r}: {num} (row {row!r}) is not in {cited.group(1)}"
                n_checked += 1
    assert n_checked > 100, n_checked
