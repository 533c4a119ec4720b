"""Repository hygiene that no other test sees: merge-conflict markers committed by mistake (a conflicted merge of
docs/slam3d.md once landed with its markers; the docs tests read pages by section and did not notice)."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^(<{7} |>{7} |={7}$)", re.M)


def _tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
        names = out.split()
    except (OSError, subprocess.CalledProcessError):  # not a git checkout (an sdist): scan the tree
        names = [str(p.relative_to(ROOT)) for p in ROOT.rglob("*") if p.is_file() and ".venv" not in p.parts]
    suffixes = {".py", ".md", ".toml", ".yaml", ".yml", ".cfg", ".txt", ".json"}
    return [ROOT / n for n in names if Path(n).suffix in suffixes or Path(n).name in ("Makefile", "run")]


def test_no_merge_conflict_markers() -> None:
    bad = []
    for path in _tracked_text_files():
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError):
            continue
        for m in MARKER.finditer(text):
            bad.append(f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0).strip()}")
    assert not bad, "merge-conflict markers:\n" + "\n".join(bad)
