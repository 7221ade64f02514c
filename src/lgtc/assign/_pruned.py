"""The local search of ``_kernels.local_search`` with pruned rounds of moves and swaps (numba):
the same decisions, in the same order, on the same values, with most candidates never
evaluated. Each skip rests on a lower bound of the change of the value that is at least the
acceptance threshold plus a rounding margin (``MARGIN`` of a bound of the terms' magnitudes,
far above the float64 error of either expression); every candidate not skipped is evaluated
with ``_kernels``' own expression and accepted the same way.

*Moves.* With agent ``i`` taken out of ``f = a_i``, moving it to ``m`` changes the value by
``d_m = c_im - 2 so_i . r_m + |so_i|^2 - out`` (``r_m = de_m - S_m``, ``out`` its marginal at
``f``); since ``so >= 0``, ``so_i . r_m <= so_i . R`` with ``R_l >= max_m r_ml``, so
``d_m >= c_im + (|so_i|^2 - out - 2 so_i . R)``: a read of ``c_im`` instead of a K-term product
for every consumer that cannot beat the best move found so far.

*Swaps.* With the potential ``phi_x(m) = c_xm - 2 so_x . r_m``, the change of the value when
agents ``i`` (at ``f``) and ``j`` (at ``g = a_j``) swap is, expanded,

    d_ij = [phi_j(f) - phi_j(g)] + [phi_i(g) - phi_i(f)] + 2 |so_i - so_j|^2
         >= T[g, f] + phi_i(g) - phi_i(f),    T[g, f] = min_{x: a_x = g} phi_x(f) - phi_x(g),

so every pair of agent ``i`` with an agent at ``g`` is rejected when that bound is at least
``-tol`` plus the margin. After an accepted swap the entries of ``T`` of the two consumers
are updated (``O(n K)``: every agent's potential there, and their members' rows), so the
bound holds for the pairs after it. The potentials are computed where they are read, not
stored: a stored ``[n, M]`` matrix has its two columns rewritten at every accepted swap, a
cache miss per agent, which at N = 3000 (hundreds of swaps in a warm round) cost more than the
swaps saved. A round costs ``O(n M K)`` for the table and the candidates instead of
``O(n^2 K)``, plus ``O(n K)`` per accepted swap.

At N = 1000, M = 250 the env's warm reassignment (one round of moves and swaps) was dominated
by these two rounds (docs/design.md, "Swarm scale").
"""

from __future__ import annotations

import numba as nb
import numpy as np

from ._kernels import _marginal, _repair, _swap, _swap_delta

INF = np.inf
#: The rounding margin of the skip test, as a fraction of the terms' magnitude.
MARGIN = 1e-9


@nb.njit(cache=True)
def local_search_pruned(a, so, sq, c, de, cover: bool, z: int, tol: float, max_rounds: int):
    """``_kernels.local_search`` (same arguments, the same ``a`` at the end, bit for bit) with
    the pruned rounds of the module doc."""
    S, cnt = _repair(a, so, sq, c, de, cover, z)
    improved = True
    rounds = 0
    while improved and rounds != max_rounds:
        rounds += 1
        improved = _move_round_pruned(a, so, sq, c, de, cover, z, tol, S, cnt)
        improved = _swap_round_pruned(a, so, c, de, tol, S) or improved


@nb.njit(cache=True)
def _move_round_pruned(a, so, sq, c, de, cover: bool, z: int, tol: float, S, cnt) -> bool:
    """``_kernels._move_round`` with the skip test of the module doc; whether one moved."""
    n, k = so.shape
    m_ = de.shape[0]
    R = np.full(k, -INF)  # R_l >= r_ml for every m: r_f grows when an agent leaves f
    rtot = 0.0  # |r_ml| <= de_ml + sum_x so_xl
    for kd in range(k):
        for m in range(m_):
            R[kd] = max(R[kd], de[m, kd] - S[m, kd])
        rtot = max(rtot, de[:, kd].max() + so[:, kd].sum())
    somax = so.max()
    margin = MARGIN * (1.0 + 2.0 * np.abs(c).max() + 4.0 * k * somax * (rtot + somax))
    improved = False
    unc = 0
    for m in range(m_):
        unc += cnt[m] == 0
    for i in range(n):
        f = a[i]
        sr = 0.0
        for kd in range(k):
            S[f, kd] -= so[i, kd]
            R[kd] = max(R[kd], de[f, kd] - S[f, kd])
            sr += so[i, kd] * R[kd]
        out = _marginal(i, f, so, sq, c, de, S)
        bnd = sq[i] - out - 2.0 * sr  # d_m >= c_im + bnd
        best, bm = -tol, -1
        for m in range(m_):
            if m == f:
                continue
            if cover and cnt[f] == 1 and cnt[m] > 0 and unc + 1 > z:
                continue
            if c[i, m] + bnd >= best + margin:
                continue
            d = _marginal(i, m, so, sq, c, de, S) - out
            if d < best:
                best, bm = d, m
        if bm < 0:
            bm = f
        else:
            improved = True
            unc += (cnt[f] == 1) - (cnt[bm] == 0)
            cnt[f] -= 1
            cnt[bm] += 1
            a[i] = bm
        for kd in range(k):
            S[bm, kd] += so[i, kd]
    return improved


