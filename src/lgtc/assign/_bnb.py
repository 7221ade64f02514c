"""Depth-first branch and bound for one sub-problem of Eq. QP (numba).

Values are in the delta space of ``_kernels``. Agents are branched on in the given order
(``0 .. n-1``); at depth ``d`` agents ``0 .. d-1`` are placed. The bound of a node (see
``_bounds``) is the largest of:

- ``cur + B_comp + rest_lb[comp_end[d]]``, with ``B_comp`` the independent or the Lagrangian
  bound of the current component's remaining agents; later components (which share no kind
  with it, so are independent of it but for the column constraint) are bounded by
  ``rest_lb``, lower bounds of their own optima. At a component's first agent,
  ``cur + rest_lb[d]``. The Lagrangian prices are improved by a few supergradient steps per
  node, warm-started from the parent (prices do not move when an agent goes from "relaxed"
  to "placed"); they are skipped near the leaves.
- With the column constraint (consumers in ``mask`` need an agent; ``z`` zero-supply agents
  fill up to ``z`` of them for free), when ``need`` = open consumers - ``z`` > 0:
  ``cur + B_all + (need smallest extra costs of sending agents to open consumers)``, and
  ``[the first bound] + cover_penalty``: ``need`` open consumers must be covered, each either
  by an agent of the current component or by a later component ``r``, which costs at least
  ``dmin[comp + 1, m]`` (``dmin[r, m]``: lower bound of what covering ``m`` costs components
  ``r ..`` over their own optimum; ``dmin[p] = inf``).

Children (consumers for agent ``d``) are tried by increasing bound; identical consecutive
agents (``same_prev``) take non-decreasing consumer indices (symmetry breaking).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._bounds import cover_penalty, independent, lagrangian, smallest_sum
from ._kernels import _marginal, _now

INF = np.inf


@nb.njit(cache=True)
def branch_and_bound(
    so, sq, c, de, same_prev, comp_end, comp_id, rest_lb, dmin, mask, z, inc_val, inc_assign,
    tol, deadline, params,
):  # fmt: skip
    """Exact minimum of the sub-problem (delta space) from an incumbent.

    Args:
        so [n, K], sq [n], c [n, M], de [M, K]: the sub-problem (agents in branching order).
        same_prev [n] bool: agent ``i`` is identical to agent ``i - 1``.
        comp_end [n + 1] int: one past the last agent of the component of agent ``i``.
        comp_id [n] int: component index (0 .. p-1) of agent ``i``.
        rest_lb [n + 1]: lower bound of the value of the agents ``i ..`` when ``i`` starts a
            component (-inf where unknown: values can be negative); ``rest_lb[n] = 0``.
        dmin [p + 1, M]: see the module docstring (zeros and a last row of inf: unknown).
        mask [M] bool: consumers that need an agent; ``z``: zero-supply fillers.
        inc_val, inc_assign [n]: the incumbent (``inf`` and anything: none).
        tol: a node is pruned when its bound is >= incumbent - tol.
        deadline: ``time.perf_counter()`` value after which the search stops (inf: none).
        params [5]: supergradient steps at the root and at other nodes, their step sizes, and
            the number of remaining agents at or below which the Lagrangian bound is skipped.

    Returns:
        (value, assign [n], lower_bound, proven, nodes).
    """
    n, k = so.shape
    m_ = de.shape[0]
    best = np.empty(n, np.int64)
    for j in range(n):
        best[j] = inc_assign[j]
    inc = inc_val
    S = np.zeros((m_, k))
    cnt = np.zeros(m_, np.int64)
    isopen = np.zeros(m_, np.bool_)
    assign = np.full(n, -1, np.int64)
    cand = np.zeros((n, m_), np.int64)
    qv = np.zeros((n, m_))  # bound of each child, sorted increasing
    ncand = np.zeros(n, np.int64)
    pos = np.zeros(n, np.int64)
    cur_at = np.zeros(n + 1)
    urow = np.zeros(m_)
    extra = np.zeros(n)
    ecov = np.zeros(m_)
    cuts = np.zeros(3)
    mus = np.zeros((n + 1, m_, k))
    for m in range(m_):
        for kd in range(k):
            mus[0, m, kd] = -2.0 * de[m, kd]
    nzk = np.zeros((n, k), np.int64)
    nnz = np.zeros(n, np.int64)
    for j in range(n):
        for kd in range(k):
            if so[j, kd] > 0.0:
                nzk[j, nnz[j]] = kd
                nnz[j] += 1
    wv = np.zeros((7, m_))
    wm = np.zeros((3, m_, k))
    wrow = wv[0]
    nodes = 0
    proven = True

    d = n * 0  # a run-time 0: a literal would make numba compile the callees twice
    cur = 0.0
    while True:
        # ---- evaluate the node at depth d (state S, cnt, cur) ----
        nodes += 1
        bound = INF
        unc = 0
        for m in range(m_):
            isopen[m] = mask[m] and cnt[m] == 0
            unc += isopen[m]
        need = unc - z
        cutoff = inc - tol
        if d == n:
            bound = cur if need <= 0 else INF
            if bound < cutoff:
                inc = cur
                for j in range(n):
                    best[j] = assign[j]
        elif need <= n - d:
            ce = comp_end[d]
            # first agent of its component, whose own optimum is bounded by rest_lb[d]
            first = (d == 0 or comp_end[d - 1] != ce) and rest_lb[d] > -INF
            dnext = dmin[comp_id[d] + 1]
            tot_c, tot_a, min_d = independent(d, ce, so, sq, c, de, S, isopen, urow, extra, ecov)
            b_ind = cur + tot_c + rest_lb[ce]
            bound = b_ind
            if first:
                bound = max(bound, cur + rest_lb[d])
            if need > 0:
                if first:
                    bound = max(
                        bound,
                        cur + rest_lb[d] + cover_penalty(dmin[comp_id[d]], dnext, isopen, need),
                    )
                bound = max(bound, b_ind + cover_penalty(ecov, dnext, isopen, need))
                bound = max(bound, cur + tot_a + smallest_sum(extra, n - d, need))
            b_lag = -INF
            min_w = 0.0
            if bound < cutoff and n - d > params[4]:
                iters = int(params[0]) if d == 0 else int(params[1])
                step = params[2] if d == 0 else params[3]
                cuts[0] = cutoff - cur - rest_lb[ce]
                cuts[1] = cutoff - cur
                cuts[2] = cuts[0]
                l_c, l_a, l_v, min_w = lagrangian(
                    d, ce, so, nzk, nnz, c, de, S, isopen, need, dnext, mus[d], iters, step,
                    cuts, wv, wm,
                )  # fmt: skip
                b_lag = cur + l_c + rest_lb[ce]
                bound = max(bound, b_lag, cur + l_a, cur + l_v + rest_lb[ce])
            if bound < cutoff:
                # children of agent d, sorted by their bound
                lo = assign[d - 1] if d > 0 and same_prev[d] else 0
                only_open = need == n - d
                nc = 0
                for m in range(lo, m_):
                    if only_open and not isopen[m]:
                        continue
                    q = max(b_ind - min_d + urow[m], b_lag - min_w + wrow[m])
                    if q >= cutoff:
                        continue
                    t = nc
                    while t > 0 and qv[d, t - 1] > q:
                        qv[d, t] = qv[d, t - 1]
                        cand[d, t] = cand[d, t - 1]
                        t -= 1
                    qv[d, t] = q
                    cand[d, t] = m
                    nc += 1
                ncand[d] = nc
                pos[d] = 0
                cur_at[d] = cur
                if nc == 0:
                    bound = INF
        # ---- move: descend into the next child, or backtrack ----
        if deadline < INF and (nodes & 1023) == 0 and _now() > deadline:
            proven = False
            break
        if not (bound < inc - tol and d < n):
            while True:  # backtrack to the deepest level with a promising untried child
                d -= 1
                if d < 0:
                    break
                m = assign[d]
                for kd in range(k):
                    S[m, kd] -= so[d, kd]
                cnt[m] -= 1
                assign[d] = -1
                cur = cur_at[d]
                if pos[d] < ncand[d] and qv[d, pos[d]] < inc - tol:
                    break
            if d < 0:
                break
        m = cand[d, pos[d]]
        pos[d] += 1
        cur = cur_at[d] + _marginal(d, m, so, sq, c, de, S)
        cnt[m] += 1
        for kd in range(k):
            S[m, kd] += so[d, kd]
        assign[d] = m
        for m in range(m_):
            for kd in range(k):
                mus[d + 1, m, kd] = mus[d, m, kd]
        d += 1

    lb = inc
    if not proven:
        for t in range(max(d, 0)):
            if pos[t] < ncand[t] and qv[t, pos[t]] < lb:
                lb = qv[t, pos[t]]
        if d < n and bound < lb:
            lb = bound
    return inc, best, lb, proven, nodes
