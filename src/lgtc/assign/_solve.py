"""Per-instance driver of the exact Eq. QP solver (numba): reduction, decomposition, search.

Steps for one instance (``exact.solve_exact`` loops over the batch):

1. Keep active agents. Zero-supply agents cost exactly 0 wherever they go (``c_im = 0`` and no
   delivery), so they are set aside and used last, as free fillers of uncovered consumers.
2. The column constraint ("each consumer gets an agent") holds only when there are at least
   ``M`` active agents; otherwise it is dropped.
3. Agents with positive supply are split into components: two agents are linked when they
   carry a common kind. Without the column constraint the objective is a sum over components
   (each kind's mismatch only involves the agents carrying it), so each component is solved
   alone (phase 1). If their union leaves ``U`` consumers uncovered and ``|U|`` exceeds the
   number of zero-supply agents, phase 2 solves each component again forced to cover each
   ``m`` in ``U`` (giving lower bounds ``delta[r, m]`` of that extra cost, and candidate
   solutions), then the whole problem with the column constraint, with the phase-1 optima of
   later components and ``delta`` as bounds.
4. In each search agents are branched on by decreasing |so_i|^2; identical agents are
   made adjacent for symmetry breaking.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._bnb import branch_and_bound
from ._kernels import _marginal, _now, greedy, local_search, value_of
from ._prepare import _place_zeros, _prepare

INF = np.inf


@nb.njit(cache=True)
def _alone(n: int, m_: int):
    """``comp_end``, ``comp_id``, ``rest_lb`` and ``dmin`` of ``branch_and_bound`` for one
    component solved alone: its own optimum is unknown (``rest_lb[0] = -inf``: values can be
    negative, 0 is no bound), nothing comes after it (``rest_lb[n] = 0``); ``dmin``: 0 (any
    extra cost is >= 0) for itself, inf for later components (there are none)."""
    dmin = np.zeros((2, m_))
    rest_lb = np.full(n + 1, -INF)
    rest_lb[n] = 0.0
    for m in range(m_):
        dmin[1, m] = INF
    return np.full(n + 1, n, np.int64), np.zeros(n, np.int64), rest_lb, dmin


@nb.njit(cache=True)
def _forced(a, so, sq, c, de, m):
    """``a`` with the agent that is cheapest to move sent to consumer ``m`` (if none is)."""
    out = a.copy()
    n, k = so.shape
    for i in range(n):
        if a[i] == m:
            return out
    S = np.zeros((de.shape[0], k))
    for i in range(n):
        for kd in range(k):
            S[a[i], kd] += so[i, kd]
    best, bi = INF, 0
    for i in range(n):
        f = a[i]
        for kd in range(k):
            S[f, kd] -= so[i, kd]
        dv = _marginal(i, m, so, sq, c, de, S) - _marginal(i, f, so, sq, c, de, S)
        for kd in range(k):
            S[f, kd] += so[i, kd]
        if dv < best:
            best, bi = dv, i
    out[bi] = m
    return out


@nb.njit(cache=True)
def objective_of(so, de, dist, assign) -> float:
    """``l1 + l2`` of Eq. QP for one instance (as ``problem.objective``); ``assign`` -1: out."""
    n, k = so.shape
    m_ = de.shape[0]
    S = np.zeros((m_, k))
    l2 = 0.0
    for i in range(n):
        m = assign[i]
        if m < 0:
            continue
        tot = 0.0
        for kd in range(k):
            S[m, kd] += so[i, kd]
            tot += so[i, kd]
            if de[m, kd] > 0.0:
                l2 += so[i, kd] / de[m, kd]
        l2 += dist[i, m] * tot
    l1 = 0.0
    for m in range(m_):
        for kd in range(k):
            l1 += (de[m, kd] - S[m, kd]) ** 2
    return l1 + l2


@nb.njit(cache=True)
def solve_one(so_all, de, dist, act, time_limit, params):
    """Exact Eq. QP for one instance: ``so_all`` [N, K], ``de`` [M, K], ``dist`` [N, M],
    ``act`` [N] bool; ``time_limit`` seconds (inf: none); ``params``: see ``branch_and_bound``.

    Returns ``(assign [N] (-1 inactive), objective, optimal, gap, nodes)``: ``objective`` of
    ``assign`` (``l1 + l2``), ``optimal`` when proven, ``objective - gap`` a lower bound of the
    optimum (``gap`` 0 when ``optimal``; as ``problem.finish``) and the number of nodes.
    """
    deadline = _now() + time_limit if time_limit < INF else INF
    n_all, k = so_all.shape
    m_ = de.shape[0]
    assign = np.full(n_all, -1, np.int64)
    base = 0.0
    for m in range(m_):
        for kd in range(k):
            base += de[m, kd] ** 2
    tol = 1e-10 * max(1.0, base)
    n_act = 0
    n_pos = 0
    positive = np.zeros(n_all, np.bool_)
    for i in range(n_all):
        if act[i]:
            n_act += 1
            for kd in range(k):
                positive[i] = positive[i] or so_all[i, kd] > 0.0
            n_pos += positive[i]
    pos_idx = np.empty(n_pos, np.int64)
    zero_idx = np.empty(n_act - n_pos, np.int64)
    a, b = 0, 0
    for i in range(n_all):
        if positive[i]:
            pos_idx[a] = i
            a += 1
        elif act[i]:
            zero_idx[b] = i
            b += 1
    cover = n_act >= m_
    z = n_act - n_pos
    off = n_act < 0  # a run-time False and 0: literals would compile the kernels again
    nil = n_act * 0
    cnt = np.zeros(m_, np.int64)
    if n_pos == 0:
        _place_zeros(assign, zero_idx, dist, cnt)
        return assign, base, n_act >= 0, 0.0, nil
    order, so, sq, c, same_prev, starts = _prepare(so_all, de, dist, pos_idx)
    p = starts.size - 1
    # ---- phase 1: components alone, no column constraint ----
    sol = np.empty(n_pos, np.int64)
    vals = np.zeros(p)
    lbs = np.zeros(p + 1)  # lbs[r]: bound of components r.. together
    proven = True
    nodes = nil
    no_mask = np.zeros(m_, np.bool_)
    for r in range(p):
        s0, s1 = starts[r], starts[r + 1]
        so_r, sq_r, c_r = so[s0:s1], sq[s0:s1], c[s0:s1]
        inc = greedy(so_r, sq_r, c_r, de)
        local_search(inc, so_r, sq_r, c_r, de, off, nil, tol, nil - 1)  # to a local optimum
        val = value_of(inc, so_r, c_r, de)
        ce, cid, rl, dmin = _alone(s1 - s0, m_)
        v, a_r, lb, pr, nd = branch_and_bound(
            so_r, sq_r, c_r, de, same_prev[s0:s1], ce, cid, rl, dmin, no_mask, nil, val, inc,
            tol, deadline, params,
        )  # fmt: skip
        for i in range(s1 - s0):
            sol[s0 + i] = a_r[i]
        vals[r] = v
        lbs[r] = min(lb, v - tol) if pr else lb
        proven = proven and pr
        nodes += nd
    for r in range(p - 1, -1, -1):
        lbs[r] += lbs[r + 1]
    for i in range(n_pos):
        cnt[sol[i]] += 1
    unc = 0
    for m in range(m_):
        unc += cnt[m] == 0
    lower = base + lbs[0]
    if cover and unc > z:
        sol, proven, lb, nd = _phase2(
            so, sq, c, de, same_prev, starts, sol, vals, lbs, cnt, z, tol, deadline, params
        )
        lower = max(lower, base + lb)
        nodes += nd
        for m in range(m_):
            cnt[m] = 0
        for i in range(n_pos):
            cnt[sol[i]] += 1
    for i in range(n_pos):
        assign[pos_idx[order[i]]] = sol[i]
    _place_zeros(assign, zero_idx, dist, cnt)
    v = objective_of(so_all, de, dist, assign)
    g = max(v - lower, 0.0)
    optimal = proven or g <= 1e-9 * max(1.0, abs(v))
    return assign, v, optimal, 0.0 if optimal else g, nodes


@nb.njit(cache=True)
def _phase2(so, sq, c, de, same_prev, starts, sol1, vals, lbs, cnt1, z, tol, deadline, params):
    """The whole problem with the column constraint, after phase 1 left too few consumers
    covered. Returns ``(assign [n], proven, lower bound (delta space), nodes)``."""
    n = so.shape[0]
    m_ = de.shape[0]
    p = starts.size - 1
    nodes = n * 0
    delta = np.zeros((p, m_))
    best, best_v = sol1.copy(), INF
    for r in range(p):  # component r forced to cover m, for each uncovered m
        s0, s1 = starts[r], starts[r + 1]
        so_r, sq_r, c_r = so[s0:s1], sq[s0:s1], c[s0:s1]
        for m in range(m_):
            if cnt1[m] > 0:
                continue
            mask = np.zeros(m_, np.bool_)
            mask[m] = True
            inc = _forced(sol1[s0:s1], so_r, sq_r, c_r, de, m)
            val = value_of(inc, so_r, c_r, de)
            ce, cid, rl, dm = _alone(s1 - s0, m_)
            v, a_r, lb, pr, nd = branch_and_bound(
                so_r, sq_r, c_r, de, same_prev[s0:s1], ce, cid, rl, dm, mask, nodes * 0, val,
                inc, tol, deadline, params,
            )  # fmt: skip
            nodes += nd
            delta[r, m] = max(0.0, (min(lb, v - tol) if pr else lb) - vals[r])
            cand = sol1.copy()  # candidate: component r's forced solution, the others' own
            for i in range(s1 - s0):
                cand[s0 + i] = a_r[i]
            cnt = np.zeros(m_, np.int64)
            for i in range(n):
                cnt[cand[i]] += 1
            unc = 0
            for q in range(m_):
                unc += cnt[q] == 0
            tot = vals.sum() - vals[r] + v
            if unc <= z and tot < best_v:
                best, best_v = cand, tot
    dmin = np.zeros((p + 1, m_))
    for m in range(m_):
        dmin[p, m] = INF
        for r in range(p - 1, -1, -1):
            dmin[r, m] = min(delta[r, m], dmin[r + 1, m])
    comp_end = np.empty(n + 1, np.int64)
    comp_id = np.empty(n, np.int64)
    rest_lb = np.full(n + 1, -INF)  # only read at component starts and at n
    rest_lb[n] = 0.0
    for r in range(p):
        for i in range(starts[r], starts[r + 1]):
            comp_end[i] = starts[r + 1]
            comp_id[i] = r
        rest_lb[starts[r]] = lbs[r]
    comp_end[n] = n
    for start in (sol1, greedy(so, sq, c, de)):  # local-search incumbents
        a = start.copy()
        local_search(a, so, sq, c, de, n >= 0, z, tol, n * 0 - 1)  # (a run-time True, -1)
        v = value_of(a, so, c, de)
        if v < best_v:
            best, best_v = a, v
    mask = np.ones(m_, np.bool_)
    v, a, lb, pr, nd = branch_and_bound(
        so, sq, c, de, same_prev, comp_end, comp_id, rest_lb, dmin, mask, z, best_v, best,
        tol, deadline, params,
    )  # fmt: skip
    return a, pr, lb, nodes + nd
