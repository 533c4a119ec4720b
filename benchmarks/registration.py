"""Registration speed and accuracy side by side with small_gicp, Open3D and CSM, in one run (``make bench``).

KITTI: the 27 consecutive frame pairs of kitti_mini (sequences 01, 03, 05), both clouds voxel-downsampled once
(icpslam's voxel_downsample, 1 m) and handed to every library as the same float64 arrays, from the identity, with
the same correspondence distance (2 m), iteration cap (50) and neighbour count for normals / covariances (10).
Each library's time covers what our ``register`` call covers: building its point clouds and K-D trees, normals or
covariances, and the iterations. Each pair is timed ``--repeats`` times and the fastest run kept (other processes
share this machine); the table gives the median over the pairs. Errors are against KITTI's ground truth moved into
the LiDAR frame (T = Tr^-1 P Tr).

Threads: small_gicp at 1 and 2 threads (its ``num_threads``), ours (the compiled backend) at ``n_threads`` 1 and 2
(normals, correspondence search and linear systems of large clouds), Open3D at 1 OpenMP thread (OMP_NUM_THREADS=1
is set, and it runs in a process of its own pinned to one core: it starts threads of its own regardless), and the
engines take turns pair by pair. The two backends are timed too: ``numpy`` (the reference path, what the core was
before the compiled kernels) beside ``numba``.

PLICP: every laserazos pair (778 x 2 sets, 361 beams) matched with the PLICP settings of ``icpslam experiment
laserazos`` (no restarts: tuning found they do not help PLICP); the fastest of ``--repeats`` runs per pair, median
over pairs. CSM (Censi's C library) would be built and run here on the same pairs when its source and a C compiler
are present; its source is on none of the package registries this machine reaches, so the section says why it is
skipped and repeats the figures of shared/data/README.md (measured on this kind of machine, not in this run).

Start-up: ``icpslam --version`` and a first registration in fresh processes (the compiled kernels loaded from
numba's cache, and once compiled from an empty cache), with ``--old-src`` the same beside another checkout's
``src`` (e.g. a worktree of the commit before the compiled kernels). ``--pipelines`` runs the three systems end to
end with that checkout and with this one, interleaved: the 2D pipeline on a prefix of the Intel log (relations
error), MIM_SLAM on a prefix of the benchmark's simulated 2 km urban sequence (ATE) and the multi-robot study on a
few trials.

    .venv/bin/python benchmarks/registration.py [--repeats 5] [--out benchmarks/results/registration.md]
        [--old-src /path/to/old/src [--pipelines]]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")  # Open3D: one OpenMP thread (read when it loads)
# The engines take turns pair by pair, so an OpenMP pool that spins while it waits (the default) keeps the cores
# from the next library's threads: interleaved, both libraries' 2-thread rows took longer than their 1-thread ones
# (first 6 KITTI pairs, point-to-plane: ours 50.8 / 38.1 ms, small_gicp 57.9 / 51.8 ms; passive: 29.4 / 37.6 and
# 27.6 / 48.6 ms). Passive waiting (threads sleep between parallel regions) applies to both libraries' pools alike.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numpy as np

from _machine import cpu_model, provenance
from icpslam.datasets.laserazos import read_laserazos_pairs
from icpslam.experiments import kitti_pairs as kp
from icpslam.experiments import laserazos as lz
from icpslam.registration import RegistrationConfig, register

FloatArray = np.ndarray
MAX_DIST = 2.0
MAX_ITER = 50
NEIGHBORS = 10
T_EPS = 1e-3
R_EPS = float(np.radians(0.1))


@dataclass
class Row:
    engine: str
    method: str
    threads: int
    ms: list[float]
    cpu_ms: list[float]
    t_err: list[float]
    r_err: list[float]
    iterations: list[int]

    @property
    def median_ms(self) -> float:
        return float(np.median(self.ms))


def best_of(fn: Callable[[], tuple[FloatArray, int]], repeats: int) -> tuple[float, float, FloatArray, int]:
    """Fastest wall time and fastest process CPU time (ms) of ``repeats`` runs, and the result."""
    best = best_cpu = np.inf
    T = np.eye(4)
    it = 0
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        T, it = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best * 1e3, best_cpu * 1e3, T, it


def json_key(name: str) -> str:
    """A results-file key the docs' figure markers can name (no spaces, dots, colons or brackets)."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name).strip("_")


