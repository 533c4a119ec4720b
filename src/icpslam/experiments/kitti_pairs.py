"""Consecutive KITTI frame pairs against ground truth in the LiDAR frame.

For each sequence of kitti_mini (01 highway, 03 and 05 residential; 10 frames each, so 9 pairs each and 27 in all)
frame k+1 (source) is registered onto frame k (target) from the identity, after voxel downsampling of both
clouds. The ground truth is T_velo_k_velo_k+1 = G_k^-1 G_k+1 with G = Tr^-1 P Tr (KITTI's cam0 poses P moved to
the LiDAR frame by the calibration Tr, :func:`icpslam.datasets.kitti.poses_in_lidar_frame`). The error of an
estimate T is E = T_gt^-1 T: translation |t_E| and rotation angle of R_E.

KITTI's ground truth itself is accurate to a few centimetres frame to frame, and the scans are not de-skewed
(about 1 m of motion during one 0.1 s sweep on these sequences), so errors of a few cm and < 0.2 deg are what any
frame-to-frame method reaches here; the table compares methods, it does not rank them against KITTI's metric.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import PositiveFloat

from icpslam.config import Config, field
from icpslam.data import data_path
from icpslam.datasets.kitti import poses_in_lidar_frame, read_calib, read_kitti_poses, read_velodyne_bin
from icpslam.geometry import se3
from icpslam.outputs import markdown_table
from icpslam.registration import RegistrationConfig, register
from icpslam.runs.folder import RunFolder
from icpslam.spatial import voxel_downsample

FloatArray = NDArray[np.float64]
Method = Literal["point_to_point", "point_to_plane", "gicp"]


@dataclass(frozen=True)
class KittiPair:
    sequence: str
    index: int  # target frame k; the source is frame k + 1
    source: FloatArray  # (N, 3) downsampled frame k + 1
    target: FloatArray  # (M, 3) downsampled frame k
    T_target_source_gt: FloatArray  # 4x4


def load_kitti_pairs(
    voxel_size: float, sequences: Sequence[str] = ("01", "03", "05"), frames: int = 10
) -> list[KittiPair]:
    """Consecutive pairs of the first ``frames`` frames of each kitti_mini sequence, voxel-downsampled (the point
    closest to each voxel's centroid is kept, so every point is a real return)."""
    pairs: list[KittiPair] = []
    for seq in sequences:
        root = data_path("lidar3d", "kitti_mini", "sequences", seq)
        Tr = read_calib(root / "calib.txt")["Tr"]
        G = poses_in_lidar_frame(read_kitti_poses(root / "poses_gt_kitti.txt")[:frames], Tr)
        clouds = [
            voxel_downsample(
                read_velodyne_bin(root / "velodyne" / f"{i:06d}.bin")[:, :3].astype(float), voxel_size, "closest"
            )
            for i in range(frames)
        ]
        for k in range(frames - 1):
            pairs.append(KittiPair(seq, k, clouds[k + 1], clouds[k], se3.inverse(G[k]) @ G[k + 1]))
    return pairs


def pose_error(T_gt: FloatArray, T_est: FloatArray) -> tuple[float, float]:
    """(translation error m, rotation error deg) of E = T_gt^-1 T_est."""
    E = se3.inverse(T_gt) @ T_est
    return float(np.linalg.norm(E[:3, 3])), float(np.degrees(se3.rotation_angle(E[:3, :3])))


def _registration(method: str) -> RegistrationConfig:
    """Settings of the KITTI pairs (shared by the benchmark so that the peers get the same thresholds).

    * max correspondence distance 2 m: the frames are 0.6-1.0 m apart here and we start from the identity;
    * stopping tolerances 1e-3 m / 0.1 deg: small_gicp's defaults (its translation_epsilon, rotation_epsilon),
      far below the few-centimetre accuracy of the ground truth;
    * 10 PCA neighbours for normals and covariances (our default).
    """
    return RegistrationConfig(
        method=method,
        max_correspondence_distance=2.0,
        max_iterations=50,
        translation_tolerance=1e-3,
        rotation_tolerance=float(np.radians(0.1)),
        covariance="none",
    )


class KittiPairsConfig(Config):
    """Settings of the KITTI pairs study."""

    sequences: tuple[str, ...] = field(("01", "03", "05"), "kitti_mini sequences")
    frames: int = field(10, "Frames per sequence (frames - 1 pairs)", "frames", ge=2, le=10)
    voxel_size: float = field(1.0, "Voxel size of the downsampling of both clouds", "m", gt=0)
    methods: tuple[Method, ...] = field(("point_to_point", "point_to_plane", "gicp"), "ICP variants")
    pyramid_voxel_sizes: tuple[PositiveFloat, ...] = field(
        (2.0,), "Coarse levels of the multi-level rows (each method is also run with this pyramid); empty = none", "m"
    )
    point_to_point: RegistrationConfig = field(_registration("point_to_point"), "Point-to-point settings")
    point_to_plane: RegistrationConfig = field(_registration("point_to_plane"), "Point-to-plane settings")
    gicp: RegistrationConfig = field(_registration("gicp"), "GICP settings")

    def registration(self, method: str) -> RegistrationConfig:
        reg: RegistrationConfig = getattr(self, method)
        return reg


@dataclass(frozen=True)
class PairRecord:
    sequence: str
    index: int
    method: str
    variant: str  # "single" or "pyramid"
    translation_error_m: float
    rotation_error_deg: float
    gt_translation_m: float
    iterations: int
    ms: float
    status: str
    n_source: int
    n_target: int
    min_rel_eigenvalue: float  # smallest relative eigenvalue of the degeneracy Hessian (see registration.degeneracy)


@dataclass(frozen=True)
class KittiSummary:
    method: str
    variant: str
    n_pairs: int
    valid: int
    median_translation_error_m: float
    max_translation_error_m: float
    median_rotation_error_deg: float
    max_rotation_error_deg: float
    mean_iterations: float
    median_ms: float
    min_rel_eigenvalue: float


def run_kitti_pairs(cfg: KittiPairsConfig, log: list[str] | None = None) -> tuple[list[KittiSummary], list[PairRecord]]:
    pairs = load_kitti_pairs(cfg.voxel_size, cfg.sequences, cfg.frames)
    variants: list[tuple[str, tuple[float, ...]]] = [("single", ())]
    if cfg.pyramid_voxel_sizes:
        variants.append(("pyramid", cfg.pyramid_voxel_sizes))
    records: list[PairRecord] = []
    summaries: list[KittiSummary] = []
    for method in cfg.methods:
        for variant, levels in variants:
            reg = cfg.registration(method).replace(pyramid_voxel_sizes=levels)
            recs = []
            for p in pairs:
                t0 = time.perf_counter()
                res = register(p.source, p.target, init=np.eye(4), config=reg)
                ms = (time.perf_counter() - t0) * 1e3
                et, er = pose_error(p.T_target_source_gt, res.T_target_source)
                recs.append(
                    PairRecord(
                        p.sequence,
                        p.index,
                        method,
                        variant,
                        et,
                        er,
                        float(np.linalg.norm(p.T_target_source_gt[:3, 3])),
                        res.iterations,
                        ms,
                        res.status.value,
                        p.source.shape[0],
                        p.target.shape[0],
                        float(np.min(res.hessian_eigenvalues)) if res.hessian_eigenvalues is not None else np.nan,
                    )
                )
                if log is not None:
                    log.append(
                        f"{p.sequence}/{p.index} {method} {variant}: t {et:.4f} m, r {er:.4f} deg, "
                        f"{res.iterations} it, {ms:.1f} ms, {res.status.value}"
                    )
            summaries.append(summarize(recs))
            records += recs
    return summaries, records


def summarize(recs: Sequence[PairRecord]) -> KittiSummary:
    t = np.array([r.translation_error_m for r in recs])
    a = np.array([r.rotation_error_deg for r in recs])
    return KittiSummary(
        method=recs[0].method,
        variant=recs[0].variant,
        n_pairs=len(recs),
        valid=sum(r.status == "converged" for r in recs),
        median_translation_error_m=float(np.median(t)),
        max_translation_error_m=float(t.max()),
        median_rotation_error_deg=float(np.median(a)),
        max_rotation_error_deg=float(a.max()),
        mean_iterations=float(np.mean([r.iterations for r in recs])),
        median_ms=float(np.median([r.ms for r in recs])),
        min_rel_eigenvalue=float(np.min([r.min_rel_eigenvalue for r in recs])),
    )


# Columns of the results table, in order; summary_cells fills them (the console table shows a subset).
SUMMARY_COLUMNS = (
    "method",
    "levels",
    "pairs",
    "valid",
    "median t err (cm)",
    "max t err (cm)",
    "median r err (deg)",
    "max r err (deg)",
    "mean iterations",
    "median ms",
    "smallest relative eigenvalue",
)


def summary_cells(s: KittiSummary) -> dict[str, str]:
    """One summary as formatted cells by column name: the markdown table and the console table both use it."""
    values = (
        s.method,
        s.variant,
        str(s.n_pairs),
        str(s.valid),
        f"{100 * s.median_translation_error_m:.1f}",
        f"{100 * s.max_translation_error_m:.1f}",
        f"{s.median_rotation_error_deg:.3f}",
        f"{s.max_rotation_error_deg:.3f}",
        f"{s.mean_iterations:.1f}",
        f"{s.median_ms:.1f}",
        f"{s.min_rel_eigenvalue:.3f}",
    )
    return dict(zip(SUMMARY_COLUMNS, values, strict=True))


def results_markdown(summaries: Sequence[KittiSummary], voxel_size: float, levels: tuple[float, ...]) -> str:
    rows = [list(summary_cells(s).values()) for s in summaries]
    pyramid = ", ".join(f"{v:g}" for v in levels) or "-"
    intro = f"Voxel {voxel_size:g} m; pyramid rows run coarse levels {pyramid} m first.\n\n"
    return intro + markdown_table(SUMMARY_COLUMNS, rows)


def metrics(summaries: Sequence[KittiSummary]) -> dict[str, float]:
    out: dict[str, float] = {}
    for s in summaries:
        key = f"{s.method}_{s.variant}"
        out[f"{key}_median_translation_error_m"] = s.median_translation_error_m
        out[f"{key}_max_translation_error_m"] = s.max_translation_error_m
        out[f"{key}_median_rotation_error_deg"] = s.median_rotation_error_deg
        out[f"{key}_max_rotation_error_deg"] = s.max_rotation_error_deg
        out[f"{key}_mean_iterations"] = s.mean_iterations
        out[f"{key}_median_ms"] = s.median_ms
        out[f"{key}_min_relative_hessian_eigenvalue"] = s.min_rel_eigenvalue
        out[f"{key}_valid_pairs"] = s.valid
        out[f"{key}_pairs"] = s.n_pairs
    return out


def records_csv(records: Sequence[PairRecord]) -> str:
    head = (
        "sequence,index,method,levels,translation_error_m,rotation_error_deg,gt_translation_m,iterations,ms,"
        "status,n_source,n_target,min_rel_eigenvalue"
    )
    rows = [
        f"{r.sequence},{r.index},{r.method},{r.variant},{r.translation_error_m:.6g},{r.rotation_error_deg:.6g},"
        f"{r.gt_translation_m:.4f},{r.iterations},{r.ms:.3f},{r.status},{r.n_source},{r.n_target},{r.min_rel_eigenvalue:.4f}"
        for r in records
    ]
    return "\n".join([head, *rows]) + "\n"


def kitti_pairs_study(cfg: KittiPairsConfig, folder: RunFolder) -> list[KittiSummary]:
    """``icpslam experiment kitti-pairs``: every method, written into the open run folder (results.md, pairs.csv,
    config, metrics)."""
    folder.save_config(cfg)
    log: list[str] = []
    summaries, records = run_kitti_pairs(cfg, log)
    folder.write_text("results.md", results_markdown(summaries, cfg.voxel_size, cfg.pyramid_voxel_sizes))
    folder.write_text("pairs.csv", records_csv(records))
    folder.save_metrics(metrics(summaries))
    folder.log_lines(log)
    return summaries
