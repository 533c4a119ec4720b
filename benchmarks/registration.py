"""Registration speed and accuracy side by side with small_gicp and Open3D, in one run (``make bench``).

KITTI: the 27 consecutive frame pairs of kitti_mini (sequences 01, 03, 05), both clouds voxel-downsampled once
(icpslam's voxel_downsample, 1 m) and handed to every library as the same float64 arrays, from the identity, with
the same correspondence distance (2 m), iteration cap (50) and neighbour count for normals / covariances (10).
Each library's time covers what our ``register`` call covers: building its point clouds and K-D trees, normals or
covariances, and the iterations. Each pair is timed ``--repeats`` times and the fastest run kept (other processes
share this machine); the table gives the median over the pairs. Errors are against KITTI's ground truth moved into
the LiDAR frame (T = Tr^-1 P Tr).

Threads: small_gicp at 1 and 2 threads (its ``num_threads``), ours at ``workers`` 1 and 2 (K-D tree queries; the
NumPy work is single-threaded, ``blas_threads`` 1), Open3D at 1 OpenMP thread (OMP_NUM_THREADS=1 is set before it
is imported: it has no per-call thread setting).

PLICP: every laserazos pair (778 x 2 sets, 361 beams) matched with the PLICP settings of ``icpslam experiment
laserazos`` (no restarts: tuning found they do not help PLICP); the fastest of ``--repeats`` runs per pair, median
over pairs. CSM's figures are the ones in shared/data/README.md, measured on this
kind of machine but not in this run (CSM is a C library we do not build here).

    .venv/bin/python benchmarks/registration.py [--repeats 5] [--out benchmarks/results/registration.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")  # Open3D: one OpenMP thread (read when it loads)

import numpy as np

from _machine import cpu_model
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


def ours(method: str, workers: int) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, int]]:
    cfg = kp.KittiPairsConfig().registration(method).replace(n_threads=workers)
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


def open3d_runner(kind: str) -> Callable[[FloatArray, FloatArray], tuple[FloatArray, int]]:
    import open3d as o3d

    reg = o3d.pipelines.registration
    # Open3D stops on relative changes of fitness and RMSE (its own criterion; defaults 1e-6) or max_iteration.
    criteria = reg.ICPConvergenceCriteria(max_iteration=MAX_ITER)

    def run(src: FloatArray, tgt: FloatArray) -> tuple[FloatArray, int]:
        t = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
        s = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
        if kind == "point_to_plane":
            t.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(NEIGHBORS))
            est = reg.TransformationEstimationPointToPlane()
        else:
            est = reg.TransformationEstimationPointToPoint()
        res = reg.registration_icp(s, t, MAX_DIST, np.eye(4), est, criteria)
        return np.asarray(res.transformation), -1  # Open3D does not report its iteration count

    return run


def machine_info() -> list[str]:
    import scipy
    from threadpoolctl import threadpool_info

    cpu = cpu_model()
    versions = [f"python {platform.python_version()}", f"numpy {np.__version__}", f"scipy {scipy.__version__}"]
    for mod in ("small_gicp", "open3d"):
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


def kitti_section(repeats: int, voxel: float, log: Callable[[str], None]) -> list[str]:
    pairs = kp.load_kitti_pairs(voxel)
    engines: list[tuple[str, str, int, Callable[[FloatArray, FloatArray], tuple[FloatArray, int]]]] = []
    for threads in (1, 2):
        engines += [
            ("icpslam", "point_to_plane", threads, ours("point_to_plane", threads)),
            ("small_gicp", "point_to_plane", threads, small_gicp_runner("PLANE_ICP", threads)),
            ("icpslam", "gicp", threads, ours("gicp", threads)),
            ("small_gicp", "gicp", threads, small_gicp_runner("GICP", threads)),
        ]
    engines += [
        ("icpslam", "point_to_point", 1, ours("point_to_point", 1)),
        ("open3d", "point_to_point", 1, open3d_runner("point_to_point")),
        ("icpslam", "point_to_plane", 1, ours("point_to_plane", 1)),
        ("open3d", "point_to_plane", 1, open3d_runner("point_to_plane")),
    ]
    rows: dict[tuple[str, str, int], Row] = {}
    for engine, method, threads, fn in engines:
        key = (engine, method, threads)
        if key in rows:
            continue
        row = Row(engine, method, threads, [], [], [], [], [])
        for p in pairs:
            ms, cpu, T, it = best_of(lambda p=p, fn=fn: fn(p.source, p.target), repeats)  # type: ignore[misc]
            et, er = kp.pose_error(p.T_target_source_gt, T)
            row.ms.append(ms)
            row.cpu_ms.append(cpu)
            row.t_err.append(et)
            row.r_err.append(er)
            row.iterations.append(it)
        rows[key] = row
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
    ]
    for method, threads, peer in order:
        mine, theirs = rows[("icpslam", method, threads)], rows[(peer, method, threads)]
        ratio = float(np.median(np.array(mine.ms) / np.array(theirs.ms)))
        cpu_ratio = float(np.median(np.array(mine.cpu_ms) / np.array(theirs.cpu_ms)))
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
        "spin-waiting.",
    ]
    return lines


def plicp_section(repeats: int, log: Callable[[str], None]) -> list[str]:
    reg: RegistrationConfig = lz.LaserazosConfig().point_to_line
    lines = [
        "Every pair of both sets, the PLICP settings of `icpslam experiment laserazos` (ordered target, 1 m, no "
        f"trimming, stop below 1e-4 m / 1e-4 rad, no restarts). Time: median over pairs of the best of {repeats} runs; "
        "CSM's figures are from shared/data/README.md (same pairs, this kind of machine, not this run).",
        "",
        "| pairs | rays | median ms (ours) | p90 ms (ours) | median CPU ms (ours) | mean iterations (ours) "
        "| success (ours) | median ms (CSM, with restarts) | ours / CSM | target < 2 ms |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    cfg = lz.LaserazosConfig()
    for name in lz.PAIR_FILES:
        pairs = read_laserazos_pairs(lz.pair_file(name))
        ms, cpu, its, ok = [], [], [], []
        for p in pairs:
            src, tgt, T0 = p.sens_points(), p.ref_points(), p.T_ref_sens_guess
            best = best_cpu = np.inf
            for _ in range(repeats):
                c0, t0 = time.process_time(), time.perf_counter()
                res = register(src, tgt, init=T0, config=reg)
                best = min(best, time.perf_counter() - t0)
                best_cpu = min(best_cpu, time.process_time() - c0)
            ms.append(best * 1e3)
            cpu.append(best_cpu * 1e3)
            its.append(res.iterations)
            e = res.T_target_source
            ok.append(
                np.hypot(e[0, 2], e[1, 2]) < cfg.success_translation
                and abs(np.degrees(np.arctan2(e[1, 0], e[0, 0]))) < cfg.success_rotation_deg
            )
        csm = lz.CSM_REFERENCE[(name, "point_to_line")][0]
        med = float(np.median(ms))
        log(f"plicp {name}: median {med:.3f} ms")
        lines.append(
            f"| {name} | {pairs.theta.size} | {med:.2f} | {np.percentile(ms, 90):.2f} | {np.median(cpu):.2f} "
            f"| {np.mean(its):.1f} | {100 * np.mean(ok):.1f} % | {csm:.2f} | {med / csm:.2f}x "
            f"| {'met' if med < 2 else 'not met'} (wall) |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="runs per pair; the fastest is kept")
    ap.add_argument("--voxel", type=float, default=1.0, help="KITTI voxel size (m)")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "registration.md")
    ap.add_argument("--skip-kitti", action="store_true")
    ap.add_argument("--skip-plicp", action="store_true")
    args = ap.parse_args(argv)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    lines = [
        "# Registration benchmark: icpslam beside small_gicp, Open3D and CSM",
        "",
        f"Command: `.venv/bin/python benchmarks/registration.py --repeats {args.repeats} --voxel {args.voxel:g}` "
        "(`make bench`).",
        "",
        *machine_info(),
        "",
    ]
    if not args.skip_kitti:
        lines += ["## KITTI consecutive pairs (3D)", "", *kitti_section(args.repeats, args.voxel, log), ""]
    if not args.skip_plicp:
        lines += ["## PLICP on laserazos pairs (2D, 361 beams)", "", *plicp_section(args.repeats, log), ""]
    lines.append(f"Total benchmark time {time.perf_counter() - t0:.0f} s.")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    from icpslam.outputs import write_text

    write_text(args.out, "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