def ours(
    method: str, threads: int, backend: str = "numba"
) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, int]]:
    cfg = kp.KittiPairsConfig().registration(method).replace(n_threads=threads, backend=backend)
    assert cfg.max_correspondence_distance == MAX_DIST and cfg.max_iterations == MAX_ITER
    assert cfg.normal_neighbors == NEIGHBORS

    def run(src: FloatArray, tgt: FloatArray) -> tuple[FloatArray, int]:
        res = register(src, tgt, init=np.eye(4), config=cfg)
        return res.T_target_source, res.iterations

    return run


def small_gicp_runner(kind: str, threads: int) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, int]]:
    import small_gicp

    def run(src: FloatArray, tgt: FloatArray) -> tuple[FloatArray, int]:
        t = small_gicp.PointCloud(tgt)
        s = small_gicp.PointCloud(src)
        t_tree = small_gicp.KdTree(t, num_threads=threads)
        if kind == "GICP":
            s_tree = small_gicp.KdTree(s, num_threads=threads)
            small_gicp.estimate_covariances(t, t_tree, num_neighbors=NEIGHBORS, num_threads=threads)
            small_gicp.estimate_covariances(s, s_tree, num_neighbors=NEIGHBORS, num_threads=threads)
        else:
            small_gicp.estimate_normals(t, t_tree, num_neighbors=NEIGHBORS, num_threads=threads)
        res = small_gicp.align(
            t, s, t_tree, np.eye(4), registration_type=kind, max_correspondence_distance=MAX_DIST,
            num_threads=threads, max_iterations=MAX_ITER, rotation_epsilon=R_EPS, translation_epsilon=T_EPS,
        )  # fmt: skip
        return np.asarray(res.T_target_source), int(res.iterations)

    return run


def _open3d_worker(conn: Any, kind: str, repeats: int) -> None:
    """Open3D in a process of its own, pinned to one core: it starts threads of its own whatever OMP_NUM_THREADS
    says (its CPU time exceeded its wall time in this process), and pinning threads inside the benchmark's own
    process upset the other libraries' OpenMP pools. Answers (wall ms, CPU ms, T, -1) per (source, target)."""
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    try:
        import open3d as o3d
    except ImportError as exc:  # e.g. libusb-1.0.so.0 missing: say so rather than die with a broken pipe
        conn.send(("error", str(exc)))
        return
    conn.send(("ready", ""))

    reg = o3d.pipelines.registration
    # Open3D stops on relative changes of fitness and RMSE (its own criterion; defaults 1e-6) or max_iteration.
    criteria = reg.ICPConvergenceCriteria(max_iteration=MAX_ITER)

    def run(src: FloatArray, tgt: FloatArray) -> tuple[FloatArray, int]:
        t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
        s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        if kind == "point_to_plane":
            t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NEIGHBORS))
            est: Any = reg.TransformationEstimationPointToPlane()
        else:
            est = reg.TransformationEstimationPointToPoint()
        res = reg.registration_icp(s, t, MAX_DIST, np.eye(4), est, criteria)
        return np.asarray(res.transformation), -1  # Open3D does not report its iteration count

    while (job := conn.recv()) is not None:
        conn.send(best_of(lambda job=job: run(*job), repeats))  # type: ignore[misc]


