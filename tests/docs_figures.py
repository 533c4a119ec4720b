"""Figures in the docs that point at where they come from, and the check that they still say what it says.

A figure in a page is followed by a marker naming its source and key::

    the ATE is 0.0604<!-- fig: benchmarks/results/demo.json metrics.slam3d_ate_rmse_m --> m

The source is a JSON file: a results file under ``benchmarks/results/`` (written by one benchmark invocation on a
commit, which it names) or a run folder's ``metrics.json`` that a runnable quick-start block creates (``out/...``).
The key is a dotted path into it; a key with spaces, dots or brackets is named by :func:`marker_key`'s form of it
(``sim.urban/MIM_SLAM__3_levels_.ate_m`` for ``sim["urban/MIM_SLAM (3 levels)"]["ate_m"]``). The printed number
must equal the source's value rounded to the printed number of decimals (integers exactly).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# A minus sign belongs to the figure unless it follows a digit or a marker: "0.17<!-- fig: .. -->-0.89<!-- .. -->"
# is a range, whose dash a refresh must keep.
MARKER = re.compile(
    r"(?P<value>(?:(?<![\d>])-)?\d[\d,]*(?:\.\d+)?)(?P<pct> ?%)?<!-- fig: (?P<source>\S+) (?P<key>\S+) -->"
)


@dataclass(frozen=True)
class Figure:
    page: str
    line: int
    printed: str
    source: str
    key: str


def figures(text: str, page: str) -> list[Figure]:
    return [
        Figure(page, text.count("\n", 0, m.start()) + 1, m.group("value"), m.group("source"), m.group("key"))
        for m in MARKER.finditer(text)
    ]


def marker_key(name: str) -> str:
    """How a marker names a results-file key that holds spaces, dots or brackets: every other character than a
    letter, a digit, ``_``, ``-`` or ``/`` becomes ``_`` (``urban/MIM_SLAM (3 levels)`` ->
    ``urban/MIM_SLAM__3_levels_``)."""
    return "".join(c if c.isalnum() or c in "_-/" else "_" for c in name)


def lookup(doc: Any, key: str) -> Any:
    node = doc
    for part in key.split("."):
        if isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]  # a list's element by its index: runs.x.ate_m.3
            continue
        if not isinstance(node, dict):
            raise KeyError(part)
        if part not in node:
            named = [k for k in node if isinstance(k, str) and marker_key(k) == part]
            if len(named) != 1:  # none, or ambiguous
                raise KeyError(part)
            part = named[0]
        node = node[part]
    return node


def _finite(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def at_precision(value: float, printed: str) -> str:
    """``value`` written the way ``printed`` is: its number of decimals, thousands separators if it has them."""
    bare = printed.replace(",", "")
    decimals = len(bare.split(".")[1]) if "." in bare else 0
    return f"{value:,.{decimals}f}" if "," in printed else f"{value:.{decimals}f}"


def mismatch(fig: Figure, resolve: Callable[[str], Path]) -> str | None:
    """Why ``fig`` does not say what its source says, or None when it does."""
    path = resolve(fig.source)
    if not path.is_file():
        return f"{fig.page}:{fig.line}: {fig.source} does not exist"
    try:
        value = lookup(json.loads(path.read_text()), fig.key)
    except KeyError:
        return f"{fig.page}:{fig.line}: {fig.source} has no key {fig.key}"
    if not _finite(value):
        return f"{fig.page}:{fig.line}: {fig.source} {fig.key} = {value!r} is not a finite number"
    expected = at_precision(value, fig.printed)
    if float(expected.replace(",", "")) != float(fig.printed.replace(",", "")):
        return f"{fig.page}:{fig.line}: the page says {fig.printed}, {fig.source} {fig.key} = {value!r} ({expected})"
    return None


def refresh(text: str, resolve: Callable[[str], Path], sources: set[str] | None = None) -> tuple[str, int]:
    """``text`` with every marked figure (of ``sources``, or all) rewritten to what its source now says, at the
    printed number of decimals (thousands separators kept); returns the text and the number of figures changed.
    For after a benchmark re-run: the sentences around a figure still need a reader's eye."""
    changed = 0
    docs: dict[str, Any] = {}  # each source read once

    def one(m: re.Match[str]) -> str:
        nonlocal changed
        source, printed = m.group("source"), m.group("value")
        path = resolve(source)
        if (sources is not None and source not in sources) or not path.is_file():
            return m.group(0)
        if source not in docs:
            docs[source] = json.loads(path.read_text())
        try:
            value = lookup(docs[source], m.group("key"))
        except KeyError:
            return m.group(0)
        if not _finite(value):
            return m.group(0)
        new = at_precision(value, printed)
        if float(new.replace(",", "")) == float(printed.replace(",", "")):
            return m.group(0)
        changed += 1
        return new + m.group(0)[m.end("value") - m.start() :]

    return MARKER.sub(one, text), changed
