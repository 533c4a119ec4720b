"""A compiled K-D tree and the neighbourhood PCA built on it (numba, cached to disk on first use).

What the registration core asks of a tree, in compiled loops instead of SciPy calls and NumPy batches:

* ``FastKDTree(points, workers=..)``: a median-split tree (as ``spatial.kdtree.KDTree`` builds with SciPy), leaves
  of at most ``LEAF_SIZE`` points, the points stored in tree order for locality; on several threads its subtrees
  are built in parallel (``_build_parallel``: the serial build's arrays);
* ``query(Q, k, distance_upper_bound)``: the exact k nearest neighbours of each row, the same answer as
  ``KDTree.query`` (strictly closer than the bound, misses as index -1 and distance inf), except that ties between
  equidistant points may break differently;
* ``normals_at(rows, k)``: the PCA normal of each asked row's k-neighbourhood (the eigenvector of the smallest
  eigenvalue of its sample covariance, by cyclic Jacobi rotations: accurate to rounding, like LAPACK's ``eigh``,
  but per point without a library call).

Every per-row loop has a serial and a ``prange`` driver over one row function: rows are independent, so the
parallel answer is the serial one bit for bit, whatever the thread count. The parallel driver runs only when the
caller asks for more than one thread and there are at least ``MIN_PARALLEL_ROWS`` rows (a parallel region costs
more than a small batch of queries). Compiled functions are cached in ``__pycache__`` (``cache=True``): the first
call in a fresh install compiles them (seconds), later processes load them (milliseconds); ``warm_up`` compiles
them all ahead of use.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
from numba import njit, prange
from numpy.typing import ArrayLike, NDArray

from icpslam.errors import InputError

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.intp]

LEAF_SIZE = 16
# Below this many rows a batch runs serially even when threads are allowed: waking a second thread costs more
# than a few hundred tree queries (measured: a numba/OpenMP parallel region ~10 us on an idle core, ~1 ms when the
# cores are shared).
MIN_PARALLEL_ROWS = 1024
ROW_BLOCK = 64  # rows per task of a batch (serial and parallel drivers alike)
# numba's parallel transforms for functions that only want their prange loops: the others (array expressions,
# allocations, reductions) would turn small operations into parallel regions, each costing more than its work.
# A function with threads of its own runs its prange loops itself rather than calling the parallel drivers: a cached
# serial function calling a cached parallel one can crash when loaded from the cache (numba issue 8578).
PRANGE_ONLY: Any = {  # Any: numba's type stubs take only a bool (numba itself also takes these options)
    "prange": True, "comprehension": False, "reduction": False, "inplace_binop": False, "setitem": False,
    "numpy": False, "stencil": False, "fusion": False,
}  # fmt: skip
_STACK = 128  # depth-first stack of a query: the tree depth is at most log2(n) + 1 < 64 levels, two entries each


def resolve_threads(n_threads: int) -> int:
    """The thread count for ``n_threads`` (0 or -1 = all the cores numba may use), capped at what numba allows."""
    top = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    return top if n_threads <= 0 else min(int(n_threads), top)


def parallel_rows(rows: int, threads: int) -> bool:
    """Whether a batch of ``rows`` runs on the parallel driver with ``threads`` allowed (0 / -1: all cores)."""
    return (threads > 1 or threads <= 0) and rows >= MIN_PARALLEL_ROWS and resolve_threads(threads) > 1


@njit(cache=True, inline="always")
def n_blocks(rows: int) -> int:
    """Blocks of ROW_BLOCK rows covering ``rows``."""
    return (rows + ROW_BLOCK - 1) // ROW_BLOCK


# --------------------------------------------------------------------------------------------------------- build


@njit(cache=True)
def _select(perm: IntArray, work: FloatArray, lo: int, hi: int, kth: int, dim: int) -> None:
    """Reorder perm[lo:hi] so that perm[kth] holds the point of rank kth along ``dim`` (Hoare's selection), the rows
    of ``work`` (the points in perm's order) with it: the scans read the coordinates in order rather than through
    perm."""
    D = work.shape[1]
    while hi - lo > 1:
        pivot = work[(lo + hi) // 2, dim]
        i, j = lo, hi - 1
        while i <= j:
            while work[i, dim] < pivot:
                i += 1
            while work[j, dim] > pivot:
                j -= 1
            if i <= j:
                perm[i], perm[j] = perm[j], perm[i]
                for d in range(D):
                    work[i, d], work[j, d] = work[j, d], work[i, d]
                i += 1
                j -= 1
        if kth <= j:
            hi = j + 1
        elif kth >= i:
            lo = i
        else:
            return


@njit(cache=True, inline="always")
def _bounding_box(work: FloatArray, lo: int, hi: int, box: FloatArray) -> None:
    """box[0] = smallest, box[1] = largest coordinates of the points work[lo:hi]."""
    box[0, :] = np.inf
    box[1, :] = -np.inf
    for i in range(lo, hi):
        for d in range(work.shape[1]):
            v = work[i, d]
            box[0, d] = min(box[0, d], v)
            box[1, d] = max(box[1, d], v)


@njit(cache=True, inline="always")
def _split_node(
    points: FloatArray, perm: IntArray, lo: int, hi: int, leaf_size: int, box: FloatArray, left_box: FloatArray,
    right_box: FloatArray,
) -> tuple[int, int]:  # fmt: skip
    """Split the node of perm[lo:hi] (bounding box ``box``) at the median along the longest side of its box
    (perm[lo:hi] and ``points``, the points in perm's order, reordered): (axis, mid), the children's boxes into
    ``left_box``, ``right_box`` (whose entries along the axis are the node's cut); axis -1 for a leaf (at most
    ``leaf_size`` points, or all equal)."""
    D = points.shape[1]
    dim = 0
    for d in range(1, D):
        if box[1, d] - box[0, d] > box[1, dim] - box[0, dim]:
            dim = d
    if hi - lo <= leaf_size or box[1, dim] - box[0, dim] <= 0.0:
        return -1, 0
    mid = lo + (hi - lo) // 2
    _select(perm, points, lo, hi, mid, dim)
    # The children's boxes in the scans that find the cut (the child then needs no pass of its own).
    _bounding_box(points, lo, mid, left_box)
    _bounding_box(points, mid, hi, right_box)
    return dim, mid


@njit(cache=True, inline="always")
def _capacity(n: int, leaf_size: int) -> int:
    """An upper bound on the node count of a tree on n points (every leaf holds at least half a leaf)."""
    return 2 * (n // max((leaf_size + 1) // 2, 1) + 1) + 1


@njit(cache=True)
def _split_down(
    points: FloatArray, perm: IntArray, leaf_size: int, nodes: IntArray, cut: FloatArray, boxes: FloatArray,
    base: int, depth: int, roots: IntArray,
) -> tuple[int, int]:  # fmt: skip
    """Split the node in row 0 of ``nodes`` (its lo, hi set; its box in ``boxes[0]``) and its descendants depth first
    (left child first), each node's children numbered when it is split (child ids stored plus ``base``). With
    ``depth`` >= 0 the nodes at that depth are not split but left as roots of subtrees to build (left -2, right: the
    subtree's number s, ``roots[s]``: its row). Returns (node count, subtree count)."""
    count = 1
    n_sub = 0
    stack = np.empty((_STACK, 2), dtype=np.intp)  # (row, depth)
    stack[0, 0] = stack[0, 1] = 0
    top = 1
    while top > 0:
        top -= 1
        node, level = stack[top, 0], stack[top, 1]
        if level == depth:
            nodes[node, 2], nodes[node, 3], nodes[node, 4] = -2, n_sub, -1
            roots[n_sub] = node
            n_sub += 1
            continue
        left, right = count, count + 1
        dim, mid = _split_node(points, perm, nodes[node, 0], nodes[node, 1], leaf_size, boxes[node], boxes[left],
                               boxes[right])  # fmt: skip
        if dim < 0:
            nodes[node, 2] = nodes[node, 3] = nodes[node, 4] = -1
            continue
        count += 2
        nodes[left, 0], nodes[left, 1] = nodes[node, 0], mid
        nodes[right, 0], nodes[right, 1] = mid, nodes[node, 1]
        nodes[node, 2], nodes[node, 3], nodes[node, 4] = left + base, right + base, dim
        cut[node, 0], cut[node, 1] = boxes[left, 1, dim], boxes[right, 0, dim]
        stack[top, 0], stack[top, 1] = right, level + 1
        stack[top + 1, 0], stack[top + 1, 1] = left, level + 1
        top += 2
    return count, n_sub


@njit(cache=True)
def _build_nodes(
    points: FloatArray, perm: IntArray, lo: int, hi: int, box: FloatArray, leaf_size: int, nodes: IntArray,
    cut: FloatArray, base: int,
) -> int:  # fmt: skip
    """The subtree of perm[lo:hi] (``points``: the points in perm's order, reordered with it; bounding box ``box``)
    into ``nodes`` / ``cut`` (its root in row 0, see ``_split_down``); returns its node count."""
    boxes = np.empty((nodes.shape[0] + 2, 2, points.shape[1]))  # + 2: the children views of the last node (a leaf)
    boxes[0] = box
    nodes[0, 0], nodes[0, 1] = lo, hi
    return _split_down(points, perm, leaf_size, nodes, cut, boxes, base, -1, np.empty(0, dtype=np.intp))[0]


@njit(cache=True)
def _build(points: FloatArray, leaf_size: int) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:
    """Tree arrays: the points in tree order, their original rows, per node (lo, hi, left, right, split axis) with
    left = right = -1 for a leaf (its points are pts[lo:hi]), and per node the cut (largest coordinate of the left
    child, smallest of the right child) along the split axis.

    Each node splits at the median along the longest side of its points' bounding box."""
    n, D = points.shape
    perm = np.arange(n)
    ordered = points.copy()  # reordered with perm by the splits
    max_nodes = _capacity(n, leaf_size)
    nodes = np.empty((max_nodes, 5), dtype=np.intp)
    cut = np.zeros((max_nodes, 2))
    box = np.empty((2, D))
    _bounding_box(ordered, 0, n, box)
    count = _build_nodes(ordered, perm, 0, n, box, leaf_size, nodes, cut, 0)
    return ordered, perm, nodes[:count].copy(), cut[:count].copy()


# The parallel build: the same tree in three phases, each correct by construction.
# 1. ``_build_top`` (serial) splits the nodes above depth ``depth`` as ``_build_nodes`` does and leaves the nodes at
#    that depth as subtrees to build (at most 2**depth, disjoint ranges perm[lo:hi]).
# 2. ``_build_parallel`` builds each subtree with ``_build_nodes`` in a task of its own: a task reorders only its
#    own range of perm and of the points in its order (a node's split touches only its range) and writes only its
#    own rows of the preallocated subtree arrays; the ranges and rows of two tasks are disjoint.
# 3. ``_assemble`` (serial) numbers the nodes as the serial build does: its depth-first walk numbers a node's
#    children when it splits, and runs through a subtree's nodes without a break, so a subtree's row r > 0 is the
#    node numbered (count at its root's visit) - 1 + r, child ids alike. Splits, perm, cuts and numbering are the
#    serial build's: the four arrays are equal to ``_build``'s, bit for bit.


@njit(cache=True)
def _build_top(
    points: FloatArray, perm: IntArray, leaf_size: int, depth: int, tnodes: IntArray, tcut: FloatArray,
    tboxes: FloatArray, roots: IntArray,
) -> int:  # fmt: skip
    """The nodes above ``depth`` (``points``: in perm's order, as in ``_build_nodes``) into ``tnodes`` (lo, hi, left,
    right, axis; left -1: a leaf, -2: the root of subtree number ``right``, at depth ``depth``), their cuts and
    boxes; ``roots[s]``: the row of subtree s. Returns the subtree count."""
    n = points.shape[0]
    _bounding_box(points, 0, n, tboxes[0])
    tnodes[0, 0], tnodes[0, 1] = 0, n
    return _split_down(points, perm, leaf_size, tnodes, tcut, tboxes, 0, depth, roots)[1]


@njit(cache=True)
def _assemble(
    tnodes: IntArray, tcut: FloatArray, offsets: IntArray, counts: IntArray, sub_nodes: IntArray,
    sub_cut: FloatArray, nodes: IntArray, cut: FloatArray,
) -> int:  # fmt: skip
    """The top nodes and the subtrees into ``nodes`` / ``cut`` in the serial build's numbering; returns the node
    count."""
    stack = np.empty((_STACK, 2), dtype=np.intp)  # (top row, node id)
    stack[0, 0] = stack[0, 1] = 0
    top = 1
    count = 1
    while top > 0:
        top -= 1
        t, g = stack[top, 0], stack[top, 1]
        kind = tnodes[t, 2]
        if kind == -2:
            s = tnodes[t, 3]
            base = count - 1
            for r in range(counts[s]):
                row = offsets[s] + r
                gr = g if r == 0 else base + r
                nodes[gr, 0], nodes[gr, 1] = sub_nodes[row, 0], sub_nodes[row, 1]
                if sub_nodes[row, 2] >= 0:
                    nodes[gr, 2], nodes[gr, 3] = sub_nodes[row, 2] + base, sub_nodes[row, 3] + base
                    nodes[gr, 4] = sub_nodes[row, 4]
                else:
                    nodes[gr, 2] = nodes[gr, 3] = nodes[gr, 4] = -1
                cut[gr, 0], cut[gr, 1] = sub_cut[row, 0], sub_cut[row, 1]
            count += counts[s] - 1
        elif kind == -1:
            nodes[g, 0], nodes[g, 1] = tnodes[t, 0], tnodes[t, 1]
            nodes[g, 2] = nodes[g, 3] = nodes[g, 4] = -1
        else:
            left, right = count, count + 1
            count += 2
            nodes[g, 0], nodes[g, 1] = tnodes[t, 0], tnodes[t, 1]
            nodes[g, 2], nodes[g, 3], nodes[g, 4] = left, right, tnodes[t, 4]
            cut[g, 0], cut[g, 1] = tcut[t, 0], tcut[t, 1]
            stack[top, 0], stack[top, 1] = tnodes[t, 3], right
            stack[top + 1, 0], stack[top + 1, 1] = tnodes[t, 2], left
            top += 2
    return count


@njit(cache=True, parallel=PRANGE_ONLY)
def _build_parallel(
    points: FloatArray, leaf_size: int, depth: int
) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:  # fmt: skip
    """``_build``'s arrays (equal to them), the subtrees below ``depth`` (at most 2**depth) built in parallel."""
    n, D = points.shape
    perm = np.arange(n)
    ordered = points.copy()  # reordered with perm by the splits
    n_top = 2 ** (depth + 1)  # nodes of depth <= depth in a binary tree: 2**(depth + 1) - 1
    tnodes = np.empty((n_top, 5), dtype=np.intp)
    tcut = np.zeros((n_top, 2))
    tboxes = np.empty((n_top + 2, 2, D))  # + 2: the children views of the last node, as in _build_nodes
    roots = np.empty(n_top, dtype=np.intp)
    n_sub = _build_top(ordered, perm, leaf_size, depth, tnodes, tcut, tboxes, roots)
    offsets = np.zeros(n_sub + 1, dtype=np.intp)
    for s in range(n_sub):
        t = roots[s]
        offsets[s + 1] = offsets[s] + _capacity(tnodes[t, 1] - tnodes[t, 0], leaf_size)
    sub_nodes = np.empty((offsets[n_sub], 5), dtype=np.intp)
    sub_cut = np.zeros((offsets[n_sub], 2))
    counts = np.empty(n_sub, dtype=np.intp)
    for s in prange(n_sub):
        t = roots[s]
        rows = slice(offsets[s], offsets[s + 1])
        counts[s] = _build_nodes(ordered, perm, tnodes[t, 0], tnodes[t, 1], tboxes[t], leaf_size, sub_nodes[rows],
                                 sub_cut[rows], 0)  # fmt: skip
    max_nodes = _capacity(n, leaf_size)
    nodes = np.empty((max_nodes, 5), dtype=np.intp)
    cut = np.zeros((max_nodes, 2))
    count = _assemble(tnodes, tcut, offsets, counts, sub_nodes, sub_cut, nodes, cut)
    return ordered, perm, nodes[:count].copy(), cut[:count].copy()


@njit(cache=True, inline="always")
def query_scratch(k: int) -> tuple[IntArray, FloatArray, FloatArray, FloatArray, IntArray]:
    """Work arrays of one query: the pending-subtree stack (node, bound, per-axis offsets) and the k best."""
    return (
        np.empty(_STACK, dtype=np.intp), np.empty(_STACK), np.empty((_STACK, 3)), np.empty(k),
        np.empty(k, dtype=np.intp),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------------------- query


@njit(cache=True, inline="always")
def _dist2(pts: FloatArray, i: int, q0: float, q1: float, q2: float) -> float:
    e0, e1 = q0 - pts[i, 0], q1 - pts[i, 1]
    d2 = e0 * e0 + e1 * e1
    if pts.shape[1] == 3:
        e2 = q2 - pts[i, 2]
        d2 += e2 * e2
    return d2


@njit(cache=True, inline="always")
def _insert(d2: float, i: int, k: int, out_d2: FloatArray, out_j: IntArray) -> None:
    """Insert (d2, i) into the ascending list of the k best; the last one falls off."""
    m = k - 1
    while m > 0 and out_d2[m - 1] > d2:
        out_d2[m] = out_d2[m - 1]
        out_j[m] = out_j[m - 1]
        m -= 1
    out_d2[m] = d2
    out_j[m] = i


@njit(cache=True, inline="always")
def knn_into(
    pts: FloatArray, nodes: IntArray, cut: FloatArray, q0: float, q1: float, q2: float, k: int, bound2: float,
    stack: IntArray, stack_lb: FloatArray, stack_off: FloatArray, out_d2: FloatArray, out_j: IntArray,
    seed0: int = -1, seed1: int = -1, seed2: int = -1,
) -> None:  # fmt: skip
    """The k nearest tree-order points to (q0, q1[, q2]) strictly closer than sqrt(bound2): squared distances
    ascending in ``out_d2`` (inf where fewer were found) and tree-order indices in ``out_j`` (-1).

    Depth first, nearer child first, with nanoflann's incremental bound (Arya & Mount 1993): each pending subtree
    carries the squared per-axis offsets of q from its region, and their sum, a lower bound on any distance in it.
    ``seed0``, ``seed1``, ``seed2`` (tree-order indices, -1: none; distinct) are candidates offered first, e.g. the last
    answer of a query that moved a little: they tighten the bound from the start, the answer is the same.
    """
    D = pts.shape[1]
    for m in range(k):
        out_d2[m] = np.inf
        out_j[m] = -1
    worst = bound2
    seeded = seed0 >= 0 or seed1 >= 0 or seed2 >= 0
    for seed in (seed0, seed1, seed2):
        if seed >= 0:
            d2 = _dist2(pts, seed, q0, q1, q2)
            if d2 < worst:
                _insert(d2, seed, k, out_d2, out_j)
                if out_j[k - 1] >= 0:
                    worst = out_d2[k - 1]
    stack[0] = 0
    stack_lb[0] = 0.0
    for d in range(D):
        stack_off[0, d] = 0.0
    top = 1
    while top > 0:
        top -= 1
        node, lb = stack[top], stack_lb[top]
        if lb >= worst:
            continue
        off0, off1, off2 = stack_off[top, 0], stack_off[top, 1], stack_off[top, 2] if D == 3 else 0.0
        while nodes[node, 2] >= 0:
            dim = nodes[node, 4]
            v = q0 if dim == 0 else (q1 if dim == 1 else q2)
            # cut[node] = (largest coordinate of the left child, smallest of the right child) along dim.
            g_lo, g_hi = v - cut[node, 0], v - cut[node, 1]
            if g_lo + g_hi < 0.0:
                near, far, c = nodes[node, 2], nodes[node, 3], g_hi * g_hi
            else:
                near, far, c = nodes[node, 3], nodes[node, 2], g_lo * g_lo
            old = off0 if dim == 0 else (off1 if dim == 1 else off2)
            far_lb = lb - old + c
            if far_lb < worst:
                stack[top] = far
                stack_lb[top] = far_lb
                stack_off[top, 0], stack_off[top, 1] = off0, off1
                if D == 3:
                    stack_off[top, 2] = off2
                stack_off[top, dim] = c
                top += 1
            node = near
        for i in range(nodes[node, 0], nodes[node, 1]):
            e0, e1 = q0 - pts[i, 0], q1 - pts[i, 1]
            d2 = e0 * e0 + e1 * e1
            if D == 3:
                e2 = q2 - pts[i, 2]
                d2 += e2 * e2
            if d2 < worst:
                if seeded and (i == seed0 or i == seed1 or i == seed2):
                    continue
                _insert(d2, i, k, out_d2, out_j)
                if out_j[k - 1] >= 0:
                    worst = out_d2[k - 1]


@njit(cache=True)
def _knn_block(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, Q: FloatArray, k: int, bound2: float,
    blk: int, out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    """Rows blk * ROW_BLOCK .. of a batch of queries. (Per-row calls would cost more than the query: numba counts
    references of every array argument at each call.)"""
    stack, stack_lb, stack_off, d2, j = query_scratch(k)
    three = Q.shape[1] == 3
    for r in range(blk * ROW_BLOCK, min((blk + 1) * ROW_BLOCK, Q.shape[0])):
        knn_into(pts, nodes, cut, Q[r, 0], Q[r, 1], Q[r, 2] if three else 0.0, k, bound2, stack, stack_lb,
                 stack_off, d2, j)  # fmt: skip
        for m in range(k):
            out_d[r, m] = math.sqrt(d2[m])
            out_i[r, m] = perm[j[m]] if j[m] >= 0 else -1


@njit(cache=True)
def _knn_rows_serial(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray,
    Q: FloatArray, k: int, bound2: float, out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    for blk in range(n_blocks(Q.shape[0])):
        _knn_block(pts, perm, nodes, cut, Q, k, bound2, blk, out_d, out_i)


@njit(cache=True, parallel=True)
def _knn_rows_parallel(
    pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray,
    Q: FloatArray, k: int, bound2: float, out_d: FloatArray, out_i: IntArray,
) -> None:  # fmt: skip
    for blk in prange(n_blocks(Q.shape[0])):
        _knn_block(pts, perm, nodes, cut, Q, k, bound2, blk, out_d, out_i)


# ------------------------------------------------------------------------------------------------------- normals


@njit(cache=True, inline="always")
def _rotate(A: FloatArray, V: FloatArray, p: int, q: int) -> bool:
    """One Jacobi rotation zeroing A[p, q] of the symmetric 3x3 A (Golub & Van Loan, Alg. 8.4.2); V collects the
    rotations (its columns converge to the eigenvectors). An entry below rounding of its diagonal pair
    (|a_pq| <= eps sqrt|a_pp a_qq|, the criterion of Demmel & Veselic's relatively accurate Jacobi) is set to zero
    instead; returns whether a rotation was applied."""
    apq = A[p, q]
    if abs(apq) <= 2.220446049250313e-16 * math.sqrt(abs(A[p, p] * A[q, q])):
        A[p, q] = A[q, p] = 0.0
        return False
    theta = (A[q, q] - A[p, p]) / (2.0 * apq)
    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
    if theta < 0.0:
        t = -t
    c = 1.0 / math.sqrt(t * t + 1.0)
    s = t * c
    for r in range(3):
        arp, arq = A[r, p], A[r, q]
        A[r, p] = c * arp - s * arq
        A[r, q] = s * arp + c * arq
    for r in range(3):
        apr, aqr = A[p, r], A[q, r]
        A[p, r] = c * apr - s * aqr
        A[q, r] = s * apr + c * aqr
    A[p, q] = A[q, p] = 0.0
    for r in range(3):
        vrp, vrq = V[r, p], V[r, q]
        V[r, p] = c * vrp - s * vrq
        V[r, q] = s * vrp + c * vrq
    return True


# Below this eigenvalue gap (lambda_mid - lambda_min, relative to the largest eigenvalue) the closed form gives way to
# Jacobi's sweeps: the cubic's angle is then ill-conditioned (a line-like neighbourhood). 3-5 % of KITTI's 1 m points.
_CLOSED_FORM_GAP = 0.05


@njit(cache=True, inline="always")
def _smallest_eigenvector_closed(C: FloatArray, out: FloatArray) -> bool:
    """The smallest eigenvector of the symmetric 3x3 ``C`` in closed form, into ``out``; False (``out`` untouched)
    when the two smallest eigenvalues are too close for it (:data:`_CLOSED_FORM_GAP`).

    Eigenvalues by the trigonometric solution of the characteristic cubic (Smith 1961): lambda_k = q + 2 p
    cos(phi + 2 pi k / 3) with 3 phi = acos(det((C - q I) / p) / 2). The acos loses digits near +-1, but the
    smallest eigenvalue (k = 1) is insensitive to phi near -1 (two largest close: a disc) and near +1 the two
    smallest are close (a line), which is left to Jacobi. The smallest is polished by Newton steps; the eigenvector
    is the largest cross product of two rows of C - lambda I (their common normal: an adjugate column, error
    ~ eps |C| / gap)."""
    c00, c01, c02, c11, c12, c22 = C[0, 0], C[0, 1], C[0, 2], C[1, 1], C[1, 2], C[2, 2]
    q = (c00 + c11 + c22) / 3.0
    a00, a11, a22 = c00 - q, c11 - q, c22 - q
    p2 = (a00 * a00 + a11 * a11 + a22 * a22 + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12)) / 6.0
    if not p2 > 0.0:
        return False
    p = math.sqrt(p2)
    det = a00 * (a11 * a22 - c12 * c12) - c01 * (c01 * a22 - c12 * c02) + c02 * (c01 * c12 - a11 * c02)
    half = min(max(det / (2.0 * p2 * p), -1.0), 1.0)
    phi = math.acos(half) / 3.0
    lam_max = q + 2.0 * p * math.cos(phi)
    lam = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    for _ in range(2):  # Newton on det(C - lambda I): KITTI's normals then agree with LAPACK's to 4e-15, not 2e-14
        b00, b11, b22 = c00 - lam, c11 - lam, c22 - lam
        f = b00 * (b11 * b22 - c12 * c12) - c01 * (c01 * b22 - c12 * c02) + c02 * (c01 * c12 - b11 * c02)
        df = -((b11 * b22 - c12 * c12) + (b00 * b22 - c02 * c02) + (b00 * b11 - c01 * c01))
        if df == 0.0:
            break
        lam -= f / df
    lam_mid = 3.0 * q - lam - lam_max
    if not lam_mid - lam > _CLOSED_FORM_GAP * max(abs(lam_max), 1e-300):
        return False
    b00, b11, b22 = c00 - lam, c11 - lam, c22 - lam
    # Cross products of the rows (b00, c01, c02), (c01, b11, c12), (c02, c12, b22) of C - lambda I.
    x0, x1, x2 = c01 * c12 - c02 * b11, c02 * c01 - b00 * c12, b00 * b11 - c01 * c01
    y0, y1, y2 = c01 * b22 - c02 * c12, c02 * c02 - b00 * b22, b00 * c12 - c01 * c02
    z0, z1, z2 = b11 * b22 - c12 * c12, c12 * c02 - c01 * b22, c01 * c12 - b11 * c02
    nx, ny, nz = x0 * x0 + x1 * x1 + x2 * x2, y0 * y0 + y1 * y1 + y2 * y2, z0 * z0 + z1 * z1 + z2 * z2
    if nx >= ny and nx >= nz:
        v0, v1, v2, n2 = x0, x1, x2, nx
    elif ny >= nz:
        v0, v1, v2, n2 = y0, y1, y2, ny
    else:
        v0, v1, v2, n2 = z0, z1, z2, nz
    if not n2 > 0.0:
        return False
    inv = 1.0 / math.sqrt(n2)
    out[0], out[1], out[2] = v0 * inv, v1 * inv, v2 * inv
    return True


@njit(cache=True, inline="always")
def smallest_eigenvector(C: FloatArray, A: FloatArray, V: FloatArray, out: FloatArray) -> None:
    """Unit eigenvector of the smallest eigenvalue of the symmetric 2x2 or 3x3 ``C`` into ``out`` (``A``, ``V``:
    3x3 scratch). 2D in closed form (the angle of the eigenvectors); 3D in closed form where the two smallest
    eigenvalues are well apart (``_smallest_eigenvector_closed``), otherwise by cyclic Jacobi sweeps until a sweep
    finds every off-diagonal entry below rounding (quadratic convergence: 3-5 sweeps)."""
    D = C.shape[0]
    if D == 2:
        phi = 0.5 * math.atan2(2.0 * C[0, 1], C[0, 0] - C[1, 1])
        out[0], out[1] = -math.sin(phi), math.cos(phi)
        return
    if _smallest_eigenvector_closed(C, out):
        return
    for i in range(3):
        for j in range(3):
            A[i, j] = C[i, j]
            V[i, j] = 1.0 if i == j else 0.0
    for _ in range(32):
        r01 = _rotate(A, V, 0, 1)
        r02 = _rotate(A, V, 0, 2)
        r12 = _rotate(A, V, 1, 2)
        if not (r01 or r02 or r12):
            break
    m = 0
    if A[1, 1] < A[m, m]:
        m = 1
    if A[2, 2] < A[m, m]:
        m = 2
    for i in range(3):
        out[i] = V[i, m]


@njit(cache=True)
def _normals_block(
    points: FloatArray, pts: FloatArray, nodes: IntArray, cut: FloatArray, rows: IntArray, k: int, blk: int,
    out: FloatArray,
) -> None:  # fmt: skip
    """PCA normals of points[rows[r]] for the rows r of block blk: the k nearest neighbours (the point itself
    included), their sample covariance over k, its smallest eigenvector."""
    D = points.shape[1]
    stack, stack_lb, stack_off, d2, j = query_scratch(k)
    C, A, V = np.empty((D, D)), np.empty((3, 3)), np.empty((3, 3))
    for r in range(blk * ROW_BLOCK, min((blk + 1) * ROW_BLOCK, rows.size)):
        row = rows[r]
        knn_into(pts, nodes, cut, points[row, 0], points[row, 1], points[row, 2] if D == 3 else 0.0, k, np.inf,
                 stack, stack_lb, stack_off, d2, j)  # fmt: skip
        m0 = m1 = m2 = 0.0
        for m in range(k):
            m0 += pts[j[m], 0]
            m1 += pts[j[m], 1]
            if D == 3:
                m2 += pts[j[m], 2]
        m0, m1, m2 = m0 / k, m1 / k, m2 / k
        c00 = c01 = c02 = c11 = c12 = c22 = 0.0
        for m in range(k):
            e0, e1 = pts[j[m], 0] - m0, pts[j[m], 1] - m1
            c00 += e0 * e0
            c01 += e0 * e1
            c11 += e1 * e1
            if D == 3:
                e2 = pts[j[m], 2] - m2
                c02 += e0 * e2
                c12 += e1 * e2
                c22 += e2 * e2
        C[0, 0], C[0, 1], C[1, 0], C[1, 1] = c00 / k, c01 / k, c01 / k, c11 / k
        if D == 3:
            C[0, 2] = C[2, 0] = c02 / k
            C[1, 2] = C[2, 1] = c12 / k
            C[2, 2] = c22 / k
        smallest_eigenvector(C, A, V, out[r])


@njit(cache=True)
def _normals_serial(
    points: FloatArray, pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, rows: IntArray, k: int,
    out: FloatArray,
) -> None:  # fmt: skip
    for blk in range(n_blocks(rows.size)):
        _normals_block(points, pts, nodes, cut, rows, k, blk, out)


@njit(cache=True, parallel=True)
def _normals_parallel(
    points: FloatArray, pts: FloatArray, perm: IntArray, nodes: IntArray, cut: FloatArray, rows: IntArray, k: int,
    out: FloatArray,
) -> None:  # fmt: skip
    for blk in prange(n_blocks(rows.size)):
        _normals_block(points, pts, nodes, cut, rows, k, blk, out)


@njit(cache=True)
def _normals_at(
    points: FloatArray, pts: FloatArray, nodes: IntArray, cut: FloatArray, rows: IntArray, k: int,
    known: NDArray[np.bool_], store: FloatArray,
) -> FloatArray:  # fmt: skip
    """store[rows], computing (serially) the rows not yet ``known`` first."""
    new = _unknown_rows(rows, known)
    out = np.empty((new.size, points.shape[1]))
    for blk in range(n_blocks(new.size)):
        _normals_block(points, pts, nodes, cut, new, k, blk, out)
    D = points.shape[1]
    # Element by element: a row-slice assignment costs more than the copy (a view per row).
    for r in range(new.size):
        for d in range(D):
            store[new[r], d] = out[r, d]
    res = np.empty((rows.size, D))
    if D == 3:  # written out: a loop over D costs several times the copy
        for r in range(rows.size):
            j = rows[r]
            res[r, 0], res[r, 1], res[r, 2] = store[j, 0], store[j, 1], store[j, 2]
        return res
    for r in range(rows.size):
        for d in range(D):
            res[r, d] = store[rows[r], d]
    return res


@njit(cache=True)
def _unknown_rows(rows: IntArray, known: NDArray[np.bool_]) -> IntArray:
    """The distinct rows not yet ``known`` (marked known on the way), in order of first appearance."""
    out = np.empty(rows.size, dtype=np.intp)
    n = 0
    for r in rows:
        if not known[r]:
            known[r] = True
            out[n] = r
            n += 1
    return out[:n]


# ------------------------------------------------------------------------------------------------------- the tree


class FastKDTree:
    """Compiled K-D tree on an (N, D) point set (D = 2 or 3), with a lazily filled normal per point."""

    def __init__(self, points: ArrayLike, leaf_size: int = LEAF_SIZE, workers: int = 1) -> None:
        """The tree of ``points``, built on ``workers`` threads (0 / -1: all cores) when there are at least
        ``MIN_PARALLEL_ROWS`` points: the same arrays as on one."""
        P = np.ascontiguousarray(points, dtype=float)
        if P.ndim != 2 or P.shape[0] == 0 or P.shape[1] not in (2, 3):
            raise InputError(f"FastKDTree needs a non-empty (N, 2) or (N, 3) array, got shape {P.shape}")
        if not np.all(np.isfinite(P)):
            raise InputError("FastKDTree: points contain NaN or inf")
        self.points = P
        if parallel_rows(P.shape[0], workers):
            # One subtree per thread: the median splits give them equal point counts.
            depth = max(1, math.ceil(math.log2(resolve_threads(workers))))
            self.pts, self.perm, self.nodes, self.cut = _build_parallel(P, leaf_size, depth)
        else:
            self.pts, self.perm, self.nodes, self.cut = _build(P, leaf_size)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @property
    def dim(self) -> int:
        return int(self.points.shape[1])

    @property
    def arrays(self) -> tuple[FloatArray, IntArray, IntArray, FloatArray]:
        """(tree-order points, their original rows, nodes, cuts) for compiled callers."""
        return self.pts, self.perm, self.nodes, self.cut

    def query(
        self, queries: ArrayLike, k: int = 1, distance_upper_bound: float = np.inf, workers: int = 1
    ) -> tuple[FloatArray, IntArray]:
        """Nearest ``k`` neighbours of each query: (distances, indices), shapes (M,) for k=1 else (M, k); as
        ``KDTree.query``, on ``workers`` threads (-1 or 0: all cores)."""
        Q = np.ascontiguousarray(queries, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self.dim:
            raise InputError(f"query points must be (M, {self.dim}), got shape {Q.shape}")
        if k < 1:
            raise InputError(f"k must be >= 1, got {k}")
        d = np.empty((Q.shape[0], k))
        i = np.empty((Q.shape[0], k), dtype=np.intp)
        bound2 = distance_upper_bound * distance_upper_bound
        run = _knn_rows_parallel if parallel_rows(Q.shape[0], workers) else _knn_rows_serial
        run(*self.arrays, Q, k, bound2, d, i)
        return (d[:, 0], i[:, 0]) if k == 1 else (d, i)

    def normals(self, rows: IntArray, k: int, workers: int = 1) -> FloatArray:
        """PCA normals (len(rows), D) of ``points[rows]`` over their k nearest neighbours (D <= k <= N), on
        ``workers`` threads."""
        if k < self.dim or k > len(self):
            raise InputError(f"normals need {self.dim} <= k <= {len(self)} neighbours, got {k}")
        rows = np.ascontiguousarray(rows, dtype=np.intp)
        out = np.empty((rows.size, self.dim))
        run = _normals_parallel if parallel_rows(rows.size, workers) else _normals_serial
        run(self.points, *self.arrays, rows, k, out)
        return out


def unknown_rows(rows: IntArray, known: NDArray[np.bool_]) -> IntArray:
    """The distinct entries of ``rows`` whose ``known`` flag is False, flagged True on the way (first-seen order)."""
    return _unknown_rows(np.ascontiguousarray(rows, dtype=np.intp), known)


def normals_at(
    tree: FastKDTree, rows: IntArray, k: int, known: NDArray[np.bool_], store: FloatArray, workers: int = 1
) -> FloatArray:
    """``store[rows]`` (N, D) of PCA normals over k neighbours, filling first the rows whose ``known`` flag is False
    (flagged on the way): a lazily computed ``tree.normals(arange(N), k)``. Parallel when many rows are new."""
    rows = np.ascontiguousarray(rows, dtype=np.intp)
    if parallel_rows(rows.size, workers):
        new = _unknown_rows(rows, known)
        if new.size:
            store[new] = tree.normals(new, k, workers)
    return _normals_at(tree.points, tree.pts, tree.nodes, tree.cut, rows, k, known, store)


def warm_up(n_threads: int = 2) -> None:
    """Compile (or load from the cache) every kernel of this module for 2D and 3D, serial and parallel."""
    rng = np.random.default_rng(0)
    for D in (2, 3):
        P = rng.normal(size=(MIN_PARALLEL_ROWS, D))
        tree = FastKDTree(P)
        FastKDTree(P, workers=max(2, n_threads))  # the parallel build
        for threads in (1, max(2, n_threads)):
            tree.query(P, k=2, distance_upper_bound=1.0, workers=threads)
            tree.normals(np.arange(len(P)), 10, workers=threads)
        normals_at(tree, np.arange(8), 10, np.zeros(len(P), dtype=bool), np.zeros_like(P))