class Open3DWorker:
    """The parent's side of :func:`_open3d_worker`: timings measured in the pinned process."""

    def __init__(self, kind: str, repeats: int) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_open3d_worker, args=(child, kind, repeats), daemon=True)
        self.proc.start()
        state, detail = self.conn.recv()
        if state != "ready":
            self.proc.join(timeout=30)
            raise RuntimeError(
                f"Open3D does not import in its worker process: {detail} (it needs the Debian package "
                "libusb-1.0-0; see the Makefile's bench target)"
            )

    def time(self, src: FloatArray, tgt: FloatArray) -> tuple[float, float, FloatArray, int]:
        self.conn.send((src, tgt))
        out: tuple[float, float, FloatArray, int] = self.conn.recv()
        return out

    def close(self) -> None:
        self.conn.send(None)
        self.proc.join(timeout=30)


def machine_info() -> list[str]:
    import scipy
    from threadpoolctl import threadpool_info

    cpu = cpu_model()
    versions = [f"python {platform.python_version()}", f"numpy {np.__version__}", f"scipy {scipy.__version__}"]
    for mod in ("numba", "small_gicp", "open3d"):
        try:
            from importlib.metadata import version

            versions.append(f"{mod} {version(mod.replace('open3d', 'open3d-cpu').replace('_', '-'))}")
        except Exception:
            versions.append(f"{mod} ?")
    blas = ", ".join(
        f"{i.get('internal_api')} {i.get('version')} ({i.get('architecture')}, {i.get('num_threads')} threads)"
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    )
    env = ", ".join(f"{k}={os.environ[k]}" for k in ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE") if k in os.environ)
    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return [
        f"- CPU: {cpu}, {os.cpu_count()} logical cores; {platform.system()} {platform.release()}",
        f"- {'; '.join(versions)}",
        f"- BLAS: {blas or '?'}{'; ' + env if env else ''}",
        f"- load average at the start (1 / 5 / 15 min): {load} (other processes may share the cores)",
    ]


def kitti_section(repeats: int, voxel: float, log: Callable[[str], None]) -> tuple[list[str], dict[str, Any]]:
    pairs = kp.load_kitti_pairs(voxel)
    # (engine, method, threads, run): run(source, target) -> (T, iterations); Open3D's -> its timed best_of.
    engines: list[tuple[str, str, int, Callable[[FloatArray, FloatArray], Any]]] = []
    for threads in (1, 2):
        engines += [
            ("icpslam", "point_to_plane", threads, ours("point_to_plane", threads)),
            ("small_gicp", "point_to_plane", threads, small_gicp_runner("PLANE_ICP", threads)),
            ("icpslam", "gicp", threads, ours("gicp", threads)),
            ("small_gicp", "gicp", threads, small_gicp_runner("GICP", threads)),
        ]
    workers = {kind: Open3DWorker(kind, repeats) for kind in ("point_to_point", "point_to_plane")}
    engines += [
        ("icpslam", "point_to_point", 1, ours("point_to_point", 1)),
        ("open3d", "point_to_point", 1, workers["point_to_point"].time),
        ("icpslam", "point_to_plane", 1, ours("point_to_plane", 1)),
        ("open3d", "point_to_plane", 1, workers["point_to_plane"].time),
    ]
    for method in ("point_to_plane", "gicp", "point_to_point"):
        engines.append(("icpslam numpy", method, 1, ours(method, 1, "numpy")))
    rows: dict[tuple[str, str, int], Row] = {}
    unique: dict[tuple[str, str, int], Callable[[FloatArray, FloatArray], Any]] = {}
    for engine, method, threads, fn in engines:
        unique.setdefault((engine, method, threads), fn)
    for key in unique:
        rows[key] = Row(key[0], key[1], key[2], [], [], [], [], [])
    # Pair by pair, every engine in turn: a change of the machine's load then hits all engines alike, where
    # engine after engine it moved the ratios by several percent between runs.
    for p in pairs:
        for (engine, method, threads), fn in unique.items():
            if engine == "open3d":
                ms, cpu, T, it = fn(p.source, p.target)  # timed in its pinned process
            else:
                ms, cpu, T, it = best_of(lambda p=p, fn=fn: fn(p.source, p.target), repeats)  # type: ignore[misc]
            et, er = kp.pose_error(p.T_target_source_gt, T)
            row = rows[(engine, method, threads)]
            row.ms.append(ms)
            row.cpu_ms.append(cpu)
            row.t_err.append(et)
            row.r_err.append(er)
            row.iterations.append(it)
    for w in workers.values():
        w.close()
    for (engine, method, threads), row in rows.items():
        log(
            f"kitti {engine} {method} {threads}t: median {row.median_ms:.1f} ms, "
            f"t err median {np.median(row.t_err):.4f} m"
        )
    n_src = np.median([p.source.shape[0] for p in pairs])
    lines = [
        f"27 pairs, voxel {voxel:g} m (median {n_src:.0f} points per cloud), from the identity, correspondence "
        f"distance {MAX_DIST:g} m, at most {MAX_ITER} iterations, {NEIGHBORS} neighbours, stop below "
        f"{T_EPS:g} m / 0.1 deg (small_gicp's defaults; Open3D uses its own relative fitness / RMSE criterion). "
        f"Time: median over pairs of the best of {repeats} runs.",
        "",
        "| method | threads | library | median ms | ours / peer | median CPU ms | ours / peer (CPU) "
        "| median t err (cm) | max t err (cm) | median r err (deg) | max r err (deg) | mean iterations |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    order = [
        ("point_to_plane", 1, "small_gicp"),
        ("point_to_plane", 2, "small_gicp"),
        ("gicp", 1, "small_gicp"),
        ("gicp", 2, "small_gicp"),
        ("point_to_point", 1, "open3d"),
        ("point_to_plane", 1, "open3d"),
        ("point_to_plane", 1, "icpslam numpy"),
        ("gicp", 1, "icpslam numpy"),
        ("point_to_point", 1, "icpslam numpy"),
    ]
    raw: dict[str, Any] = {
        f"{method}_{threads}t": {
            json_key(engine): {
                "median_ms": r.median_ms,
                "median_cpu_ms": float(np.median(r.cpu_ms)),
                "median_t_err_cm": float(100 * np.median(r.t_err)),
                "median_r_err_deg": float(np.median(r.r_err)),
                "mean_iterations": float(np.mean(r.iterations)) if min(r.iterations) >= 0 else None,
            }
            for (engine, m, t), r in rows.items()
            if (m, t) == (method, threads)
        }
        for (_, method, threads) in rows
    }
    for method, threads, peer in order:
        mine, theirs = rows[("icpslam", method, threads)], rows[(peer, method, threads)]
        ratio = float(np.median(np.array(mine.ms) / np.array(theirs.ms)))
        cpu_ratio = float(np.median(np.array(mine.cpu_ms) / np.array(theirs.cpu_ms)))
        raw[f"{method}_{threads}t"][f"ratio_vs_{json_key(peer)}"] = ratio
        raw[f"{method}_{threads}t"][f"cpu_ratio_vs_{json_key(peer)}"] = cpu_ratio
        for r, rat, crat in ((mine, f"{ratio:.2f}x", f"{cpu_ratio:.2f}x"), (theirs, "", "")):
            its = f"{np.mean(r.iterations):.1f}" if min(r.iterations) >= 0 else "n/a"
            lines.append(
                f"| {method} | {threads} | {r.engine} | {r.median_ms:.1f} | {rat} | {np.median(r.cpu_ms):.1f} | {crat} "
                f"| {100 * np.median(r.t_err):.1f} "
                f"| {100 * max(r.t_err):.1f} | {np.median(r.r_err):.3f} | {max(r.r_err):.3f} | {its} |"
            )
    lines += [
        "",
        '"ours / peer" is the median over pairs of the per-pair time ratio (below 1: we are faster). CPU ms is '
        "the process CPU time of the fastest run (all threads summed): on a shared machine it is closer to the "
        "unloaded wall time of a single-threaded run than the wall time is; for 2 threads it also counts OpenMP's "
        'spin-waiting. "icpslam" is the compiled backend (the default), "icpslam numpy" the NumPy / SciPy '
        "reference path. The engines take turns pair by pair (so a change of load hits them alike). Open3D runs in a "
        "process of its own pinned to one core (it starts threads whatever OMP_NUM_THREADS says); its times are "
        "measured there.",
    ]
    return lines, raw


def csm_skip_reason() -> str:
    """Why CSM is not built and run in this invocation (it needs its C source and a C compiler)."""
    compiler = shutil.which("cc") or shutil.which("gcc")
    return (
        "CSM not run in this invocation: its C source is not on this machine and is on none of the package "
        "registries it reaches (no Debian package or source package, no PyPI sdist and no npm package carries "
        f"it); C compiler: {compiler or 'none'}"
    )


def plicp_section(repeats: int, log: Callable[[str], None]) -> tuple[list[str], dict[str, Any]]:
    reg: RegistrationConfig = lz.LaserazosConfig().point_to_line
    lines = [
        "Every pair of both sets, the PLICP settings of `icpslam experiment laserazos` (ordered target, 1 m, no "
        f"trimming, stop below 1e-4 m / 1e-4 rad, no restarts). Time: median over pairs of the best of {repeats} runs "
        "(the two backends alternate pair by pair); success = error below 1 cm and 0.1 deg. "
        f"{csm_skip_reason()}: its figures are from shared/data/README.md (same pairs, this kind of machine, not "
        "this run), so the ours / CSM ratio compares runs at different loads.",
        "",
        "| pairs | backend | rays | median ms (ours) | p90 ms (ours) | median CPU ms (ours) | mean iterations (ours) "
        "| success (ours) | median ms (CSM, README) | ours / CSM |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    cfg = lz.LaserazosConfig()
    raw: dict[str, Any] = {}
    backends = ("numba", "numpy")
    for name in lz.PAIR_FILES:
        pairs = read_laserazos_pairs(lz.pair_file(name))
        ms: dict[str, list[float]] = {b: [] for b in backends}
        cpu: dict[str, list[float]] = {b: [] for b in backends}
        its: dict[str, list[int]] = {b: [] for b in backends}
        ok: dict[str, list[bool]] = {b: [] for b in backends}
        for p in pairs:
            src, tgt, T0 = p.sens_points(), p.ref_points(), p.T_ref_sens_guess
            for b in backends:
                c_b = reg.replace(backend=b)
                best = best_cpu = np.inf
                for _ in range(repeats):
                    c0, t0 = time.process_time(), time.perf_counter()
                    res = register(src, tgt, init=T0, config=c_b)
                    best = min(best, time.perf_counter() - t0)
                    best_cpu = min(best_cpu, time.process_time() - c0)
                ms[b].append(best * 1e3)
                cpu[b].append(best_cpu * 1e3)
                its[b].append(res.iterations)
                e = res.T_target_source
                ok[b].append(
                    bool(np.hypot(e[0, 2], e[1, 2]) < cfg.success_translation)
                    and bool(abs(np.degrees(np.arctan2(e[1, 0], e[0, 0]))) < cfg.success_rotation_deg)
                )
        csm = lz.CSM_REFERENCE[(name, "point_to_line")][0]
        for b in backends:
            med = float(np.median(ms[b]))
            log(f"plicp {name} {b}: median {med:.3f} ms, success {100 * np.mean(ok[b]):.1f} %")
            raw.setdefault(json_key(name), {})[b] = {
                "median_ms": med,
                "success_pct": float(100 * np.mean(ok[b])),
                "csm_readme_ms": csm,
                "ratio_vs_csm_readme": med / csm,
            }
            lines.append(
                f"| {name} | {b} | {pairs.theta.size} | {med:.2f} | {np.percentile(ms[b], 90):.2f} "
                f"| {np.median(cpu[b]):.2f} | {np.mean(its[b]):.1f} | {100 * np.mean(ok[b]):.1f} % | {csm:.2f} "
                f"| {med / csm:.2f}x |"
            )
    return lines, raw


def _python(src: Path | None, code: str, env: dict[str, str] | None = None) -> tuple[float, str]:
    """Wall time (s) and stdout of ``python -c code`` in a fresh process, on ``src`` (None: this checkout)."""
    full = dict(os.environ, **(env or {}))
    if src is not None:
        full["PYTHONPATH"] = str(src)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], env=full, capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, out.stdout


def startup_section(old_src: Path | None, repeats: int, log: Callable[[str], None]) -> tuple[list[str], dict[str, Any]]:
    """``icpslam --version`` and a first PLICP registration in fresh processes (median of ``repeats``)."""
    version = "import sys; sys.argv = ['icpslam', '--version']; from icpslam.cli.main import main; main()"
    first = (
        "import time; t0 = time.perf_counter(); import numpy as np; from icpslam.registration import register; "
        "t1 = time.perf_counter(); a = np.random.default_rng(0).normal(size=(360, 2)); "
        "register(a, a, method='point_to_line'); print(t1 - t0, time.perf_counter() - t1)"
    )
    checkouts = [("this checkout", None)] + ([("--old-src", old_src)] if old_src is not None else [])
    times: dict[str, list[float]] = {}
    for _ in range(repeats):  # interleaved
        for label, src in checkouts:
            wall, _ = _python(src, version)
            times.setdefault(f"{label}: icpslam --version", []).append(wall)
            wall, out = _python(src, first)
            imp, reg = (float(x) for x in out.split())
            times.setdefault(f"{label}: import icpslam.registration", []).append(imp)
            times.setdefault(f"{label}: first register(point_to_line) after the import", []).append(reg)
            times.setdefault(f"{label}: whole process (import, one registration)", []).append(wall)
    with tempfile.TemporaryDirectory() as cache:
        _, out = _python(None, first, {"NUMBA_CACHE_DIR": cache})
        times["this checkout, empty numba cache: first register(point_to_line) (compiles its kernels)"] = [
            float(out.split()[1])
        ]
    lines = [
        f"Fresh processes, median of {repeats} (interleaved); load average at the start "
        f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}.",
        "",
        "| what | median s | min s |",
        "|---|---|---|",
    ]
    for what, v in times.items():
        log(f"start-up {what}: {np.median(v):.3f} s")
        lines.append(f"| {what} | {np.median(v):.3f} | {min(v):.3f} |")
    return lines, {json_key(what): float(np.median(v)) for what, v in times.items()}