@nb.njit(cache=True)
def _potential_row(x: int, c, so, r2, row) -> None:
    """``row[m] = phi_x(m) = c_xm - so_x . r2_m`` for every consumer (``r2 = 2 (de - S)``)."""
    k = so.shape[1]
    for m in range(c.shape[1]):
        acc = c[x, m]
        for kd in range(k):
            acc -= so[x, kd] * r2[m, kd]
        row[m] = acc


@nb.njit(cache=True)
def _table(a, c, so, r2, pa, row):
    """``U [M, M]``: ``U[m, h] = min_{x: a_x = h} phi_x(m) - phi_x(h)`` (inf: no agent at
    ``h``; the table ``T[h, m]`` of the module doc, transposed so that an agent's candidates
    read one row); ``pa[x] = phi_x(a_x)`` filled in place."""
    m_ = c.shape[1]
    T = np.full((m_, m_), INF)
    for x in range(a.shape[0]):
        _potential_row(x, c, so, r2, row)
        h = a[x]
        pa[x] = row[h]
        for m in range(m_):
            v = row[m] - pa[x]
            if v < T[h, m]:
                T[h, m] = v
    return np.ascontiguousarray(T.T)


@nb.njit(cache=True)
def _retable(U, a, c, cT, so, r2, pa, row, f: int, g: int) -> None:
    """``_table``'s entries and ``pa`` in place after agents at ``f`` and ``g`` swapped (the
    members and potentials of ``f`` and ``g`` changed; ``r2`` already updated): ``pa`` of
    their members, the entries ``U[f, :]``, ``U[g, :]`` (every agent's potential at ``f``,
    ``g``: ``cT = c^T`` read along rows) and ``U[:, f]``, ``U[:, g]`` (their members' rows)."""
    m_ = U.shape[0]
    k = so.shape[1]
    for m in range(m_):
        U[f, m] = U[g, m] = U[m, f] = U[m, g] = INF
    for x in range(a.shape[0]):
        h = a[x]
        if h in (f, g):
            _potential_row(x, c, so, r2, row)
            pa[x] = row[h]
            for m in range(m_):
                U[m, h] = min(U[m, h], row[m] - pa[x])
        else:
            vf, vg = cT[f, x], cT[g, x]
            for kd in range(k):
                vf -= so[x, kd] * r2[f, kd]
                vg -= so[x, kd] * r2[g, kd]
            U[f, h] = min(U[f, h], vf - pa[x])
            U[g, h] = min(U[g, h], vg - pa[x])


@nb.njit(cache=True)
def _candidates(i: int, f: int, U, c, so, r2, row, bar: float, ok) -> None:
    """``ok[g]``: whether the bound lets a pair of agent ``i`` (at ``f``) with an agent at
    ``g`` improve by more than ``tol`` (``bar = -tol + margin``)."""
    _potential_row(i, c, so, r2, row)
    for g in range(U.shape[0]):
        ok[g] = U[f, g] + (row[g] - row[f]) < bar


@nb.njit(cache=True)
def _swap_round_pruned(a, so, c, de, tol: float, S) -> bool:
    """``_kernels._swap_round`` with the skip test of the module doc; whether a swap was
    made."""
    n, k = so.shape
    m_ = de.shape[0]
    r2 = np.empty((m_, k))  # 2 (de - S), kept current
    for m in range(m_):
        for kd in range(k):
            r2[m, kd] = 2.0 * (de[m, kd] - S[m, kd])
    row = np.empty(m_)
    pa = np.empty(n)
    U = _table(a, c, so, r2, pa, row)
    cT = np.ascontiguousarray(c.T)
    # a bound of every term's magnitude over the round: |r_ml| <= de_ml + sum_x so_xl
    rtot = 0.0
    for kd in range(k):
        rtot = max(rtot, de[:, kd].max() + so[:, kd].sum())
    cmax, somax = np.abs(c).max(), so.max()
    pmax = cmax + 2.0 * k * somax * rtot
    bar = -tol + MARGIN * (1.0 + 2.0 * pmax + 4.0 * cmax + 4.0 * k * (rtot + somax) ** 2)
    ok = np.empty(m_, np.bool_)
    improved = False
    for i in range(n):
        _candidates(i, a[i], U, c, so, r2, row, bar, ok)
        for j in range(i + 1, n):
            f, g = a[i], a[j]
            if f == g or not ok[g]:
                continue
            if _swap_delta(i, j, f, g, so, c, de, S) < -tol:
                improved = True
                _swap(i, j, f, g, a, so, S)
                for kd in range(k):
                    r2[f, kd] = 2.0 * (de[f, kd] - S[f, kd])
                    r2[g, kd] = 2.0 * (de[g, kd] - S[g, kd])
                _retable(U, a, c, cT, so, r2, pa, row, f, g)
                _candidates(i, a[i], U, c, so, r2, row, bar, ok)
    return improved
