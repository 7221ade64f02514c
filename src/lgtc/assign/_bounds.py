"""Lower bounds used by the branch and bound of ``_bnb`` (numba).

At a node, agents ``0 .. d-1`` are placed, ``S`` [M, K] is what they deliver and ``r = de - S``
the residual demand. The remaining agents ``R = d .. n-1`` add
``sum_m (|X_m|^2 - 2 r_m . X_m) + sum_{j in R} c_{j,a_j}`` (``X_m``: their supply to ``m``).
Both bounds below are valid because supplies are >= 0:

- independent: ``sum_j min_m u_jm(S)`` (each agent alone; the cross terms ``2 so_i . so_j``
  between agents of ``R`` are >= 0 and dropped);
- Lagrangian (the convex relaxation of Eq. QP): for any prices ``mu`` [M, K],
  ``sum_l min{sum_m X_ml^2 - (2 r_ml + mu_ml) X_ml : X_.l >= 0, sum_m X_ml = cap_l}``
  ``+ sum_j min_m (c_jm + mu_m . so_j)`` with ``cap_l = sum_{j in R} so_jl``; the first part
  is a water filling.

Each bound is split into the part of the current component (agents ``d .. ce-1`` and their
kinds) and the rest. For the column constraint both also give, per agent, the extra cost of
going to an open consumer (``extra``) and, per open consumer, the least extra cost of sending
a current-component agent there (``ecov``).
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._kernels import _marginal, water_fill

INF = np.inf


@nb.njit(cache=True)
def sort_prefix(x, n: int) -> None:
    """Sort ``x[:n]`` in place (insertion sort: ``n`` is small)."""
    for i in range(1, n):
        v = x[i]
        t = i
        while t > 0 and x[t - 1] > v:
            x[t] = x[t - 1]
            t -= 1
        x[t] = v


@nb.njit(cache=True)
def smallest_sum(x, n: int, k: int) -> float:
    """Sum of the ``k`` smallest of ``x[:n]`` (sorts ``x[:n]`` in place)."""
    sort_prefix(x, n)
    acc = 0.0
    for i in range(k):
        acc += x[i]
    return acc


@nb.njit(cache=True)
def cover_penalty(ecov, dnext, isopen, need: int) -> float:
    """Least extra cost of covering ``need`` open consumers: covering ``m`` costs at least
    ``kappa_m = min(ecov[m], dnext[m])`` (an agent of the current component, or a later
    component), and covering a set costs at least its largest ``kappa``; so the ``need``-th
    smallest ``kappa`` over open consumers (0 if ``need <= 0``)."""
    if need <= 0:
        return 0.0
    kap = np.empty(isopen.shape[0])
    t = 0
    for m in range(isopen.shape[0]):
        if isopen[m]:
            kap[t] = min(ecov[m], dnext[m])
            t += 1
    if need > t:
        return INF
    sort_prefix(kap, t)
    return kap[need - 1]


@nb.njit(cache=True)
def independent(d, ce, so, sq, c, de, S, isopen, urow, extra, ecov):
    """Independent bound: returns ``(sum over the component, sum over all, min_m u_dm)`` and
    fills ``urow`` [M] (``u_dm``), ``extra`` [n - d] and ``ecov`` [M]."""
    n = so.shape[0]
    m_ = de.shape[0]
    tot_c = 0.0
    tot_a = 0.0
    min_d = 0.0
    for m in range(m_):
        ecov[m] = INF
    row = np.empty(m_)
    for j in range(d, n):
        bj, bu = INF, INF
        for m in range(m_):
            u = _marginal(j, m, so, sq, c, de, S)
            row[m] = u
            urow[m] = u if j == d else urow[m]
            if u < bj:
                bj = u
            if isopen[m] and u < bu:
                bu = u
        if j == d:
            min_d = bj
        if j < ce:
            tot_c += bj
            for m in range(m_):
                if isopen[m]:
                    ecov[m] = min(ecov[m], row[m] - bj)
        tot_a += bj
        extra[j - d] = bu - bj
    return tot_c, tot_a, min_d


@nb.njit(cache=True)
def lagrangian(d, ce, so, nzk, nnz, c, de, S, isopen, need, dnext, mu, iters, step, cuts, wv, wm):
    """Best Lagrangian bounds over at most ``iters`` supergradient steps from ``mu`` [M, K].

    Returns ``(L_comp, L_all, L_cover, min_m w_dm)``: ``L_comp`` covers the component's agents
    and kinds, ``L_all`` everything plus the ``need`` smallest extras, ``L_cover`` is
    ``L_comp`` plus ``cover_penalty`` (``-inf`` unless ``need > 0``). ``mu`` ends at the
    prices of the best ``L_comp`` and ``wv[0]`` [M] at the matching ``w_dm``. Stops once a
    bound reaches its cut in ``cuts`` [3] (the node is pruned), when ``L_comp`` stalls, or
    when the supergradient vanishes. ``wv`` [7, M], ``wm`` [3, M, K] are scratch.
    """
    n, k = so.shape
    m_ = de.shape[0]
    wrow, wtmp, a, srt, xcol, ecov, row = wv[0], wv[1], wv[2], wv[3], wv[4], wv[5], wv[6]
    X, B, mu_best = wm[0], wm[1], wm[2]
    cap = np.zeros(k)
    capc = np.zeros(k)
    extra = np.zeros(n)
    for j in range(d, n):
        for t in range(nnz[j]):
            kd = nzk[j, t]
            cap[kd] += so[j, kd]
            if j < ce:
                capc[kd] += so[j, kd]
    best_c, best_a, best_v, min_wd = -INF, -INF, -INF, 0.0
    stall = 0
    for it in range(iters):
        lk_c = 0.0
        lk_a = 0.0
        for kd in range(k):
            if cap[kd] > 0.0:
                for m in range(m_):
                    a[m] = 2.0 * (de[m, kd] - S[m, kd]) + mu[m, kd]
                v = water_fill(a, cap[kd], xcol, srt)
                for m in range(m_):
                    X[m, kd] = xcol[m]
                lk_a += v
                if capc[kd] > 0.0:
                    lk_c += v
        for m in range(m_):
            ecov[m] = INF
            for kd in range(k):
                B[m, kd] = 0.0
        lw_c = 0.0
        lw_a = 0.0
        mwd = 0.0
        for j in range(d, n):
            bw, bu, bm = INF, INF, 0
            for m in range(m_):
                w = c[j, m]
                for t in range(nnz[j]):
                    kd = nzk[j, t]
                    w += mu[m, kd] * so[j, kd]
                wtmp[m] = w if j == d else wtmp[m]
                row[m] = w
                if w < bw:
                    bw, bm = w, m
                if isopen[m] and w < bu:
                    bu = w
            if j == d:
                mwd = bw
            for t in range(nnz[j]):
                kd = nzk[j, t]
                B[bm, kd] += so[j, kd]
            lw_a += bw
            if j < ce:
                lw_c += bw
                for m in range(m_):
                    if isopen[m]:
                        ecov[m] = min(ecov[m], row[m] - bw)
            extra[j - d] = bu - bw
        l_c = lk_c + lw_c
        l_a = lk_a + lw_a
        if need > 0:
            best_v = max(best_v, l_c + cover_penalty(ecov, dnext, isopen, need))
            l_a += smallest_sum(extra, n - d, need)
        if l_c > best_c + 1e-9 * (1.0 + abs(l_c)):
            stall = 0
        else:
            stall += 1
        if l_c > best_c:
            best_c = l_c
            min_wd = mwd
            for m in range(m_):
                wrow[m] = wtmp[m]
                for kd in range(k):
                    mu_best[m, kd] = mu[m, kd]
        best_a = max(best_a, l_a)
        if best_c >= cuts[0] or best_a >= cuts[1] or best_v >= cuts[2] or stall >= 4:
            break
        g = step / (1.0 + it)
        gg = 0.0
        for kd in range(k):
            if cap[kd] > 0.0:
                for m in range(m_):
                    t = B[m, kd] - X[m, kd]
                    mu[m, kd] += 2.0 * g * t
                    gg += t * t
        if gg < 1e-24:  # zero supergradient: mu is optimal
            break
    for m in range(m_):
        for kd in range(k):
            mu[m, kd] = mu_best[m, kd]
    return best_c, best_a, best_v, min_wd
