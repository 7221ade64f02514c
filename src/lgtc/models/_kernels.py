"""Numba kernels of the policy's per-tick graph and consumer views on the CPU (issue 22), each
giving the torch rule it replaces bit for bit (``tests/models/test_view_kernels.py``):

- ``masked_support``: ``graph.mask_support``'s ``S_ij a_i a_j`` (the same two products, in
  torch's order) and the row counts of its non-zeros (``S != 0``, a NaN counts), in one pass;
- ``neighbor_lists``: ``graph.neighbors_of``'s lists from that masked support (non-zeros in
  increasing column, padded with ``j = i`` and weight 0).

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
