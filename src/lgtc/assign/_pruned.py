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
``-tol`` plus the margin. After an accepted swap the potentials of the two consumers and the
table ``T`` are updated, so the bound holds for the pairs after it. A round costs ``O(n M K)``
for the potentials and ``O(n M)`` for the table instead of ``O(n^2 K)``.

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
def _potentials(phi, so, c, de, S, ms) -> float:
    """``phi[x, m] = phi_x(m) = c_xm - 2 so_x . (de_m - S_m)`` in place for the consumers
    ``ms`` and every agent; returns the largest ``|phi|`` written."""
    n, k = so.shape
    r = np.empty((ms.shape[0], k))
    for t in range(ms.shape[0]):
        for kd in range(k):
            r[t, kd] = 2.0 * (de[ms[t], kd] - S[ms[t], kd])
    pmax = 0.0
    for x in range(n):
        for t in range(ms.shape[0]):
            acc = c[x, ms[t]]
            for kd in range(k):
                acc -= so[x, kd] * r[t, kd]
            phi[x, ms[t]] = acc
            pmax = max(pmax, abs(acc))
    return pmax


@nb.njit(cache=True)
def _magnitude(so, de, S, pmax: float, cmax: float) -> float:
    """A bound of the magnitudes of the terms of either expression of ``d_ij``: ``|phi|``
    (``pmax``), ``|c|`` (``cmax``) and ``(|r| + |so|)^2`` per kind."""
    k = so.shape[1]
    rmax = 0.0
    for m in range(de.shape[0]):
        for kd in range(k):
            rmax = max(rmax, abs(de[m, kd] - S[m, kd]))
    return 1.0 + 2.0 * pmax + 4.0 * cmax + 4.0 * k * (rmax + so.max()) ** 2


@nb.njit(cache=True)
def _table(phi, a, m_: int):
    """``T [M, M]``: ``T[h, m] = min_{x: a_x = h} phi_x(m) - phi_x(h)`` (inf: no agent at h)."""
    T = np.full((m_, m_), INF)
    for x in range(a.shape[0]):
        h = a[x]
        for m in range(m_):
            v = phi[x, m] - phi[x, h]
            if v < T[h, m]:
                T[h, m] = v
    return T


@nb.njit(cache=True)
def _retable(T, phi, a, f: int, g: int) -> None:
    """``_table``'s entries in place after agents at ``f`` and ``g`` swapped (the members and
    potentials of ``f`` and ``g`` changed): rows ``f``, ``g`` and columns ``f``, ``g``."""
    m_ = T.shape[0]
    for m in range(m_):
        T[f, m] = T[g, m] = T[m, f] = T[m, g] = INF
    for x in range(a.shape[0]):
        h = a[x]
        base = phi[x, h]
        if h in (f, g):
            for m in range(m_):
                v = phi[x, m] - base
                if v < T[h, m]:
                    T[h, m] = v
        else:
            T[h, f] = min(T[h, f], phi[x, f] - base)
            T[h, g] = min(T[h, g], phi[x, g] - base)


@nb.njit(cache=True)
def _candidates(i: int, f: int, phi, T, bar: float, ok) -> None:
    """``ok[g]``: whether the bound lets a pair of agent ``i`` (at ``f``) with an agent at
    ``g`` improve by more than ``tol`` (``bar = -tol + margin``)."""
    for g in range(T.shape[0]):
        ok[g] = T[g, f] + (phi[i, g] - phi[i, f]) < bar


@nb.njit(cache=True)
def _swap_round_pruned(a, so, c, de, tol: float, S) -> bool:
    """``_kernels._swap_round`` with the skip test of the module doc; whether a swap was
    made."""
    n = so.shape[0]
    m_ = de.shape[0]
    phi = np.empty((n, m_))
    pmax = _potentials(phi, so, c, de, S, np.arange(m_))
    T = _table(phi, a, m_)
    cmax = np.abs(c).max()
    bar = -tol + MARGIN * _magnitude(so, de, S, pmax, cmax)
    ok = np.empty(m_, np.bool_)
    improved = False
    for i in range(n):
        _candidates(i, a[i], phi, T, bar, ok)
        for j in range(i + 1, n):
            f, g = a[i], a[j]
            if f == g or not ok[g]:
                continue
            if _swap_delta(i, j, f, g, so, c, de, S) < -tol:
                improved = True
                _swap(i, j, f, g, a, so, S)
                two = np.array([f, g])  # the consumers whose S changed
                pmax = max(pmax, _potentials(phi, so, c, de, S, two))
                _retable(T, phi, a, f, g)
                bar = -tol + MARGIN * _magnitude(so, de, S, pmax, cmax)
                _candidates(i, a[i], phi, T, bar, ok)
    return improved
