"""Preparation of an instance for the exact solver (numba): costs, components, branching order."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True)
def _agent_before(i, j, comp_rank, sq, so, c) -> bool:
    """Strict order of agents: component, decreasing ``|so_i|^2`` (the agent's weight in the
    quadratic; measured the best of the static orders tried), then supply and cost rows."""
    if comp_rank[i] != comp_rank[j]:
        return comp_rank[i] < comp_rank[j]
    if sq[i] != sq[j]:
        return sq[i] > sq[j]
    for kd in range(so.shape[1]):
        if so[i, kd] != so[j, kd]:
            return so[i, kd] > so[j, kd]
    for m in range(c.shape[1]):
        if c[i, m] != c[j, m]:
            return c[i, m] < c[j, m]
    return False


@nb.njit(cache=True)
def _components(so):
    """Component label [n] (0..p-1) of agents linked by a common kind, and p."""
    n, k = so.shape
    lab = np.arange(n)
    for kd in range(k):
        first = -1
        for i in range(n):
            if so[i, kd] > 0.0:
                if first < 0:
                    first = i
                else:  # merge the labels of i and first
                    a, b = lab[i], lab[first]
                    if a != b:
                        lo, hi = min(a, b), max(a, b)
                        for t in range(n):
                            if lab[t] == hi:
                                lab[t] = lo
    out = np.full(n, -1, np.int64)
    p = 0
    for i in range(n):
        r = lab[i]
        if out[r] < 0:
            out[r] = p
            p += 1
        out[i] = out[r]
    return out, p


@nb.njit(cache=True)
def _place_zeros(assign, zero_idx, dist, cnt):
    """Zero-supply agents: first one per uncovered consumer (nearest free one), then nearest."""
    m_ = dist.shape[1]
    used = np.zeros(zero_idx.size, np.bool_)
    for m in range(m_):
        if cnt[m] > 0:
            continue
        best, bz = np.inf, -1
        for t in range(zero_idx.size):
            if not used[t] and dist[zero_idx[t], m] < best:
                best, bz = dist[zero_idx[t], m], t
        if bz < 0:
            break
        used[bz] = True
        assign[zero_idx[bz]] = m
        cnt[m] += 1
    for t in range(zero_idx.size):
        if not used[t]:
            best, bm = np.inf, 0
            for m in range(m_):
                if dist[zero_idx[t], m] < best:
                    best, bm = dist[zero_idx[t], m], m
            assign[zero_idx[t]] = bm


@nb.njit(cache=True)
def _prepare(so_all, de, dist, pos_idx):
    """Sub-problem of the agents ``pos_idx`` in branching order.

    Returns ``(order, so, sq, c, same_prev, starts)``: ``order`` [n] maps branching position
    to ``pos_idx`` position; ``so`` [n, K], ``sq`` [n], ``c`` [n, M] (Eq. QP's ``c_im``, see
    ``problem.agent_costs``); ``same_prev`` [n]; component ``r`` is ``starts[r]:starts[r+1]``.
    """
    n = pos_idx.size
    k = so_all.shape[1]
    m_ = de.shape[0]
    so0 = np.empty((n, k))
    tot0 = np.zeros(n)
    sq0 = np.zeros(n)
    c0 = np.empty((n, m_))
    for i in range(n):
        for kd in range(k):
            so0[i, kd] = so_all[pos_idx[i], kd]
            tot0[i] += so0[i, kd]
            sq0[i] += so0[i, kd] ** 2
        for m in range(m_):
            acc = dist[pos_idx[i], m] * tot0[i]
            for kd in range(k):
                if de[m, kd] > 0.0:
                    acc += so0[i, kd] / de[m, kd]
            c0[i, m] = acc
    lab, p = _components(so0)
    size = np.zeros(p, np.int64)
    for i in range(n):
        size[lab[i]] += 1
    rank0 = np.empty(n, np.int64)  # components by decreasing size, ties by label
    for i in range(n):
        r = 0
        for q in range(p):
            r += size[q] > size[lab[i]] or (size[q] == size[lab[i]] and q < lab[i])
        rank0[i] = r
    order = np.arange(n)
    for i in range(1, n):  # insertion sort with _agent_before
        t = order[i]
        j = i - 1
        while j >= 0 and _agent_before(t, order[j], rank0, sq0, so0, c0):
            order[j + 1] = order[j]
            j -= 1
        order[j + 1] = t
    so = np.empty((n, k))
    c = np.empty((n, m_))
    sq = np.empty(n)
    rank = np.empty(n, np.int64)
    for i in range(n):
        o = order[i]
        rank[i] = rank0[o]
        sq[i] = sq0[o]
        for kd in range(k):
            so[i, kd] = so0[o, kd]
        for m in range(m_):
            c[i, m] = c0[o, m]
    same_prev = np.zeros(n, np.bool_)
    for i in range(1, n):
        same_prev[i] = not _agent_before(i - 1, i, rank, sq, so, c)
    starts = np.zeros(p + 1, np.int64)
    for i in range(n):
        starts[rank[i] + 1] += 1
    for r in range(p):
        starts[r + 1] += starts[r]
    return order, so, sq, c, same_prev, starts
