"""Global registration without an initial guess: FPFH features matched between the clouds, then RANSAC over
triples of matches (3D).

Fast Point Feature Histograms (Rusu, Blodow & Beetz, "Fast Point Feature Histograms (FPFH) for 3D registration",
ICRA 2009). For a point p_s and a neighbour p_t with unit normals n_s, n_t (the one whose normal makes the
smaller angle with the line joining them is the source of the pair), the Darboux frame u = n_s,
v = (p_t - p_s) x u / |.|, w = u x v gives three angles of the pair:

    alpha = v . n_t,    phi = u . (p_t - p_s) / |p_t - p_s|,    theta = atan2(w . n_t, u . n_t)

Each is binned into ``bins`` bins over its range; a point's Simplified PFH is the three histograms over its
neighbours within ``feature_radius`` (as fractions of its neighbour count), and its FPFH adds the mean of its
neighbours' SPFHs weighted by 1 / distance: FPFH(p) = SPFH(p) + (1/k) sum_k SPFH(p_k) / d_k, each histogram
renormalized to sum 100. Features are matched by mutual nearest neighbours in feature space.

RANSAC (Fischler & Bolles 1981) then draws triples of matches with ``rng``, drops a triple whose three edge
lengths differ between the clouds by more than ``edge_ratio`` (a rigid motion keeps every distance), solves each
remaining triple in closed form (:func:`icpslam.geometry.rigid_align`'s SVD, batched) and keeps the motion with
the most matches within ``inlier_distance``, refitted on all of them. The answer is a starting point for ICP,
not a final estimate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree

from icpslam.config import Config
from icpslam.config import field as cfield
from icpslam.errors import DegenerateGeometryError, InputError
from icpslam.geometry import rigid_align
from icpslam.spatial import voxel_downsample
from icpslam.spatial.kdtree import KDTree
from icpslam.spatial.normals import estimate_normals

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]


class GlobalRegistrationConfig(Config):
    """FPFH features and RANSAC (:func:`global_register`)."""

    voxel: float = cfield(1.0, "Both clouds are downsampled to this voxel before the features", "m", gt=0)
    normal_radius: float = cfield(2.0, "Neighbours within this radius give each point's normal", "m", gt=0)
    feature_radius: float = cfield(5.0, "Support radius of a point's FPFH", "m", gt=0)
    max_neighbors: int = cfield(40, "At most this many neighbours per normal or histogram", "points", ge=3)
    bins: int = cfield(11, "Bins per angle of the histograms (3 angles: 3 x bins features)", "bins", ge=2, le=64)
    ransac_iterations: int = cfield(20000, "Triples of matches drawn", "triples", ge=1)
    inlier_distance: float = cfield(1.5, "A match is an inlier of a motion when it maps within this", "m", gt=0)
    edge_ratio: float = cfield(
        0.9, "A triple is kept only if each edge length in one cloud is within this ratio of the other's", "-",
        gt=0, lt=1,
    )  # fmt: skip
    min_inliers: int = cfield(8, "Fewer inlier matches than this: no answer", "matches", ge=3)


@dataclass(frozen=True)
class GlobalMatch:
    """The outcome of :func:`global_register`."""

    T_target_source: FloatArray
    inliers: int
    """Feature matches within ``inlier_distance`` under the answer."""
    matches: int
    """Mutual feature matches RANSAC drew from."""
    found: bool
    """At least ``min_inliers`` inliers (else ``T_target_source`` is the identity)."""


def pair_features(
    p_s: FloatArray, n_s: FloatArray, p_t: FloatArray, n_t: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """The three angles (alpha, phi, theta) of each point pair (rows), and which pairs have them (a pair along its
    normal has no Darboux frame)."""
    d = p_t - p_s
    dist = np.linalg.norm(d, axis=1)
    safe = np.where(dist > 0, dist, 1.0)
    cos_s = np.einsum("ij,ij->i", n_s, d) / safe
    cos_t = np.einsum("ij,ij->i", n_t, d) / safe
    # The source of the pair is the point whose normal is closer to the line joining them.
    swap = np.abs(cos_s) < np.abs(cos_t)
    u = np.where(swap[:, None], n_t, n_s)
    other = np.where(swap[:, None], n_s, n_t)
    d = np.where(swap[:, None], -d, d)
    phi = np.where(swap, -cos_t, cos_s)
    v = np.cross(d, u)
    vn = np.linalg.norm(v, axis=1)
    ok = (dist > 0) & (vn > 1e-12)
    v = v / np.where(vn > 0, vn, 1.0)[:, None]
    w = np.cross(u, v)
    alpha = np.einsum("ij,ij->i", v, other)
    theta = np.arctan2(np.einsum("ij,ij->i", w, other), np.einsum("ij,ij->i", u, other))
    return alpha, phi, theta, ok


def _bin(x: FloatArray, lo: float, hi: float, bins: int) -> IntArray:
    return np.clip(np.floor((x - lo) / (hi - lo) * bins), 0, bins - 1).astype(np.intp)


def fpfh(points: FloatArray, normals: FloatArray, radius: float, max_neighbors: int = 40, bins: int = 11) -> FloatArray:
    """FPFH (N, 3 bins) of every point (see the module docstring); a point without neighbours gets zeros."""
    P = np.asarray(points, dtype=float)
    n = P.shape[0]
    tree = KDTree(P)
    k = min(max_neighbors + 1, n)
    dist, idx = tree.query(P, k=k, distance_upper_bound=radius)
    dist, idx = dist.reshape(n, k)[:, 1:], idx.reshape(n, k)[:, 1:]  # the first neighbour is the point itself
    valid = idx >= 0
    rows, cols = np.nonzero(valid)
    nb = idx[rows, cols]
    alpha, phi, theta, ok = pair_features(P[rows], normals[rows], P[nb], normals[nb])
    rows, nb, d = rows[ok], nb[ok], dist[rows, cols][ok]
    width = 3 * bins
    angles = ((alpha[ok], -1.0, 1.0), (phi[ok], -1.0, 1.0), (theta[ok], -np.pi, np.pi))
    flat = [rows * width + j * bins + _bin(x, lo, hi, bins) for j, (x, lo, hi) in enumerate(angles)]
    spfh = np.bincount(np.concatenate(flat), minlength=n * width).reshape(n, width).astype(float)
    count = np.bincount(rows, minlength=n).astype(float)
    spfh /= np.maximum(count, 1.0)[:, None]
    # FPFH: own SPFH plus the neighbours' weighted by 1 / distance, averaged over the neighbours (a sparse product).
    W = csr_matrix((1.0 / np.maximum(d, 1e-9), (rows, nb)), shape=(n, n))
    out = spfh + (W @ spfh) / np.maximum(count, 1.0)[:, None]
    for j in range(3):
        block = out[:, j * bins : (j + 1) * bins]
        total = block.sum(axis=1, keepdims=True)
        out[:, j * bins : (j + 1) * bins] = 100.0 * block / np.where(total > 0, total, 1.0)
    return out


@dataclass(frozen=True)
class Features:
    """A cloud ready for global registration: its downsampled points and their FPFH."""

    points: FloatArray
    features: FloatArray

    @classmethod
    def of(cls, cloud: FloatArray, config: GlobalRegistrationConfig) -> Features:
        P = voxel_downsample(np.asarray(cloud, dtype=float), config.voxel, "closest")
        if P.shape[0] < config.min_inliers:
            return cls(P, np.zeros((P.shape[0], 3 * config.bins)))
        normals, _ = estimate_normals(P, k=min(config.max_neighbors, P.shape[0]), radius=config.normal_radius)
        return cls(P, fpfh(P, normals, config.feature_radius, config.max_neighbors, config.bins))


def mutual_matches(a: FloatArray, b: FloatArray) -> tuple[IntArray, IntArray]:
    """Rows (i, j) whose features are each other's nearest neighbour."""
    if a.shape[0] == 0 or b.shape[0] == 0:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    _, ab = cKDTree(b).query(a, k=1)
    _, ba = cKDTree(a).query(b, k=1)
    i = np.arange(a.shape[0])
    keep = ba[ab] == i
    return i[keep].astype(np.intp), np.asarray(ab[keep], dtype=np.intp)