def _cli(src: Path | None, args: list[str]) -> float:
    code = f"import sys; sys.argv = ['icpslam', *{args!r}]; from icpslam.cli.main import main; main()"
    wall, _ = _python(src, code)
    return wall


PIPELINES: dict[str, tuple[str, list[str], tuple[str, ...]]] = {
    # name -> (what, CLI arguments before --out, metrics to report)
    "intel": (
        "2D pipeline (full), Intel log, first 2000 scans; relations error",
        ["slam2d", "{data}/laser2d/intel/intel.clf.bz2", "--relations", "{data}/laser2d/intel/intel.relations",
         "--count", "2000", "-q"],
        ("relations_abs_trans_m_mean", "relations_abs_rot_deg_mean"),
    ),
    "mimslam": (
        "MIM_SLAM, simulated 2 km urban sequence of benchmarks/slam3d.py, first 300 frames; ATE",
        ["slam3d", "/tmp/icpslam-bench/urban_2000m_seed1/sequences/00", "--count", "300", "--no-plots", "-q"],
        ("ate_rmse_m",),
    ),
    "multirobot": (
        "multi-robot study, paper setting, 4 trials in this process",
        ["experiment", "multirobot", "--trials", "4", "--workers", "0", "--no-plots", "-q"],
        (),
    ),
}  # fmt: skip


