"""Figures in the docs that point at where they come from, and the check that they still say what it says.

A figure in a page is followed by a marker naming its source and key::

    the ATE is 0.0604<!-- fig: benchmarks/results/demo.json metrics.slam3d_ate_rmse_m --> m

The source is a JSON file: a results file under ``benchmarks/results/`` (written by one benchmark invocation on a
commit, which it names) or a run folder's ``metrics.json`` that a runnable quick-start block creates (``out/...``).
The key is a dotted path into it. The printed number must equal the source's value rounded to the printed number
of decimals (integers exactly).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

MARKER = re.compile(r"(?P<value>-?\d[\d,]*(?:\.\d+)?)(?P<pct> ?%)?<!-- fig: (?P<source>\S+) (?P<key>\S+) -->")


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


def lookup(doc: Any, key: str) -> Any:
    node = doc
    for part in key.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(part)
        node = node[part]
    return node


def mismatch(fig: Figure, resolve: Callable[[str], Path]) -> str | None:
    """Why ``fig`` does not say what its source says, or None when it does."""
    path = resolve(fig.source)
    if not path.is_file():
        return f"{fig.page}:{fig.line}: {fig.source} does not exist"
    try:
        value = lookup(json.loads(path.read_text()), fig.key)
    except KeyError:
        return f"{fig.page}:{fig.line}: {fig.source} has no key {fig.key}"
    printed = fig.printed.replace(",", "")
    if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
        return f"{fig.page}:{fig.line}: {fig.source} {fig.key} = {value!r} is not a finite number"
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    expected = f"{value:.{decimals}f}"
    if float(expected) != float(printed):
        return f"{fig.page}:{fig.line}: the page says {fig.printed}, {fig.source} {fig.key} = {value!r} ({expected})"
    return None


def refresh(text: str, resolve: Callable[[str], Path], sources: set[str] | None = None) -> tuple[str, int]:
    """``text`` with every marked figure (of ``sources``, or all) rewritten to what its source now says, at the
    printed number of decimals (thousands separators kept); returns the text and the number of figures changed.
    For after a benchmark re-run: the sentences around a figure still need a reader's eye."""
    changed = 0

    def one(m: re.Match[str]) -> str:
        nonlocal changed
        source, key, printed = m.group("source"), m.group("key"), m.group("value")
        path = resolve(source)
        if (sources is not None and source not in sources) or not path.is_file():
            return m.group(0)
        try:
            value = lookup(json.loads(path.read_text()), key)
        except KeyError:
            return m.group(0)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value):
            return m.group(0)
        bare = printed.replace(",", "")
        decimals = len(bare.split(".")[1]) if "." in bare else 0
        new = f"{value:,.{decimals}f}" if "," in printed else f"{value:.{decimals}f}"
        if float(new.replace(",", "")) == float(bare):
            return m.group(0)
        changed += 1
        return new + m.group(0)[m.end("value") - m.start() :]

    return MARKER.sub(one, text), changed