def _batched_kabsch(S: FloatArray, Q: FloatArray) -> FloatArray:
    """(B, 4, 4) rigid transforms mapping each (3, 3) point triple S[b] onto Q[b] in the least-squares sense."""
    ms, mq = S.mean(axis=1, keepdims=True), Q.mean(axis=1, keepdims=True)
    W = np.einsum("bki,bkj->bij", Q - mq, S - ms)
    U, _, Vt = np.linalg.svd(W)
    det = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= det[:, None]
    R = U @ Vt
    T = np.zeros((S.shape[0], 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = mq[:, 0] - np.einsum("bij,bj->bi", R, ms[:, 0])
    T[:, 3, 3] = 1.0
    return T


def global_register(
    source: Features, target: Features, config: GlobalRegistrationConfig, rng: np.random.Generator
) -> GlobalMatch:
    """T_target_source from feature matches and RANSAC (see the module docstring), with ``rng`` drawing the
    triples (deterministic for a seeded generator)."""
    if source.points.ndim != 2 or source.points.shape[1] != 3 or target.points.shape[1:] != (3,):
        raise InputError("global registration works on (N, 3) clouds")
    si, ti = mutual_matches(source.features, target.features)
    m = si.size
    none = GlobalMatch(np.eye(4), 0, m, False)
    if m < max(3, config.min_inliers):
        return none
    Ps, Pt = source.points[si], target.points[ti]
    picks = rng.integers(0, m, size=(config.ransac_iterations, 3))
    picks = picks[(picks[:, 0] != picks[:, 1]) & (picks[:, 1] != picks[:, 2]) & (picks[:, 0] != picks[:, 2])]
    if picks.shape[0] == 0:
        return none
    S, Q = Ps[picks], Pt[picks]
    keep = np.ones(picks.shape[0], dtype=bool)
    for a, b in ((0, 1), (1, 2), (0, 2)):
        ls = np.linalg.norm(S[:, a] - S[:, b], axis=1)
        lq = np.linalg.norm(Q[:, a] - Q[:, b], axis=1)
        keep &= (np.minimum(ls, lq) > config.edge_ratio * np.maximum(ls, lq)) & (ls > config.inlier_distance)
    S, Q = S[keep], Q[keep]
    if S.shape[0] == 0:
        return none
    best_T, best_n = np.eye(4), -1
    for start in range(0, S.shape[0], 512):
        T = _batched_kabsch(S[start : start + 512], Q[start : start + 512])
        diff = np.matmul(Ps[None], np.swapaxes(T[:, :3, :3], 1, 2)) + T[:, None, :3, 3] - Pt[None]
        counts = np.count_nonzero(np.einsum("bki,bki->bk", diff, diff) < config.inlier_distance**2, axis=1)
        b = int(np.argmax(counts))
        if counts[b] > best_n:
            best_n, best_T = int(counts[b]), T[b]
    if best_n < config.min_inliers:
        return GlobalMatch(np.eye(4), max(best_n, 0), m, False)
    inl = np.linalg.norm(Ps @ best_T[:3, :3].T + best_T[:3, 3] - Pt, axis=1) < config.inlier_distance
    try:
        best_T = rigid_align(Ps[inl], Pt[inl])
    except DegenerateGeometryError:
        pass
    return GlobalMatch(best_T, int(np.count_nonzero(inl)), m, True)