def pipelines_section(old_src: Path, log: Callable[[str], None]) -> tuple[list[str], dict[str, Any]]:
    """Each pipeline with the old checkout and this one, one after the other, in fresh processes."""
    from icpslam.data import data_root

    data = str(data_root())
    lines = [
        f"Old: `{old_src}`; new: this checkout. Wall time of the whole command (reading, running, scoring, writing) "
        "in a fresh process; the two run one after the other.",
        "",
        "| pipeline | checkout | wall s | load (1 min) | metrics |",
        "|---|---|---|---|---|",
    ]
    raw: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, (what, args, keys) in PIPELINES.items():
            for label, src in (("old", old_src), ("new", None)):
                out = Path(tmp) / f"{name}_{label}"
                load = os.getloadavg()[0]
                wall = _cli(src, [a.format(data=data) for a in args] + ["--out", str(out)])
                metrics = json.loads((out / "metrics.json").read_text())
                shown = ", ".join(f"{k} {metrics[k]:.5g}" for k in keys if metrics.get(k) is not None)
                log(f"pipeline {name} {label}: {wall:.1f} s {shown}")
                lines.append(f"| {what} | {label} | {wall:.1f} | {load:.2f} | {shown or '-'} |")
                raw.setdefault(name, {})[label] = {
                    "wall_s": wall,
                    "load_1min": load,
                    **{k: metrics.get(k) for k in keys},
                }
    return lines, raw


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs per pair; the fastest is kept")
    ap.add_argument("--voxel", type=float, default=1.0, help="KITTI voxel size (m)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "registration.md")
    ap.add_argument("--skip-kitti", action="store_true")
    ap.add_argument("--skip-plicp", action="store_true")
    ap.add_argument("--old-src", type=Path, default=None, help="src/ of another checkout for the start-up timings")
    ap.add_argument("--pipelines", action="store_true", help="also the three pipelines, old (--old-src) and new")
    args = ap.parse_args(argv)
    if args.old_src is not None and not (args.old_src / "icpslam" / "__init__.py").is_file():
        # A checkout's root instead of its src/ would silently import this checkout's package as the "old" one.
        ap.error(f"--old-src {args.old_src}: no icpslam/__init__.py in it (give the src/ folder of the old checkout)")
    if args.pipelines and args.old_src is None:
        ap.error("--pipelines needs --old-src")
    from icpslam.registration.compiled import warm_up

    warm_up()  # compile (once per install) or load the kernels before anything is timed

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    prov = provenance()  # at the start: the commit whose code runs
    lines = [
        "# Registration benchmark: icpslam beside small_gicp, Open3D and CSM",
        "",
        f"Command: `.venv/bin/python benchmarks/registration.py --repeats {args.repeats} --voxel {args.voxel:g}"
        f"{' --old-src OLD' if args.old_src else ''}{' --pipelines' if args.pipelines else ''}` (`make bench`); "
        f"commit {prov['commit']}.",
        "",
        *machine_info(),
        "",
    ]
    raw: dict[str, Any] = {"provenance": prov}
    if not args.skip_kitti:
        part, raw["kitti"] = kitti_section(args.repeats, args.voxel, log)
        lines += ["## KITTI consecutive pairs (3D)", "", *part, ""]
    if not args.skip_plicp:
        part, raw["plicp"] = plicp_section(args.repeats, log)
        lines += ["## PLICP on laserazos pairs (2D, 361 beams)", "", *part, ""]
    part, raw["startup_s"] = startup_section(args.old_src, 5, log)
    lines += ["## Start-up", "", *part, ""]
    if args.pipelines and args.old_src is not None:
        part, raw["pipelines"] = pipelines_section(args.old_src, log)
        lines += ["## The pipelines end to end, old and new", "", *part, ""]
    raw["total_s"] = time.perf_counter() - t0
    lines.append(f"Total benchmark time {raw['total_s']:.0f} s.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, "\n".join(lines) + "\n")
    # The figures the docs quote come from this file (tests/test_docs_figures.py).
    write_text(args.out.with_suffix(".json"), json.dumps(raw, indent=1, sort_keys=True) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
