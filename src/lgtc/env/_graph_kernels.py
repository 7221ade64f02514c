"""Numba kernel of ``adjacency``'s k-nearest rule (``lgtc.env.graph``, issue 22).

One pass over each row of the distances keeps the ``k`` nearest admissible columns seen so far
in a buffer sorted by ``(distance, column)``; columns come in increasing order, so an equal
distance never displaces an earlier column: the buffer ends as the first ``k`` of a stable
sort of the row's admissible distances, the dense rule's ``k`` nearest with ties at the
``k``-th distance to the lower index. Self-contained (no callee in another file), so numba's
on-disk cache (``cache=True``) follows this file's source.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def nearest_k(d, radius: float, active, k: int, out) -> None:
    """``out[b, i, j] = 1`` for the ``k`` nearest ``j`` of each active ``i`` among the active
    ``j != i`` with ``d[b, i, j] <= radius`` (ties to the lower ``j``); ``d`` ``[B, N, N]``,
    ``active`` ``[B, N]`` bool, ``out`` ``[B, N, N]`` zeros on entry; ``radius`` of ``d``'s
    dtype (as torch compares ``d <= radius``). A NaN distance is not admissible (``d <= radius``
    is then False)."""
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
    n = 0
    for b in range(B):
        for i in range(N):
            if active[b, i]:
                for j in range(N):
                    if d[b, i, j] < eps and j != i and active[b, j]:
                        n += 1
    ob = np.empty(n, np.int64)
    oi = np.empty(n, np.int64)
    oj = np.empty(n, np.int64)
    od = np.empty(n, d.dtype)
    t = 0
    for b in range(B):
        for i in range(N):
            if active[b, i]:
                for j in range(N):
                    x = d[b, i, j]
                    if x < eps and j != i and active[b, j]:
                        ob[t], oi[t], oj[t], od[t] = b, i, j, x
                        t += 1
    return ob, oi, oj, od
