"""Copy re-measured figures into the docs: every ``VALUE<!-- fig: SOURCE KEY -->`` marker in README.md and docs/
gets its source's current value (at the printed precision). Run it after a benchmark re-run, then read the diff:
the sentences around a figure (better / worse, below a target) are not rewritten.

    python benchmarks/refresh_figures.py [benchmarks/results/demo.json ...]   # only these sources; default: all
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from docs_figures import refresh  # noqa: E402


def main(argv: list[str]) -> int:
    sources = set(argv) or None
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = page.read_text(encoding="utf-8")
        new, changed = refresh(text, lambda s: ROOT / s, sources)
        if changed:
            page.write_text(new, encoding="utf-8")
            print(f"{page.relative_to(ROOT)}: {changed} figure(s) updated")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
