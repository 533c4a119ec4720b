"""Threads of the compiled backend inside a whole pipeline: MIM_SLAM on a prefix of the simulated 2 km urban sequence.

Why ``RegistrationConfig.n_threads`` defaults to 1: the per-pair benchmark (registration.py) times one registration;
here the whole pipeline runs in a fresh process per setting, the settings interleaved (repeat r of each setting one
after the other), with the NumPy reference beside them. MIM_SLAM builds its registration configs itself, so the
setting is injected as the default of ``RegistrationConfig.create`` in the child process (benchmark only).

    python benchmarks/registration_threads.py [--count 300] [--repeats 2] [--sequence DIR]

The sequence is the one benchmarks/slam3d.py simulates into ``/tmp/icpslam-bench`` (run it first, or pass
``--sequence``). Writes benchmarks/results/registration_threads.md and .json (commit, load).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from _machine import load_average, provenance

SETTINGS = {  # key -> (label, backend, n_threads, extra environment)
    "numpy": ("numpy reference", "numpy", 1, {}),
    "numba_1": ("numba, n_threads=1 (default)", "numba", 1, {}),
    "numba_0": ("numba, n_threads=0 (all cores)", "numba", 0, {}),
    "numba_0_passive": ("numba, n_threads=0, OMP_WAIT_POLICY=PASSIVE", "numba", 0, {"OMP_WAIT_POLICY": "PASSIVE"}),
}

CHILD = """
import sys
from icpslam.registration import RegistrationConfig
from icpslam.cli.main import main
backend, n_threads = sys.argv[1], int(sys.argv[2])
create = RegistrationConfig.create.__func__
def with_setting(cls, **values):
    values.setdefault("backend", backend)
    values.setdefault("n_threads", n_threads)
    return create(cls, **values)
RegistrationConfig.create = classmethod(with_setting)
sys.exit(main(sys.argv[3:]))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--sequence", type=Path, default=Path("/tmp/icpslam-bench/urban_2000m_seed1/sequences/00"))
    ap.add_argument("--work", type=Path, default=Path("/tmp/icpslam-bench/threads"))
    args = ap.parse_args()
    if not args.sequence.is_dir():
        sys.exit(f"{args.sequence}: no sequence (run benchmarks/slam3d.py first, or pass --sequence)")
    out = Path(__file__).resolve().parent / "results"
    prov = provenance()
    walls: dict[str, list[float]] = {name: [] for name in SETTINGS}
    loads: dict[str, list[float]] = {name: [] for name in SETTINGS}
    for _ in range(args.repeats):
        for name, (label, backend, n_threads, env) in SETTINGS.items():
            run = args.work / name
            cmd = [sys.executable, "-c", CHILD, backend, str(n_threads), "slam3d", str(args.sequence),
                   "--count", str(args.count), "--no-plots", "-q", "-o", str(run), "--overwrite"]  # fmt: skip
            loads[name].append(load_average())
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, env={**os.environ, **env})
            walls[name].append(time.perf_counter() - t0)
            print(f"{label}: {walls[name][-1]:.1f} s (load {loads[name][-1]:.2f})", flush=True)
    median = {name: statistics.median(walls[name]) for name in SETTINGS}
    rows = [
        f"| {SETTINGS[name][0]} | {median[name]:.1f} | {median[name] / median['numba_1']:.2f}x | "
        f"{statistics.median(loads[name]):.2f} |"
        for name in SETTINGS
    ]
    lines = [
        "# Compiled backend threads inside MIM_SLAM",
        "",
        f"Command: `python benchmarks/registration_threads.py --count {args.count} --repeats {args.repeats}`; "
        f"commit {prov['commit']}; CPU {prov.get('cpu', '')}.",
        "",
        f"MIM_SLAM on the first {args.count} frames of `{args.sequence}`, a fresh process per run (import, "
        "cached kernels, run, write), settings interleaved; wall time median of the repeats.",
        "",
        "| setting | wall s | / n_threads=1 | load (1 min) |",
        "|---|---|---|---|",
        *rows,
        "",
    ]
    out.mkdir(exist_ok=True)
    (out / "registration_threads.md").write_text("\n".join(lines))
    (out / "registration_threads.json").write_text(
        json.dumps(
            {"provenance": prov, "count": args.count, "median_wall_s": median, "walls_s": walls, "loads": loads},
            indent=2,
        )
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
