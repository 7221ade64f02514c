"""Numba kernels of the env's per-step geometry on the CPU (issue 22), each giving the torch
rule it replaces bit for bit (``tests/env/test_graph_kernel.py``):

- ``pair_dist``: ``graph.pairwise_dist`` with the arithmetic of torch's CPU vector norm of
  the differences (see its doc);
- ``nearest_k``: ``graph.adjacency``'s k-nearest rule. One pass over each row of the
  distances keeps the ``k`` nearest admissible columns seen so far in a buffer sorted by
  ``(distance, column)``; columns come in increasing order, so an equal distance never
  displaces an earlier column: the buffer ends as the first ``k`` of a stable sort of the
  row's admissible distances, the dense rule's ``k`` nearest with ties at the ``k``-th
  distance to the lower index;
- ``close_pairs``: ``rewards.ClosePairs.of``'s lists;
- ``nearest_inside``: ``delivery.consumer_index``.

Self-contained (no callee in another file), so numba's on-disk cache (``cache=True``) follows
this file's source.
"""

from __future__ import annotations

import numba as nb
import numpy as np
from numba.extending import intrinsic


@intrinsic
def _fma(typingctx, x, y, z):
    """``x y + z`` rounded once (LLVM's ``llvm.fma``), in the type of ``x``."""
    sig = x(x, y, z)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@nb.njit(cache=True)
def pair_dist(a, b, out) -> None:
    """``out[t, p, q] = |a[t, p] - b[t, q]|`` for ``a`` ``[B, P, n]``, ``b`` ``[B, Q, n]``
    (one float dtype): per coordinate the difference, then ``acc = fma(x, x, acc)`` from
    ``acc = 0`` in coordinate order, then the square root, in that dtype. That is how torch's
    CPU ``norm(dim=-1)`` of the differences reduces 2 or 3 coordinates on FMA hardware
    (measured bit for bit; ``graph.pairwise_dist`` checks it before use)."""
    B, P, n = a.shape
    Q = b.shape[1]
    for t in range(B):
        for p in range(P):
            for q in range(Q):
                acc = a.dtype.type(0.0)
                for e in range(n):
                    x = a[t, p, e] - b[t, q, e]
                    acc = _fma(x, x, acc)
                out[t, p, q] = np.sqrt(acc)


@nb.njit(cache=True)
def nearest_k(d, radius: float, active, k: int, out) -> None:
    """``out[b, i, j] = 1`` for the ``k`` nearest ``j`` of each active ``i`` among the active
    ``j != i`` with ``d[b, i, j] <= radius`` (ties to the lower ``j``); ``d`` ``[B, N, N]``,
    ``active`` ``[B, N]`` bool, ``out`` ``[B, N, N]`` zeros on entry, ``k >= 1`` (the caller's
    check: the buffer has ``k`` slots); ``radius`` of ``d``'s dtype (as torch compares
    ``d <= radius``). A NaN distance is not admissible (``d <= radius`` is then False)."""
    B, N = active.shape
    bd = np.empty(k, d.dtype)  # the buffer: distances, ascending...
    bj = np.empty(k, np.int64)  # ...and their columns
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            n = 0
            lim = radius  # admits x <= lim while the buffer fills, then x < lim (its last)
            for j in range(N):
                x = d[b, i, j]
                if not x <= lim or (n == k and x == lim) or j == i or not active[b, j]:
                    continue
                t = n if n < k else k - 1  # the slot freed (the last one when full)
                while t > 0 and bd[t - 1] > x:  # shift the larger ones up (stable)
                    bd[t] = bd[t - 1]
                    bj[t] = bj[t - 1]
                    t -= 1
                bd[t] = x
                bj[t] = j
                if n < k:
                    n += 1
                if n == k:
                    lim = bd[k - 1]
            for t in range(n):
                out[b, i, bj[t]] = 1.0


@nb.njit(cache=True)
def close_pairs(d, eps: float, active):
    """``(b, i, j, dist)``: the ordered pairs of active agents ``i != j`` with
    ``d[b, i, j] < eps``, in row-major order (as ``nonzero`` lists them); ``d`` ``[B, N, N]``,
    ``active`` ``[B, N]`` bool, ``eps`` of ``d``'s dtype (``rewards.ClosePairs.of``)."""
    B, N = active.shape
    n = 0  # an upper bound (self and inactive pairs included): a branch-free count
    for b in range(B):
        for i in range(N):
            for j in range(N):
                n += d[b, i, j] < eps
    ob = np.empty(n, np.int64)
    oi = np.empty(n, np.int64)
    oj = np.empty(n, np.int64)
    od = np.empty(n, d.dtype)
    t = 0
    W = 16  # columns tested at once (branch-free) before those of a block are looked at
    for b in range(B):
        for i in range(N):
            if not active[b, i]:
                continue
            for j0 in range(0, N, W):
                j1 = min(j0 + W, N)
                hit = False
                for j in range(j0, j1):
                    hit |= d[b, i, j] < eps
                if not hit:
                    continue
                for j in range(j0, j1):
                    x = d[b, i, j]
                    if x < eps and j != i and active[b, j]:
                        ob[t], oi[t], oj[t], od[t] = b, i, j, x
                        t += 1
    return ob[:t], oi[:t], oj[:t], od[:t]


@nb.njit(cache=True)
def nearest_inside(dist, radius, active, out) -> None:
    """``out[b, i]``: the consumer agent ``i`` is at (``delivery.consumer_index``), -1 for
    none: the first ``m`` of least ``dist[b, i, m]`` counting those outside ``radius[b, m]``
    as infinitely far (torch's ``argmin`` of the masked row: its first minimum), kept if
    inside and the agent is active. ``dist`` ``[B, N, M]`` (M >= 1), ``radius`` ``[B, M]`` of
    its dtype, ``active`` ``[B, N]`` bool, ``out`` ``[B, N]`` int64."""
    B, N, M = dist.shape
    inf = dist.dtype.type(np.inf)
    for b in range(B):
        for i in range(N):
            best, bm, ins = inf, 0, False
            for m in range(M):
                x = dist[b, i, m]
                inside = x <= radius[b, m]
                v = x if inside else inf
                if m == 0 or v < best:
                    best, bm, ins = v, m, inside
            out[b, i] = bm if ins and active[b, i] else -1
