"""The demo's figures (docs/demo-and-reports.md) from one run on this commit: ``python benchmarks/demo.py``.

Runs ``icpslam demo`` (every system, default seed, with the report) into a temporary folder and writes
benchmarks/results/demo.json (the demo's metrics.json, the provenance: commit, date, CPU, load before and after)
and benchmarks/results/demo.md (the summary table). The figures in docs/demo-and-reports.md point at keys of
demo.json; tests/test_docs_figures.py checks that they are equal, and tests/test_demo.py that a fresh demo run
(CI's) still gives the same figures.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from _machine import load_average, provenance
from icpslam.demo import DemoConfig, run_demo
from icpslam.outputs import markdown_table, write_text

RESULTS = Path(__file__).resolve().parent / "results"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=RESULTS, help="where demo.json and demo.md go")
    args = ap.parse_args(argv)
    meta = provenance()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = run_demo(Path(tmp) / "demo", DemoConfig(seed=args.seed), plots=True)
        wall = time.perf_counter() - t0
        metrics = json.loads((Path(tmp) / "demo" / "metrics.json").read_text())
    meta["load_1min_after"] = round(load_average(), 2)
    doc = {"provenance": meta, "seed": args.seed, "wall_s": wall, "metrics": metrics}
    write_text(args.out / "demo.json", json.dumps(doc, indent=1, sort_keys=True) + "\n")
    rows = [(s, q, v, u, t) for s, q, v, u, t in result.rows()]
    table = markdown_table(("system", "figure", "value", "unit", "wall time (s)"), rows)
    head = (
        f"# The demo, measured\n\n`python benchmarks/demo.py` on commit {meta['commit']}, {meta['date']}, "
        f"{meta['cpu']} ({meta['cores']} cores), load {meta['load_1min']} before and {meta['load_1min_after']} "
        f"after; seed {args.seed}; {wall:.1f} s in all.\n\n"
    )
    write_text(args.out / "demo.md", head + table)
    print(head + table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
