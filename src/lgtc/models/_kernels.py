"""Numba kernels of the policy's per-tick graph and consumer views on the CPU (docs/design.md,
"Swarm scale"), each
giving the torch rule it replaces bit for bit (``tests/models/test_view_kernels.py``):

- ``masked_support``: ``graph.mask_support``'s ``S_ij a_i a_j`` (the same two products, in
  torch's order) and the row counts of its non-zeros (``S != 0``, a NaN counts), in one pass;
- ``neighbor_lists``: ``graph.neighbors_of``'s lists from that masked support (non-zeros in
  increasing column, padded with ``j = i`` and weight 0);
- ``nearest_view``: ``relative.nearest_consumers``' squared distances (torch's arithmetic:
  difference, square, then the sum in coordinate order) and the ``k`` smallest of each row,
  nearest first, with a flag on each row whose answer a tie could change (equal values among
  the ``k``, at the ``k``-th, or a non-finite one): torch's ``topk`` orders ties in a way of
  its own (measured: not by index), so the caller takes ``topk`` on those rows.

Self-contained (no callee in another file), so numba's on-disk cache (``cache=True``) follows
this file's source.
"""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def masked_support(S, a, out, cnt) -> int:
    """``out[b, i, j] = S[b, i, j] * a[b, i] * a[b, j]`` (left to right, as torch's
    ``S * a.unsqueeze(-1) * a.unsqueeze(-2)``: a NaN or infinite ``S_ij`` of a disabled agent
    stays NaN) and ``cnt[b, i]`` the number of ``j`` with ``out[b, i, j] != 0``; returns the
    largest count (0 when ``B N = 0``). ``S`` ``[B, N, N]``, ``a`` ``[B, N]`` of its dtype,
    ``out`` ``[B, N, N]``, ``cnt`` ``[B, N]`` int64."""
    B, N = a.shape
    most = 0
    for b in range(B):
        for i in range(N):
            ai = a[b, i]
            c = 0
            for j in range(N):
                v = S[b, i, j] * ai * a[b, j]
                out[b, i, j] = v
                c += v != 0  # branch-free
            cnt[b, i] = c
            most = max(most, c)
    return most


@nb.njit(cache=True)
def neighbor_lists(S, cnt, idx, w, mask) -> None:
    """``graph.neighbors_of(S)`` into ``idx``, ``w``, ``mask`` ``[B, N, k]`` (``k`` at least
    the largest of ``cnt``): row ``i`` lists the ``j`` with ``S[b, i, j] != 0`` in increasing
    ``j`` with their values, then padding ``j = i``, weight 0, mask False. ``S`` ``[B, N, N]``
    (the masked support), ``cnt`` ``[B, N]`` its row counts (``masked_support``). Each row
    is screened first, eight columns at a time (branch-free counts, which the compiler
    vectorizes); only the blocks holding a non-zero are then read one by one."""
    B, N, k = idx.shape
    zero = w.dtype.type(0.0)
    W = 8
    nblk = N // W
    hits = np.empty(nblk, np.int64)
    for b in range(B):
        for i in range(N):
            t = 0
            if cnt[b, i] > 0:
                for q in range(nblk):
                    h = 0
                    for u in range(W):
                        h += S[b, i, q * W + u] != 0
                    hits[q] = h
                for q in range(nblk + 1):  # the last: the N % W columns left
                    if q < nblk and hits[q] == 0:
                        continue
                    for j in range(q * W, min(q * W + W, N)):
                        v = S[b, i, j]
                        if v != 0:
                            idx[b, i, t], w[b, i, t], mask[b, i, t] = j, v, True
                            t += 1
            for s in range(t, k):
                idx[b, i, s], w[b, i, s], mask[b, i, s] = i, zero, False


@nb.njit(cache=True)
def nearest_view(p, c, k: int, d2, idx, tied) -> None:
    """``d2[b, i, m] = sum_e (c[b, m, e] - p[b, i, e])^2`` (each square rounded, then added in
    coordinate order, as torch's ``.square().sum(-1)``; no FMA) and ``idx[b, i]`` the ``k``
    columns of least ``d2``, nearest first (ties to the lower column); ``tied[b, i]`` is True
    where that answer is not the only one: two of the ``k`` equal, another column at the
    ``k``-th value, or a non-finite value among the ``k`` (NaN taken as the largest, as torch's
    ``topk`` does). ``p`` ``[B, N, n]``, ``c`` ``[B, M, n]`` (one float dtype), ``1 <= k <= M``,
    ``d2`` ``[B, N, M]``, ``idx`` ``[B, N, k]`` int64, ``tied`` ``[B, N]`` bool. A row's
    distances are computed first (coordinate by coordinate over the consumers: vectorized),
    then one pass keeps the ``k`` nearest seen so far in a buffer sorted by distance."""
    B, N, n = p.shape
    M = c.shape[1]
    inf = d2.dtype.type(np.inf)
    ct = np.empty((n, M), c.dtype)  # the consumers' coordinates, one row per coordinate
    bd = np.empty(k, d2.dtype)  # the buffer: keys (NaN as inf), ascending...
    bj = np.empty(k, np.int64)  # ...and their columns
    for b in range(B):
        for e in range(n):
            for m in range(M):
                ct[e, m] = c[b, m, e]
        for i in range(N):
            row = d2[b, i]
            x0 = p[b, i, 0]
            for m in range(M):
                x = ct[0, m] - x0
                row[m] = x * x
            for e in range(1, n):
                xe = p[b, i, e]
                for m in range(M):
                    x = ct[e, m] - xe
                    row[m] = row[m] + x * x
            nfill = 0
            for m in range(M):
                key = row[m]
                key = inf if np.isnan(key) else key
                if nfill == k and not key < bd[k - 1]:
                    continue  # equal: the lower column stays (ties are flagged below)
                t = nfill if nfill < k else k - 1  # the slot freed (the last one when full)
                while t > 0 and bd[t - 1] > key:  # shift the larger ones up (stable)
                    bd[t] = bd[t - 1]
                    bj[t] = bj[t - 1]
                    t -= 1
                bd[t] = key
                bj[t] = m
                if nfill < k:
                    nfill += 1
            kth = bd[k - 1]
            tie = not kth < inf  # a non-finite value among the k
            for t in range(k - 1):
                tie |= bd[t] == bd[t + 1]
            if not tie:
                at = 0  # columns at the k-th value: 1 unless a tie
                for m in range(M):
                    at += row[m] == kth
                tie = at > 1
            tied[b, i] = tie
            for t in range(k):
                idx[b, i, t] = bj[t]
